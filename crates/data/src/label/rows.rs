//! Reading a label file row by row: the runaway-file bound, the checks of each row (fields,
//! class, box or polygon, corners against the image, duplicates) and the issues they raise,
//! at most [`MAX_ISSUES_PER_KIND`] of each kind.

use super::{BoxCheck, BoxOutcome, Label, LabelCheck, check_box};
use crate::report::{Action, Issue};
use std::path::Path;

/// Result of checking one label file.
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedLabels {
    /// The boxes kept.
    pub labels: Vec<Label>,
    /// Some row was dropped or clipped.
    pub fixed: bool,
    /// A row could not be trusted (wrong field count, not a number, class out of range,
    /// far outside the image): the sample must be skipped, since dropping only that row
    /// would teach the model that a fruit is background.
    pub reject: bool,
}

/// Most boxes (rows) one label file may hold. Far above any real image (a dense orchard
/// photo has a few hundred fruit), and low enough that a runaway file (10 million rows took
/// 4 min 49 s and 4.65 GB before this bound) is refused before a row of it is parsed.
pub const MAX_LABEL_BOXES: usize = 10_000;

/// Largest label file read, bytes: 10 000 rows of 6.7 kB each (polygons of 370 points), so
/// reading one is bounded in memory before [`MAX_LABEL_BOXES`] is counted.
pub const MAX_LABEL_BYTES: u64 = 64 << 20;

/// Issues of one kind listed per label file; the rest are counted in one issue
/// ("... and N more"), so a broken file cannot print megabytes of warnings.
pub const MAX_ISSUES_PER_KIND: usize = 10;

/// What can be wrong with a row (the kinds [`MAX_ISSUES_PER_KIND`] counts separately).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Problem {
    Fields,
    ClassId,
    NotANumber,
    ClassRange,
    Negative,
    ZeroSize,
    Clipped,
    Far,
    Duplicate,
}

impl Problem {
    const COUNT: usize = 9;
    const ALL: [Problem; Problem::COUNT] = [
        Problem::Fields,
        Problem::ClassId,
        Problem::NotANumber,
        Problem::ClassRange,
        Problem::Negative,
        Problem::ZeroSize,
        Problem::Clipped,
        Problem::Far,
        Problem::Duplicate,
    ];

    /// What is done to the sample: a row that cannot be trusted skips it, a repair keeps it.
    fn action(self) -> Action {
        match self {
            Problem::ZeroSize | Problem::Clipped | Problem::Duplicate => Action::Fixed,
            _ => Action::Skipped,
        }
    }

    /// The problem in words, for the count of the unlisted ones.
    fn rows(self) -> &'static str {
        match self {
            Problem::Fields => "with a wrong field count",
            Problem::ClassId => "whose class id is not a non-negative integer",
            Problem::NotANumber => "with a coordinate that is not a finite number",
            Problem::ClassRange => "whose class id is out of range",
            Problem::Negative => "with a negative box size",
            Problem::ZeroSize => "with a zero-size box, dropped",
            Problem::Clipped => "slightly outside [0, 1], clipped",
            Problem::Far => "far outside [0, 1]",
            Problem::Duplicate => "duplicating an earlier row, removed",
        }
    }
}

/// The issues of one label file, at most [`MAX_ISSUES_PER_KIND`] of each kind.
struct Reporter<'a> {
    path: &'a Path,
    issues: &'a mut Vec<Issue>,
    /// Per kind: rows found so far, and the line of the first one not listed.
    seen: [(usize, usize); Problem::COUNT],
}

impl<'a> Reporter<'a> {
    fn new(path: &'a Path, issues: &'a mut Vec<Issue>) -> Self {
        Self {
            path,
            issues,
            seen: [(0, 0); Problem::COUNT],
        }
    }

    /// Reports `kind` at `line`; the message is only formatted when it is listed.
    fn push(&mut self, kind: Problem, line: usize, msg: impl FnOnce() -> String) {
        let s = &mut self.seen[kind as usize];
        s.0 += 1;
        if s.0 <= MAX_ISSUES_PER_KIND {
            let issue = Issue::new(self.path, Some(line), msg(), kind.action());
            self.issues.push(issue);
        } else if s.0 == MAX_ISSUES_PER_KIND + 1 {
            s.1 = line;
        }
    }

