//! Steps 1-4 of [`Tracker::update`]: the detections checked and split by score, the
//! confirmed tracks predicted, and the three associations (confirmed tracks with the high
//! detections, the tracked ones left with the low detections, unconfirmed tracks with the
//! high detections left), with the cost they share and what a track does when it takes a
//! detection.

use citrus_core::geometry;

use crate::assign::gated_assignment;
use crate::kalman::xyxy_to_xyah;

use super::track::{Fate, State, Track, Valid, dist3};
use super::{Det, Tracker};
use crate::View;

/// The tracks by their role in this frame, taken before anything in it changes them.
pub(super) struct Roles {
    /// Confirmed tracks, tracked or lost: predicted, then the first association.
    pub(super) confirmed: Vec<usize>,
    /// Tracked but not confirmed (born last frame): the third association.
    pub(super) unconfirmed: Vec<usize>,
    /// Whether each track was lost before this frame (the only ones that can expire).
    pub(super) was_lost: Vec<bool>,
}

impl Tracker {
    /// The detections whose score and box are finite and whose box is not empty, each
    /// with its index in `dets`; a position that is not finite is dropped (the box stays).
    /// The others are counted in `invalid`.
    pub(super) fn valid_detections(&mut self, dets: &[Det]) -> Vec<Valid> {
        let mut valid = Vec::with_capacity(dets.len());
        for (index, det) in dets.iter().enumerate() {
            let b = det.bbox;
            let ok = det.score.is_finite()
                && b.iter().all(|v| v.is_finite())
                && b[2] > b[0]
                && b[3] > b[1];
            if !ok {
                self.invalid += 1;
                continue;
            }
            let mut det = *det;
            if det.pos.is_some_and(|p| !p.iter().all(|v| v.is_finite())) {
                det.pos = None;
            }
            valid.push(Valid {
                det,
                index,
                bbox: b.map(f64::from),
            });
        }
        valid
    }

    /// Indices into `valid` of the high detections (`>= track_high_thresh`) and of the low
    /// ones (above `track_low_thresh`, below high); the rest are ignored.
    pub(super) fn split_by_score(&self, valid: &[Valid]) -> (Vec<usize>, Vec<usize>) {
        let (hi, lo) = (self.config.track_high_thresh, self.config.track_low_thresh);
        let high = (0..valid.len())
            .filter(|&i| valid[i].det.score >= hi)
            .collect();
        let low = (0..valid.len())
            .filter(|&i| {
                let s = valid[i].det.score;
                s > lo && s < hi
            })
            .collect();
        (high, low)
    }

    pub(super) fn roles(&self) -> Roles {
        let t = &self.tracks;
        Roles {
            confirmed: (0..t.len()).filter(|&i| t[i].activated).collect(),
            unconfirmed: (0..t.len())
                .filter(|&i| t[i].state == State::Tracked && !t[i].activated)
                .collect(),
            was_lost: t.iter().map(|t| t.state == State::Lost).collect(),
        }
    }

    /// Each track of `tracks` moved to this frame by its Kalman filter.
    pub(super) fn predict(&mut self, tracks: &[usize]) {
        for &t in tracks {
            let track = &mut self.tracks[t];
            // A lost track's height velocity is stopped, as ByteTrack: its box must not
            // grow or shrink without limit while nothing is seen.
            if track.state == State::Lost {
                track.kf.mean[7] = 0.0;
            }
            self.kf.predict(&mut track.kf);
            track.bbox = track.kf.xyxy();
        }
    }

    /// Every track with a position gets its box centred where that position projects in
    /// `view` (the Kalman filter's centre set there, its size and velocities kept).
    pub(super) fn place_in_view(&mut self, view: &View) {
        for track in &mut self.tracks {
            if let Some(c) = track.pos().and_then(|p| view.project(p)) {
                track.kf.mean[0] = c[0];
                track.kf.mean[1] = c[1];
                track.bbox = track.kf.xyxy();
            }
        }
    }

    /// Step 2: every confirmed track, tracked or lost, with the high detections (gate
    /// `match_thresh`). Returns the tracks left and the high detections left.
    pub(super) fn first_association(
        &mut self,
        confirmed: &[usize],
        high: &[usize],
        valid: &[Valid],
    ) -> (Vec<usize>, Vec<usize>) {
        let c = self.costs(confirmed, high, valid, self.config.fuse_score);
        let a = gated_assignment(&c, confirmed.len(), high.len(), self.config.match_thresh);
        for &(ti, di) in &a.matches {
            self.take(confirmed[ti], &valid[high[di]]);
        }
        (
            a.unmatched_rows.iter().map(|&i| confirmed[i]).collect(),
            a.unmatched_cols.iter().map(|&j| high[j]).collect(),
        )
    }

