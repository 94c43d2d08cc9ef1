//! CLEAR MOT as motmetrics computes it (`compare_to_groundtruth(gt, dt, 'iou', distth=0.5)`
//! and its default metrics): frame by frame, the events of `MOTAccumulator.update`.
//!
//! Per frame, with distance `1 - IoU` and pairs farther than 0.5 not pairable:
//! 1. an object still paired (from earlier frames) with a hypothesis present and pairable in
//!    this frame keeps it: a match (objects in the file's order, each taking the first free
//!    hypothesis of its id);
//! 2. the rest are assigned by minimum total distance among the assignments with the most
//!    pairable pairs (motmetrics replaces the unpairable entries by one large cost before
//!    scipy; the same matrix goes to [`linear_sum_assignment`], which picks scipy's pairs): a
//!    pair contradicting the object's previous hypothesis is a switch, else a match;
//! 3. objects left are misses, hypotheses left false positives.
//!
//! Also counted as motmetrics does: transfers (a hypothesis taking another object), ascends
//! and migrates, fragmentations (a tracked object going to missed within its tracked span)
//! and the mostly tracked / partially tracked / mostly lost objects. The per-frame pairable
//! pairs are handed on to the ID measures (`mot::identity`).

use std::collections::{BTreeSet, HashMap, HashSet};

use citrus_core::geometry;
use citrus_core::memory;
use citrus_track::assign::linear_sum_assignment;

use super::file::{MotBox, MotError, MotSequence};

/// motmetrics' `distth`: pairs with `1 - IoU` above this are not pairable.
pub const MAX_IOU_DISTANCE: f64 = 0.5;

/// What the accumulator counted.
#[derive(Debug, Clone, Default)]
pub(crate) struct Clear {
    pub num_frames: u64,
    pub num_objects: u64,
    pub num_predictions: u64,
    pub num_matches: u64,
    pub num_switches: u64,
    pub num_transfer: u64,
    pub num_ascend: u64,
    pub num_migrate: u64,
    pub num_false_positives: u64,
    pub num_misses: u64,
    pub dist_sum: f64,
    pub num_gt_ids: u64,
    pub num_pred_ids: u64,
    pub num_fragmentations: u64,
    pub mostly_tracked: u64,
    pub partially_tracked: u64,
    pub mostly_lost: u64,
    /// Frames in which each (object, hypothesis) pair was pairable, for the ID measures.
    pub pairable: HashMap<(i64, i64), u64>,
}

/// Bytes of an `n x m` f64 matrix, checked against the memory budget.
pub(crate) fn check_matrix(what: &str, n: usize, m: usize) -> Result<(), MotError> {
    memory::check_bytes(&format!("{what} [{n}, {m}]"), (n as u128) * (m as u128) * 8)?;
    Ok(())
}

/// motmetrics' `add_expensive_edges`: unpairable entries become one cost larger than any
/// assignment of pairable ones could make up for.
fn expensive_edges(costs: &mut [f64], rows: usize, cols: usize) -> bool {
    let mut max_abs = f64::NEG_INFINITY;
    let mut any = false;
    for &c in costs.iter() {
        if c.is_finite() {
            any = true;
            max_abs = max_abs.max(c.abs());
        }
    }
    if !any {
        return false;
    }
    let r = rows.min(cols) as f64;
    let large = 2.0 * r * (max_abs + 1.0) + 1.0;
    for c in costs.iter_mut() {
        if !c.is_finite() {
            *c = large;
        }
    }
    true
}

/// The boxes of frame `f` of `seq` (none where the frame is absent).
fn boxes(seq: &MotSequence, f: u64) -> &[MotBox] {
    seq.frames.get(&f).map_or(&[], Vec::as_slice)
}

/// Pairings so far: object -> hypothesis (`m`), hypothesis -> object (`res_m`), and the
/// objects and hypotheses matched before.
#[derive(Default)]
struct Pairings {
    m: HashMap<i64, i64>,
    res_m: HashMap<i64, i64>,
    last_match: HashSet<i64>,
    hyp_history: HashSet<i64>,
}

/// One frame: its objects, hypotheses, their distances and which of them are paired so far.
struct Frame<'a> {
    objs: &'a [MotBox],
    hyps: &'a [MotBox],
    /// `objs x hyps` row-major `1 - IoU`, NaN where not pairable.
    dist: &'a [f64],
    o_done: Vec<bool>,
    h_done: Vec<bool>,
}

/// Runs the accumulator over every frame of either sequence.
pub(crate) fn accumulate(gt: &MotSequence, pred: &MotSequence) -> Result<Clear, MotError> {
    let frames: BTreeSet<u64> = gt
        .frames
        .keys()
        .chain(pred.frames.keys())
        .copied()
        .collect();
    let mut out = Clear {
        num_frames: frames.len() as u64,
        ..Clear::default()
    };
    let mut pairings = Pairings::default();
    // Per object, in frame order: was it missed?
    let mut missed: HashMap<i64, Vec<bool>> = HashMap::new();
    let mut pred_ids: HashSet<i64> = HashSet::new();
    let mut dist = Vec::new();
    for f in frames {
        let objs = boxes(gt, f);
        let hyps = boxes(pred, f);
        let (no, nh) = (objs.len(), hyps.len());
        out.num_objects += no as u64;
        out.num_predictions += nh as u64;
        pred_ids.extend(hyps.iter().map(|h| h.id));
        check_matrix("MOT frame distance matrix", no, nh)?;
        frame_distances(objs, hyps, &mut dist, &mut out.pairable);
        let mut frame = Frame {
            objs,
            hyps,
            dist: &dist,
            o_done: vec![false; no],
            h_done: vec![false; nh],
        };
        if no > 0 && nh > 0 {
            carry_over(&mut frame, &mut pairings, &mut out);
            assign_rest(&mut frame, &mut pairings, &mut out);
        }
        // 3. and 4. Misses and false positives.
        for (i, o) in objs.iter().enumerate() {
            out.num_misses += u64::from(!frame.o_done[i]);
            missed.entry(o.id).or_default().push(!frame.o_done[i]);
        }
        out.num_false_positives += frame.h_done.iter().filter(|d| !**d).count() as u64;
    }
    out.num_gt_ids = missed.len() as u64;
    out.num_pred_ids = pred_ids.len() as u64;
    track_coverage(&missed, &mut out);
    Ok(out)
}