    /// One issue per kind with unlisted rows: how many, from the first unlisted line.
    fn finish(self) {
        for (kind, (count, line)) in Problem::ALL.into_iter().zip(self.seen) {
            if count > MAX_ISSUES_PER_KIND {
                let more = count - MAX_ISSUES_PER_KIND;
                self.issues.push(Issue::new(
                    self.path,
                    Some(line),
                    format!(
                        "... and {more} more rows {} from this line on (not listed)",
                        kind.rows()
                    ),
                    kind.action(),
                ));
            }
        }
    }
}

/// Parses and validates the text of a label file. `nc` is the number of classes, `img_w` and
/// `img_h` the image size in pixels (for the zero-size check). Every problem is pushed to
/// `issues` with `path` and its 1-based line, at most [`MAX_ISSUES_PER_KIND`] of each kind
/// (the rest counted in one issue). Rows of 7+ (odd) fields are polygons
/// (`class x1 y1 x2 y2 ...`, ultralytics' segment format) and become their bounding box. A
/// file of more than [`MAX_LABEL_BOXES`] rows is rejected before any row is parsed.
pub fn parse_labels(
    text: &str,
    path: &Path,
    nc: usize,
    img_w: u32,
    img_h: u32,
    check: &LabelCheck,
    issues: &mut Vec<Issue>,
) -> ParsedLabels {
    if refuse_runaway(text, path, issues) {
        return ParsedLabels {
            labels: Vec::new(),
            fixed: false,
            reject: true,
        };
    }
    let rows = RowCheck {
        nc,
        img_w,
        img_h,
        check,
    };
    let mut labels: Vec<(Label, usize)> = Vec::new();
    let mut fixed = false;
    let mut reject = false;
    let mut rep = Reporter::new(path, issues);
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let row = raw.trim();
        if row.is_empty() {
            continue;
        }
        let verdict = rows.check(row, line, &mut rep);
        let Some(label) = verdict.apply(&mut fixed, &mut reject) else {
            continue;
        };
        if let Some((_, first)) = labels.iter().find(|(l, _)| *l == label) {
            let first = *first;
            rep.push(Problem::Duplicate, line, || {
                format!("duplicate of line {first} removed")
            });
            fixed = true;
            continue;
        }
        labels.push((label, line));
    }
    rep.finish();
    ParsedLabels {
        labels: labels.into_iter().map(|(l, _)| l).collect(),
        fixed,
        reject,
    }
}

/// True (with an issue) when `text` holds more than [`MAX_LABEL_BOXES`] rows. Counted
/// first, stopping at the first row over: nothing of a runaway file is parsed.
fn refuse_runaway(text: &str, path: &Path, issues: &mut Vec<Issue>) -> bool {
    let Some((i, _)) = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .nth(MAX_LABEL_BOXES)
    else {
        return false;
    };
    issues.push(Issue::new(
        path,
        Some(i + 1),
        format!(
            "more than {MAX_LABEL_BOXES} boxes, the most a label file may hold \
             (MAX_LABEL_BOXES): the file is refused"
        ),
        Action::Skipped,
    ));
    true
}

/// The checks of one row: the number of classes and the image size (pixels).
struct RowCheck<'a> {
    nc: usize,
    img_w: u32,
    img_h: u32,
    check: &'a LabelCheck,
}