    /// Step 3: the tracked ones of `left` (the first association's) with the low detections
    /// (plain IoU, gate `second_match_thresh`); those still unmatched are lost.
    pub(super) fn second_association(&mut self, left: &[usize], low: &[usize], valid: &[Valid]) {
        let rest: Vec<usize> = left
            .iter()
            .copied()
            .filter(|&t| self.tracks[t].state == State::Tracked)
            .collect();
        let c = self.costs(&rest, low, valid, false);
        let a = gated_assignment(&c, rest.len(), low.len(), self.config.second_match_thresh);
        for &(ti, di) in &a.matches {
            self.take(rest[ti], &valid[low[di]]);
        }
        for &ti in &a.unmatched_rows {
            self.tracks[rest[ti]].state = State::Lost;
        }
    }

    /// Step 4: unconfirmed tracks with the high detections `left` (gate
    /// `unconfirmed_match_thresh`): confirmed, or removed. Returns the detections of `left`
    /// still unmatched.
    pub(super) fn unconfirmed_association(
        &mut self,
        unconfirmed: &[usize],
        left: &[usize],
        valid: &[Valid],
    ) -> Vec<usize> {
        let c = self.costs(unconfirmed, left, valid, self.config.fuse_score);
        let gate = self.config.unconfirmed_match_thresh;
        let a = gated_assignment(&c, unconfirmed.len(), left.len(), gate);
        for &(ti, di) in &a.matches {
            self.take(unconfirmed[ti], &valid[left[di]]);
        }
        for &ti in &a.unmatched_rows {
            self.tracks[unconfirmed[ti]].dead = Some(Fate::Dropped);
        }
        a.unmatched_cols.iter().map(|&j| left[j]).collect()
    }

    /// Track `t` gets its id (the next one, if it has none) and counts as confirmed.
    pub(super) fn confirm(&mut self, t: usize) {
        if self.tracks[t].id == 0 {
            self.tracks[t].id = self.next_id;
            self.next_id += 1;
        }
        self.tracks[t].activated = true;
    }

    /// The association cost of track `t` and detection `d` (`+inf` where never paired).
    fn pair_cost(&self, t: &Track, d: &Valid, fuse: bool) -> f64 {
        if self.config.class_aware && t.class != d.det.class {
            return f64::INFINITY;
        }
        let iou = geometry::iou(&t.bbox, &d.bbox);
        let mut c = if fuse {
            1.0 - iou * f64::from(d.det.score)
        } else {
            1.0 - iou
        };
        let td = &self.config.three_d;
        if td.enabled
            && let (Some(tp), Some(dp)) = (t.pos(), d.det.pos)
        {
            let dist = dist3(&tp, &dp);
            if !(dist <= td.veto_dist) {
                return f64::INFINITY;
            }
            // Nearness only ever lowers the cost (it is 1 at max_dist, so the cost is
            // continuous in the distance): a close pair wins over its boxes' doubt.
            if dist <= td.max_dist {
                c = c.min((1.0 - td.weight) * c + td.weight * dist / td.max_dist);
            }
        }
        c
    }

    /// The cost matrix, row-major: `tracks` by `dets` (indices into `valid`).
    fn costs(&self, tracks: &[usize], dets: &[usize], valid: &[Valid], fuse: bool) -> Vec<f64> {
        let mut out = Vec::with_capacity(tracks.len() * dets.len());
        for &t in tracks {
            let t = &self.tracks[t];
            for &d in dets {
                out.push(self.pair_cost(t, &valid[d], fuse));
            }
        }
        out
    }

    /// Track `t` takes detection `d`: the Kalman correction (or a restart for a lost track
    /// re-identified away from its prediction) and the bookkeeping.
    fn take(&mut self, t: usize, d: &Valid) {
        let frame = self.frame;
        let kf = self.kf;
        let track = &mut self.tracks[t];
        let m = xyxy_to_xyah(&d.bbox);
        let far = track.state == State::Lost && geometry::iou(&track.bbox, &d.bbox) <= 0.0;
        if far || !kf.update(&mut track.kf, m) {
            track.kf = kf.initiate(m);
        }
        track.bbox = track.kf.xyxy();
        track.state = State::Tracked;
        track.observe(d, frame);
        self.confirm(t);
    }
}
