//! MOT Challenge text files: one box per line, `frame,id,x,y,w,h,conf,...` (x, y the top-left
//! corner, pixels; frames from 1). Ground truth as the sequences write it,
//! `frame,id,x,y,w,h,1,1,visibility`; predictions as trackers do, `frame,id,x,y,w,h,score,
//! -1,-1,-1`.
//!
//! A ground-truth row with conf 0 is MOT's "do not evaluate" mark and is left out (as
//! motmetrics' `eval_motchallenge` with `min_confidence=1` and TrackEval's `zero_marked`);
//! every other row counts, whatever its class or visibility. Prediction rows are all kept.
//!
//! Stricter than pandas: a non-numeric field, a non-finite value, a negative size, a frame
//! below 1 or not whole, an id not whole, or an id twice in one frame is an error naming the
//! file and the line. Fields are separated by commas (or, on a line without one, by
//! whitespace, as motmetrics accepts); blank lines are skipped; a trailing comma is allowed.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use citrus_core::fs::{FsError, read_input_string};
use citrus_core::memory::MemoryError;

/// Largest MOT file read (MOT17's largest gt.txt is a few MB; a 1000-frame row sequence of
/// 100 fruit is about 4 MB).
pub const MAX_MOT_BYTES: u64 = 512 << 20;

/// Why a MOT evaluation failed; every variant about a file names it.
#[derive(Debug, thiserror::Error)]
pub enum MotError {
    /// The file was refused (not a regular file, over [`MAX_MOT_BYTES`]) or could not be read.
    #[error(transparent)]
    Read(#[from] FsError),
    /// A line that is not a valid MOT row.
    #[error("{}:{line}: {msg}", path.display())]
    Line {
        /// The file.
        path: PathBuf,
        /// Line number, from 1.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// A matrix the evaluation needs is over the memory budget (a frame with very many
    /// boxes).
    #[error(transparent)]
    Memory(#[from] MemoryError),
}

/// Which side a file is: ground truth drops its conf-0 rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Ground truth (`gt.txt`).
    Gt,
    /// Predicted tracks.
    Pred,
    /// Per-frame detections before tracking (MOT Challenge's `det.txt`: the id column is -1
    /// on every row, so an id may repeat within a frame).
    Det,
}

/// One box of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotBox {
    /// Track or object id.
    pub id: i64,
    /// `[x, y, w, h]` as in the file (top-left corner, size).
    pub xywh: [f64; 4],
    /// The conf / score column (1 when the row has none).
    pub conf: f64,
}

impl MotBox {
    /// `[x1, y1, x2, y2]`.
    pub fn xyxy(&self) -> [f64; 4] {
        let [x, y, w, h] = self.xywh;
        [x, y, x + w, y + h]
    }
}

/// A sequence: the boxes of each frame in file order, frames ascending.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MotSequence {
    /// Frame number -> its boxes (in the order of the file).
    pub frames: BTreeMap<u64, Vec<MotBox>>,
}

impl MotSequence {
    /// Boxes in all frames.
    pub fn num_boxes(&self) -> usize {
        self.frames.values().map(Vec::len).sum()
    }
}

/// Whole numbers are exact in f64 up to 2^53: frames and ids beyond are refused.
const MAX_WHOLE: f64 = 9_007_199_254_740_992.0;

/// Parses the text of a MOT file; `path` only names it in errors.
pub fn parse_mot(text: &str, path: &Path, role: Role) -> Result<MotSequence, MotError> {
    let err = |line: usize, msg: String| MotError::Line {
        path: path.to_path_buf(),
        line,
        msg,
    };
    let mut seq = MotSequence::default();
    // (frame, id) -> the line that gave it, dropped rows included.
    let mut seen: HashMap<(u64, i64), usize> = HashMap::new();
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let raw = raw.trim();
        if raw.is_empty() {
            continue;
        }
        let mut fields: Vec<&str> = if raw.contains(',') {
            raw.split(',').map(str::trim).collect()
        } else {
            raw.split_whitespace().collect()
        };
        if fields.len() > 1 && fields.last() == Some(&"") {
            fields.pop();
        }
        if fields.len() < 6 {
            return Err(err(
                line,
                format!(
                    "{} fields, a MOT row has at least 6 (frame,id,x,y,w,h)",
                    fields.len()
                ),
            ));
        }
        let mut v = Vec::with_capacity(fields.len());
        for (k, f) in fields.iter().enumerate() {
            match f.parse::<f64>() {
                Ok(x) if x.is_finite() => v.push(x),
                Ok(x) => return Err(err(line, format!("field {} is {x}", k + 1))),
                Err(_) => {
                    return Err(err(
                        line,
                        format!("field {} ({f:?}) is not a number", k + 1),
                    ));
                }
            }
        }
        let frame = v[0];
        if frame < 1.0 || frame.fract() != 0.0 || frame > MAX_WHOLE {
            return Err(err(
                line,
                format!("frame {frame} is not a whole number from 1"),
            ));
        }
        let id = v[1];
        if id.fract() != 0.0 || id.abs() > MAX_WHOLE {
            return Err(err(line, format!("id {id} is not a whole number")));
        }
        let (frame, id) = (frame as u64, id as i64);
        let (w, h) = (v[4], v[5]);
        if w < 0.0 || h < 0.0 {
            return Err(err(line, format!("negative size {w} x {h}")));
        }
        if role != Role::Det
            && let Some(first) = seen.insert((frame, id), line)
        {
            return Err(err(
                line,
                format!("id {id} twice in frame {frame} (first on line {first})"),
            ));
        }
        let conf = v.get(6).copied().unwrap_or(1.0);
        if role == Role::Gt && conf == 0.0 {
            continue;
        }
        seq.frames.entry(frame).or_default().push(MotBox {
            id,
            xywh: [v[2], v[3], w, h],
            conf,
        });
    }
    Ok(seq)
}

