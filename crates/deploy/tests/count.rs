//! `deploy count` on a short synthetic row, fed the true boxes as MOT detections (so the
//! figure is the tracker's and the counter's, not a detector's): the files it writes, a
//! count near the truth with poses, and the inputs it refuses.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use citrus_data::synth::v2::{SequenceOptions, SynthV2Options, generate_sequence};

fn deploy(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A 12-frame row and its true boxes as `det.txt` (`frame,-1,x,y,w,h,0.9,-1,-1,-1`).
fn row(dir: &Path) -> PathBuf {
    let seq = SequenceOptions {
        frames: 12,
        size: (640, 360),
        min_visible_px: 20,
        ..Default::default()
    };
    let v2 = SynthV2Options {
        seed: 5,
        ..Default::default()
    };
    generate_sequence(dir, &seq, &v2).unwrap();
    let gt = std::fs::read_to_string(dir.join("gt/gt.txt")).unwrap();
    let mut det = String::new();
    for l in gt.lines() {
        let f: Vec<&str> = l.split(',').collect();
        det.push_str(&format!(
            "{},-1,{},{},{},{},0.9,-1,-1,-1\n",
            f[0], f[2], f[3], f[4], f[5]
        ));
    }
    let p = dir.join("det.txt");
    std::fs::write(&p, det).unwrap();
    p
}

#[test]
fn a_row_is_counted_per_metre_against_its_truth() {
    let d = std::env::temp_dir().join(format!("citrus-count-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let det = row(&d);
    let (images, poses, truth, out) = (
        d.join("images"),
        d.join("poses.json"),
        d.join("gt/fruits.csv"),
        d.join("out"),
    );
    let o = deploy(&[
        "count",
        "--frames",
        s(&images),
        "--poses",
        s(&poses),
        "--detections",
        s(&det),
        "--truth",
        s(&truth),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["counts.csv", "counts.png", "count.json", "tracks.txt"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("count.json")).unwrap()).unwrap();
    let (counted, want) = (
        j["row"]["counted"].as_u64().unwrap(),
        j["row"]["truth"].as_u64().unwrap(),
    );
    // Against the fruit seen in 3 frames or more (what a counter at --min-hits 3 can count;
    // a 12-frame row has many seen only at its ends).
    let err = j["count_error_countable"].as_f64().unwrap();
    assert!(
        want > 20 && err.abs() < 0.15,
        "{counted} counted of {want}: {j}"
    );
    assert!(j["located"].as_u64().unwrap() * 10 >= j["detections"].as_u64().unwrap() * 9);
    let csv = std::fs::read_to_string(out.join("counts.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("from_m,to_m,counted,truth"));
    let (mut c, mut t) = (0, 0);
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        c += f[2].parse::<u64>().unwrap();
        t += f[3].parse::<u64>().unwrap();
    }
    assert_eq!(
        (c, t),
        (counted - j["row"]["unplaced"].as_u64().unwrap(), want)
    );

    // Without poses the row is counted by frames, with no truth.
    let o = deploy(&[
        "count",
        "--frames",
        s(&images),
        "--detections",
        s(&det),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("counts.csv")).unwrap();
    assert!(
        csv.starts_with("from_frame,to_frame,counted\n0,10,"),
        "{csv}"
    );

    // Refused, exit 2, naming the file: boxes past the last frame, poses of another
    // sequence's length, --truth without --poses, an output over an input.
    let short = d.join("short.txt");
    std::fs::write(&short, "13,-1,0,0,5,5,0.9\n").unwrap();
    let few = d.join("few");
    std::fs::create_dir_all(&few).unwrap();
    std::fs::copy(images.join("000001.jpg"), few.join("000001.jpg")).unwrap();
    let over = d.join("over");
    std::fs::create_dir_all(&over).unwrap();
    std::fs::copy(&det, over.join("tracks.txt")).unwrap();
    let over_det = over.join("tracks.txt");
    for (args, want) in [
        (
            vec!["--frames", s(&images), "--detections", s(&short)],
            "frame 13",
        ),
        (
            vec![
                "--frames",
                s(&few),
                "--poses",
                s(&poses),
                "--detections",
                s(&det),
            ],
            "poses.json",
        ),
        (
            vec![
                "--frames",
                s(&images),
                "--detections",
                s(&det),
                "--truth",
                s(&truth),
            ],
            "--poses",
        ),
    ] {
        let mut a = vec!["count"];
        a.extend(args);
        a.extend(["--out", s(&out)]);
        let o = deploy(&a);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{a:?}: {e}");
        assert!(e.contains(want), "{a:?}: {e}");
    }
    let o = deploy(&[
        "count",
        "--frames",
        s(&images),
        "--detections",
        s(&over_det),
        "--out",
        s(&over),
    ]);
    assert_ne!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("tracks.txt"));
    let _ = std::fs::remove_dir_all(&d);
}

/// `--camera`: a RealSense recording's frames (the fixture: one fruit per frame), each box
/// placed in the camera frame from the aligned depth; `--poses` with it is refused.
#[test]
fn a_recording_is_counted_from_its_aligned_depth() {
    let d = std::env::temp_dir().join(format!("citrus-count-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let rec = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/realsense/orchard.db3");
    // The fixture's true boxes (orchard_truth.json), as MOT detections.
    let det = d.join("det.txt");
    std::fs::write(
        &det,
        "1,-1,24,18,12,12,0.9\n2,-1,33,15,11,10,0.9\n3,-1,15,23,12,12,0.9\n",
    )
    .unwrap();
    let out = d.join("out");
    let o = deploy(&[
        "count",
        "--camera",
        s(&rec),
        "--detections",
        s(&det),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("count.json")).unwrap()).unwrap();
    assert_eq!(
        (j["frames"].as_u64(), j["detections"].as_u64()),
        (Some(3), Some(3))
    );
    assert_eq!(j["located"].as_u64(), Some(3), "{j}");
    assert!(out.join("counts.png").is_file() && out.join("tracks.txt").is_file());
    let late = d.join("late.txt");
    std::fs::write(&late, "4,-1,24,18,12,12,0.9\n").unwrap();
    let o = deploy(&[
        "count",
        "--camera",
        s(&rec),
        "--detections",
        s(&late),
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("frame 4"));
    let o = deploy(&[
        "count",
        "--camera",
        s(&rec),
        "--poses",
        s(&det),
        "--detections",
        s(&det),
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&d);
}
