//! Reading the dataset's text files (data.yaml, list files, label files, COCO JSON, VOC XML)
//! under the same rule as images: regular files only (a symlink to `/dev/zero` or a FIFO
//! would read forever or block) and a size limit, checked before reading.

use crate::error::DatasetError;
use std::io::Read;
use std::path::Path;

/// Largest text file read: COCO's own train2017 annotations are 448 MB.
pub const MAX_TEXT_BYTES: u64 = 1 << 30;

/// The bytes of `path`, refusing anything but a regular file of at most [`MAX_TEXT_BYTES`].
pub fn read_bytes(path: &Path) -> Result<Vec<u8>, DatasetError> {
    let meta = std::fs::metadata(path).map_err(|e| DatasetError::read(path, e))?;
    if !meta.is_file() {
        let kind = if meta.is_dir() {
            "a folder"
        } else {
            "a device, FIFO or socket"
        };
        return Err(DatasetError::invalid(
            path,
            format!("is {kind}, not a regular file"),
        ));
    }
    if meta.len() > MAX_TEXT_BYTES {
        return Err(DatasetError::invalid(
            path,
            format!(
                "file is {} bytes, over the limit of {MAX_TEXT_BYTES} bytes for a text file",
                meta.len()
            ),
        ));
    }
    let f = std::fs::File::open(path).map_err(|e| DatasetError::read(path, e))?;
    let mut out = Vec::with_capacity(meta.len() as usize);
    // `take`: a file that grows while it is read still stops at the limit.
    f.take(MAX_TEXT_BYTES + 1)
        .read_to_end(&mut out)
        .map_err(|e| DatasetError::read(path, e))?;
    if out.len() as u64 > MAX_TEXT_BYTES {
        return Err(DatasetError::invalid(
            path,
            format!("file grew past the limit of {MAX_TEXT_BYTES} bytes while being read"),
        ));
    }
    Ok(out)
}

/// [`read_bytes`] as text; invalid UTF-8 is replaced (label and list files are ASCII in
/// practice, and a stray byte should be reported where it breaks a field, not as a file error).
pub fn read_text(path: &Path) -> Result<String, DatasetError> {
    read_bytes(path).map(|b| String::from_utf8_lossy(&b).into_owned())
}
