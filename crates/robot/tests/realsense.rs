//! RealSense recordings the reader must refuse or must not touch: a FIFO or a folder given as
//! a recording, a WAL-mode rosbag2 `.db3` (read without writing `-shm`/`-wal` beside it),
//! names holding URI syntax, and extrinsics that are no rigid transform. The recordings are
//! built here: a small rosbag2 `.db3` in librealsense's layout (raw 8x6 frames, the
//! stream-level `camera_info` text, `Depth_Units`, `tf` text), written with rusqlite.

use citrus_robot::realsense::bag::Bag;
use citrus_robot::realsense::{CameraError, Recording};
use rusqlite::Connection;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

/// A scratch folder unique to this test process and `tag`.
fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "citrus-robot-realsense-{}-{tag}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// CDR `std_msgs/String`.
fn cdr_string(text: &str) -> Vec<u8> {
    let mut m = vec![0, 1, 0, 0];
    m.extend((text.len() as u32 + 1).to_le_bytes());
    m.extend(text.as_bytes());
    m.push(0);
    m
}

/// CDR `sensor_msgs/Image` with an empty frame id.
fn cdr_image(enc: &str, w: u32, h: u32, step: u32, data: &[u8]) -> Vec<u8> {
    let mut m = vec![0, 1, 0, 0];
    m.extend(0u32.to_le_bytes()); // stamp.sec
    m.extend(0u32.to_le_bytes()); // stamp.nanosec
    m.extend(1u32.to_le_bytes()); // frame_id "" (its NUL)
    m.push(0);
    let pad = |m: &mut Vec<u8>| {
        while !(m.len() - 4).is_multiple_of(4) {
            m.push(0);
        }
    };
    pad(&mut m);
    m.extend(h.to_le_bytes());
    m.extend(w.to_le_bytes());
    m.extend((enc.len() as u32 + 1).to_le_bytes());
    m.extend(enc.as_bytes());
    m.push(0);
    m.push(0); // is_bigendian
    pad(&mut m);
    m.extend(step.to_le_bytes());
    m.extend((data.len() as u32).to_le_bytes());
    m.extend(data);
    m
}

const W: u32 = 8;
const H: u32 = 6;
const COLOR_TF: &str = "/device_0/sensor_1/Color_0/tf/ref_1";
const IDENTITY_TF: &str = "rotation=1,0,0,0,1,0,0,0,1;translation=0,0,0";

/// Writes a recording of 3 frame pairs to `path` in `journal` mode, with `color_tf` as the
/// colour stream's extrinsics text.
fn write_recording(path: &Path, journal: &str, color_tf: &str) {
    let c = Connection::open(path).unwrap();
    let mode: String = c
        .query_row(&format!("PRAGMA journal_mode={journal}"), [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, journal.to_lowercase());
    c.execute_batch(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
             serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
             timestamp INTEGER NOT NULL, data BLOB NOT NULL);",
    )
    .unwrap();
    let intrinsics = format!("width={W};height={H};fx=6;ppx=4;fy=6;ppy=3");
    let depth: Vec<u8> = (0..W * H)
        .flat_map(|i| (1000 + i as u16).to_le_bytes())
        .collect();
    let color: Vec<u8> = (0..W * H * 3).map(|i| i as u8).collect();
    let topics: [(&str, &str, Vec<Vec<u8>>); 7] = [
        (
            "/device_0/sensor_0/Depth_0/image/data",
            "sensor_msgs/msg/Image",
            vec![cdr_image("mono16", W, H, W * 2, &depth); 3],
        ),
        (
            "/device_0/sensor_1/Color_0/image/data",
            "sensor_msgs/msg/Image",
            vec![cdr_image("rgb8", W, H, W * 3, &color); 3],
        ),
        (
            "/device_0/sensor_0/Depth_0/camera_info",
            "std_msgs/msg/String",
            vec![cdr_string(&intrinsics)],
        ),
        (
            "/device_0/sensor_1/Color_0/camera_info",
            "std_msgs/msg/String",
            vec![cdr_string(&intrinsics)],
        ),
        (
            "/device_0/sensor_0/option/Depth_Units/value",
            "std_msgs/msg/String",
            vec![cdr_string("0.001000")],
        ),
        (
            "/device_0/sensor_0/Depth_0/tf/ref_1",
            "std_msgs/msg/String",
            vec![cdr_string(IDENTITY_TF)],
        ),
        (COLOR_TF, "std_msgs/msg/String", vec![cdr_string(color_tf)]),
    ];
    for (id, (name, typ, msgs)) in topics.iter().enumerate() {
        c.execute(
            "INSERT INTO topics VALUES (?1, ?2, ?3, 'cdr', '')",
            rusqlite::params![id as i64 + 1, name, typ],
        )
        .unwrap();
        for (k, data) in msgs.iter().enumerate() {
            c.execute(
                "INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
                rusqlite::params![id as i64 + 1, 1_000_000_000 + k as i64 * 33_000_000, data],
            )
            .unwrap();
        }
    }
}

