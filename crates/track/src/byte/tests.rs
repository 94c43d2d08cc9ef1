//! The tracker's tests: ids kept, low scores, births, buffers, the 3D term, bad input, classes.

use super::*;

fn det(x: f32, y: f32, score: f32) -> Det {
    Det {
        bbox: [x, y, x + 40.0, y + 40.0],
        score,
        class: 0,
        pos: None,
    }
}

fn tracker() -> Tracker {
    Tracker::new(TrackerConfig::default()).unwrap()
}

fn ids(out: &[TrackOut]) -> Vec<u64> {
    let mut v: Vec<u64> = out.iter().map(|o| o.id).collect();
    v.sort_unstable();
    v
}

#[test]
fn steady_fruit_keep_their_ids() {
    let mut t = tracker();
    for f in 0..30 {
        let x = f as f32 * 3.0;
        let out = t.update(&[
            det(x, 0.0, 0.9),
            det(x + 100.0, 0.0, 0.8),
            det(x, 100.0, 0.7),
        ]);
        assert_eq!(ids(&out), vec![1, 2, 3], "frame {f}");
        // Detection 0 keeps track 1 (the first frame's order), and so on.
        for o in &out {
            assert_eq!(o.id, o.det_index as u64 + 1);
            assert!(o.bbox[0] > x - 5.0 || o.det_index != 0);
        }
    }
    assert_eq!(t.count(30), 3);
    let s = t.summaries();
    assert_eq!(
        (s[0].first_frame, s[0].last_frame, s[0].frames_seen),
        (1, 30, 30)
    );
    assert_eq!(s[0].best_score, 0.9);
}

#[test]
fn a_low_score_keeps_the_track_and_alone_starts_none() {
    let mut t = tracker();
    for f in 0..5 {
        t.update(&[det(f as f32, 0.0, 0.9)]);
    }
    // Behind a leaf: 0.15 is below track_high_thresh but above track_low_thresh.
    for f in 5..8 {
        let out = t.update(&[det(f as f32, 0.0, 0.15), det(300.0, 300.0, 0.15)]);
        assert_eq!(
            ids(&out),
            vec![1],
            "frame {f}: the second association keeps it"
        );
    }
    let out = t.update(&[det(8.0, 0.0, 0.9)]);
    assert_eq!(ids(&out), vec![1]);
    // The lone low detection started nothing.
    assert_eq!(t.summaries().len(), 1);
}

#[test]
fn births_need_a_second_frame() {
    let mut t = tracker();
    t.update(&[det(0.0, 0.0, 0.9)]);
    // A flash at frame 2: unconfirmed, never output, removed at frame 3.
    let out = t.update(&[det(0.0, 0.0, 0.9), det(200.0, 0.0, 0.9)]);
    assert_eq!(ids(&out), vec![1]);
    let out = t.update(&[det(0.0, 0.0, 0.9)]);
    assert_eq!(ids(&out), vec![1]);
    // A new fruit seen twice is confirmed and gets the next id.
    t.update(&[det(0.0, 0.0, 0.9), det(400.0, 0.0, 0.9)]);
    let out = t.update(&[det(0.0, 0.0, 0.9), det(401.0, 0.0, 0.9)]);
    assert_eq!(ids(&out), vec![1, 2]);
    assert_eq!(t.summaries().len(), 2);
    assert_eq!(t.summaries()[1].frames_seen, 2);
    // Below new_track_thresh nothing is born.
    let mut t = tracker();
    assert!(t.update(&[det(0.0, 0.0, 0.2)]).is_empty());
    assert!(t.summaries().is_empty());
}

#[test]
fn lost_tracks_are_refound_within_the_buffer_only() {
    for (gap, same) in [(10u32, true), (31, false)] {
        let mut t = tracker();
        for _ in 0..5 {
            t.update(&[det(50.0, 50.0, 0.9)]);
        }
        for _ in 0..gap {
            assert!(t.update(&[]).is_empty());
        }
        t.update(&[det(50.0, 50.0, 0.9)]);
        let out = t.update(&[det(50.0, 50.0, 0.9)]);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id == 1, same, "gap {gap}: id {}", out[0].id);
    }
}

