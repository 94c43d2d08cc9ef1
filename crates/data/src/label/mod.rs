//! YOLO label files (`class cx cy w h` per line, coordinates normalised to the image size)
//! and their validation, following ultralytics' `verify_image_label`.

mod rows;

pub use rows::{MAX_ISSUES_PER_KIND, MAX_LABEL_BOXES, MAX_LABEL_BYTES, ParsedLabels, parse_labels};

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

/// What became of one box of an annotation (its issue, if any, already reported): the
/// verdict the YOLO, COCO and VOC readers share, before their duplicate check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum BoxOutcome {
    /// A good box.
    Kept(Label),
    /// Slightly outside the image, clipped: kept, and the sample counts as repaired.
    Clipped(Label),
    /// Dropped (zero-size): the sample counts as repaired.
    Dropped,
    /// Not to be trusted: the sample must be skipped.
    Rejected,
}

impl BoxOutcome {
    /// The label to keep, if any; sets `fixed` for a repair and `reject` for a rejection.
    pub(crate) fn apply(self, fixed: &mut bool, reject: &mut bool) -> Option<Label> {
        match self {
            BoxOutcome::Kept(l) => Some(l),
            BoxOutcome::Clipped(l) => {
                *fixed = true;
                Some(l)
            }
            BoxOutcome::Dropped => {
                *fixed = true;
                None
            }
            BoxOutcome::Rejected => {
                *reject = true;
                None
            }
        }
    }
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
    use crate::report::{Action, Issue};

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
            (
                "0 1e308 0.5 0.2 0.1\n",
                "coordinate \"1e308\" is beyond the range of an f32 (+-3.4e38), far outside [0, 1]",
                true,
            ),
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
