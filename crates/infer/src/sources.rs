//! What `predict` reads: an image file, a folder of images (not recursive, sorted), or a list
//! file of image paths (`.txt`, one per line, relative to the list's folder; `#` comments).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use citrus_data::imageio::{IMAGE_EXTENSIONS, is_image_path};

/// The image paths named by `source`. Paths in a list file are returned even if they do not
/// exist, so the caller reports each bad entry and goes on with the rest.
pub fn image_paths(source: &Path) -> Result<Vec<PathBuf>> {
    if source.is_dir() {
        let mut out: Vec<PathBuf> = std::fs::read_dir(source)
            .with_context(|| format!("cannot list {}", source.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image_path(p))
            .collect();
        out.sort();
        if out.is_empty() {
            bail!(
                "{}: no images ({}) in this folder",
                source.display(),
                IMAGE_EXTENSIONS.join(", ")
            );
        }
        return Ok(out);
    }
    if !source.exists() {
        bail!("{} does not exist", source.display());
    }
    if is_image_path(source) {
        return Ok(vec![source.to_path_buf()]);
    }
    let is_list = source
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("txt"));
    if !is_list {
        bail!(
            "{}: not an image ({}), a folder or a .txt list of images",
            source.display(),
            IMAGE_EXTENSIONS.join(", ")
        );
    }
    let text = std::fs::read_to_string(source)
        .with_context(|| format!("cannot read list {}", source.display()))?;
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
        bail!("list {} names no images", source.display());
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
        let e = image_paths(&d.join("missing")).unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        std::fs::create_dir_all(d.join("empty")).unwrap();
        assert!(
            image_paths(&d.join("empty"))
                .unwrap_err()
                .to_string()
                .contains("no images")
        );
        std::fs::write(d.join("x.bmp"), b"x").unwrap();
        assert!(image_paths(&d.join("x.bmp")).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }
}
