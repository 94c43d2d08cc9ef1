//! [`DatasetError`]: what goes wrong with a dataset as a whole (a file that cannot be read,
//! broken YAML/JSON/XML, a missing split, an output folder inside its input), naming the file
//! and, where the format has them, the line and column. Problems of single samples are not
//! errors but [`crate::Issue`]s of a [`crate::CheckReport`].
//!
//! Every message is complete in itself (`{e}` prints the cause too), so printing the error
//! alone or through `citrus_core::cli` says the same.

use crate::imageio::DecodeError;
use std::path::PathBuf;

/// A dataset-level failure.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or folder could not be read.
    #[error("cannot read {}: {err}", path.display())]
    Read {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        err: std::io::Error,
    },
    /// A file or folder could not be written.
    #[error("cannot write {}: {err}", path.display())]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        err: String,
    },
    /// The file is not valid YAML, JSON or XML.
    #[error("{}{}: invalid {format}: {message}", path.display(), at(*line, *column))]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line, when known.
        line: Option<usize>,
        /// 1-based column, when known.
        column: Option<usize>,
        /// "YAML", "JSON" or "XML".
        format: &'static str,
        /// What the parser found wrong, in its words.
        message: String,
    },
    /// Well-formed, but not what the format requires (a field missing or of the wrong kind).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// The data.yaml has no such split.
    #[error("{}: no split `{split}` (has {})", yaml.display(), available.join(", "))]
    NoSplit {
        /// The data.yaml.
        yaml: PathBuf,
        /// The split asked for.
        split: String,
        /// The splits it has.
        available: Vec<String>,
    },
    /// A split names a folder, list file or image that does not exist.
    #[error("split source {} not found", path.display())]
    SourceMissing {
        /// The missing path.
        path: PathBuf,
    },
    /// A split folder holds no image.
    #[error("no .jpg/.png images under {}", path.display())]
    NoImages {
        /// The folder.
        path: PathBuf,
    },
    /// A split of a data.yaml failed to load.
    #[error("{}: split `{split}`: {err}", yaml.display())]
    Split {
        /// The data.yaml.
        yaml: PathBuf,
        /// The split.
        split: String,
        /// Why.
        err: Box<DatasetError>,
    },
    /// A conversion would write into the dataset it reads.
    #[error(
        "output folder {} is inside the input {}: converting there would overwrite the data it \
         reads; choose another output folder",
        output.display(),
        input.display()
    )]
    OutputInsideInput {
        /// The output folder.
        output: PathBuf,
        /// The input folder (or the folder of the input file).
        input: PathBuf,
    },
    /// Pre-labels would replace a file of their folder that no earlier pre-label run into
    /// it wrote (or that changed since).
    #[error(
        "{} exists and was not written by an earlier pre-label run into {} (or was changed \
         since): pre-labels never replace it; write them into an empty or new folder",
        path.display(),
        dir.display()
    )]
    WouldReplace {
        /// The existing file.
        path: PathBuf,
        /// The pre-label folder.
        dir: PathBuf,
    },
    /// An image failed the decode guard where a whole operation needs it.
    #[error("{0}")]
    Image(#[from] DecodeError),
}

/// An error and its causes on one line, `error: cause: root cause` (what anyhow's `{:#}`
/// printed), for a message that quotes a typed error whole.
pub(crate) fn chain_text(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut next = e.source();
    while let Some(c) = next {
        s.push_str(": ");
        s.push_str(&c.to_string());
        next = c.source();
    }
    s
}

fn at(line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(":{l}:{c}"),
        (Some(l), None) => format!(":{l}"),
        _ => String::new(),
    }
}

impl DatasetError {
    pub(crate) fn read(path: impl Into<PathBuf>, err: std::io::Error) -> Self {
        Self::Read {
            path: path.into(),
            err,
        }
    }

    pub(crate) fn write(path: impl Into<PathBuf>, err: impl std::fmt::Display) -> Self {
        Self::Write {
            path: path.into(),
            err: err.to_string(),
        }
    }

    /// A refusal or failure of `citrus_core::fs`'s output guard or atomic write as a write
    /// error of `path` (an OS error in its own words, a refusal in the guard's).
    pub(crate) fn output(path: impl Into<PathBuf>, e: citrus_core::fs::FsError) -> Self {
        match e {
            citrus_core::fs::FsError::Io { source, .. } => Self::write(path, source),
            other => Self::write(path, other),
        }
    }

    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }

    /// A serde_json error as a syntax error (or, for a type mismatch, an invalid file) of
    /// `path`, with serde's "at line L column C" moved to the front as `path:L:C`.
    pub(crate) fn json(path: impl Into<PathBuf>, e: &serde_json::Error) -> Self {
        let text = e.to_string();
        let message = match text.rfind(" at line ") {
            Some(i) => text[..i].to_string(),
            None => text,
        };
        let message = if e.is_eof() {
            format!("{message} (the file ends early: truncated?)")
        } else {
            message
        };
        Self::Syntax {
            path: path.into(),
            line: (e.line() > 0).then_some(e.line()),
            // serde_json says column 0 at the start of a line: no column to point at.
            column: (e.line() > 0 && e.column() > 0).then_some(e.column()),
            format: "JSON",
            message,
        }
    }

    /// A YAML syntax error of `path`.
    pub(crate) fn yaml(path: impl Into<PathBuf>, e: &serde_norway::Error) -> Self {
        let loc = e.location();
        let mut message = e.to_string();
        if let Some(l) = &loc {
            message = message.replacen(
                &format!(" at line {} column {}", l.line(), l.column()),
                "",
                1,
            );
        }
        Self::Syntax {
            path: path.into(),
            line: loc.as_ref().map(|l| l.line()),
            column: loc.as_ref().map(|l| l.column()),
            format: "YAML",
            message,
        }
    }
}

/// The kind of a JSON value in words ("a number", "a list", ...), for messages.
pub(crate) fn json_kind(v: &serde_json::Value) -> &'static str {
    use serde_json::Value::*;
    match v {
        Null => "null",
        Bool(_) => "a boolean",
        Number(_) => "a number",
        String(_) => "a string",
        Array(_) => "a list",
        Object(_) => "an object",
    }
}