fn sidecars(p: &Path) -> Vec<PathBuf> {
    ["-shm", "-wal", "-journal"]
        .iter()
        .map(|s| PathBuf::from(format!("{}{s}", p.display())))
        .filter(|f| f.exists())
        .collect()
}

#[test]
fn a_wal_mode_recording_is_read_without_writing_beside_it() {
    let d = scratch("wal");
    let p = d.join("rec.db3");
    write_recording(&p, "WAL", IDENTITY_TF);
    // The writer's own -wal/-shm (if its close left any) are not the reader's.
    for f in sidecars(&p) {
        std::fs::remove_file(f).unwrap();
    }
    let header = std::fs::read(&p).unwrap();
    assert_eq!((header[18], header[19]), (2, 2), "not a WAL-mode file");
    let rec = Recording::open(&p).unwrap();
    assert_eq!(rec.pairs(), [(0, 0), (1, 1), (2, 2)]);
    assert_eq!(rec.depth_units_m, 0.001);
    assert_eq!(rec.depth_image(2).unwrap().get(1, 0), Some(1001));
    assert_eq!(rec.color_image(1).unwrap()[..3], [0, 1, 2]);
    let median = rec.depth_median_mm(0).unwrap().unwrap();
    assert!((median - 1023.5).abs() < 1e-9, "{median}");
    assert_eq!(sidecars(&p), Vec::<PathBuf>::new(), "while open");
    drop(rec);
    assert_eq!(sidecars(&p), Vec::<PathBuf>::new(), "after closing");
    let names: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["rec.db3"]);
    // The control: a plain read-only open of the same file does write beside it.
    let copy = d.join("control.db3");
    std::fs::copy(&p, &copy).unwrap();
    let c = Connection::open_with_flags(&copy, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY).unwrap();
    let _: i64 = c
        .query_row("SELECT count(*) FROM messages", [], |r| r.get(0))
        .unwrap();
    assert!(
        !sidecars(&copy).is_empty(),
        "the fixture shows no WAL side files"
    );
}

#[test]
fn names_with_uri_syntax_open_as_the_file_they_name() {
    let d = scratch("uri");
    let odd = d.join("a ?b#c%41 100%.db3");
    write_recording(&odd, "DELETE", IDENTITY_TF);
    // A file named as the unescaped name would decode ("%41" is "A"): not the one read.
    std::fs::write(d.join("a ?b#cA 100%.db3"), b"not this one").unwrap();
    let rec = Recording::open(&odd).unwrap();
    assert_eq!(rec.pairs().len(), 3);
    assert_eq!(rec.path(), odd);
}

/// `Recording::open` on another thread: Err after at most 5 s instead of a hung test.
fn open_within_5s(p: &Path) -> String {
    let (tx, rx) = mpsc::channel();
    let p2 = p.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(Recording::open(&p2).err().map(|e| e.to_string()));
    });
    rx.recv_timeout(Duration::from_secs(5))
        .unwrap_or_else(|_| panic!("opening {} hangs", p.display()))
        .unwrap_or_else(|| panic!("{} opened", p.display()))
}

