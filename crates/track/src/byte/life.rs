//! Steps 5-6 of [`Tracker::update`]: births from the high detections nothing took, deaths
//! of tracks lost too long, duplicates, and the sweep that summarises finished tracks.

use citrus_core::geometry;

use crate::kalman::xyxy_to_xyah;

use super::Tracker;
use super::track::{Fate, State, Track, Valid, dist3};

impl Tracker {
    /// Step 5: each detection of `unclaimed` scoring `new_track_thresh` starts an
    /// unconfirmed track (confirmed at once in the first frame).
    pub(super) fn births(&mut self, unclaimed: &[usize], valid: &[Valid]) {
        let frame = self.frame;
        for &j in unclaimed {
            let d = valid[j];
            if d.det.score < self.config.new_track_thresh {
                continue;
            }
            let kf = self.kf.initiate(xyxy_to_xyah(&d.bbox));
            self.tracks.push(Track::born(kf, &d, frame));
            if frame == 1 {
                // Nothing to confirm against in the first frame: ByteTrack takes it as is.
                let n = self.tracks.len() - 1;
                self.confirm(n);
            }
        }
    }

    /// Step 6: a track lost before this frame and still lost expires `track_buffer` frames
    /// after it was last seen (`three_d.lost_buffer` with a position in 3D mode).
    pub(super) fn deaths(&mut self, was_lost: &[bool]) {
        let (frame, cfg) = (self.frame, &self.config);
        for (t, track) in self.tracks.iter_mut().enumerate() {
            if t < was_lost.len() && was_lost[t] && track.state == State::Lost {
                let buffer = if cfg.three_d.enabled && track.pos_n > 0 {
                    cfg.three_d.lost_buffer
                } else {
                    cfg.track_buffer
                };
                if frame - track.end_frame > u64::from(buffer) {
                    track.dead = Some(Fate::Expired);
                }
            }
        }
    }

    /// A tracked and a lost track on the same box are one fruit twice: the one seen for the
    /// shorter time goes (the tracked one on a tie, as ByteTrack). Two tracks whose
    /// positions are farther apart than `three_d.veto_dist` are two fruit, whatever the boxes,
    /// and so are two of different classes when the tracker is class-aware.
    pub(super) fn remove_duplicates(&mut self) {
        let td = &self.config.three_d;
        let tracked: Vec<usize> = (0..self.tracks.len())
            .filter(|&t| self.tracks[t].dead.is_none() && self.tracks[t].state == State::Tracked)
            .collect();
        let lost: Vec<usize> = (0..self.tracks.len())
            .filter(|&t| self.tracks[t].dead.is_none() && self.tracks[t].state == State::Lost)
            .collect();
        let mut drop = Vec::new();
        for &p in &tracked {
            for &q in &lost {
                let (a, b) = (&self.tracks[p], &self.tracks[q]);
                if 1.0 - geometry::iou(&a.bbox, &b.bbox) >= self.config.duplicate_thresh
                    || (self.config.class_aware && a.class != b.class)
                {
                    continue;
                }
                if td.enabled
                    && let (Some(pa), Some(pb)) = (a.pos(), b.pos())
                    && dist3(&pa, &pb) > td.veto_dist
                {
                    continue;
                }
                let age_p = a.end_frame - a.start_frame;
                let age_q = b.end_frame - b.start_frame;
                drop.push(if age_p > age_q { q } else { p });
            }
        }
        for t in drop {
            self.tracks[t].dead = Some(Fate::Dropped);
        }
    }

    /// The tracks marked dead leave: an expired one is summarised, a dropped one forgotten.
    pub(super) fn sweep(&mut self) {
        let mut kept = Vec::with_capacity(self.tracks.len());
        for t in std::mem::take(&mut self.tracks) {
            match t.dead {
                None => kept.push(t),
                Some(Fate::Expired) => self.finished.push(t.summary()),
                // The fruit of a duplicate is counted by the track that stays.
                Some(Fate::Dropped) => {}
            }
        }
        self.tracks = kept;
    }
}
