//! Row sequences of the v2 orchard (`synth::v2::generate_sequence`): MOT ground truth whose
//! ids follow the fruit, poses that put each fruit where its box is, and the same bytes for
//! the same seed.

use citrus_data::synth::v2::{SequenceOptions, SequencePoses, SynthV2Options, generate_sequence};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-seq-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Six frames of 480x270: small enough to be quick, fruit still ~12 px across.
fn short() -> SequenceOptions {
    SequenceOptions {
        frames: 6,
        size: (480, 270),
        min_visible_px: 12,
        ..Default::default()
    }
}

fn v2(seed: u64) -> SynthV2Options {
    SynthV2Options {
        seed,
        ..Default::default()
    }
}

/// A row of gt.txt: frame, id, box (x, y, w, h), visibility.
#[derive(Debug, Clone, Copy)]
struct Row {
    frame: usize,
    id: usize,
    b: [f64; 4],
    vis: f64,
}

fn read_gt(dir: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(dir.join("gt/gt.txt")).unwrap();
    text.lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 9, "{l}");
            assert_eq!((f[6], f[7]), ("1", "1"), "{l}");
            let n = |i: usize| f[i].parse::<f64>().unwrap();
            Row {
                frame: f[0].parse().unwrap(),
                id: f[1].parse().unwrap(),
                b: [n(2), n(3), n(4), n(5)],
                vis: n(8),
            }
        })
        .collect()
}

/// fruits.csv: id -> (world centre, radius, frames).
fn read_fruits(dir: &Path) -> BTreeMap<usize, ([f64; 3], f64, usize)> {
    let text = std::fs::read_to_string(dir.join("gt/fruits.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("id,x,y,z,radius,frames"));
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[0] as usize, ([f[1], f[2], f[3]], f[4], f[5] as usize))
        })
        .collect()
}

/// A world point in frame `k`'s camera (poses: p_world = R p_cam + t) and its pixel.
fn project(p: &SequencePoses, k: usize, w: [f64; 3]) -> ([f64; 3], [f64; 2]) {
    let f = &p.frames[k];
    let d = [0, 1, 2].map(|i| w[i] - f.translation[i]);
    let c = [0, 1, 2].map(|j| (0..3).map(|i| f.rotation[i][j] * d[i]).sum::<f64>());
    let i = &f.intrinsics;
    (c, [i.fx * c[0] / c[2] + i.cx, i.fy * c[1] / c[2] + i.cy])
}

fn hash(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    })
}

