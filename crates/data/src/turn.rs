//! A copy of a YOLO dataset folder with named photos turned 90 degrees clockwise, labels
//! untouched: for photos whose boxes were drawn on the turned photo while the file stores it
//! unturned and without an EXIF orientation (two of the OrangeFruitNet samples; see
//! `benches/citrus/README.md`). `dataset turn` is its command.

use std::path::{Path, PathBuf};

use crate::convert::resolved;
use crate::error::DatasetError;
use crate::imageio;

/// JPEG quality of the re-encoded turned photos.
const JPEG_QUALITY: u8 = 95;

/// What [`turned_copy`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Turned {
    /// Images turned (file names under `images/`).
    pub turned: Vec<String>,
    /// Other files copied as they are.
    pub copied: usize,
}

/// Copies the dataset folder `src` (its `images/`, `labels/` and top-level files such as
/// `data.yaml` and split lists) into `out`, each image under `images/` whose file name starts
/// with one of `photos` turned 90 degrees clockwise. Every entry of `photos` must match an
/// image; `out` may not be `src` or inside it.
pub fn turned_copy(src: &Path, out: &Path, photos: &[String]) -> Result<Turned, DatasetError> {
    if resolved(out).starts_with(resolved(src)) {
        return Err(DatasetError::OutputInsideInput {
            output: out.to_path_buf(),
            input: src.to_path_buf(),
        });
    }
    let images = src.join("images");
    let mut names = list(&images)?;
    names.retain(|n| imageio::is_image_path(Path::new(n)));
    if let Some(missing) = photos
        .iter()
        .find(|p| !names.iter().any(|n| n.starts_with(p.as_str())))
    {
        return Err(DatasetError::invalid(
            &images,
            format!("no image named {missing}* to turn"),
        ));
    }
    let mut done = Turned {
        turned: Vec::new(),
        copied: 0,
    };
    for sub in ["images", "labels"] {
        create(&out.join(sub))?;
    }
    for name in &names {
        let (from, to) = (images.join(name), out.join("images").join(name));
        if photos.iter().any(|p| name.starts_with(p.as_str())) {
            let img = imageio::open_rgb(&from)?;
            let turned = image::imageops::rotate90(&img);
            imageio::save_rgb(&turned, &to, JPEG_QUALITY).map_err(|e| DatasetError::Write {
                path: to.clone(),
                err: crate::error::chain_text(&e),
            })?;
            done.turned.push(name.clone());
        } else {
            copy(&from, &to)?;
            done.copied += 1;
        }
    }
    let labels = src.join("labels");
    if labels.is_dir() {
        for name in list(&labels)? {
            copy(&labels.join(&name), &out.join("labels").join(&name))?;
            done.copied += 1;
        }
    }
    for name in list(src)? {
        let from = src.join(&name);
        if from.is_file() {
            copy(&from, &out.join(&name))?;
            done.copied += 1;
        }
    }
    Ok(done)
}

/// File names in `dir`, sorted.
fn list(dir: &Path) -> Result<Vec<String>, DatasetError> {
    let read = |err| DatasetError::Read {
        path: dir.to_path_buf(),
        err,
    };
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(read)? {
        names.push(
            entry
                .map_err(read)?
                .file_name()
                .to_string_lossy()
                .into_owned(),
        );
    }
    names.sort();
    Ok(names)
}

fn create(dir: &PathBuf) -> Result<(), DatasetError> {
    std::fs::create_dir_all(dir).map_err(|e| DatasetError::Write {
        path: dir.clone(),
        err: e.to_string(),
    })
}

/// Copies the bytes only, so the copy is writable even where the source is read-only.
fn copy(from: &Path, to: &Path) -> Result<(), DatasetError> {
    let bytes = std::fs::read(from).map_err(|err| DatasetError::Read {
        path: from.to_path_buf(),
        err,
    })?;
    std::fs::write(to, bytes).map_err(|e| DatasetError::Write {
        path: to.to_path_buf(),
        err: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    #[test]
    fn turns_the_named_photos_and_copies_the_rest() {
        let d = std::env::temp_dir().join(format!("citrus-turn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let src = d.join("src");
        std::fs::create_dir_all(src.join("images")).unwrap();
        std::fs::create_dir_all(src.join("labels")).unwrap();
        // A 6x4 photo, red in its top-left pixel, which turned clockwise goes top-right.
        let mut img = RgbImage::from_pixel(6, 4, Rgb([0, 0, 255]));
        img.put_pixel(0, 0, Rgb([255, 0, 0]));
        for stem in ["a_1", "b_2"] {
            img.save(src.join(format!("images/{stem}.png"))).unwrap();
            std::fs::write(
                src.join(format!("labels/{stem}.txt")),
                "0 0.5 0.5 0.1 0.1\n",
            )
            .unwrap();
        }
        std::fs::write(
            src.join("data.yaml"),
            "path: .\ntest: images\nnames:\n  0: orange\n",
        )
        .unwrap();

        let out = d.join("out");
        let done = turned_copy(&src, &out, &["b_".to_string()]).unwrap();
        assert_eq!(done.turned, ["b_2.png"]);
        assert_eq!(done.copied, 4); // a_1.png, two labels, data.yaml
        let turned = imageio::open_rgb(&out.join("images/b_2.png")).unwrap();
        assert_eq!(turned.dimensions(), (4, 6));
        assert_eq!(turned.get_pixel(3, 0), &Rgb([255, 0, 0]));
        let kept = imageio::open_rgb(&out.join("images/a_1.png")).unwrap();
        assert_eq!(kept.dimensions(), (6, 4));
        assert_eq!(
            std::fs::read(out.join("labels/b_2.txt")).unwrap(),
            b"0 0.5 0.5 0.1 0.1\n"
        );
        assert!(out.join("data.yaml").is_file());

        let e = turned_copy(&src, &d.join("out2"), &["zzz".to_string()]).unwrap_err();
        assert!(e.to_string().contains("no image named zzz"), "{e}");
        let e = turned_copy(&src, &src.join("inner"), &[]).unwrap_err();
        assert!(matches!(e, DatasetError::OutputInsideInput { .. }), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
