//! What the dataset check found: one [`Issue`] per problem (file, line, what was done) and the
//! counts of a [`CheckReport`], printed as a summary like ultralytics' "Scanning ..." line.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::PathBuf;

/// What was done about an issue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Action {
    /// The sample was repaired (row dropped, box clipped, duplicate removed) and kept.
    Fixed,
    /// The whole sample was left out of the dataset.
    Skipped,
    /// Kept as it is; worth knowing (e.g. truncated JPEG that still decodes).
    Warned,
}

/// One problem in one file. `line` is 1-based where the file has lines (label files, list
/// files, VOC XML); `None` for problems of a whole file (unreadable image) or of formats
/// without lines (COCO JSON entries name their index instead).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Issue {
    /// The file the problem is in.
    pub file: PathBuf,
    /// 1-based line, where the file has lines.
    pub line: Option<usize>,
    /// What is wrong, in words.
    pub message: String,
    /// What was done about it.
    pub action: Action,
}

impl Issue {
    /// An issue of `file` (at `line`).
    pub fn new(
        file: impl Into<PathBuf>,
        line: Option<usize>,
        message: impl Into<String>,
        action: Action,
    ) -> Self {
        Self {
            file: file.into(),
            line,
            message: message.into(),
            action,
        }
    }
}

impl fmt::Display for Issue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        let what = match self.action {
            Action::Fixed => "fixed",
            Action::Skipped => "sample skipped",
            Action::Warned => "kept",
        };
        write!(f, ": {} ({what})", self.message)
    }
}

/// Counts and issues of loading one split.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CheckReport {
    /// Split name ("train", "val", ...) or the source file for COCO/VOC.
    pub split: String,
    /// Image entries found (before skipping).
    pub images: usize,
    /// Samples kept in the dataset.
    pub kept: usize,
    /// Images with a label file holding at least one box.
    pub labelled: usize,
    /// Images without a label file (kept as background).
    pub backgrounds: usize,
    /// Images whose label file holds no box (kept as background).
    pub empty: usize,
    /// Samples kept after a repair.
    pub fixed: usize,
    /// Samples left out.
    pub skipped: usize,
    /// Boxes in the kept samples.
    pub boxes: usize,
    /// Every problem found, in file order.
    pub issues: Vec<Issue>,
    /// Remarks that are not about a sample (cache used or not written, ...).
    pub notes: Vec<String>,
    /// True when the samples came from the label cache.
    pub from_cache: bool,
}

impl CheckReport {
    /// True when nothing was skipped or fixed.
    pub fn is_clean(&self) -> bool {
        self.skipped == 0 && self.fixed == 0
    }

    /// One line: "train: 1284 images, 1284 kept (1270 labelled, 14 backgrounds, 0 empty), 0 fixed, 0 skipped, 10234 boxes".
    pub fn summary(&self) -> String {
        format!(
            "{}: {} images, {} kept ({} labelled, {} backgrounds, {} empty), {} fixed, {} skipped, {} boxes{}",
            self.split,
            self.images,
            self.kept,
            self.labelled,
            self.backgrounds,
            self.empty,
            self.fixed,
            self.skipped,
            self.boxes,
            if self.from_cache { " (from cache)" } else { "" }
        )
    }
}

impl fmt::Display for CheckReport {
    /// Every issue, then the notes, then the summary line.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for issue in &self.issues {
            writeln!(f, "{issue}")?;
        }
        for note in &self.notes {
            writeln!(f, "note: {note}")?;
        }
        write!(f, "{}", self.summary())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issue_names_file_and_line() {
        let i = Issue::new(
            "labels/a.txt",
            Some(3),
            "class id 4 out of range",
            Action::Skipped,
        );
        assert_eq!(
            i.to_string(),
            "labels/a.txt:3: class id 4 out of range (sample skipped)"
        );
        let i = Issue::new("images/b.jpg", None, "unreadable", Action::Skipped);
        assert_eq!(i.to_string(), "images/b.jpg: unreadable (sample skipped)");
    }
}
