//! What `predict` reads: an image file, a folder of images (not recursive, sorted), or a list
//! file of image paths (`.txt`, one per line, relative to the list's folder; `#` comments).

use std::path::{Path, PathBuf};

use citrus_core::fs::read_input_string;
use citrus_data::imageio::is_image_path;

use crate::error::InferError;

/// Largest list file read: a million paths of 60 characters.
pub const MAX_LIST_BYTES: u64 = 64 << 20;

/// The image paths named by `source`. Paths in a list file are returned even if they do not
/// exist, so the caller reports each bad entry and goes on with the rest.
pub fn image_paths(source: &Path) -> Result<Vec<PathBuf>, InferError> {
    if source.is_dir() {
        let mut out: Vec<PathBuf> = std::fs::read_dir(source)
            .map_err(|e| InferError::ListFolder {
                path: source.to_path_buf(),
                source: e,
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image_path(p))
            .collect();
        out.sort();
        if out.is_empty() {
            return Err(InferError::NoImages {
                path: source.to_path_buf(),
            });
        }
        return Ok(out);
    }
    if !source.exists() {
        return Err(InferError::NoSource {
            path: source.to_path_buf(),
        });
    }
    // An image is opened (through the decoder's guard) by the caller.
    if is_image_path(source) {
        return Ok(vec![source.to_path_buf()]);
    }
    let is_list = source
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("txt"));
    if !is_list {
        return Err(InferError::NotASource {
            path: source.to_path_buf(),
        });
    }
    // The guard: a `list.txt` that is a FIFO or a device is refused, not read forever.
    let text = read_input_string(source, MAX_LIST_BYTES).map_err(|e| InferError::ReadList {
        path: source.to_path_buf(),
        source: e,
    })?;
    let base = source.parent().unwrap_or(Path::new("."));
    let out: Vec<PathBuf> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let p = PathBuf::from(l);
            if p.is_absolute() { p } else { base.join(p) }
        })
        .collect();
    if out.is_empty() {
        return Err(InferError::EmptyList {
            path: source.to_path_buf(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folder_list_and_file_sources() {
        let d = std::env::temp_dir().join(format!("citrus-sources-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("imgs")).unwrap();
        for n in ["b.jpg", "a.PNG", "notes.txt"] {
            std::fs::write(d.join("imgs").join(n), b"x").unwrap();
        }
        let got = image_paths(&d.join("imgs")).unwrap();
        let names: Vec<_> = got
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap())
            .collect();
        assert_eq!(names, ["a.PNG", "b.jpg"]);
        std::fs::write(d.join("list.txt"), "# test\nimgs/b.jpg\n\n/abs/c.jpg\n").unwrap();
        assert_eq!(
            image_paths(&d.join("list.txt")).unwrap(),
            vec![d.join("imgs/b.jpg"), PathBuf::from("/abs/c.jpg")]
        );
        assert_eq!(
            image_paths(&d.join("imgs/b.jpg")).unwrap(),
            vec![d.join("imgs/b.jpg")]
        );
        let e = image_paths(&d.join("missing")).unwrap_err();
        assert!(matches!(e, InferError::NoSource { .. }), "{e}");
        assert!(e.to_string().contains("does not exist"), "{e}");
        std::fs::create_dir_all(d.join("empty")).unwrap();
        let e = image_paths(&d.join("empty")).unwrap_err();
        assert!(matches!(e, InferError::NoImages { .. }), "{e}");
        assert!(e.to_string().contains("no images"), "{e}");
        std::fs::write(d.join("x.bmp"), b"x").unwrap();
        let e = image_paths(&d.join("x.bmp")).unwrap_err();
        assert!(matches!(e, InferError::NotASource { .. }), "{e}");
        std::fs::write(d.join("blank.txt"), "# nothing\n\n").unwrap();
        let e = image_paths(&d.join("blank.txt")).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("list {} names no images", d.join("blank.txt").display())
        );
        // A list that is a device: refused by the guard at once, not read forever.
        #[cfg(unix)]
        {
            let dev = d.join("zero.txt");
            std::os::unix::fs::symlink("/dev/zero", &dev).unwrap();
            let e = image_paths(&dev).unwrap_err();
            assert!(
                matches!(
                    &e,
                    InferError::ReadList {
                        source: citrus_core::fs::FsError::NotAFile { .. },
                        ..
                    }
                ),
                "{e:?}"
            );
            assert!(e.to_string().contains("zero.txt"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