impl RowCheck<'_> {
    /// Checks one non-empty row (at `line`), short of the duplicate check: its fields and
    /// class, its box or polygon, then its corners against the image.
    fn check(&self, row: &str, line: usize, rep: &mut Reporter) -> BoxOutcome {
        let Some((class, nums)) = self.fields(row, line, rep) else {
            return BoxOutcome::Rejected;
        };
        let (b, what) = match corners(&nums, line, rep) {
            Ok(c) => c,
            Err(outcome) => return outcome,
        };
        let b = match check_box(b, self.img_w, self.img_h, self.check) {
            BoxCheck::Ok(b) => b,
            BoxCheck::Clipped(b) => {
                rep.push(Problem::Clipped, line, || {
                    format!("{what} slightly outside [0, 1], clipped")
                });
                return BoxOutcome::Clipped(Label::from_xyxy(class, b));
            }
            BoxCheck::Far(b) => {
                let hint = if b[2].max(b[3]) > 1.5 {
                    " (pixel coordinates? labels must be normalised to 0..1)"
                } else {
                    ""
                };
                rep.push(Problem::Far, line, || {
                    format!(
                        "{what} corners ({:.4}, {:.4}, {:.4}, {:.4}) far outside [0, 1]{hint}",
                        b[0], b[1], b[2], b[3]
                    )
                });
                return BoxOutcome::Rejected;
            }
            BoxCheck::TooSmall(wp, hp) => {
                rep.push(Problem::ZeroSize, line, || {
                    format!(
                        "zero-size box ({wp:.2} x {hp:.2} px, under {} px) dropped",
                        self.check.min_size_px
                    )
                });
                return BoxOutcome::Dropped;
            }
        };
        BoxOutcome::Kept(Label::from_xyxy(class, b))
    }

    /// The class id and the numbers of a row, or `None` (reported) when its field count,
    /// class id or a coordinate is wrong, or the class is out of range.
    fn fields(&self, row: &str, line: usize, rep: &mut Reporter) -> Option<(usize, Vec<f32>)> {
        let fields: Vec<&str> = row.split_whitespace().collect();
        let n = fields.len();
        if !(n == 5 || (n >= 7 && n % 2 == 1)) {
            rep.push(Problem::Fields, line, || {
                format!("expected 5 fields `class cx cy w h`, found {n}: {row:?}")
            });
            return None;
        }
        let Some(class) = parse_class(fields[0]) else {
            rep.push(Problem::ClassId, line, || {
                format!("class id {:?} is not a non-negative integer", fields[0])
            });
            return None;
        };
        let mut nums = Vec::with_capacity(n - 1);
        for f in &fields[1..] {
            // Read as f64, so that a finite number beyond f32's range (1e308) is told from
            // text that is no number at all (it would read as an f32 inf).
            match f.parse::<f64>() {
                Ok(v) if v.is_finite() && v.abs() <= f64::from(f32::MAX) => nums.push(v as f32),
                Ok(v) if v.is_finite() => {
                    rep.push(Problem::Far, line, || {
                        format!(
                            "coordinate {f:?} is beyond the range of an f32 (+-3.4e38), far \
                             outside [0, 1]"
                        )
                    });
                    return None;
                }
                _ => {
                    rep.push(Problem::NotANumber, line, || {
                        format!("coordinate {f:?} is not a finite number")
                    });
                    return None;
                }
            }
        }
        let nc = self.nc;
        if class >= nc {
            rep.push(Problem::ClassRange, line, || {
                format!(
                    "class id {class} out of range (the dataset has {nc} classes, ids 0..{})",
                    nc.saturating_sub(1)
                )
            });
            return None;
        }
        Some((class, nums))
    }
}

/// The corners of a row's numbers (`cx cy w h`, or a polygon's points) and what they are
/// ("box" or "polygon"); a box of negative or zero size is reported and is the outcome.
fn corners(
    nums: &[f32],
    line: usize,
    rep: &mut Reporter,
) -> Result<([f32; 4], &'static str), BoxOutcome> {
    if nums.len() == 4 {
        let (cx, cy, w, h) = (nums[0], nums[1], nums[2], nums[3]);
        // A negative size is not a rounding slip but a broken exporter (x2 - x1 the
        // wrong way round, or corners written as sizes): nothing to repair it from.
        if w < 0.0 || h < 0.0 {
            rep.push(Problem::Negative, line, || {
                format!("negative box size (w {w}, h {h}): width and height must be positive")
            });
            return Err(BoxOutcome::Rejected);
        }
        if w == 0.0 || h == 0.0 {
            rep.push(Problem::ZeroSize, line, || {
                format!("zero-size box (w {w}, h {h}) dropped")
            });
            return Err(BoxOutcome::Dropped);
        }
        Ok((
            [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
            "box",
        ))
    } else {
        let (mut x1, mut y1, mut x2, mut y2) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in nums.chunks_exact(2) {
            (x1, x2) = (x1.min(p[0]), x2.max(p[0]));
            (y1, y2) = (y1.min(p[1]), y2.max(p[1]));
        }
        Ok(([x1, y1, x2, y2], "polygon"))
    }
}

/// Class ids are integers; "1.0" is accepted since some exporters write floats.
fn parse_class(s: &str) -> Option<usize> {
    if let Ok(v) = s.parse::<usize>() {
        return Some(v);
    }
    let f: f64 = s.parse().ok()?;
    (f.is_finite() && f >= 0.0 && f.fract() == 0.0 && f < 1e9).then_some(f as usize)
}
