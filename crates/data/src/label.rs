//! YOLO label files (`class cx cy w h` per line, coordinates normalised to the image size)
//! and their validation, following ultralytics' `verify_image_label`.

use crate::report::{Action, Issue};
use serde::{Deserialize, Serialize};
use std::ffi::OsStr;
use std::path::{Component, Path, PathBuf};

/// One box: class index and centre/size normalised to the image (0..1, x by width, y by height).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Label {
    /// Class id, `0..num_classes`.
    pub class: usize,
    /// Centre x, by image width.
    pub cx: f32,
    /// Centre y, by image height.
    pub cy: f32,
    /// Width, by image width.
    pub w: f32,
    /// Height, by image height.
    pub h: f32,
}

impl Label {
    /// Corners (x1, y1, x2, y2), normalised.
    pub fn xyxy(&self) -> [f32; 4] {
        [
            self.cx - self.w / 2.0,
            self.cy - self.h / 2.0,
            self.cx + self.w / 2.0,
            self.cy + self.h / 2.0,
        ]
    }

    /// From normalised corners.
    pub fn from_xyxy(class: usize, b: [f32; 4]) -> Self {
        Self {
            class,
            cx: (b[0] + b[2]) / 2.0,
            cy: (b[1] + b[3]) / 2.0,
            w: b[2] - b[0],
            h: b[3] - b[1],
        }
    }

    /// One label-file row with 6 decimals (sub-pixel at any practical image size).
    pub fn to_row(&self) -> String {
        format!(
            "{} {:.6} {:.6} {:.6} {:.6}",
            self.class, self.cx, self.cy, self.w, self.h
        )
    }
}

/// The label file of an image as ultralytics derives it: the last `images` component of the
/// path replaced by `labels`, the extension replaced by `.txt`. Without an `images`
/// component the label file sits beside the image.
pub fn label_path_for(image: &Path) -> PathBuf {
    let comps: Vec<Component> = image.components().collect();
    // The file name itself is never the component replaced, only a folder.
    let folder_comps = comps.len().saturating_sub(1);
    let pos = comps[..folder_comps]
        .iter()
        .rposition(|c| c.as_os_str() == OsStr::new("images"));
    let mut out = PathBuf::new();
    for (i, c) in comps.iter().enumerate() {
        if Some(i) == pos {
            out.push("labels");
        } else {
            out.push(c.as_os_str());
        }
    }
    out.set_extension("txt");
    out
}

/// Tolerances of the label check.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LabelCheck {
    /// Corners up to this far outside [0, 1] (normalised) are clipped; further is an error.
    pub clip_tolerance: f32,
    /// Boxes narrower or lower than this many pixels (after clipping) are dropped as zero-size.
    pub min_size_px: f32,
}

impl Default for LabelCheck {
    fn default() -> Self {
        Self {
            clip_tolerance: 0.02,
            min_size_px: 1.0,
        }
    }
}

/// Verdict on one box's normalised corners.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoxCheck {
    /// Inside [0, 1] (rounding noise at the border clipped silently).
    Ok([f32; 4]),
    /// Slightly outside, clipped.
    Clipped([f32; 4]),
    /// Further outside than the tolerance: the corners as given.
    Far([f32; 4]),
    /// Under the minimum size after clipping: width and height in pixels.
    TooSmall(f32, f32),
}

