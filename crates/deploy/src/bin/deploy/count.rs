//! `deploy count`: the fruit of a row from a sequence of frames. Each frame is detected (or
//! its boxes read from a MOT detections file), the boxes tracked (`citrus_infer::track`,
//! with each box's world position when the sequence's poses are given), and the tracks
//! seen long enough counted per stretch of row (`citrus_deploy::count`): `counts.csv`,
//! `counts.png` (counted, and true with `--truth`, along the row), `count.json` (totals,
//! count error) and `tracks.txt` (MOT rows) in `--out`.

use anyhow::Result;

use crate::args::CountArgs;

#[cfg(feature = "detector")]
pub(crate) fn count(a: CountArgs, device: Option<&str>) -> Result<()> {
    use anyhow::Context;
    use std::path::Path;

    use citrus_core::Detection;
    use citrus_core::bounds::{float_in, in_range};
    use citrus_core::cli;
    use citrus_core::fs::{check_output, write_atomic};
    use citrus_deploy::count::{read_fruits, row_count};
    use citrus_deploy::infer::sources::image_paths;
    use citrus_deploy::infer::track::world::SequenceWorld;
    use citrus_deploy::infer::track::{SequenceTracker, read_tracker_config, track_sequence};
    use citrus_metrics::mot::{Role, read_mot};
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
    let paths = image_paths(&a.frames)?;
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

    let n = paths.len();
    let run = match (&a.weights, &a.detections) {
        (Some(w), _) => {
            let mut p = super::predictor(w, a.conf, a.imgsz, device)?;
            track_sequence(&mut p, None, &paths, cfg, world.as_ref(), |f| {
                eprintln!("frame {}/{n}: {} boxes", f.frame, f.detections.len());
                Ok(())
            })?
        }
        (None, Some(d)) => {
            let dets = read_mot(d, Role::Det)?;
            if let Some((&last, _)) = dets.frames.last_key_value()
                && last as usize > n
            {
                return Err(cli::usage(format!(
                    "{}: boxes for frame {last}, but {} has {n} frames",
                    d.display(),
                    a.frames.display()
                )));
            }
            let mut seq = SequenceTracker::new(cfg)?;
            for (k, path) in paths.iter().enumerate() {
                let frame = k as u64 + 1;
                let boxes: Vec<Detection> = dets
                    .frames
                    .get(&frame)
                    .map_or(&[][..], |v| v.as_slice())
                    .iter()
                    .map(|b| Detection {
                        bbox: b.xyxy().map(|v| v as f32),
                        score: b.conf as f32,
                        class: 0,
                    })
                    .collect();
                let pos = match &world {
                    Some(w) => w.positions(frame, &boxes)?,
                    None => Vec::new(),
                };
                let view = world.as_ref().and_then(|w| w.view(frame));
                seq.push_located(path, &boxes, &pos, view.as_ref());
            }
            seq.finish()
        }
        (None, None) => return Err(cli::usage("give --weights or --detections")),
    };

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
