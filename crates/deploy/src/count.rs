//! Counting a row (`deploy count`): the tracks of a sequence as fruit per stretch of row
//! ([`citrus_track::count_by_segment`]), set beside the truth where a synthetic sequence
//! has it (`gt/fruits.csv`), with the count error a grower's yield estimate carries.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use citrus_core::fs::{FsError, read_input_string};
use citrus_track::{TrackSummary, count_by_segment};
use serde::Serialize;

/// Largest `fruits.csv` read.
pub const MAX_FRUITS_BYTES: u64 = 64 << 20;

/// Why a truth file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CountError {
    /// Refused by the file guard, or unreadable.
    #[error(transparent)]
    Read(#[from] FsError),
    /// A line that is not `id,x,y,z,radius,frames`.
    #[error("{}:{line}: {msg}", path.display())]
    Line {
        /// The file.
        path: PathBuf,
        /// Line number, from 1.
        line: usize,
        /// What is wrong.
        msg: String,
    },
}

/// One fruit of `gt/fruits.csv`: its place along the row (world X, metres) and the frames
/// it is visible in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueFruit {
    /// Its id (as in `gt.txt`).
    pub id: u64,
    /// World X, metres.
    pub x: f64,
    /// Rows of `gt.txt` it has (0: never visible).
    pub frames: u64,
}

/// Reads `gt/fruits.csv` (`id,x,y,z,radius,frames`, a header line first), every field
/// checked, errors naming the file and line.
pub fn read_fruits(path: &Path) -> Result<Vec<TrueFruit>, CountError> {
    let text = read_input_string(path, MAX_FRUITS_BYTES)?;
    let err = |line: usize, msg: String| CountError::Line {
        path: path.to_path_buf(),
        line,
        msg,
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == "id,x,y,z,radius,frames" => {}
        _ => return Err(err(1, "the header is not id,x,y,z,radius,frames".into())),
    }
    let mut out = Vec::new();
    for (i, l) in lines {
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        if f.len() != 6 {
            return Err(err(i + 1, format!("{} fields, want 6", f.len())));
        }
        let whole = |k: usize| {
            f[k].parse::<u64>()
                .map_err(|_| err(i + 1, format!("field {} '{}' is not a count", k + 1, f[k])))
        };
        let x: f64 = f[1]
            .parse()
            .ok()
            .filter(|x: &f64| x.is_finite())
            .ok_or_else(|| err(i + 1, format!("x '{}' is not a finite number", f[1])))?;
        out.push(TrueFruit {
            id: whole(0)?,
            x,
            frames: whole(5)?,
        });
    }
    Ok(out)
}

/// One stretch of the row: the fruit counted there, and the true fruit where known.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CountRow {
    /// Start, in the row's unit (metres or frames).
    pub from: f64,
    /// End.
    pub to: f64,
    /// Tracks counted (seen in `min_hits` frames or more) placed here.
    pub counted: usize,
    /// True fruit visible in some frame whose place is here.
    pub truth: Option<usize>,
}

/// A row counted: per stretch, in all, and against the truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RowCount {
    /// `"m"` (world metres along the row) or `"frame"`.
    pub unit: &'static str,
    /// Stretch width in that unit.
    pub width: f64,
    /// Least frames a track is seen in to count.
    pub min_hits: u32,
    /// Every stretch from the first fruit's to the last's.
    pub segments: Vec<CountRow>,
    /// All counted tracks (the placed and the unplaced).
    pub counted: usize,
    /// Counted tracks with no place (no position, no frame).
    pub unplaced: usize,
    /// True fruit visible in some frame, when the truth is given.
    pub truth: Option<usize>,
    /// `(counted - truth) / truth`, when the truth is given (and not 0).
    pub count_error: Option<f64>,
    /// Mean over stretches of `|counted - truth|`, when the truth is given.
    pub segment_mae: Option<f64>,
}