#[test]
fn a_short_row_has_stable_ids_poses_and_the_same_bytes_twice() {
    let (a, b) = (tmpdir("a"), tmpdir("b"));
    let seq = short();
    let s = generate_sequence(&a, &seq, &v2(5)).unwrap();
    let gt = read_gt(&a);
    assert!(s.ids >= 10 && s.boxes == gt.len(), "{s:?}");
    let (w, h) = (480.0, 270.0);
    // Frames from 1, in order; boxes inside the image; visibility a fraction.
    let mut last = (0, 0);
    for r in &gt {
        assert!((1..=6).contains(&r.frame), "{r:?}");
        assert!((r.frame, r.id) > last, "rows by frame then id: {r:?}");
        last = (r.frame, r.id);
        let [x, y, bw, bh] = r.b;
        assert!(x >= 0.0 && y >= 0.0 && bw > 0.0 && bh > 0.0, "{r:?}");
        assert!(x + bw <= w && y + bh <= h, "{r:?}");
        assert!(r.vis > 0.0 && r.vis <= 1.0, "{r:?}");
    }
    let poses: SequencePoses =
        serde_json::from_str(&std::fs::read_to_string(a.join("poses.json")).unwrap()).unwrap();
    assert_eq!(poses.frames.len(), 6);
    for (k, f) in poses.frames.iter().enumerate() {
        assert_eq!(f.frame, k + 1);
        assert!(a.join(&f.image).is_file() && a.join(&f.depth).is_file());
        if k > 0 {
            // 0.25 m along +X a frame, +-2 cm of jitter each side.
            let dx = f.translation[0] - poses.frames[k - 1].translation[0];
            assert!((dx - 0.25).abs() <= 0.041, "frame {}: dx {dx}", k + 1);
        }
    }
    let fruits = read_fruits(&a);
    let mut by_id: BTreeMap<usize, Vec<Row>> = BTreeMap::new();
    for r in &gt {
        by_id.entry(r.id).or_default().push(*r);
    }
    let (mut gaps, mut moves) = (0, 0);
    for (id, rows) in &by_id {
        let &(centre, radius, frames) = fruits.get(id).expect("every gt id in fruits.csv");
        assert_eq!(frames, rows.len(), "id {id}");
        for r in rows {
            // The fruit's world centre projects into its visible box, grown by its radius.
            let (c, uv) = project(&poses, r.frame - 1, centre);
            let rp = poses.intrinsics.fx * radius / c[2] + 1.5;
            let [x, y, bw, bh] = r.b;
            assert!(
                uv[0] > x - rp && uv[0] < x + bw + rp && uv[1] > y - rp && uv[1] < y + bh + rp,
                "id {id} frame {}: centre at {uv:?}, box {:?}",
                r.frame,
                r.b
            );
        }
        for p in rows.windows(2) {
            // The camera moves right: the fruit's box moves left.
            let cx = |r: &Row| r.b[0] + r.b[2] / 2.0;
            if p[1].frame == p[0].frame + 1 {
                assert!(cx(&p[1]) < cx(&p[0]), "id {id}: {:?} then {:?}", p[0], p[1]);
                moves += 1;
            }
            // A gap is a frame where the fruit is in view but hidden: its centre projects
            // into the image and something nearer than its front covers that pixel.
            for k in p[0].frame + 1..p[1].frame {
                let (c, uv) = project(&poses, k - 1, centre);
                assert!(uv[0] >= -2.0 && uv[0] < w + 2.0 && uv[1] >= -2.0 && uv[1] < h + 2.0);
                let d = image::open(a.join(&poses.frames[k - 1].depth))
                    .unwrap()
                    .to_luma16();
                let (px, py) = (uv[0].clamp(0.0, w - 1.0), uv[1].clamp(0.0, h - 1.0));
                let z = d.get_pixel(px as u32, py as u32)[0] as f64 / 1000.0;
                assert!(
                    z < c[2] - radius * 0.5,
                    "id {id} frame {k}: depth {z} vs {c:?}"
                );
                gaps += 1;
            }
        }
    }
    assert!(
        moves > 3 * by_id.len() / 2,
        "{moves} moves of {} ids",
        by_id.len()
    );
    eprintln!(
        "{} ids, {} boxes, {moves} moves, {gaps} gap frames",
        by_id.len(),
        gt.len()
    );
    // Depth: 16-bit, the frame's size.
    let d = image::open(a.join("depth/000001.png")).unwrap();
    assert_eq!((d.width(), d.height()), (480, 270));
    assert!(matches!(d, image::DynamicImage::ImageLuma16(_)));
    // The same seed: the same gt, poses and image bytes.
    generate_sequence(&b, &seq, &v2(5)).unwrap();
    for f in ["gt/gt.txt", "gt/fruits.csv", "poses.json", "README.txt"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    for k in 1..=6 {
        for f in [format!("images/{k:06}.jpg"), format!("depth/{k:06}.png")] {
            let h = |d: &Path| hash(&std::fs::read(d.join(&f)).unwrap());
            assert_eq!(h(&a), h(&b), "{f}");
        }
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn stop_and_go_holds_the_camera_and_keeps_the_fruit_still() {
    let d = tmpdir("stops");
    let seq = SequenceOptions {
        frames: 7,
        size: (160, 90),
        stop_every: 2,
        stop_frames: 2,
        min_visible_px: 4,
        ..Default::default()
    };
    let s = generate_sequence(&d, &seq, &v2(8)).unwrap();
    assert!(s.ids > 0, "{s:?}");
    assert!((s.path_m - 1.0).abs() < 1e-9, "{s:?}");
    let poses: SequencePoses =
        serde_json::from_str(&std::fs::read_to_string(d.join("poses.json")).unwrap()).unwrap();
    let x: Vec<f64> = poses.frames.iter().map(|f| f.translation[0]).collect();
    // Moves into frames 2 and 3, stands for 4 and 5, moves into 6 and 7.
    for (k, moved) in [
        (1, true),
        (2, true),
        (3, false),
        (4, false),
        (5, true),
        (6, true),
    ] {
        let dx = x[k] - x[k - 1];
        let want = if moved { 0.25 } else { 0.0 };
        assert!((dx - want).abs() <= 0.041, "frame {}: dx {dx}", k + 1);
    }
    // While it stands (frames 3 to 5), a fruit's box moves by the jitter only (~2 px here);
    // while it moves, by about 0.25 m * f / 1.9 m (~13 px).
    let gt = read_gt(&d);
    let at = |frame: usize, id: usize| {
        gt.iter()
            .find(|r| r.frame == frame && r.id == id)
            .map(|r| r.b[0] + r.b[2] / 2.0)
    };
    let (mut still, mut moving) = (0, 0);
    for r in gt.iter().filter(|r| r.frame == 3 || r.frame == 6) {
        match (r.frame, at(r.frame + 1, r.id)) {
            (3, Some(x)) => {
                assert!((x - at(3, r.id).unwrap()).abs() <= 4.0, "{r:?} then {x}");
                still += 1;
            }
            (6, Some(x)) => {
                assert!(x < at(6, r.id).unwrap() - 4.0, "{r:?} then {x}");
                moving += 1;
            }
            _ => {}
        }
    }
    assert!(still > 0 && moving > 0, "{still} {moving}");
    let text = std::fs::read_to_string(d.join("README.txt")).unwrap();
    assert!(
        text.contains("seed: 8") && text.contains("frames: 7"),
        "{text}"
    );
    assert!(text.contains("after every 2 moving frames, 2 frames standing still"));
    // Refused settings name the field.
    let bad = SequenceOptions {
        distance_m: (3.0, 1.0),
        ..seq
    };
    let e = generate_sequence(&d, &bad, &v2(8)).unwrap_err();
    let chain = format!("{e}: {}", std::error::Error::source(&e).unwrap());
    assert!(
        chain.contains("distance_m: min 3 must not exceed max 1"),
        "{chain}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
