//! `predict --track` and the library under it (`citrus_infer::track`): a short sequence in
//! which the same synthetic fruit move a few pixels per frame, detected exactly by a
//! colour detector, must keep one id per fruit (scored with `citrus_metrics::mot` against
//! the true boxes); the binary, on a tiny random-init checkpoint, must write the three
//! files in their formats and refuse what it should.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use citrus_core::Detection;
use citrus_infer::InferError;
use citrus_infer::track::{TrackedFrame, track_sequence};
use citrus_metrics::mot::{Role, evaluate_files, read_mot};
use citrus_model::{Detector, ModelConfig};
use citrus_track::TrackerConfig;
use image::{Rgb, RgbImage};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-track-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The fruit: a colour each, a start and a step per frame (pixels), a side.
const FRUIT: [([u8; 3], [u32; 2], [i32; 2], u32); 3] = [
    ([250, 40, 40], [10, 10], [3, 0], 24),
    ([40, 250, 40], [90, 60], [-2, 1], 30),
    ([40, 40, 250], [30, 80], [2, -2], 20),
];
const FRAMES: u32 = 8;

/// Frame `f`'s (from 0) box of fruit `k`, xyxy.
fn truth(k: usize, f: u32) -> [u32; 4] {
    let (_, [x, y], [dx, dy], s) = FRUIT[k];
    let x = (x as i32 + dx * f as i32) as u32;
    let y = (y as i32 + dy * f as i32) as u32;
    [x, y, x + s, y + s]
}

/// Writes the sequence as `000001.png ...` and the true boxes as a MOT gt file (id k + 1).
fn write_sequence(dir: &Path) -> (Vec<PathBuf>, PathBuf) {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let (mut paths, mut gt) = (Vec::new(), String::new());
    for f in 0..FRAMES {
        let mut img = RgbImage::from_pixel(160, 120, Rgb([20, 60, 20]));
        for (k, (colour, ..)) in FRUIT.iter().enumerate() {
            let [x1, y1, x2, y2] = truth(k, f);
            for y in y1..y2 {
                for x in x1..x2 {
                    img.put_pixel(x, y, Rgb(*colour));
                }
            }
            let row = format!(
                "{},{},{x1},{y1},{},{},1,1,1\n",
                f + 1,
                k + 1,
                x2 - x1,
                y2 - y1
            );
            gt.push_str(&row);
        }
        let p = images.join(format!("{:06}.png", f + 1));
        citrus_data::imageio::save_rgb(&img, &p, 90).unwrap();
        paths.push(p);
    }
    let gt_path = dir.join("gt.txt");
    std::fs::write(&gt_path, gt).unwrap();
    (paths, gt_path)
}

/// Each fruit's box by its colour: the bounding box of the pixels of that colour. The
/// fruit are listed in another order every frame, so ids cannot follow the list order.
fn colour_detector(img: &RgbImage) -> Result<Vec<Detection>, InferError> {
    let mut out = Vec::new();
    for (colour, ..) in FRUIT {
        let (mut b, mut any) = ([u32::MAX, u32::MAX, 0, 0], false);
        for (x, y, p) in img.enumerate_pixels() {
            if p.0 == colour {
                any = true;
                b = [b[0].min(x), b[1].min(y), b[2].max(x + 1), b[3].max(y + 1)];
            }
        }
        if any {
            out.push(Detection {
                bbox: b.map(|v| v as f32),
                score: 0.9,
                class: 0,
            });
        }
    }
    // The sum of the tops changes by one a frame: the list turns by one each frame.
    let turn = out.iter().map(|d| d.bbox[1] as usize).sum::<usize>();
    let n = out.len().max(1);
    out.rotate_left(turn % n);
    Ok(out)
}