/// The coordinate rules shared by every format: corners `b` (x1, y1, x2, y2, normalised)
/// of an `img_w` x `img_h` image.
pub fn check_box(mut b: [f32; 4], img_w: u32, img_h: u32, check: &LabelCheck) -> BoxCheck {
    let tol = check.clip_tolerance;
    let lo = b[0].min(b[1]);
    let hi = b[2].max(b[3]);
    if lo < -tol || hi > 1.0 + tol || b.iter().any(|v| !v.is_finite()) {
        return BoxCheck::Far(b);
    }
    let mut clipped = false;
    if lo < 0.0 || hi > 1.0 {
        for v in &mut b {
            *v = v.clamp(0.0, 1.0);
        }
        // Rounding to 6 decimals puts an edge box at 1.0000005: noise, not a problem.
        clipped = lo < -1e-4 || hi > 1.0 + 1e-4;
    }
    let (wp, hp) = ((b[2] - b[0]) * img_w as f32, (b[3] - b[1]) * img_h as f32);
    if wp < check.min_size_px || hp < check.min_size_px {
        return BoxCheck::TooSmall(wp, hp);
    }
    if clipped {
        BoxCheck::Clipped(b)
    } else {
        BoxCheck::Ok(b)
    }
}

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
    let rejected = ParsedLabels {
        labels: Vec::new(),
        fixed: false,
        reject: true,
    };
    // Counted first, stopping at the first row over: nothing of a runaway file is parsed.
    if let Some((i, _)) = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .nth(MAX_LABEL_BOXES)
    {
        issues.push(Issue::new(
            path,
            Some(i + 1),
            format!(
                "more than {MAX_LABEL_BOXES} boxes, the most a label file may hold \
                 (MAX_LABEL_BOXES): the file is refused"
            ),
            Action::Skipped,
        ));
        return rejected;
    }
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
        let fields: Vec<&str> = row.split_whitespace().collect();
        let n = fields.len();
        if !(n == 5 || (n >= 7 && n % 2 == 1)) {
            rep.push(Problem::Fields, line, || {
                format!("expected 5 fields `class cx cy w h`, found {n}: {row:?}")
            });
            reject = true;
            continue;
        }
        let class = match parse_class(fields[0]) {
            Some(c) => c,
            None => {
                rep.push(Problem::ClassId, line, || {
                    format!("class id {:?} is not a non-negative integer", fields[0])
                });
                reject = true;
                continue;
            }
        };
        let mut nums = Vec::with_capacity(n - 1);
        let mut non_number = None;
        for f in &fields[1..] {
            match f.parse::<f32>() {
                Ok(v) if v.is_finite() => nums.push(v),
                _ => {
                    non_number = Some(*f);
                    break;
                }
            }
        }
        if let Some(f) = non_number {
            rep.push(Problem::NotANumber, line, || {
                format!("coordinate {f:?} is not a finite number")
            });
            reject = true;
            continue;
        }
        if class >= nc {
            rep.push(Problem::ClassRange, line, || {
                format!(
                    "class id {class} out of range (the dataset has {nc} classes, ids 0..{})",
                    nc.saturating_sub(1)
                )
            });
            reject = true;
            continue;
        }
        let (b, what) = if n == 5 {
            let (cx, cy, w, h) = (nums[0], nums[1], nums[2], nums[3]);
            // A negative size is not a rounding slip but a broken exporter (x2 - x1 the
            // wrong way round, or corners written as sizes): nothing to repair it from.
            if w < 0.0 || h < 0.0 {
                rep.push(Problem::Negative, line, || {
                    format!("negative box size (w {w}, h {h}): width and height must be positive")
                });
                reject = true;
                continue;
            }
            if w == 0.0 || h == 0.0 {
                rep.push(Problem::ZeroSize, line, || {
                    format!("zero-size box (w {w}, h {h}) dropped")
                });
                fixed = true;
                continue;
            }
            (
                [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
                "box",
            )
        } else {
            let (mut x1, mut y1, mut x2, mut y2) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
            for p in nums.chunks_exact(2) {
                (x1, x2) = (x1.min(p[0]), x2.max(p[0]));
                (y1, y2) = (y1.min(p[1]), y2.max(p[1]));
            }
            ([x1, y1, x2, y2], "polygon")
        };
        let b = match check_box(b, img_w, img_h, check) {
            BoxCheck::Ok(b) => b,
            BoxCheck::Clipped(b) => {
                rep.push(Problem::Clipped, line, || {
                    format!("{what} slightly outside [0, 1], clipped")
                });
                fixed = true;
                b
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
                reject = true;
                continue;
            }
            BoxCheck::TooSmall(wp, hp) => {
                rep.push(Problem::ZeroSize, line, || {
                    format!(
                        "zero-size box ({wp:.2} x {hp:.2} px, under {} px) dropped",
                        check.min_size_px
                    )
                });
                fixed = true;
                continue;
            }
        };
        let label = Label::from_xyxy(class, b);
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

/// Class ids are integers; "1.0" is accepted since some exporters write floats.
fn parse_class(s: &str) -> Option<usize> {
    if let Ok(v) = s.parse::<usize>() {
        return Some(v);
    }
    let f: f64 = s.parse().ok()?;
    (f.is_finite() && f >= 0.0 && f.fract() == 0.0 && f < 1e9).then_some(f as usize)
}

/// Text of a label file for `labels`, one row per box.
pub fn format_labels(labels: &[Label]) -> String {
    let mut s = String::new();
    for l in labels {
        s.push_str(&l.to_row());
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> (ParsedLabels, Vec<Issue>) {
        let mut issues = Vec::new();
        let p = parse_labels(
            text,
            Path::new("l.txt"),
            2,
            640,
            480,
            &LabelCheck::default(),
            &mut issues,
        );
        (p, issues)
    }

    #[test]
    fn label_path_replaces_last_images_component() {
        assert_eq!(
            label_path_for(Path::new("/d/images/train/a.jpg")),
            PathBuf::from("/d/labels/train/a.txt")
        );
        assert_eq!(
            label_path_for(Path::new("/images/d/images/a.PNG")),
            PathBuf::from("/images/d/labels/a.txt")
        );
        assert_eq!(
            label_path_for(Path::new("/d/pics/a.jpg")),
            PathBuf::from("/d/pics/a.txt")
        );
        // A file called "images" is not a folder to replace.
        assert_eq!(
            label_path_for(Path::new("/d/x/images")),
            PathBuf::from("/d/x/images.txt")
        );
    }

    #[test]
    fn good_rows_parse() {
        let (p, issues) = parse("0 0.5 0.5 0.2 0.1\n\n1 0.25 0.75 0.1 0.1\n");
        assert!(issues.is_empty(), "{issues:?}");
        assert!(!p.fixed && !p.reject);
        assert_eq!(p.labels.len(), 2);
        assert_eq!(p.labels[1].class, 1);
        assert!((p.labels[0].w - 0.2).abs() < 1e-6);
    }

    #[test]
    fn each_problem_named_with_line() {
        let cases: &[(&str, &str, bool)] = &[
            ("0 0.5 0.5 0.2\n", "expected 5 fields", true),
            ("0 0.5 abc 0.2 0.1\n", "not a finite number", true),
            ("0 0.5 nan 0.2 0.1\n", "not a finite number", true),
            ("x 0.5 0.5 0.2 0.1\n", "not a non-negative integer", true),
            ("-1 0.5 0.5 0.2 0.1\n", "not a non-negative integer", true),
            ("2 0.5 0.5 0.2 0.1\n", "out of range", true),
            ("0 320 240 50 40\n", "pixel coordinates", true),
            ("0 0.5 0.5 1.5 0.1\n", "far outside", true),
            ("0 0.5 0.5 0 0.1\n", "zero-size", false),
            ("0 0.5 0.5 -0.2 0.1\n", "negative box size", true),
            ("0 0.5 0.5 0.2 -0.1\n", "negative box size", true),
            ("0 0.5 0.5 0.001 0.1\n", "zero-size", false),
            ("0 0.995 0.5 0.02 0.1\n", "clipped", false),
            (
                "0 0.5 0.5 0.2 0.1\n0 0.5 0.5 0.2 0.1\n",
                "duplicate of line 1",
                false,
            ),
        ];
        for (text, want, reject) in cases {
            let (p, issues) = parse(text);
            assert_eq!(issues.len(), 1, "{text:?}: {issues:?}");
            assert!(issues[0].message.contains(want), "{text:?}: {}", issues[0]);
            assert_eq!(p.reject, *reject, "{text:?}");
            assert_eq!(p.fixed, !*reject, "{text:?}");
            let line = if want.starts_with("duplicate") { 2 } else { 1 };
            assert_eq!(issues[0].line, Some(line));
            assert_eq!(
                issues[0].action,
                if *reject {
                    Action::Skipped
                } else {
                    Action::Fixed
                }
            );
        }
        // The clipped box really lies inside.
        let (p, _) = parse("0 0.995 0.5 0.02 0.1\n");
        let b = p.labels[0].xyxy();
        assert!(b[2] <= 1.0 && b[0] >= 0.0, "{b:?}");
    }

    #[test]
    fn rounding_noise_at_the_border_is_not_an_issue() {
        let (p, issues) = parse("0 0.950000 0.5 0.100001 0.1\n");
        assert!(issues.is_empty() && !p.fixed, "{issues:?}");
        assert!(p.labels[0].xyxy()[2] <= 1.0);
    }

    #[test]
    fn polygon_rows_become_boxes() {
        let (p, issues) = parse("1 0.1 0.2 0.3 0.2 0.3 0.6 0.1 0.6\n");
        assert!(issues.is_empty());
        let b = p.labels[0].xyxy();
        for (x, y) in b.iter().zip([0.1, 0.2, 0.3, 0.6]) {
            assert!((x - y).abs() < 1e-6, "{b:?}");
        }
    }

    #[test]
    fn garbage_never_panics() {
        for text in [
            "\u{0}\u{1}",
            "0 1e40 0 0 0",
            "99999999999999999999 0.5 0.5 0.1 0.1",
            "0 -inf 0.5 0.1 0.1",
            "  \t \n\r\n",
        ] {
            let _ = parse(text);
        }
    }

    #[test]
    fn issues_of_a_kind_are_capped_and_the_rest_counted() {
        let mut text = "0 0.5 0.5\n".repeat(25);
        text.push_str("0 0.5 0.5 0 0.1\n");
        let (p, issues) = parse(&text);
        assert!(p.reject);
        // 10 listed, one count of the other 15 from line 11; the zero-size row on its own.
        assert_eq!(issues.len(), MAX_ISSUES_PER_KIND + 2, "{issues:?}");
        let more = issues.last().unwrap();
        assert_eq!(more.line, Some(MAX_ISSUES_PER_KIND + 1));
        assert_eq!(
            more.message,
            "... and 15 more rows with a wrong field count from this line on (not listed)"
        );
        assert_eq!(more.action, Action::Skipped);
        assert!(
            issues[10].message.starts_with("zero-size box"),
            "{}",
            issues[10]
        );
    }

    #[test]
    fn a_file_over_the_box_limit_is_refused_before_parsing() {
        // Distinct valid rows, blank lines between them (they do not count).
        let row = |i: usize| format!("0 0.5 0.5 0.1 {:.6}\n\n", 0.01 + i as f64 * 1e-5);
        let at_limit: String = (0..MAX_LABEL_BOXES).map(row).collect();
        let (p, issues) = parse(&at_limit);
        assert!(issues.is_empty() && !p.reject, "{:?}", &issues[..1]);
        assert_eq!(p.labels.len(), MAX_LABEL_BOXES);
        // One row more: one issue at the row that went over, and no row parsed.
        let over = format!("{at_limit}0 0.5 0.5 x\n");
        let (p, issues) = parse(&over);
        assert!(p.reject && p.labels.is_empty());
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].line, Some(2 * MAX_LABEL_BOXES + 1));
        assert!(
            issues[0]
                .to_string()
                .starts_with("l.txt:20001: more than 10000 boxes, the most a label file may hold"),
            "{}",
            issues[0]
        );
    }

    #[test]
    fn format_round_trips() {
        let l = vec![Label {
            class: 1,
            cx: 0.5,
            cy: 0.25,
            w: 0.125,
            h: 0.0625,
        }];
        let (p, issues) = parse(&format_labels(&l));
        assert!(issues.is_empty());
        assert_eq!(p.labels, l);
    }
}