/// Reads and parses a MOT file through [`citrus_core::fs`]'s input guard.
pub fn read_mot(path: &Path, role: Role) -> Result<MotSequence, MotError> {
    let text = read_input_string(path, MAX_MOT_BYTES)?;
    parse_mot(&text, path, role)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, role: Role) -> Result<MotSequence, MotError> {
        parse_mot(text, Path::new("seq/gt.txt"), role)
    }

    fn msg(text: &str) -> String {
        parse(text, Role::Pred).unwrap_err().to_string()
    }

    #[test]
    fn reads_rows_in_file_order_and_drops_ignored_gt() {
        let text =
            "2,7,10,20,30,40,1,1,0.5\n\n1,3,0,0,5,5,0,1,1\n1,1, 1.5 ,2,3,4,1,1,1,\n2,2,0,0,1,1\n";
        let gt = parse(text, Role::Gt).unwrap();
        assert_eq!(gt.num_boxes(), 3);
        assert_eq!(gt.frames[&1].len(), 1);
        assert_eq!(gt.frames[&1][0].xyxy(), [1.5, 2.0, 4.5, 6.0]);
        assert_eq!(
            gt.frames[&2].iter().map(|b| b.id).collect::<Vec<_>>(),
            vec![7, 2]
        );
        assert_eq!(gt.frames[&2][1].conf, 1.0);
        // Predictions keep conf-0 rows.
        assert_eq!(parse(text, Role::Pred).unwrap().num_boxes(), 4);
        // Whitespace-separated rows, as motmetrics reads them.
        assert_eq!(parse("1 2 3 4 5 6 0.9", Role::Pred).unwrap().num_boxes(), 1);
        assert!(parse("", Role::Gt).unwrap().frames.is_empty());
    }

    #[test]
    fn bad_rows_name_the_file_and_line() {
        let e = msg("1,1,0,0,1,1\n1,x,0,0,1,1\n");
        assert!(e.starts_with("seq/gt.txt:2: field 2"), "{e}");
        assert!(msg("1,1,0,0,1,NaN").contains(":1: field 6 is NaN"));
        assert!(msg("1,1,0,0,1,inf").contains("field 6 is inf"));
        assert!(msg("1,1,0,0,-1,1").contains("negative size"));
        assert!(msg("0,1,0,0,1,1").contains("frame 0 is not a whole number from 1"));
        assert!(msg("1.5,1,0,0,1,1").contains("frame 1.5"));
        assert!(msg("1,2.5,0,0,1,1").contains("id 2.5"));
        assert!(msg("1e300,1,0,0,1,1").contains("frame"));
        assert!(msg("1,1,0,0,1").contains("5 fields"));
        let e = msg("1,4,0,0,1,1\n2,4,0,0,1,1\n1,4,5,5,1,1\n");
        assert!(
            e.contains(":3: id 4 twice in frame 1 (first on line 1)"),
            "{e}"
        );
        // A duplicate of an ignored gt row is still a duplicate.
        assert!(parse("1,4,0,0,1,1,0\n1,4,0,0,1,1,1\n", Role::Gt).is_err());
        // Detections (det.txt) repeat id -1 in a frame; their other fields are checked.
        let det = parse("1,-1,0,0,1,1,0.9\n1,-1,5,5,2,2,0.4\n", Role::Det).unwrap();
        assert_eq!(det.frames[&1].len(), 2);
        assert!(parse("1,-1,0,0,-1,1,0.9\n", Role::Det).is_err());
    }

    /// Whatever the bytes, parsing returns (never panics).
    #[test]
    fn arbitrary_text_never_panics() {
        let pieces = [
            "1",
            ",",
            "-",
            ".",
            "e",
            "9",
            "nan",
            " ",
            "\n",
            "\t",
            "0",
            "1e400",
            "x",
            ",,",
            "18446744073709551616",
            "-0",
            "inf",
        ];
        let mut state = 12345u64;
        for _ in 0..4000 {
            let mut s = String::new();
            for _ in 0..(state % 40) {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                s.push_str(pieces[(state >> 33) as usize % pieces.len()]);
            }
            let _ = parse(&s, Role::Gt);
            let _ = parse(&s, Role::Pred);
        }
    }
}
