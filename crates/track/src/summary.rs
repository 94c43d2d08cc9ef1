//! What a track leaves behind for counting: [`TrackSummary`] (first and last frame, frames
//! seen, best box, 3D position), [`count`], the fruit of a row as the tracks seen
//! long enough, and [`count_by_segment`], that count along the row.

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
    /// Where it is (metres): the per-axis median of its last 31 detections' positions,
    /// `None` when none had one.
    pub pos: Option<[f64; 3]>,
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

/// Euclidean distance of two positions (metres).
pub(crate) fn dist3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// One fruit seen by several tracks: tracks whose positions are within `max_dist` of
/// each other (metres) and which never lived at the same time (one was last seen before
/// the other was first seen) are joined, each joint track taking the id, first frame and
/// best box of its earliest part and the frames seen of all parts, its position their
/// mean weighted by positions seen. A track without a position stays as it is. A fruit
/// half hidden for a frame, or lost and found again too late for the tracker, is then
/// counted once: two fruit cannot be at one place, and two tracks seen in one frame are
/// two fruit. Returned by first frame.
pub fn join_fragments(summaries: &[TrackSummary], max_dist: f64) -> Vec<TrackSummary> {
    let mut order: Vec<&TrackSummary> = summaries.iter().collect();
    order.sort_by_key(|s| (s.first_frame, s.id));
    let mut out: Vec<TrackSummary> = Vec::with_capacity(order.len());
    for s in order {
        // The nearest joinable fruit so far, if any.
        let best = out
            .iter()
            .enumerate()
            .filter_map(|(i, j)| {
                let d = dist3(&j.pos?, &s.pos?);
                (d <= max_dist && j.last_frame < s.first_frame).then_some((i, d))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i);
        match best {
            Some(i) => {
                let j = &mut out[i];
                let (na, nb) = (f64::from(j.pos_seen), f64::from(s.pos_seen));
                if let (Some(a), Some(b)) = (j.pos, s.pos) {
                    j.pos = Some(std::array::from_fn(|k| {
                        (a[k] * na + b[k] * nb) / (na + nb).max(1.0)
                    }));
                }
                j.pos_seen += s.pos_seen;
                j.frames_seen += s.frames_seen;
                j.last_frame = s.last_frame;
                if s.best_score > j.best_score {
                    (j.best_box, j.best_score, j.best_frame) =
                        (s.best_box, s.best_score, s.best_frame);
                }
            }
            None => out.push(s.clone()),
        }
    }
    out
}

/// The fruit counted in one stretch of a row: `from <= along < to`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentCount {
    /// Start of the stretch (metres along the row, or a frame number).
    pub from: f64,
    /// Its end.
    pub to: f64,
    /// Tracks seen in at least `min_hits` frames whose place falls in it.
    pub counted: usize,
}

/// The counted tracks (seen in at least `min_hits` frames) by where they are along the row:
/// `along(s)` places a track (its world position along the row in metres, or the frame it
/// was best seen in), stretches of `width` from 0, every stretch from the first track's to
/// the last track's listed (empty ones with 0). Returns the stretches and the counted
/// tracks `along` could not place (or placed at a non-finite value).
pub fn count_by_segment(
    summaries: &[TrackSummary],
    min_hits: u32,
    width: f64,
    along: impl Fn(&TrackSummary) -> Option<f64>,
) -> (Vec<SegmentCount>, usize) {
    let mut unplaced = 0;
    let mut cells: Vec<i64> = Vec::new();
    for s in summaries.iter().filter(|s| s.frames_seen >= min_hits) {
        match along(s).filter(|x| x.is_finite()) {
            // Clamped: a segment index beyond i32 is a unit slip, not a row.
            Some(x) if width > 0.0 => {
                cells.push((x / width).floor().clamp(-1e9, 1e9) as i64);
            }
            _ => unplaced += 1,
        }
    }
    let (Some(&lo), Some(&hi)) = (cells.iter().min(), cells.iter().max()) else {
        return (Vec::new(), unplaced);
    };
    // At most 100,000 stretches (100 km of row at 1 m): beyond that a placement is garbage,
    // and counts as unplaced.
    let hi = hi.min(lo + 99_999);
    let mut out: Vec<SegmentCount> = (lo..=hi)
        .map(|k| SegmentCount {
            from: k as f64 * width,
            to: (k + 1) as f64 * width,
            counted: 0,
        })
        .collect();
    for c in cells {
        match usize::try_from(c - lo).ok().and_then(|i| out.get_mut(i)) {
            Some(seg) => seg.counted += 1,
            None => unplaced += 1,
        }
    }
    (out, unplaced)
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
            pos: None,
            pos_seen: 0,
        };
        let all = [s(1, 1), s(2, 3), s(3, 10)];
        assert_eq!(count(&all, 0), 3);
        assert_eq!(count(&all, 3), 2);
        assert_eq!(count(&all, 11), 0);
    }

    #[test]
    fn segments_cover_the_row_and_count_the_placed_tracks() {
        let s = |id, frames_seen, x: Option<f64>| TrackSummary {
            id,
            class: 0,
            first_frame: 1,
            last_frame: 1,
            frames_seen,
            best_box: [0.0; 4],
            best_score: 0.5,
            best_frame: 1,
            pos: x.map(|x| [x, 0.0, 0.0]),
            pos_seen: 1,
        };
        let all = [
            s(1, 5, Some(-0.5)),
            s(2, 5, Some(0.2)),
            s(3, 5, Some(0.9)),
            s(4, 1, Some(5.0)),
            s(5, 5, Some(2.5)),
            s(6, 5, None),
            s(7, 5, Some(f64::NAN)),
        ];
        let (segs, unplaced) = count_by_segment(&all, 3, 1.0, |s| s.pos.map(|p| p[0]));
        let got: Vec<(f64, f64, usize)> = segs.iter().map(|g| (g.from, g.to, g.counted)).collect();
        assert_eq!(
            got,
            [(-1.0, 0.0, 1), (0.0, 1.0, 2), (1.0, 2.0, 0), (2.0, 3.0, 1)]
        );
        assert_eq!(unplaced, 2);
        let total: usize = segs.iter().map(|g| g.counted).sum();
        assert_eq!(total + unplaced, count(&all, 3));
        assert_eq!(count_by_segment(&all, 99, 1.0, |_| Some(0.0)), (vec![], 0));
        // A placement a billion stretches away is not a billion empty rows.
        let far = [s(1, 5, Some(0.0)), s(2, 5, Some(1e300))];
        let (segs, unplaced) = count_by_segment(&far, 3, 1.0, |s| s.pos.map(|p| p[0]));
        assert_eq!((segs.len(), unplaced), (100_000, 1));
    }
}