/// Counts the tracks `summaries` along the row: `along` places a track (its world X, or its
/// best frame), stretches of `width`; `truth` (the true fruit's places, only those visible
/// in some frame) adds the true count of each stretch and the error.
pub fn row_count(
    summaries: &[TrackSummary],
    min_hits: u32,
    unit: &'static str,
    width: f64,
    along: impl Fn(&TrackSummary) -> Option<f64>,
    truth: Option<&[f64]>,
) -> RowCount {
    let (segs, unplaced) = count_by_segment(summaries, min_hits, width, along);
    let counted = citrus_track::count(summaries, min_hits);
    let cell = |x: f64| (x / width).floor().clamp(-1e9, 1e9) as i64;
    // Stretch index -> (counted, true).
    let mut by: BTreeMap<i64, (usize, usize)> = segs
        .iter()
        .map(|s| (cell(s.from + width / 2.0), (s.counted, 0)))
        .collect();
    if let Some(t) = truth {
        for &x in t.iter().filter(|x| x.is_finite()) {
            by.entry(cell(x)).or_default().1 += 1;
        }
    }
    let mut segments = Vec::new();
    if let (Some((&lo, _)), Some((&hi, _))) = (by.first_key_value(), by.last_key_value()) {
        for k in lo..=hi.min(lo + 99_999) {
            let (c, t) = by.get(&k).copied().unwrap_or_default();
            segments.push(CountRow {
                from: k as f64 * width,
                to: (k + 1) as f64 * width,
                counted: c,
                truth: truth.map(|_| t),
            });
        }
    }
    let true_total = truth.map(|t| t.iter().filter(|x| x.is_finite()).count());
    let count_error = true_total
        .filter(|&t| t > 0)
        .map(|t| (counted as f64 - t as f64) / t as f64);
    let segment_mae = truth.filter(|_| !segments.is_empty()).map(|_| {
        let sum: usize = segments
            .iter()
            .map(|s| s.counted.abs_diff(s.truth.unwrap_or(0)))
            .sum();
        sum as f64 / segments.len() as f64
    });
    RowCount {
        unit,
        width,
        min_hits,
        segments,
        counted,
        unplaced,
        truth: true_total,
        count_error,
        segment_mae,
    }
}

impl RowCount {
    /// `counts.csv`: `from,to,counted[,truth]`, one line per stretch.
    pub fn csv(&self) -> String {
        let truth = self.truth.is_some();
        let mut s = format!(
            "from_{u},to_{u},counted{}\n",
            if truth { ",truth" } else { "" },
            u = self.unit
        );
        for r in &self.segments {
            s.push_str(&format!("{},{},{}", r.from, r.to, r.counted));
            if let Some(t) = r.truth {
                s.push_str(&format!(",{t}"));
            }
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(id: u64, frames_seen: u32, x: f64) -> TrackSummary {
        TrackSummary {
            id,
            class: 0,
            first_frame: 1,
            last_frame: 1,
            frames_seen,
            best_box: [0.0; 4],
            best_score: 0.5,
            best_frame: 1,
            pos: Some([x, 0.0, 0.0]),
            pos_seen: 1,
        }
    }

    #[test]
    fn counts_stretches_against_the_truth() {
        let tracks = [
            track(1, 5, 0.2),
            track(2, 5, 0.7),
            track(3, 1, 0.8),
            track(4, 4, 2.1),
        ];
        let truth = [0.1, 0.5, 0.9, 1.5, 2.2, 3.5];
        let r = row_count(&tracks, 3, "m", 1.0, |s| s.pos.map(|p| p[0]), Some(&truth));
        let got: Vec<(f64, usize, Option<usize>)> = r
            .segments
            .iter()
            .map(|s| (s.from, s.counted, s.truth))
            .collect();
        assert_eq!(
            got,
            [
                (0.0, 2, Some(3)),
                (1.0, 0, Some(1)),
                (2.0, 1, Some(1)),
                (3.0, 0, Some(1))
            ]
        );
        assert_eq!((r.counted, r.unplaced, r.truth), (3, 0, Some(6)));
        assert!((r.count_error.unwrap() + 0.5).abs() < 1e-12);
        assert!((r.segment_mae.unwrap() - 0.75).abs() < 1e-12);
        assert_eq!(
            r.csv().lines().take(2).collect::<Vec<_>>(),
            ["from_m,to_m,counted,truth", "0,1,2,3"]
        );
        let plain = row_count(&tracks, 3, "frame", 10.0, |_| Some(3.0), None);
        assert_eq!(plain.csv(), "from_frame,to_frame,counted\n0,10,3\n");
        assert_eq!((plain.count_error, plain.segment_mae), (None, None));
    }

    #[test]
    fn fruits_csv_is_checked_line_by_line() {
        let d = std::env::temp_dir().join(format!("citrus-count-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("fruits.csv");
        std::fs::write(
            &p,
            "id,x,y,z,radius,frames\n1,0.5,1,2,0.04,3\n2,-1.25,1,2,0.04,0\n",
        )
        .unwrap();
        let f = read_fruits(&p).unwrap();
        assert_eq!(f.len(), 2);
        assert_eq!((f[1].id, f[1].x, f[1].frames), (2, -1.25, 0));
        for (text, want) in [
            ("x,y\n", ":1: the header"),
            ("id,x,y,z,radius,frames\n1,nan,1,2,0.04,3\n", ":2: x 'nan'"),
            ("id,x,y,z,radius,frames\n1,0,1,2,0.04\n", ":2: 5 fields"),
            ("id,x,y,z,radius,frames\n1,0,1,2,0.04,-3\n", ":2: field 6"),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = read_fruits(&p).unwrap_err().to_string();
            assert!(e.contains("fruits.csv") && e.contains(want), "{e}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