fn det3(x: f32, score: f32, pos: [f64; 3]) -> Det {
    Det {
        pos: Some(pos),
        ..det(x, 0.0, score)
    }
}

/// A fruit leaves the view for 50 frames (past track_buffer) and comes back at another
/// place in the image (the camera moved): the same id by its 3D position, a new one in 2D.
#[test]
fn three_d_reidentifies_a_fruit_that_left_the_view() {
    let p = [1.0, 2.0, 0.5];
    for with_pos in [true, false] {
        let mut t = tracker();
        let mk = |x: f32, dp: f64| {
            let mut d = det3(x, 0.9, [p[0] + dp, p[1], p[2]]);
            if !with_pos {
                d.pos = None;
            }
            d
        };
        for f in 0..10 {
            t.update(&[mk(100.0 + 5.0 * f as f32, 0.004 * (f % 3) as f64)]);
        }
        for _ in 0..50 {
            t.update(&[]);
        }
        t.update(&[mk(600.0, 0.01)]);
        let out = t.update(&[mk(602.0, 0.0)]);
        assert_eq!(out.len(), 1);
        assert_eq!(
            out[0].id == 1,
            with_pos,
            "with_pos {with_pos}: id {}",
            out[0].id
        );
        if with_pos {
            let s = &t.summaries()[0];
            assert_eq!(s.frames_seen, 12);
            let m = s.pos.unwrap();
            assert!(
                (m[1] - 2.0).abs() < 1e-12 && (m[0] - 1.0).abs() < 0.01,
                "{m:?}"
            );
            assert_eq!(s.pos_seen, 12);
        }
    }
}

/// Two fruit whose boxes cross in the image at different depths: positions keep each
/// track on its own fruit where IoU alone would swap them.
#[test]
fn three_d_gates_pairs_apart_in_space() {
    let (pa, pb) = ([0.0, 0.0, 1.0], [0.0, 0.0, 1.8]);
    let mut t = tracker();
    for f in 0..6 {
        let x = 10.0 * f as f32;
        t.update(&[det3(x, 0.9, pa), det3(200.0 - x, 0.9, pb)]);
    }
    // Now A's detection sits exactly on B's predicted box and the reverse.
    let out = t.update(&[det3(140.0, 0.9, pa), det3(60.0, 0.9, pb)]);
    let a = out.iter().find(|o| o.det_index == 0).unwrap();
    let b = out.iter().find(|o| o.det_index == 1).unwrap();
    assert_eq!((a.id, b.id), (1, 2));
    assert!((a.pos.unwrap()[2] - 1.0).abs() < 1e-12);
}

#[test]
fn invalid_detections_are_counted_not_fatal() {
    let mut t = tracker();
    let bad = [
        Det {
            bbox: [f32::NAN, 0.0, 1.0, 1.0],
            ..det(0.0, 0.0, 0.9)
        },
        Det {
            score: f32::INFINITY,
            ..det(0.0, 0.0, 0.9)
        },
        Det {
            bbox: [10.0, 10.0, 5.0, 20.0],
            ..det(0.0, 0.0, 0.9)
        },
        Det {
            pos: Some([f64::NAN, 0.0, 0.0]),
            ..det(0.0, 0.0, 0.9)
        },
    ];
    let out = t.update(&bad);
    assert_eq!(t.invalid_detections(), 3);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].det_index, 3);
    assert_eq!(out[0].pos, None);
}

#[test]
fn class_aware_pairs_only_one_class() {
    let cfg = TrackerConfig {
        class_aware: true,
        ..TrackerConfig::default()
    };
    let mut t = Tracker::new(cfg).unwrap();
    t.update(&[det(0.0, 0.0, 0.9)]);
    let other = Det {
        class: 1,
        ..det(0.0, 0.0, 0.9)
    };
    t.update(&[other]);
    let out = t.update(&[other]);
    assert_eq!(ids(&out), vec![2]);
    assert!(
        Tracker::new(TrackerConfig {
            match_thresh: -1.0,
            ..TrackerConfig::default()
        })
        .is_err()
    );
}
