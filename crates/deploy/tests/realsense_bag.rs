//! The ROS1 `.bag` of older RealSense Viewers (tests/realsense/make_bag_fixture.py: the
//! frames of orchard_raw.db3, which pyrealsense2 2.59.1 recorded, in librealsense's ROS1
//! layout, written by rosbags 0.11.9) reads into the same `Recording` as the `.db3`;
//! truncated, damaged and depth-less bags are typed errors.

use citrus_robot::realsense::{CameraError, Recording};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/realsense")
        .join(name)
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("citrus-realsense-bag-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn the_bag_reads_to_the_same_recording_as_the_db3() {
    let bag = Recording::open(&fixture("orchard.bag")).unwrap();
    let db3 = Recording::open(&fixture("orchard_raw.db3")).unwrap();
    assert_eq!(bag.color_frames.len(), 3);
    assert_eq!(bag.pairs(), db3.pairs());
    assert_eq!(bag.color, db3.color);
    assert_eq!(bag.depth, db3.depth);
    assert_eq!(bag.depth_units_m, db3.depth_units_m);
    assert_eq!(bag.depth_units_m, 0.0001);
    assert_eq!(bag.depth_to_color, db3.depth_to_color);
    for (b, d) in [
        (&bag.color_frames, &db3.color_frames),
        (&bag.depth_frames, &db3.depth_frames),
    ] {
        assert_eq!(b.len(), d.len());
        for (fb, fd) in b.iter().zip(d.iter()) {
            assert_eq!(fb.timestamp_ms, fd.timestamp_ms);
            assert_eq!(fb.frame_number, fd.frame_number);
            assert_eq!(fb.record_time_ns, fd.record_time_ns);
        }
    }
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("orchard_truth.json")).unwrap())
            .unwrap();
    for i in 0..3 {
        assert_eq!(bag.depth_image(i).unwrap(), db3.depth_image(i).unwrap());
        assert_eq!(bag.color_image(i).unwrap(), db3.color_image(i).unwrap());
        assert_eq!(bag.aligned_depth(i).unwrap(), db3.aligned_depth(i).unwrap());
        let m = bag.depth_median_mm(i).unwrap();
        assert_eq!(m, db3.depth_median_mm(i).unwrap());
        assert_eq!(m, truth["frames"][i]["depth_median_mm"].as_f64());
    }
    assert!(matches!(
        bag.color_image(3),
        Err(CameraError::NoSuchFrame { index: 3, .. })
    ));
}

#[test]
fn an_lz4_bag_reads_as_the_uncompressed_one() {
    // librealsense's recorder compresses chunks with LZ4 by default.
    let lz4 = Recording::open(&fixture("orchard_lz4.bag")).unwrap();
    let raw = Recording::open(&fixture("orchard.bag")).unwrap();
    assert_eq!(lz4.summary().unwrap()["frames"], 3);
    let (mut a, mut b) = (lz4.summary().unwrap(), raw.summary().unwrap());
    a.as_object_mut().unwrap().remove("path");
    b.as_object_mut().unwrap().remove("path");
    assert_eq!(a, b);
    for i in 0..3 {
        assert_eq!(lz4.depth_image(i).unwrap(), raw.depth_image(i).unwrap());
        assert_eq!(lz4.color_image(i).unwrap(), raw.color_image(i).unwrap());
    }
    // A damaged LZ4 chunk: a typed error naming the chunk, not a panic.
    let mut bytes = std::fs::read(fixture("orchard_lz4.bag")).unwrap();
    let at = bytes
        .windows(15)
        .position(|w| w == b"compression=lz4")
        .unwrap();
    let n = bytes.len();
    for b in &mut bytes[at + 200..(at + 1200).min(n)] {
        *b ^= 0x5a;
    }
    let p = scratch("bad_lz4.bag");
    std::fs::write(&p, &bytes).unwrap();
    let e = Recording::open(&p).err().unwrap();
    assert!(matches!(e, CameraError::BadBag { .. }), "{e}");
}

fn camera_json(path: &Path, out: &Path) -> Value {
    let o = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["camera", "--camera"])
        .arg(path)
        .arg("--json")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut j: Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
    assert_eq!(j["path"], path.display().to_string());
    j.as_object_mut().unwrap().remove("path");
    j
}

#[test]
fn deploy_camera_writes_the_same_json_for_the_bag_as_for_the_db3() {
    let bag = camera_json(&fixture("orchard.bag"), &scratch("bag.json"));
    let db3 = camera_json(&fixture("orchard.db3"), &scratch("db3.json"));
    assert_eq!(bag, db3);
    assert_eq!(bag["frames"], 3);
    assert_eq!(bag["depth"]["units_m"], 0.0001);
}

fn cli_error(path: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["camera", "--camera"])
        .arg(path)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{path:?}");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_bag_without_depth_is_a_typed_error() {
    let e = Recording::open(&fixture("color_only.bag")).err().unwrap();
    assert!(
        matches!(
            e,
            CameraError::NoStream {
                stream: "Depth",
                ..
            }
        ),
        "{e}"
    );
    let err = cli_error(&fixture("color_only.bag"));
    assert!(err.contains("no Depth stream"), "{err}");
    assert!(err.contains("color_only.bag"), "{err}");
}

#[test]
fn truncated_and_damaged_bags_are_typed_errors() {
    let bytes = std::fs::read(fixture("orchard.bag")).unwrap();
    let n = bytes.len();
    for cut in [n / 2, n - 1, n - 100, n / 3, 4200, 100, 20, 13] {
        let p = scratch(&format!("cut{cut}.bag"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = Recording::open(&p)
            .err()
            .unwrap_or_else(|| panic!("cut at {cut} opened"));
        assert!(matches!(e, CameraError::BadBag { .. }), "cut at {cut}: {e}");
        assert!(e.to_string().contains("truncated"), "cut at {cut}: {e}");
    }
    // The bag header record's length (just after the magic) far past the end.
    let mut huge = bytes.clone();
    huge[13..17].copy_from_slice(&u32::MAX.to_le_bytes());
    let p = scratch("huge.bag");
    std::fs::write(&p, &huge).unwrap();
    let e = Recording::open(&p).err().unwrap();
    assert!(matches!(e, CameraError::BadBag { at: 13, .. }), "{e}");
    // A chunk claiming another compression: a typed refusal naming it.
    let at = bytes
        .windows(16)
        .position(|w| w == b"compression=none")
        .unwrap();
    let mut bz2 = bytes.clone();
    bz2[at + 12..at + 16].copy_from_slice(b"bz2\0");
    let p = scratch("bz2.bag");
    std::fs::write(&p, &bz2).unwrap();
    let e = Recording::open(&p).err().unwrap();
    assert!(
        matches!(&e, CameraError::UnsupportedCompression { compression, .. } if compression.starts_with("bz2")),
        "{e}"
    );
    // The CLI: exit 1, the file and the reason.
    let p = scratch(&format!("cut{}.bag", n / 2));
    let err = cli_error(&p);
    assert!(err.contains("damaged ROS1 bag"), "{err}");
    assert!(err.contains(&format!("cut{}.bag", n / 2)), "{err}");
}
