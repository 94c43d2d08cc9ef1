//! Reading the dataset's text files (data.yaml, list files, label files, COCO JSON, VOC XML)
//! through the workspace's one input guard (`citrus_core::fs`): regular files only (a symlink
//! to `/dev/zero` or a FIFO would read forever or block) and a size limit, checked before
//! reading.

use crate::error::DatasetError;
use citrus_core::fs::{FsError, read_input};
use std::path::Path;

/// Largest text file read: COCO's own train2017 annotations are 448 MB.
pub const MAX_TEXT_BYTES: u64 = 1 << 30;

/// The bytes of `path`, refusing anything but a regular file of at most [`MAX_TEXT_BYTES`].
pub fn read_bytes(path: &Path) -> Result<Vec<u8>, DatasetError> {
    read_bytes_within(path, MAX_TEXT_BYTES)
}

/// [`read_bytes`] with a tighter bound, for files of a known small kind (label files).
pub fn read_bytes_within(path: &Path, max_bytes: u64) -> Result<Vec<u8>, DatasetError> {
    read_input(path, max_bytes).map_err(|e| from_fs(path, e))
}

/// A refusal of the guard as a [`DatasetError`]: an OS error stays [`DatasetError::Read`] (a
/// missing label file is a background image, told by its `NotFound`), a refusal becomes
/// [`DatasetError::Invalid`] whose message leaves the path to the error (issues name it).
pub(crate) fn from_fs(path: &Path, e: FsError) -> DatasetError {
    match e {
        FsError::Io { source, .. } => DatasetError::read(path, source),
        FsError::NotAFile { kind, .. } => {
            DatasetError::invalid(path, format!("is {kind}, not a regular file"))
        }
        FsError::TooLarge { bytes, limit, .. } => DatasetError::invalid(
            path,
            format!("file is {bytes} bytes, over the limit of {limit} bytes for a text file"),
        ),
        other => DatasetError::invalid(path, other.to_string()),
    }
}

/// [`read_bytes`] as text; invalid UTF-8 is replaced (label and list files are ASCII in
/// practice, and a stray byte should be reported where it breaks a field, not as a file error).
pub fn read_text(path: &Path) -> Result<String, DatasetError> {
    read_bytes(path).map(lossy)
}

/// [`read_bytes_within`] as text, as [`read_text`].
pub fn read_text_within(path: &Path, max_bytes: u64) -> Result<String, DatasetError> {
    read_bytes_within(path, max_bytes).map(lossy)
}

fn lossy(b: Vec<u8>) -> String {
    String::from_utf8(b).unwrap_or_else(|e| String::from_utf8_lossy(e.as_bytes()).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_keep_their_reason_and_a_missing_file_stays_not_found() {
        let d = std::env::temp_dir().join(format!("citrus-textfile-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let big = d.join("big.txt");
        std::fs::write(&big, b"0123456789").unwrap();
        let e = read_text_within(&big, 4).unwrap_err().to_string();
        assert!(
            e.contains("big.txt") && e.contains("10 bytes, over the limit of 4"),
            "{e}"
        );
        assert_eq!(read_text_within(&big, 10).unwrap(), "0123456789");
        let e = read_text(&d).unwrap_err().to_string();
        assert!(e.contains("is a folder, not a regular file"), "{e}");
        match read_text(&d.join("none.txt")) {
            Err(DatasetError::Read { err, .. }) => {
                assert_eq!(err.kind(), std::io::ErrorKind::NotFound)
            }
            other => panic!("{other:?}"),
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
