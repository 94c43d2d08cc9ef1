//! What keeps [`write_prelabels`](super::write_prelabels) off files it did not write: a
//! pre-label folder records every file its runs wrote in [`MARKER`] (path, size, modification
//! time and inode; JSON, named without `.json` so that no labelme reader takes it for an
//! annotation), and a run replaces an existing file only when that record still matches
//! it, that is, an earlier pre-label run into the same folder wrote it and nobody changed it
//! since (a label an annotator corrected is never overwritten). Everything else that exists
//! is refused before the first file is written: `predict --save-labels ds` on a dataset's own
//! root would otherwise replace its ground-truth `labels/*.txt`, `data.yaml` and `train.txt`.
//! An image already in place (the same file as the source: the dataset's own `images/`)
//! needs no record.

use crate::error::DatasetError;
use crate::textfile::from_fs;
use citrus_core::fs::{check_output, input_metadata, read_input, write_atomic};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The record of a pre-label folder, in that folder.
pub const MARKER: &str = ".citrus-prelabels";

/// Largest record read (10 000 images take about 1 MB).
const MAX_MARKER_BYTES: u64 = 64 << 20;

/// What a run writes into its folder, before any of it is written.
#[derive(Debug, Default)]
pub(crate) struct Plan {
    /// Folders to create, outermost first.
    pub(crate) dirs: Vec<PathBuf>,
    /// Images to place: (source, destination).
    pub(crate) images: Vec<(PathBuf, PathBuf)>,
    /// Text files and their contents, in the order the run reports them.
    pub(crate) texts: Vec<(PathBuf, String)>,
}

/// One file as a run left it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Stamp {
    len: u64,
    mtime_s: u64,
    mtime_ns: u32,
    inode: u64,
}

impl Stamp {
    /// The stamp of the regular file at `path` (not following a symlink); `None` for
    /// anything else.
    fn of(path: &Path) -> Option<Stamp> {
        let m = std::fs::symlink_metadata(path).ok()?;
        if !m.is_file() {
            return None;
        }
        let t = m
            .modified()
            .ok()?
            .duration_since(std::time::UNIX_EPOCH)
            .ok()?;
        #[cfg(unix)]
        let inode = std::os::unix::fs::MetadataExt::ino(&m);
        #[cfg(not(unix))]
        let inode = 0;
        Some(Stamp {
            len: m.len(),
            mtime_s: t.as_secs(),
            mtime_ns: t.subsec_nanos(),
            inode,
        })
    }
}

/// The record: each file's path relative to the folder and its stamp.
#[derive(Debug, Default, Serialize, Deserialize)]
pub(crate) struct Marker {
    written_by: String,
    files: BTreeMap<String, Stamp>,
}

/// `path` relative to `dir`, `/` between components (the key of the record).
fn key(dir: &Path, path: &Path) -> Option<String> {
    let rel = path.strip_prefix(dir).ok()?;
    let parts: Option<Vec<&str>> = rel.components().map(|c| c.as_os_str().to_str()).collect();
    Some(parts?.join("/"))
}

impl Marker {
    /// Whether the record of `dir` says a pre-label run wrote `path` as it is now.
    fn wrote(&self, dir: &Path, path: &Path) -> bool {
        let (Some(k), Some(now)) = (key(dir, path), Stamp::of(path)) else {
            return false;
        };
        self.files.get(&k) == Some(&now)
    }
}

/// The refusal of an existing `path` that `marker` does not vouch for; `Ok` when `path` does
/// not exist or a pre-label run into `dir` wrote it as it is.
fn refuse_unless_ours(dir: &Path, path: &Path, marker: &Marker) -> Result<(), DatasetError> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(DatasetError::read(path, e)),
        Ok(_) if marker.wrote(dir, path) => Ok(()),
        Ok(_) => Err(DatasetError::WouldReplace {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
        }),
    }
}

/// Reads the record of `dir` (an empty one when there is none; a record that does not parse
/// vouches for nothing).
fn read_marker(dir: &Path, inputs: &[&Path]) -> Result<Marker, DatasetError> {
    let path = dir.join(MARKER);
    check_output(&path, inputs).map_err(|e| DatasetError::output(&path, e))?;
    if std::fs::symlink_metadata(&path).is_err() {
        return Ok(Marker::default());
    }
    let bytes = read_input(&path, MAX_MARKER_BYTES).map_err(|e| from_fs(&path, e))?;
    Ok(serde_json::from_slice(&bytes).unwrap_or_default())
}

/// Checks `plan` against what `dir` holds before anything is written: every output passes
/// the output guard against `inputs`, every source image the input guard, and no existing
/// file is replaced unless the record vouches for it ([`DatasetError::WouldReplace`] names
/// the first one). Returns the record, for [`record`].
pub(crate) fn check(dir: &Path, plan: &Plan, inputs: &[&Path]) -> Result<Marker, DatasetError> {
    let marker = read_marker(dir, inputs)?;
    for (src, dst) in &plan.images {
        input_metadata(src).map_err(|e| from_fs(src, e))?;
        if super::same_file(src, dst) {
            continue;
        }
        check_output(dst, inputs).map_err(|e| DatasetError::output(dst, e))?;
        refuse_unless_ours(dir, dst, &marker)?;
    }
    for (path, _) in &plan.texts {
        check_output(path, inputs).map_err(|e| DatasetError::output(path, e))?;
        refuse_unless_ours(dir, path, &marker)?;
    }
    Ok(marker)
}

/// Adds the files of `written` (as they are now) to `marker` and writes it into `dir`.
pub(crate) fn record(
    dir: &Path,
    mut marker: Marker,
    written: &[PathBuf],
) -> Result<(), DatasetError> {
    marker.written_by = "citrus pre-labels (predict --save-labels): the files a pre-label run \
                         wrote into this folder, which a later run may replace"
        .into();
    for p in written {
        if let (Some(k), Some(s)) = (key(dir, p), Stamp::of(p)) {
            marker.files.insert(k, s);
        }
    }
    let path = dir.join(MARKER);
    let text = serde_json::to_string_pretty(&marker).map_err(|e| DatasetError::write(&path, e))?;
    write_atomic(&path, text.as_bytes()).map_err(|e| DatasetError::output(&path, e))
}
