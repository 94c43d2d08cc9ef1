//! [`Tracker`]: ByteTrack (Zhang et al., ECCV 2022) with an optional 3D term.
//!
//! Per frame ([`Tracker::update`]):
//! 1. detections split by score: high (`>= track_high_thresh`) and low (above
//!    `track_low_thresh`, below high); the rest are ignored;
//! 2. the confirmed tracks, tracked and lost, are predicted by their Kalman filters and
//!    associated with the high detections (cost `1 - IoU`, the IoU times the score with
//!    `fuse_score`; gate `match_thresh`);
//! 3. the tracked ones left over are associated with the low detections (plain IoU, gate
//!    `second_match_thresh`): a fruit behind a leaf scores low but is still that fruit, and
//!    this is what keeps its track alive instead of a miss; tracks still unmatched are lost;
//! 4. unconfirmed tracks (born last frame) take the high detections left (gate
//!    `unconfirmed_match_thresh`) or are removed: a track is confirmed by a second frame;
//! 5. a high detection still unmatched and scoring `new_track_thresh` starts a track;
//! 6. a lost track is removed `track_buffer` frames after it was last seen; a tracked and a
//!    lost track over the same box (IoU cost below `duplicate_thresh`) keep only the older.
//!
//! The 3D term: where a track (the median of its recent detections' positions) and a
//! detection both have a world position, a pair closer than `three_d.max_dist` costs
//! `min(box_cost, (1 - w) * box_cost + w * dist / max_dist)`, a pair between `max_dist` and
//! `three_d.veto_dist` its box cost alone (a half-hidden fruit is placed at the leaf's
//! depth), and a pair farther apart is never made. A lost track then pairs with a detection
//! whose box does not overlap its prediction at all when the two are close in space (a fruit
//! that left the view and came back), its Kalman state restarted at the new box; and it
//! waits `three_d.lost_buffer` frames instead of `track_buffer`, since a fruit on a tree
//! stays where it is. Given the frame's camera ([`Tracker::update_in_view`], a [`View`]),
//! every track with a position is first moved to where it projects.
//!
//! Ids are given when a track is confirmed, 1, 2, ...: a birth that no second frame confirms
//! uses none (ByteTrack numbers every birth).

mod associate;
mod life;
#[cfg(test)]
mod tests;
mod track;

use crate::kalman::KalmanXyah;
use crate::summary::{self, TrackSummary};
use crate::{TrackError, TrackerConfig, View};

use track::{State, Track};

/// One detection given to [`Tracker::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Det {
    /// Box `[x1, y1, x2, y2]`, pixels.
    pub bbox: [f32; 4],
    /// Detector score in 0..=1.
    pub score: f32,
    /// Class index.
    pub class: usize,
    /// The fruit's 3D position, metres in a world frame (camera poses applied), if known.
    pub pos: Option<[f64; 3]>,
}

/// One track in the current frame, as [`Tracker::update`] returns it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackOut {
    /// Track id (from 1).
    pub id: u64,
    /// The Kalman filter's box after this frame's detection, `[x1, y1, x2, y2]`.
    pub bbox: [f32; 4],
    /// Score of this frame's detection.
    pub score: f32,
    /// Class of this frame's detection.
    pub class: usize,
    /// Index of this frame's detection in the slice given to `update`.
    pub det_index: usize,
    /// The track's position: the median of its recent detections' positions.
    pub pos: Option<[f64; 3]>,
}

/// The tracker: feed it every frame's detections in order.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TrackerConfig,
    kf: KalmanXyah,
    frame: u64,
    tracks: Vec<Track>,
    finished: Vec<TrackSummary>,
    next_id: u64,
    invalid: u64,
}

impl Tracker {
    /// A tracker with `config` (checked by [`TrackerConfig::validate`]).
    pub fn new(config: TrackerConfig) -> Result<Self, TrackError> {
        config.validate()?;
        Ok(Self {
            config,
            kf: KalmanXyah::default(),
            frame: 0,
            tracks: Vec::new(),
            finished: Vec::new(),
            next_id: 1,
            invalid: 0,
        })
    }

    /// The settings in use.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Frames seen so far (the last frame's number; frames count from 1).
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// Detections ignored so far because their box or score was not finite, or their box
    /// was empty (a diverging detector must not stop the loop; this says it happened).
    pub fn invalid_detections(&self) -> u64 {
        self.invalid
    }

    /// Every confirmed track so far, finished or alive, by id.
    pub fn summaries(&self) -> Vec<TrackSummary> {
        let mut all = self.finished.clone();
        all.extend(self.tracks.iter().filter(|t| t.id != 0).map(Track::summary));
        all.sort_by_key(|s| s.id);
        all
    }

    /// The number of confirmed tracks seen in at least `min_hits` frames ([`summary::count`]).
    pub fn count(&self, min_hits: u32) -> usize {
        summary::count(&self.summaries(), min_hits)
    }

    /// One frame: associate `dets`, update the tracks, and return the confirmed tracks that
    /// took a detection in this frame. The steps are ByteTrack's (the module's list).
    pub fn update(&mut self, dets: &[Det]) -> Vec<TrackOut> {
        self.update_in_view(dets, None)
    }

    /// [`Self::update`] with this frame's camera: before the associations, every track
    /// with a position (confirmed or not) has its box moved to where that position
    /// projects (its size kept), which is where the fruit is whatever the camera did.
    pub fn update_in_view(&mut self, dets: &[Det], view: Option<&View>) -> Vec<TrackOut> {
        self.frame += 1;
        // 1. Checked, split by score; the tracks by role, the confirmed ones predicted.
        let valid = self.valid_detections(dets);
        let (high, low) = self.split_by_score(&valid);
        let roles = self.roles();
        self.predict(&roles.confirmed);
        if let Some(v) = view.filter(|_| self.config.three_d.enabled) {
            self.place_in_view(v);
        }
        // 2. Confirmed tracks with the high detections.
        let (tracks_left, high_left) = self.first_association(&roles.confirmed, &high, &valid);
        // 3. The tracked ones left with the low detections; still unmatched: lost.
        self.second_association(&tracks_left, &low, &valid);
        // 4. Unconfirmed tracks with the high detections left: confirmed or removed.
        let unclaimed = self.unconfirmed_association(&roles.unconfirmed, &high_left, &valid);
        // 5. Births from what is still unclaimed.
        self.births(&unclaimed, &valid);
        // 6. Deaths: lost too long, duplicates; the dead leave.
        self.deaths(&roles.was_lost);
        self.remove_duplicates();
        self.sweep();
        self.outputs()
    }

    /// The confirmed tracks that took a detection in this frame.
    fn outputs(&self) -> Vec<TrackOut> {
        self.tracks
            .iter()
            .filter(|t| t.state == State::Tracked && t.activated && t.end_frame == self.frame)
            .map(|t| TrackOut {
                id: t.id,
                bbox: t.bbox.map(|v| v as f32),
                score: t.score,
                class: t.class,
                det_index: t.det_index,
                pos: t.pos(),
            })
            .collect()
    }
}
