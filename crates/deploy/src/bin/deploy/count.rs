//! `deploy count`: the fruit of a row from a sequence of frames (images, or a RealSense
//! recording). Each frame is detected (or its boxes read from a MOT detections file), the
//! boxes tracked (`citrus_infer::track`, with each box's world position when the sequence's
//! poses are given; in the camera frame for a recording), and the tracks
//! seen long enough counted per stretch of row (`citrus_deploy::count`): `counts.csv`,
//! `counts.png` (counted, and true with `--truth`, along the row), `count.json` (totals,
//! count error) and `tracks.txt` (MOT rows) in `--out`.

use anyhow::Result;

use crate::args::CountArgs;

#[cfg(feature = "detector")]
pub(crate) fn count(a: CountArgs, device: Option<&str>) -> Result<()> {
    use anyhow::Context;
    use std::path::Path;

    use citrus_core::bounds::{float_in, in_range};
    use citrus_core::cli;
    use citrus_core::fs::check_output;
    use citrus_deploy::count::read_fruits;
    use citrus_deploy::infer::sources::image_paths;
    use citrus_deploy::infer::track::read_tracker_config;
    use citrus_deploy::infer::track::world::SequenceWorld;
    use citrus_metrics::mot::{Role, read_mot};
    use citrus_robot::realsense::Recording;
    use citrus_track::TrackerConfig;

    float_in("--segment-m", a.segment_m, 1e-3, 1e4).map_err(cli::usage)?;
    in_range("--segment-frames", a.segment_frames, 1, 1_000_000).map_err(cli::usage)?;
    let cfg = match &a.track_config {
        Some(p) => read_tracker_config(p).map_err(cli::usage)?,
        None => TrackerConfig::default(),
    };
    let world = a
        .poses
        .as_deref()
        .map(SequenceWorld::open)
        .transpose()
        .map_err(cli::usage)?;
    let truth = a
        .truth
        .as_deref()
        .map(read_fruits)
        .transpose()
        .map_err(cli::usage)?;
    // The frames: images (with poses, placed in the world), or a RealSense recording
    // (placed in the camera frame from its aligned depth: a camera standing still).
    let (paths, rec) = match (&a.frames, &a.camera) {
        (Some(f), _) => (image_paths(f)?, None),
        (None, Some(c)) => (Vec::new(), Some(Recording::open(c)?)),
        (None, None) => return Err(cli::usage("give --frames or --camera")),
    };
    if let Some(w) = &world {
        w.check_images(&paths).map_err(cli::usage)?;
    }
    let outs = ["counts.csv", "counts.png", "count.json", "tracks.txt"].map(|n| a.out.join(n));
    let mut inputs: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
    inputs.extend(
        [
            &a.weights,
            &a.detections,
            &a.poses,
            &a.truth,
            &a.track_config,
            &a.camera,
        ]
        .into_iter()
        .flatten()
        .map(|p| p.as_path()),
    );
    for out in &outs {
        check_output(out, &inputs)?;
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;

    let mut boxes = match (&a.weights, &a.detections) {
        (Some(w), _) => Boxes::Model(Box::new(super::predictor(w, a.conf, a.imgsz, device)?)),
        (None, Some(d)) => Boxes::File(read_mot(d, Role::Det)?, d.clone()),
        (None, None) => return Err(cli::usage("give --weights or --detections")),
    };
    let run = match &rec {
        Some(rec) => track_recording(rec, &mut boxes, cfg)?,
        None => track_frames(&paths, world.as_ref(), &mut boxes, cfg)?,
    };

    report(&a, &run, world.as_ref(), truth, &outs)
}

/// The row counted from `run` (per metre with `world`, per frames without; against `truth`
/// when given) and written to `outs` (counts.csv, counts.png, count.json, tracks.txt).
#[cfg(feature = "detector")]
fn report(
    a: &CountArgs,
    run: &citrus_deploy::infer::track::TrackRun,
    world: Option<&citrus_deploy::infer::track::world::SequenceWorld>,
    truth: Option<Vec<citrus_deploy::count::TrueFruit>>,
    outs: &[std::path::PathBuf; 4],
) -> Result<()> {
    use citrus_core::fs::write_atomic;
    use citrus_deploy::count::row_count;
    // The true fruit a counter needing `min_hits` frames can count at all.
    let countable = truth.as_ref().map(|t| {
        t.iter()
            .filter(|f| f.frames >= u64::from(a.min_hits))
            .count()
    });
    let true_x: Option<Vec<f64>> =
        truth.map(|t| t.iter().filter(|f| f.frames > 0).map(|f| f.x).collect());
    let rc = match &world {
        // Along the row: the track's world X, or (no depth under any of its boxes) the
        // camera's at the frame it was best seen.
        Some(w) => row_count(
            &run.fruit,
            a.min_hits,
            "m",
            a.segment_m,
            |s| {
                s.pos
                    .map(|p| p[0])
                    .or_else(|| w.camera_centre(s.best_frame).map(|c| c[0]))
            },
            true_x.as_deref(),
        ),
        None => row_count(
            &run.fruit,
            a.min_hits,
            "frame",
            a.segment_frames as f64,
            |s| Some(s.best_frame as f64),
            None,
        ),
    };
    write_atomic(&outs[0], rc.csv().as_bytes())?;
    plot(&outs[1], &rc)?;
    let report = serde_json::json!({
        "frames": run.frames,
        "detections": run.detections,
        "located": run.located,
        "tracks": run.summaries.len(),
        "fruit": run.fruit.len(),
        "counted": rc.counted,
        "truth_countable": countable,
        "count_error_countable": countable
            .filter(|&c| c > 0)
            .map(|c| (rc.counted as f64 - c as f64) / c as f64),
        "row": rc,
    });
    write_atomic(
        &outs[2],
        (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
    )?;
    write_atomic(&outs[3], run.mot_text().as_bytes())?;
    let vs = match (rc.truth, rc.count_error) {
        (Some(t), Some(e)) => format!(" against {t} true ({:+.1} %)", 100.0 * e),
        _ => String::new(),
    };
    println!(
        "{} frames, {} boxes ({} placed), {} tracks, {} counted{vs}; results in {}",
        run.frames,
        run.detections,
        run.located,
        run.summaries.len(),
        rc.counted,
        a.out.display()
    );
    Ok(())
}

/// Where a frame's boxes come from: the trained model, or a MOT detections file.
#[cfg(feature = "detector")]
enum Boxes {
    Model(Box<citrus_deploy::infer::Predictor>),
    File(citrus_metrics::mot::MotSequence, std::path::PathBuf),
}

#[cfg(feature = "detector")]
impl Boxes {
    /// Frame `frame`'s boxes (from 1); `image` gives its pixels when the model needs them.
    fn of(
        &mut self,
        frame: u64,
        image: impl FnOnce() -> Result<image::RgbImage>,
    ) -> Result<Vec<citrus_core::Detection>> {
        Ok(match self {
            Boxes::Model(p) => citrus_deploy::infer::detect_image(p.as_mut(), &image()?, None)?,
            Boxes::File(m, _) => m
                .frames
                .get(&frame)
                .map_or(&[][..], |v| v.as_slice())
                .iter()
                .map(|b| citrus_core::Detection {
                    bbox: b.xyxy().map(|v| v as f32),
                    score: b.conf as f32,
                    class: 0,
                })
                .collect(),
        })
    }

    /// A detections file with boxes past the last of `n` frames of `source` is refused.
    fn check_frames(&self, n: usize, source: &str) -> Result<()> {
        if let Boxes::File(m, path) = self
            && let Some((&last, _)) = m.frames.last_key_value()
            && last as usize > n
        {
            return Err(citrus_core::cli::usage(format!(
                "{}: boxes for frame {last}, but {source} has {n} frames",
                path.display()
            )));
        }
        Ok(())
    }
}

/// The image frames tracked, each box placed in the world where `world` gives the poses.
#[cfg(feature = "detector")]
fn track_frames(
    paths: &[std::path::PathBuf],
    world: Option<&citrus_deploy::infer::track::world::SequenceWorld>,
    boxes: &mut Boxes,
    cfg: citrus_track::TrackerConfig,
) -> Result<citrus_deploy::infer::track::TrackRun> {
    use citrus_deploy::infer::track::{SequenceTracker, read_frame};
    let n = paths.len();
    boxes.check_frames(n, "--frames")?;
    let mut seq = SequenceTracker::new(cfg)?;
    for (k, path) in paths.iter().enumerate() {
        let frame = k as u64 + 1;
        let dets = boxes.of(frame, || Ok(read_frame(path, frame)?))?;
        let pos = match world {
            Some(w) => w.positions(frame, &dets)?,
            None => Vec::new(),
        };
        let view = world.and_then(|w| w.view(frame));
        seq.push_located(path, &dets, &pos, view.as_ref());
        eprintln!("frame {frame}/{n}: {} boxes", dets.len());
    }
    Ok(seq.finish())
}

/// A recording's colour frames tracked, each box placed in the camera frame from the
/// aligned depth (the camera standing still: the camera frame is the world).
#[cfg(feature = "detector")]
fn track_recording(
    rec: &citrus_robot::realsense::Recording,
    boxes: &mut Boxes,
    cfg: citrus_track::TrackerConfig,
) -> Result<citrus_deploy::infer::track::TrackRun> {
    use citrus_deploy::infer::track::SequenceTracker;
    use citrus_deploy::infer::track::world::place;
    use citrus_deploy::replay;
    let k = replay::camera(rec);
    let view = citrus_track::View {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
        intrinsics: k,
    };
    let n = rec.pairs().len();
    boxes.check_frames(n, &rec.path().display().to_string())?;
    let mut seq = SequenceTracker::new(cfg)?;
    for pair in 0..n {
        let frame = pair as u64 + 1;
        let (rgb, depth) = replay::pixels(rec, pair)?;
        let (w, h) = (depth.width(), depth.height());
        let dets = boxes.of(frame, || {
            image::RgbImage::from_raw(w, h, rgb.clone())
                .ok_or_else(|| anyhow::anyhow!("frame {frame}: {w}x{h} RGB bytes do not fit"))
        })?;
        let pos = place(&dets, &depth, &k, None);
        seq.push_located(rec.path(), &dets, &pos, Some(&view));
        eprintln!("frame {frame}/{n}: {} boxes", dets.len());
    }
    Ok(seq.finish())
}

/// `counts.png`: the count of each stretch at its middle, and the truth beside it.
#[cfg(feature = "detector")]
fn plot(path: &std::path::Path, rc: &citrus_deploy::count::RowCount) -> Result<()> {
    use citrus_metrics::plots::{Line, LinePlot, PALETTE, line_plot_with};
    let mid = |r: &citrus_deploy::count::CountRow| 0.5 * (r.from + r.to);
    let mut lines = vec![Line {
        name: format!("counted (seen in {}+ frames)", rc.min_hits),
        points: rc
            .segments
            .iter()
            .map(|r| (mid(r), r.counted as f64))
            .collect(),
        color: PALETTE[0],
        width: 2,
    }];
    if rc.truth.is_some() {
        lines.push(Line {
            name: "true".into(),
            points: rc
                .segments
                .iter()
                .map(|r| (mid(r), r.truth.unwrap_or(0) as f64))
                .collect(),
            color: PALETTE[1],
            width: 2,
        });
    }
    let x = if rc.unit == "m" {
        format!("along the row, m (stretches of {} m)", rc.width)
    } else {
        format!("frame (stretches of {} frames)", rc.width)
    };
    let mut spec = LinePlot::new("Fruit counted along the row", &x, "fruit per stretch");
    let top = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.1))
        .fold(1.0, f64::max);
    spec.y_range = Some((0.0, top * 1.1));
    line_plot_with(path, &spec, &lines)?;
    Ok(())
}

/// Without the `detector` feature there is no tracking layer (citrus-infer) to count with.
#[cfg(not(feature = "detector"))]
pub(crate) fn count(_a: CountArgs, _device: Option<&str>) -> Result<()> {
    Err(citrus_core::cli::usage(
        "deploy count: this deploy was built without the detector feature of citrus-deploy \
         (which brings the tracking layer); rebuild with default features",
    ))
}