/// Fills `dist` with the frame's `1 - IoU` (NaN where not pairable) and counts pairable pairs.
fn frame_distances(
    objs: &[MotBox],
    hyps: &[MotBox],
    dist: &mut Vec<f64>,
    pairable: &mut HashMap<(i64, i64), u64>,
) {
    let nh = hyps.len();
    dist.clear();
    for o in objs {
        let ob = o.xyxy();
        for h in hyps {
            let d = 1.0 - geometry::iou(&ob, &h.xyxy());
            dist.push(if d > MAX_IOU_DISTANCE { f64::NAN } else { d });
        }
    }
    for (i, o) in objs.iter().enumerate() {
        for (j, h) in hyps.iter().enumerate() {
            if dist[i * nh + j].is_finite() {
                *pairable.entry((o.id, h.id)).or_insert(0) += 1;
            }
        }
    }
}

/// 1. Keeps, as matches, the pairs carried over from earlier frames that are still pairable.
fn carry_over(frame: &mut Frame, p: &mut Pairings, out: &mut Clear) {
    let (no, nh) = (frame.objs.len(), frame.hyps.len());
    for i in 0..no {
        let o = frame.objs[i].id;
        let Some(&hprev) = p.m.get(&o) else { continue };
        let Some(j) = (0..nh).find(|&j| !frame.h_done[j] && frame.hyps[j].id == hprev) else {
            continue;
        };
        let d = frame.dist[i * nh + j];
        if d.is_finite() {
            frame.o_done[i] = true;
            frame.h_done[j] = true;
            out.num_matches += 1;
            out.dist_sum += d;
            p.last_match.insert(o);
            p.hyp_history.insert(hprev);
        }
    }
}

/// 2. Pairs the rest by minimum cost (scipy's pairs on motmetrics' expensive-edge matrix).
fn assign_rest(frame: &mut Frame, p: &mut Pairings, out: &mut Clear) {
    let (no, nh) = (frame.objs.len(), frame.hyps.len());
    let mut costs: Vec<f64> = (0..no * nh)
        .map(|k| {
            if frame.o_done[k / nh] || frame.h_done[k % nh] {
                f64::NAN
            } else {
                frame.dist[k]
            }
        })
        .collect();
    let open = costs.clone();
    if !expensive_edges(&mut costs, no, nh) {
        return;
    }
    let pairs =
        linear_sum_assignment(&costs, no, nh).expect("finite costs: every assignment is feasible");
    for (i, j) in pairs {
        let d = open[i * nh + j];
        if !d.is_finite() {
            continue;
        }
        record_assignment(p, out, frame.objs[i].id, frame.hyps[j].id, d);
        frame.o_done[i] = true;
        frame.h_done[j] = true;
    }
}

/// Counts a newly assigned pair as a switch or match, with its transfer, ascend and migrate.
fn record_assignment(p: &mut Pairings, out: &mut Clear, o: i64, h: i64, d: f64) {
    let switch = p.m.get(&o).is_some_and(|&prev| prev != h);
    if switch && !p.hyp_history.contains(&h) {
        out.num_ascend += 1;
    }
    if p.res_m.get(&h).is_some_and(|&prev| prev != o) {
        if !p.last_match.contains(&o) {
            out.num_migrate += 1;
        }
        out.num_transfer += 1;
    }
    p.hyp_history.insert(h);
    p.last_match.insert(o);
    if switch {
        out.num_switches += 1;
    } else {
        out.num_matches += 1;
    }
    out.dist_sum += d;
    p.m.insert(o, h);
    p.res_m.insert(h, o);
}

/// Per object, the fragmentations and the mostly / partially tracked / mostly lost class.
fn track_coverage(missed: &HashMap<i64, Vec<bool>>, out: &mut Clear) {
    for seq in missed.values() {
        // Fragmentations: tracked -> missed transitions between the first and the last
        // frame the object was tracked.
        if let (Some(first), Some(last)) =
            (seq.iter().position(|x| !x), seq.iter().rposition(|x| !x))
        {
            out.num_fragmentations += (first + 1..=last)
                .filter(|&k| seq[k] && !seq[k - 1])
                .count() as u64;
        }
        let tracked = seq.iter().filter(|x| !**x).count() as f64;
        let ratio = tracked / seq.len() as f64;
        if ratio >= 0.8 {
            out.mostly_tracked += 1;
        } else if ratio >= 0.2 {
            out.partially_tracked += 1;
        } else {
            out.mostly_lost += 1;
        }
    }
}
