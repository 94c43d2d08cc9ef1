//! One track's state: its Kalman filter, the box associations compare against, what it has
//! seen (for its summary), and the detection as the stages pass it around ([`Valid`]).

use std::collections::VecDeque;

use crate::kalman::KalmanState;
use crate::summary::TrackSummary;

use super::Det;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum State {
    Tracked,
    Lost,
}

/// Why a track is removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Fate {
    /// Lost for longer than its buffer: a finished fruit, summarised.
    Expired,
    /// Unconfirmed and unmatched, or the duplicate of another track: no fruit of its own.
    Dropped,
}

#[derive(Debug, Clone)]
pub(super) struct Track {
    /// 0 until confirmed.
    pub(super) id: u64,
    pub(super) kf: KalmanState,
    /// The box associations compare against (the prediction, for predicted tracks).
    pub(super) bbox: [f64; 4],
    pub(super) state: State,
    pub(super) activated: bool,
    pub(super) score: f32,
    pub(super) class: usize,
    pub(super) det_index: usize,
    pub(super) start_frame: u64,
    pub(super) end_frame: u64,
    pub(super) frames_seen: u32,
    pub(super) best_box: [f32; 4],
    pub(super) best_score: f32,
    pub(super) best_frame: u64,
    /// Its last [`POS_WINDOW`] positions, oldest first.
    pub(super) recent: VecDeque<[f64; 3]>,
    /// Their per-axis median: where the fruit is (`None` before a position is seen).
    pub(super) pos: Option<[f64; 3]>,
    /// Positions seen over its whole life.
    pub(super) pos_n: u32,
    /// Removed at the end of this frame, and why.
    pub(super) dead: Option<Fate>,
}

/// A detection that passed the checks, with its index in the caller's slice.
#[derive(Debug, Clone, Copy)]
pub(super) struct Valid {
    pub(super) det: Det,
    pub(super) index: usize,
    pub(super) bbox: [f64; 4],
}

impl Track {
    /// A track born from detection `d` in `frame`, its filter started at `kf`: tracked,
    /// unconfirmed (no id yet), `d` its first observation.
    pub(super) fn born(kf: KalmanState, d: &Valid, frame: u64) -> Self {
        let mut t = Track {
            id: 0,
            bbox: kf.xyxy(),
            kf,
            state: State::Tracked,
            activated: false,
            score: d.det.score,
            class: d.det.class,
            det_index: d.index,
            start_frame: frame,
            end_frame: frame,
            frames_seen: 0,
            best_box: d.det.bbox,
            best_score: f32::NEG_INFINITY,
            best_frame: frame,
            recent: VecDeque::new(),
            pos: None,
            pos_n: 0,
            dead: None,
        };
        t.observe(d, frame);
        t
    }

    /// Where the fruit is: the per-axis median of its recent positions, so that the
    /// positions of frames in which a leaf hid part of it (the depth under its box centre
    /// is the leaf's) do not move it.
    pub(super) fn pos(&self) -> Option<[f64; 3]> {
        self.pos
    }

    pub(super) fn summary(&self) -> TrackSummary {
        TrackSummary {
            id: self.id,
            class: self.class,
            first_frame: self.start_frame,
            last_frame: self.end_frame,
            frames_seen: self.frames_seen,
            best_box: self.best_box,
            best_score: self.best_score,
            best_frame: self.best_frame,
            pos: self.pos,
            pos_seen: self.pos_n,
        }
    }

    /// Records detection `d` as this frame's observation (everything but the filter).
    pub(super) fn observe(&mut self, d: &Valid, frame: u64) {
        self.end_frame = frame;
        self.score = d.det.score;
        self.class = d.det.class;
        self.det_index = d.index;
        self.frames_seen += 1;
        if d.det.score > self.best_score {
            self.best_score = d.det.score;
            self.best_box = d.det.bbox;
            self.best_frame = frame;
        }
        if let Some(p) = d.det.pos {
            if self.recent.len() == POS_WINDOW {
                self.recent.pop_front();
            }
            self.recent.push_back(p);
            self.pos_n += 1;
            self.pos = Some(std::array::from_fn(|k| {
                let mut v: Vec<f64> = self.recent.iter().map(|p| p[k]).collect();
                v.sort_by(f64::total_cmp);
                let n = v.len();
                if n % 2 == 1 {
                    v[n / 2]
                } else {
                    0.5 * (v[n / 2 - 1] + v[n / 2])
                }
            }));
        }
    }
}

/// Positions a track's place is the median of (about two seconds at 15 frames/s).
pub(super) const POS_WINDOW: usize = 31;

pub(super) use crate::summary::dist3;