#[test]
fn a_fifo_or_a_folder_is_refused_before_it_is_opened() {
    let d = scratch("kinds");
    let folder = d.join("rec.db3");
    std::fs::create_dir(&folder).unwrap();
    let e = open_within_5s(&folder);
    assert_eq!(
        e,
        format!(
            "recording {} is a folder, not a regular file",
            folder.display()
        )
    );
    assert!(!e.contains("disk I/O error"), "{e}");
    let fifo = d.join("pipe.db3");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        citrus_core::skip_test(
            "a_fifo_or_a_folder_is_refused_before_it_is_opened (FIFO part)",
            "mkfifo is not available",
        );
        return;
    }
    // Opening a FIFO with no writer blocks: the old reader hung here.
    let e = open_within_5s(&fifo);
    assert!(
        e.starts_with(&format!("recording {} is ", fifo.display()))
            && e.contains("FIFO")
            && e.ends_with("not a regular file"),
        "{e}"
    );
    let (tx, rx) = mpsc::channel();
    let f2 = fifo.clone();
    std::thread::spawn(move || {
        let _ = tx.send(Bag::open(&f2).err().map(|e| e.to_string()));
    });
    let e = rx
        .recv_timeout(Duration::from_secs(5))
        .expect("Bag::open on a FIFO hangs")
        .expect("Bag::open accepted a FIFO");
    assert!(
        e.contains("FIFO") && e.ends_with("not a regular file"),
        "{e}"
    );
    // A missing file is still an open error.
    let e = Recording::open(&d.join("absent.db3")).err().unwrap();
    assert!(matches!(e, CameraError::Open { .. }), "{e}");
}

#[test]
fn truncated_and_foreign_files_are_still_corrupt() {
    let d = scratch("corrupt");
    let p = d.join("whole.db3");
    write_recording(&p, "DELETE", IDENTITY_TF);
    let bytes = std::fs::read(&p).unwrap();
    for cut in [bytes.len() / 2, 4096, 60] {
        let c = d.join(format!("cut{cut}.db3"));
        std::fs::write(&c, &bytes[..cut]).unwrap();
        let e = Recording::open(&c).err().unwrap();
        assert!(
            matches!(e, CameraError::Corrupt { .. }),
            "cut at {cut}: {e}"
        );
    }
    let t = d.join("text.db3");
    std::fs::write(
        &t,
        b"not a database, just text long enough to look like one ".repeat(40),
    )
    .unwrap();
    let e = Recording::open(&t).err().unwrap();
    assert!(matches!(e, CameraError::Corrupt { .. }), "{e}");
}

#[test]
fn extrinsics_that_are_no_rigid_transform_are_refused_naming_the_recording() {
    let d = scratch("tf");
    for (name, tf, why) in [
        (
            "scaled.db3",
            "rotation=1000,0,0,0,1000,0,0,0,1000;translation=-0.015,0,0",
            "rotation is not orthonormal (|R^T R - I| = 999999)",
        ),
        (
            "zero.db3",
            "rotation=0,0,0,0,0,0,0,0,0;translation=-0.015,0,0",
            "rotation is not orthonormal (|R^T R - I| = 1)",
        ),
        (
            "mirrored.db3",
            "rotation=1,0,0,0,1,0,0,0,-1;translation=-0.015,0,0",
            "rotation is mirrored (det = -1)",
        ),
        (
            "far.db3",
            "rotation=1,0,0,0,1,0,0,0,1;translation=1e308,0,0",
            "translation 1e308 m is over 10 m",
        ),
    ] {
        let p = d.join(name);
        write_recording(&p, "DELETE", tf);
        let e = Recording::open(&p).err().unwrap();
        assert!(matches!(e, CameraError::BadExtrinsics { .. }), "{e}");
        assert_eq!(
            e.to_string(),
            format!("recording {}: extrinsics in {COLOR_TF}: {why}", p.display())
        );
    }
    // A real one (librealsense's six decimals, 15 mm apart) reads.
    let p = d.join("good.db3");
    write_recording(
        &p,
        "DELETE",
        "rotation=0.999999,0.001000,0.000000,-0.001000,0.999999,0.000000,0.000000,0.000000,1.000000;translation=-0.015000,0.000000,0.000000",
    );
    let rec = Recording::open(&p).unwrap();
    assert_eq!(rec.depth_to_color.translation_m[0], -0.015);
}
