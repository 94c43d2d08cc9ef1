//! What a track leaves behind for counting: [`TrackSummary`] (first and last frame, frames
//! seen, best box, mean 3D position) and [`count`], the fruit of a row as the tracks seen
//! long enough.

use serde::Serialize;

/// One confirmed track over its whole life.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackSummary {
    /// The track's id (1, 2, ... in order of confirmation).
    pub id: u64,
    /// Class of its last detection.
    pub class: usize,
    /// Frame of its first detection (frames count from 1, one per `update`).
    pub first_frame: u64,
    /// Frame of its last detection.
    pub last_frame: u64,
    /// Frames in which a detection was assigned to it (its length for counting).
    pub frames_seen: u32,
    /// The box of its highest-scoring detection, xyxy pixels of that frame.
    pub best_box: [f32; 4],
    /// That detection's score.
    pub best_score: f32,
    /// Frame of that detection.
    pub best_frame: u64,
    /// Mean of its detections' 3D positions (metres), `None` when none had one.
    pub mean_pos: Option<[f64; 3]>,
    /// How many of its detections had a position.
    pub pos_seen: u32,
}

/// The number of tracks seen in at least `min_hits` frames: one fruit each, once short
/// tracks (a leaf detected for two frames, a fruit split for a moment) are left out.
pub fn count(summaries: &[TrackSummary], min_hits: u32) -> usize {
    summaries
        .iter()
        .filter(|s| s.frames_seen >= min_hits)
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn count_applies_the_threshold() {
        let s = |id, frames_seen| TrackSummary {
            id,
            class: 0,
            first_frame: 1,
            last_frame: 1,
            frames_seen,
            best_box: [0.0; 4],
            best_score: 0.5,
            best_frame: 1,
            mean_pos: None,
            pos_seen: 0,
        };
        let all = [s(1, 1), s(2, 3), s(3, 10)];
        assert_eq!(count(&all, 0), 3);
        assert_eq!(count(&all, 3), 2);
        assert_eq!(count(&all, 11), 0);
    }
}