#[test]
fn steadily_moving_fruit_keep_their_ids() {
    let d = tmpdir("lib");
    let (paths, gt) = write_sequence(&d);
    let mut seen = Vec::new();
    let mut det = colour_detector;
    let run = track_sequence(
        &mut det,
        None,
        &paths,
        TrackerConfig::default(),
        None,
        |f: &TrackedFrame<'_>| {
            seen.push((f.frame, f.detections.len(), f.tracks.len()));
            Ok(())
        },
    )
    .unwrap();
    let expect: Vec<(u64, usize, usize)> = (1..=u64::from(FRAMES)).map(|f| (f, 3, 3)).collect();
    assert_eq!(seen, expect);
    assert_eq!(
        (run.frames, run.rows.len(), run.summaries.len()),
        (8, 24, 3)
    );
    // Every fruit keeps one id: the id a fruit's box has in frame 1, in every frame.
    let id_of = |f: u64, k: usize| {
        let t = truth(k, (f - 1) as u32).map(|v| v as f32);
        let r = run.rows.iter().filter(|r| r.frame == f);
        let near = r.filter(|r| (0..4).all(|i| (r.track.bbox[i] - t[i]).abs() < 2.0));
        let ids: Vec<u64> = near.map(|r| r.track.id).collect();
        assert_eq!(ids.len(), 1, "frame {f} fruit {k}: {ids:?}");
        ids[0]
    };
    for k in 0..3 {
        let first = id_of(1, k);
        for f in 2..=u64::from(FRAMES) {
            assert_eq!(id_of(f, k), first, "frame {f} fruit {k}");
        }
    }
    // tracks.txt reads back with the MOT readers and scores perfectly against the truth.
    let dt = d.join("tracks.txt");
    std::fs::write(&dt, run.mot_text()).unwrap();
    let seq = read_mot(&dt, Role::Pred).unwrap();
    assert_eq!((seq.frames.len(), seq.num_boxes()), (8, 24));
    let s = evaluate_files(&gt, &dt).unwrap();
    assert_eq!((s.id_switches, s.num_gt_ids, s.num_pred_ids), (0, 3, 3));
    assert!(s.idf1 > 0.999 && s.mota > 0.999, "{s:?}");
    let c = run.count_report(3);
    assert_eq!((c.tracks, c.counted, c.frames, c.min_hits), (3, 3, 8, 3));
    assert_eq!(run.count_report(9).counted, 0);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn an_unreadable_frame_stops_the_run_naming_it() {
    let d = tmpdir("bad");
    let (mut paths, _) = write_sequence(&d);
    let broken = d.join("images/000003.png");
    std::fs::write(&broken, b"not a png").unwrap();
    paths.truncate(4);
    let mut det = colour_detector;
    let e = track_sequence(
        &mut det,
        None,
        &paths,
        TrackerConfig::default(),
        None,
        |_| Ok(()),
    )
    .unwrap_err();
    assert!(matches!(e, InferError::FrameRead { frame: 3, .. }), "{e:?}");
    assert!(e.to_string().contains("000003.png"), "{e}");
    // A callback's error stops it too, named by frame and file.
    paths.truncate(2);
    let e = track_sequence(
        &mut det,
        None,
        &paths,
        TrackerConfig::default(),
        None,
        |f| Err(format!("cannot draw frame {}", f.frame).into()),
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("frame 1 ("), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

fn tiny_checkpoint(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
    )
    .unwrap();
    let model = Detector::new(&ModelConfig::from_toml(&text).unwrap(), &Default::default());
    let w = dir.join("tiny.safetensors");
    citrus_model::checkpoint::save(&model, &w, &[]).unwrap();
    w
}

fn predict(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_predict"));
    cmd.args(args);
    for (flag, p) in paths {
        cmd.arg(flag).arg(p);
    }
    cmd.output().unwrap()
}

#[test]
fn predict_track_writes_mot_rows_counts_and_summaries() {
    let d = tmpdir("cli");
    let (paths, _) = write_sequence(&d);
    let w = tiny_checkpoint(&d);
    let (images, out) = (d.join("images"), d.join("out"));
    let o = predict(
        &["--track", "--imgsz", "64", "--conf", "0.01", "--draw"],
        &[
            ("--weights", &w),
            ("--source", &images),
            ("--save-dir", &out),
        ],
    );
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("frame 8/8"), "{stdout}");
    // Rows parse as MOT predictions, frames 1..=8, the last three columns -1.
    let tracks = out.join("tracks.txt");
    let seq = read_mot(&tracks, Role::Pred).unwrap();
    assert!(seq.frames.keys().all(|f| (1..=8).contains(f)));
    for line in std::fs::read_to_string(&tracks).unwrap().lines() {
        assert_eq!(line.split(',').count(), 10, "{line}");
        assert!(line.ends_with(",-1,-1,-1"), "{line}");
    }
    let count: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("count.json")).unwrap()).unwrap();
    for key in ["tracks", "counted", "frames", "min_hits"] {
        assert!(count[key].is_u64(), "{key}: {count}");
    }
    assert_eq!(
        (count["frames"].as_u64(), count["min_hits"].as_u64()),
        (Some(8), Some(3))
    );
    assert!(count["counted"].as_u64() <= count["tracks"].as_u64());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("tracks.json")).unwrap()).unwrap();
    let listed = summary["tracks"].as_array().unwrap();
    assert_eq!(Some(listed.len() as u64), count["tracks"].as_u64());
    let ids: std::collections::HashSet<i64> = seq.frames.values().flatten().map(|b| b.id).collect();
    assert_eq!(ids.len(), listed.len());
    // --draw: each frame drawn, PNG for PNG.
    assert!(out.join("000008.png").is_file());
    assert!(
        !out.join("000001.json").exists(),
        "no per-image JSON with --track"
    );

    // A frame that cannot be read: a runtime error naming it, nothing written.
    std::fs::write(&paths[4], b"broken").unwrap();
    let out2 = d.join("out2");
    let o = predict(
        &["--track", "--imgsz", "64"],
        &[
            ("--weights", &w),
            ("--source", &images),
            ("--save-dir", &out2),
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("frame 5") && err.contains("000005.png"),
        "{err}"
    );
    assert!(!out2.join("tracks.txt").exists());
    // A folder without images: a clear error naming it.
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = predict(&["--track"], &[("--weights", &w), ("--source", &empty)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no images") && err.contains("empty"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn predict_track_usage_errors_exit_2() {
    let d = tmpdir("usage");
    let cfg = d.join("bad.toml");
    std::fs::write(&cfg, "match_thresh = 5.0\n").unwrap();
    let w = d.join("missing.safetensors");
    let cases: [(&[&str], Vec<(&str, &Path)>, &str); 3] = [
        (
            &["--track", "--save-labels", "labels"],
            vec![],
            "cannot be used with",
        ),
        (&["--min-hits", "2"], vec![], "--track"),
        (&["--track"], vec![("--track-config", &cfg)], "match_thresh"),
    ];
    for (args, paths, why) in cases {
        let mut all = paths.clone();
        all.extend([("--weights", w.as_path()), ("--source", d.as_path())]);
        let o = predict(args, &all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(why), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A synthetic row (4 frames/s, the camera 0.25 m a frame): fruit jump further than their
/// own size between frames, so boxes alone cannot follow them; with the poses and depth
/// every box is placed in the world and the tracker follows where the fruit is. The
/// detector gives each frame's true boxes (no detector error in this comparison).
#[test]
fn poses_and_depth_keep_ids_that_boxes_alone_lose() {
    use citrus_data::synth::v2::{SequenceOptions, SynthV2Options, generate_sequence};
    use citrus_infer::track::world::SequenceWorld;
    let d = tmpdir("world");
    let seq = SequenceOptions {
        frames: 10,
        size: (640, 360),
        min_visible_px: 20,
        ..Default::default()
    };
    let v2 = SynthV2Options {
        seed: 3,
        ..Default::default()
    };
    generate_sequence(&d, &seq, &v2).unwrap();
    let gt_path = d.join("gt/gt.txt");
    let gt = read_mot(&gt_path, Role::Gt).unwrap();
    let paths: Vec<PathBuf> = (1..=10)
        .map(|f| d.join(format!("images/{f:06}.jpg")))
        .collect();
    let score = |world: Option<&SequenceWorld>, name: &str| {
        let mut frame = 0usize;
        let mut det = |_: &RgbImage| -> Result<Vec<Detection>, InferError> {
            frame += 1;
            let boxes = gt
                .frames
                .get(&(frame as u64))
                .map_or(&[][..], |v| v.as_slice());
            Ok(boxes
                .iter()
                .map(|b| Detection {
                    bbox: b.xyxy().map(|v| v as f32),
                    score: 0.9,
                    class: 0,
                })
                .collect())
        };
        let run = track_sequence(
            &mut det,
            None,
            &paths,
            TrackerConfig::default(),
            world,
            |_| Ok(()),
        )
        .unwrap();
        let dt = d.join(format!("{name}.txt"));
        std::fs::write(&dt, run.mot_text()).unwrap();
        (
            evaluate_files(&gt_path, &dt).unwrap(),
            run.located,
            run.detections,
        )
    };
    let (flat, located, _) = score(None, "2d");
    assert_eq!(located, 0);
    let w = SequenceWorld::open(&d.join("poses.json")).unwrap();
    let (deep, located, dets) = score(Some(&w), "3d");
    assert!(located * 10 >= dets * 9, "{located} of {dets} boxes placed");
    assert!(
        deep.idf1 > flat.idf1 + 0.3 && deep.idf1 > 0.8,
        "IDF1 3D {} vs 2D {}",
        deep.idf1,
        flat.idf1
    );
    assert!(
        deep.id_switches * 4 < flat.id_switches.max(1),
        "{deep:?} vs {flat:?}"
    );
    // Poses of another length are refused before anything is detected.
    let e = track_sequence(
        &mut |_: &RgbImage| -> Result<Vec<Detection>, InferError> { unreachable!() },
        None,
        &paths[..3],
        TrackerConfig::default(),
        Some(&w),
        |_| Ok(()),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("poses.json") && e.contains("3 images"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
