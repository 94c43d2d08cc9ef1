//! RealSense recordings written by librealsense itself (pyrealsense2 2.59.1, its software
//! device and recorder: tests/realsense/make_fixture.py), read back against the truth the
//! script wrote: frame counts, intrinsics, depth units, extrinsics, timestamps, the depth
//! frames' medians, the colour of the fruit, depth aligned to colour; and bad recordings.

use citrus_robot::realsense::{CameraError, Recording};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/realsense")
        .join(name)
}

fn truth() -> Value {
    let text = std::fs::read_to_string(fixture("orchard_truth.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// A scratch path unique to this test process.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("citrus-realsense-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn check_recording(rec: &Recording, t: &Value) {
    let n = t["frames"].as_array().unwrap().len();
    assert_eq!(n, 3);
    assert_eq!((rec.color_frames.len(), rec.depth_frames.len()), (n, n));
    assert_eq!(rec.pairs(), (0..n).map(|i| (i, i)).collect::<Vec<_>>());
    assert_eq!(rec.depth_units_m, f(&t["depth_units_m"]));
    for (k, tk) in [
        (&rec.depth, &t["depth_intrinsics"]),
        (&rec.color, &t["color_intrinsics"]),
    ] {
        assert_eq!((k.width, k.height), (64, 48));
        assert_eq!(
            [k.fx, k.fy, k.cx, k.cy],
            [f(&tk["fx"]), f(&tk["fy"]), f(&tk["ppx"]), f(&tk["ppy"])]
        );
    }
    // As librealsense's own playback reports it (it stores f32: compare to 1e-6).
    let pb = &t["playback"];
    for (a, b) in rec
        .depth_to_color
        .translation_m
        .iter()
        .zip(pb["depth_to_color_translation_m"].as_array().unwrap())
    {
        assert!((a - f(b)).abs() < 1e-6, "{a} vs {b}");
    }
    for (a, b) in rec
        .depth_to_color
        .rotation
        .iter()
        .zip(pb["depth_to_color_rotation"].as_array().unwrap())
    {
        assert!((a - f(b)).abs() < 1e-6);
    }
    for (i, fr) in t["frames"].as_array().unwrap().iter().enumerate() {
        let ts = f(&fr["timestamp_ms"]);
        // Text with six decimals.
        assert!((rec.depth_frames[i].timestamp_ms - ts).abs() < 1e-6);
        assert!((rec.color_frames[i].timestamp_ms - ts).abs() < 1e-6);
        assert_eq!(rec.depth_frames[i].frame_number, Some(i as u64 + 1));
        assert_eq!(
            rec.depth_median_mm(i).unwrap(),
            Some(f(&fr["depth_median_mm"]))
        );
    }
}

#[test]
fn compressed_recording_reads_as_the_script_wrote_it() {
    let t = truth();
    let rec = Recording::open(&fixture("orchard.db3")).unwrap();
    check_recording(&rec, &t);
    // The fruit's colour where its centre projects, the canopy's in a corner.
    let fr = &t["frames"][0];
    let c: Vec<f64> = fr["sphere_color_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    let uv = rec.color.project([c[0], c[1], c[2]]).unwrap();
    let rgb = rec.color_image(0).unwrap();
    assert_eq!(rgb.len(), 64 * 48 * 3);
    let at = |u: usize, v: usize| &rgb[(v * 64 + u) * 3..(v * 64 + u) * 3 + 3];
    assert_eq!(
        at(uv[0].round() as usize, uv[1].round() as usize),
        &[240, 140, 20]
    );
    assert_eq!(at(0, 0), &[40, 110, 40]);
}

#[test]
fn raw_recording_matches_the_compressed_one() {
    let t = truth();
    let raw = Recording::open(&fixture("orchard_raw.db3")).unwrap();
    check_recording(&raw, &t);
    let png = Recording::open(&fixture("orchard.db3")).unwrap();
    for i in 0..3 {
        // PNG is lossless: the same pixels either way.
        assert_eq!(raw.depth_image(i).unwrap(), png.depth_image(i).unwrap());
        assert_eq!(raw.color_image(i).unwrap(), png.color_image(i).unwrap());
    }
    assert!(matches!(
        raw.depth_image(3),
        Err(CameraError::NoSuchFrame {
            index: 3,
            len: 3,
            ..
        })
    ));
}

#[test]
fn aligned_depth_puts_the_fruit_under_its_colour_pixels() {
    let t = truth();
    let rec = Recording::open(&fixture("orchard.db3")).unwrap();
    let mm = rec.depth_units_m * 1000.0;
    for (i, fr) in t["frames"].as_array().unwrap().iter().enumerate() {
        let c: Vec<f64> = fr["sphere_color_mm"]
            .as_array()
            .unwrap()
            .iter()
            .map(f)
            .collect();
        let r = f(&fr["radius_mm"]);
        let a = rec.aligned_depth(i).unwrap();
        assert_eq!((a.width(), a.height()), (64, 48));
        let uv = rec.color.project([c[0], c[1], c[2]]).unwrap();
        let z = a.get(uv[0].round() as i64, uv[1].round() as i64).unwrap() as f64 * mm;
        // The sphere's near surface at its centre pixel, within a pixel's curvature.
        assert!(
            (z - (c[2] - r)).abs() < 2.0,
            "frame {i}: {z} vs {}",
            c[2] - r
        );
        // The canopy far from the fruit: the tilted plane Z = P + k Y seen along the colour
        // ray (dx, dy, 1) (the cameras differ by an x shift only): Z = P / (1 - k dy).
        let dy = (2.0 - rec.color.cy) / rec.color.fy;
        let want = f(&t["plane_mm"]) / (1.0 - f(&t["plane_tilt"]) * dy);
        let zp = a.get(2, 2).unwrap() as f64 * mm;
        assert!((zp - want).abs() < 3.0, "frame {i}: {zp} vs {want}");
    }
}

#[test]
fn a_recording_without_depth_is_a_typed_error() {
    let e = Recording::open(&fixture("color_only.db3")).err().unwrap();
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
    assert!(e.to_string().contains("no Depth stream"), "{e}");
}

#[test]
fn truncated_and_foreign_files_are_typed_errors() {
    let bytes = std::fs::read(fixture("orchard.db3")).unwrap();
    for cut in [bytes.len() / 2, bytes.len() - 4096, 4096, 60] {
        let p = scratch(&format!("cut{cut}.db3"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = Recording::open(&p)
            .err()
            .unwrap_or_else(|| panic!("cut at {cut} opened"));
        assert!(
            matches!(e, CameraError::Corrupt { .. }),
            "cut at {cut}: {e}"
        );
    }
    let p = scratch("text.db3");
    std::fs::write(
        &p,
        b"not a database at all, just some text that is long enough ".repeat(40),
    )
    .unwrap();
    assert!(matches!(
        Recording::open(&p),
        Err(CameraError::Corrupt { .. })
    ));
    let e = Recording::open(&scratch("absent.db3")).err().unwrap();
    assert!(matches!(e, CameraError::Open { .. }), "{e}");
}

#[test]
fn deploy_camera_writes_the_summary() {
    let out = scratch("camera.json");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["camera", "--camera"])
        .arg(fixture("orchard.db3"))
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let t = truth();
    assert_eq!(j["frames"], 3);
    for (side, tk) in [
        ("color", &t["color_intrinsics"]),
        ("depth", &t["depth_intrinsics"]),
    ] {
        assert_eq!(j[side]["width"], t["width"]);
        assert_eq!(j[side]["height"], t["height"]);
        for (ours, theirs) in [("fx", "fx"), ("fy", "fy"), ("cx", "ppx"), ("cy", "ppy")] {
            assert_eq!(j[side][ours], tk[theirs], "{side}.{ours}");
        }
    }
    assert_eq!(j["depth"]["units_m"], t["depth_units_m"]);
    assert_eq!(
        j["first_depth_median_mm"],
        t["frames"][0]["depth_median_mm"]
    );
    // A recording without depth: exit 1 and the reason.
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["camera", "--camera"])
        .arg(fixture("color_only.db3"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no Depth stream"));
}

#[test]
fn localization_from_the_recording_is_within_the_scene_tolerance() {
    use citrus_deploy::replay;
    use citrus_robot::localization::{LocalizerConfig, localize};
    let rec = Recording::open(&fixture("orchard.db3")).unwrap();
    let truth = replay::load_truth(&fixture("orchard_truth.json"), &rec).unwrap();
    let k = replay::camera(&rec);
    let mut errs = Vec::new();
    for i in 0..rec.pairs().len() {
        let fr = replay::frame(&rec, i, &truth).unwrap();
        assert_eq!(fr.truth.len(), 1);
        let t = &fr.truth[0];
        let b = fr.true_box(0).unwrap();
        let l = localize(b, &fr.depth, &k, &LocalizerConfig::default()).unwrap();
        let rel = (l.centre_mm[2] - t.center_mm[2]).abs() / t.center_mm[2];
        let d3: f64 = (0..3)
            .map(|a| (l.centre_mm[a] - t.center_mm[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        // Each fruit within a few mm in 3D (a 11-px fruit: one pixel of box is 4 mm of radius).
        assert!(
            d3 < 12.0,
            "frame {i}: {:?} vs {:?}",
            l.centre_mm,
            t.center_mm
        );
        errs.push(rel);
    }
    // The in-memory orchard's tolerance (citrus_deploy::scenes tests): mean relative Z error < 3 %.
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    assert!(mean < 0.03, "mean relative Z error {mean}: {errs:?}");
    // A truth file of another length is refused.
    let p = scratch("short_truth.json");
    std::fs::write(&p, r#"{"frames": [{"fruits": []}]}"#).unwrap();
    let e = replay::load_truth(&p, &rec).unwrap_err();
    assert!(
        format!("{e:#}").contains("1 frames but the recording has 3"),
        "{e:#}"
    );
}

#[test]
fn deploy_simulate_runs_the_trial_on_the_recording() {
    let out = scratch("trial.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["simulate", "--fruits", "3", "--camera"])
        .arg(fixture("orchard.db3"))
        .arg("--camera-truth")
        .arg(fixture("orchard_truth.json"))
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(j["scenes"], 3);
    assert_eq!(j["n_fruits"], 3);
    // Every fruit localized from the recording, Z within the in-memory scene's 3 % (the
    // trial's detector jitters the boxes, so X/Y are looser on 11-px fruit).
    let loc = &j["localization"];
    assert_eq!(loc["localized"], 3);
    assert_eq!(loc["mape_counts"][2], 3);
    assert!(f(&loc["mape_pct"]["z"]) < 3.0, "{loc}");
}

/// A copy of the fixture with `sql` applied (the recording as a damaged or partial one).
fn edited(name: &str, sql: &str) -> PathBuf {
    let p = scratch(name);
    std::fs::copy(fixture("orchard.db3"), &p).unwrap();
    let c = rusqlite::Connection::open(&p).unwrap();
    c.execute_batch(sql).unwrap();
    p
}

const TOPIC: &str = "SELECT id FROM topics WHERE name LIKE";

#[test]
fn partial_and_damaged_recordings_are_typed_errors() {
    // No Depth_Units option: the frame metadata's depth_units stands in.
    let p = edited(
        "no_units.db3",
        &format!("DELETE FROM messages WHERE topic_id IN ({TOPIC} '%Depth_Units%');"),
    );
    assert_eq!(Recording::open(&p).unwrap().depth_units_m, 0.0001);
    // Nonsense depth units.
    let p = edited(
        "bad_units.db3",
        &format!(
            "UPDATE messages SET data = X'000100000400000061626300' \
             WHERE topic_id IN ({TOPIC} '%Depth_Units/value');"
        ),
    );
    let e = Recording::open(&p).err().unwrap();
    assert!(
        matches!(
            e,
            CameraError::BadValue {
                what: "Depth_Units",
                ..
            }
        ),
        "{e}"
    );
    // No extrinsics.
    let p = edited(
        "no_tf.db3",
        &format!("DELETE FROM topics WHERE id IN ({TOPIC} '%/tf/%');"),
    );
    let e = Recording::open(&p).err().unwrap();
    assert!(
        matches!(
            e,
            CameraError::Missing {
                what: "the stream's extrinsics",
                ..
            }
        ),
        "{e}"
    );
    // No depth frames at all.
    let p = edited(
        "no_depth_frames.db3",
        &format!("DELETE FROM messages WHERE topic_id IN ({TOPIC} '%Depth_0/image/data%');"),
    );
    let e = Recording::open(&p).err().unwrap();
    assert!(matches!(e, CameraError::NoFrames { .. }), "{e}");
    // A depth frame whose PNG is cut short, one whose CDR is cut short: that frame fails,
    // the others still read.
    let p = edited(
        "bad_png.db3",
        &format!(
            "UPDATE messages SET data = substr(data, 1, length(data) - 40) \
             WHERE id = (SELECT min(id) FROM messages WHERE topic_id IN \
             ({TOPIC} '%compressedDepth'));
             UPDATE messages SET data = substr(data, 1, 30) \
             WHERE id = (SELECT max(id) FROM messages WHERE topic_id IN \
             ({TOPIC} '%Color_0/image/data%'));"
        ),
    );
    let rec = Recording::open(&p).unwrap();
    let e = rec.depth_image(0).unwrap_err();
    assert!(matches!(e, CameraError::BadMessage { .. }), "{e}");
    assert!(rec.depth_image(1).is_ok());
    let e = rec.color_image(2).unwrap_err();
    assert!(e.to_string().contains("ends at byte 30"), "{e}");
    // The CLI says which file and why, exit 1.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["camera", "--camera"])
        .arg(&p)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad_png.db3"));
}

/// The truth sidecar's and the frame reader's refusals, as `deploy` prints them: each names
/// the file, the cause follows.
#[test]
fn truth_and_frame_errors_name_the_file_and_keep_their_cause() {
    use citrus_deploy::replay::{self, TruthError};
    use citrus_deploy::scenes::FrameError;
    let printed = |e: anyhow::Error| citrus_core::cli::format_error(&e);
    let rec = Recording::open(&fixture("orchard.db3")).unwrap();
    let p = scratch("bad_truth.json");
    std::fs::write(&p, "{\"frames\": [").unwrap();
    let e = replay::load_truth(&p, &rec).unwrap_err();
    let serde_says = serde_json::from_str::<Value>("{\"frames\": [")
        .unwrap_err()
        .to_string();
    assert!(matches!(e, TruthError::Parse { .. }), "{e:?}");
    assert_eq!(
        printed(e.into()),
        format!("cannot parse truth {}: {serde_says}", p.display())
    );
    let fruit = r#"{"center_mm": [0, 0, -5], "radius_mm": 40, "bbox": [1, 2, 3, 4]}"#;
    let empty = r#"{"fruits": []}"#;
    std::fs::write(
        &p,
        format!(r#"{{"frames": [{empty}, {{"fruits": [{fruit}]}}, {empty}]}}"#),
    )
    .unwrap();
    let e = replay::load_truth(&p, &rec).unwrap_err();
    assert_eq!(
        printed(e.into()),
        format!(
            "truth {}: frames[1].fruits[0].center_mm[2] = -5: must be in (0, 100000] mm (in \
             front of the camera)",
            p.display(),
        )
    );
    // Each check names its field, its value (1e308 as such, not inf) and its rule.
    let (w, h) = (rec.color.width, rec.color.height);
    for (fruit, want) in [
        (
            r#"{"center_mm": [0, 0, 700], "radius_mm": 40, "bbox": [1e308, 0, 1e308, 10]}"#,
            format!(
                "fruits[0].bbox[0] = 1e308: must be in [0, {w}] px (inside the {w}x{h} colour \
                 image's width)"
            ),
        ),
        (
            r#"{"center_mm": [0, 0, 700], "radius_mm": -40}"#,
            "fruits[0].radius_mm = -40: must be in (0, 1000] mm".to_string(),
        ),
        (
            r#"{"center_mm": [1e308, 0, 700], "radius_mm": 40}"#,
            "fruits[0].center_mm[0] = 1e308: must be in [-100000, 100000] mm".to_string(),
        ),
        (
            r#"{"center_mm": [0, 0, 700], "radius_mm": 40, "bbox": [5, 2, 3, 4]}"#,
            "fruits[0].bbox = [5, 2, 3, 4]: must have x1 < x2 and y1 < y2".to_string(),
        ),
    ] {
        std::fs::write(
            &p,
            format!(r#"{{"frames": [{empty}, {{"fruits": [{fruit}]}}, {empty}]}}"#),
        )
        .unwrap();
        let e = printed(replay::load_truth(&p, &rec).unwrap_err().into());
        assert_eq!(e, format!("truth {}: frames[1].{want}", p.display()));
    }
    // Hostile input II: 100 000 fruits in a frame ran the pick order for hours; over the
    // bound the file is refused at load.
    let one = r#"{"center_mm": [0, 0, 700], "radius_mm": 40}"#;
    let many = vec![one; replay::MAX_TRUTH_FRUITS + 1].join(", ");
    std::fs::write(
        &p,
        format!(r#"{{"frames": [{empty}, {empty}, {{"fruits": [{many}]}}]}}"#),
    )
    .unwrap();
    let e = printed(replay::load_truth(&p, &rec).unwrap_err().into());
    assert_eq!(
        e,
        format!(
            "truth {}: frames[2] has 1001 fruits, over the limit of 1000 a frame",
            p.display()
        )
    );
    let missing = scratch("missing_truth.json");
    let e = replay::load_truth(&missing, &rec).unwrap_err();
    assert!(printed(e.into()).starts_with(&format!("cannot read truth {}: ", missing.display())),);
    let truth = replay::load_truth(&fixture("orchard_truth.json"), &rec).unwrap();
    let e = replay::frame(&rec, 3, &truth).unwrap_err();
    assert!(
        matches!(e, FrameError::NoSuchFrame { pair: 3, .. }),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        format!(
            "recording {} has 3 frames, frame 3 asked for",
            fixture("orchard.db3").display()
        )
    );
}
