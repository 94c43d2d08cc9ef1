//! Cutting large photos into a training set of tiles: the AC-YOLO paper's sub-images. Each
//! photo is covered by the same grid of tiles that tiled detection uses
//! ([`citrus_core::tiles::tiles`]), at one or more tile sides, and every tile is resized to
//! the training size, so a model trained on them sees fruit at the scale it will see them at
//! when a whole photo is detected with `--tile SIDE`.
//!
//! A box cut by a tile border is kept clipped when at least `min_visible` of its area is
//! inside the tile (a fruit mostly outside is not labelled as a fruit fragment the detector
//! should fire on), and dropped otherwise.

use std::path::{Path, PathBuf};

use citrus_core::bounds::{self, BoundsError, MAX_IMGSZ};
use citrus_core::tiles::tiles;
use image::RgbImage;

use crate::error::DatasetError;
use crate::imageio::open_rgb;
use crate::imgops::resize;
use crate::label::{Label, format_labels};
use crate::sample::Dataset;

/// How photos are cut.
#[derive(Debug, Clone, PartialEq)]
pub struct TileCut {
    /// Tile sides in the photos' pixels (one grid per side).
    pub sides: Vec<u32>,
    /// Overlap of neighbouring tiles, a fraction of the side.
    pub overlap: f32,
    /// Side of the written (square) tile images, pixels.
    pub out_size: u32,
    /// Keep a clipped box when at least this fraction of its area is inside the tile.
    pub min_visible: f32,
    /// Also write tiles without a box (background the model must learn to leave alone).
    pub keep_empty: bool,
}

impl TileCut {
    /// Bounds of every field.
    pub fn validate(&self) -> Result<(), BoundsError> {
        bounds::rule(
            "tile_cut.sides",
            !self.sides.is_empty(),
            "needs at least one side",
        )?;
        for s in &self.sides {
            bounds::in_range("tile_cut.sides", *s as u64, 32, MAX_IMGSZ)?;
        }
        bounds::float_in("tile_cut.overlap", self.overlap as f64, 0.0, 0.9)?;
        bounds::in_range("tile_cut.out_size", self.out_size as u64, 32, MAX_IMGSZ)?;
        bounds::float_in("tile_cut.min_visible", self.min_visible as f64, 0.0, 1.0)?;
        Ok(())
    }
}

/// The labels of the tile `[x, y, x + w, y + h]` (photo pixels) of a `pw` x `ph` photo,
/// normalised to the tile; boxes with less than `min_visible` of their area inside dropped.
pub fn tile_labels(
    labels: &[Label],
    (pw, ph): (u32, u32),
    (x, y, w, h): (u32, u32, u32, u32),
    min_visible: f32,
) -> Vec<Label> {
    let (pw, ph) = (pw as f32, ph as f32);
    let (x0, y0, tw, th) = (x as f32, y as f32, w as f32, h as f32);
    labels
        .iter()
        .filter_map(|l| {
            let b = l.xyxy();
            let b = [b[0] * pw, b[1] * ph, b[2] * pw, b[3] * ph];
            let c = [
                b[0].max(x0),
                b[1].max(y0),
                b[2].min(x0 + tw),
                b[3].min(y0 + th),
            ];
            let area = (b[2] - b[0]) * (b[3] - b[1]);
            let inside = (c[2] - c[0]).max(0.0) * (c[3] - c[1]).max(0.0);
            if area <= 0.0 || inside < min_visible * area || inside <= 0.0 {
                return None;
            }
            Some(Label::from_xyxy(
                l.class,
                [
                    (c[0] - x0) / tw,
                    (c[1] - y0) / th,
                    (c[2] - x0) / tw,
                    (c[3] - y0) / th,
                ],
            ))
        })
        .collect()
}

/// Cuts the photos `indices` of `ds` into tiles written to `out/images/` and `out/labels/`
/// (YOLO format), named `<photo stem>_s<side>_<x>_<y>.jpg`. Returns the image paths written,
/// in order. A photo that cannot be decoded is an error naming it (nothing is skipped
/// silently).
pub fn cut_tiles(
    ds: &Dataset,
    indices: &[usize],
    cut: &TileCut,
    out: &Path,
) -> Result<Vec<PathBuf>, DatasetError> {
    cut.validate().map_err(|e| DatasetError::write(out, e))?;
    let (img_dir, lbl_dir) = (out.join("images"), out.join("labels"));
    for d in [&img_dir, &lbl_dir] {
        std::fs::create_dir_all(d).map_err(|e| DatasetError::write(d, e))?;
    }
    let mut written = Vec::new();
    for &i in indices {
        let sample = &ds.samples[i];
        let photo: RgbImage =
            open_rgb(&sample.image).map_err(|e| DatasetError::write(&sample.image, e))?;
        let (pw, ph) = (photo.width(), photo.height());
        let stem = sample
            .image
            .file_stem()
            .map_or("photo".into(), |s| s.to_string_lossy().to_string());
        for &side in &cut.sides {
            for t in tiles(pw, ph, side, cut.overlap) {
                let labels = tile_labels(
                    &sample.labels,
                    (pw, ph),
                    (t.x, t.y, t.width, t.height),
                    cut.min_visible,
                );
                if labels.is_empty() && !cut.keep_empty {
                    continue;
                }
                let crop =
                    image::imageops::crop_imm(&photo, t.x, t.y, t.width, t.height).to_image();
                // Square tiles resize to square images; a tile clipped by a small photo's
                // side keeps its aspect (the letterbox pads it at training time).
                let scale = cut.out_size as f32 / t.width.max(t.height) as f32;
                let (ow, oh) = (
                    ((t.width as f32 * scale).round() as u32).max(1),
                    ((t.height as f32 * scale).round() as u32).max(1),
                );
                let img = resize(&crop, ow, oh);
                let name = format!("{stem}_s{side}_{}_{}", t.x, t.y);
                let ip = img_dir.join(format!("{name}.jpg"));
                img.save(&ip).map_err(|e| DatasetError::write(&ip, e))?;
                let lp = lbl_dir.join(format!("{name}.txt"));
                std::fs::write(&lp, format_labels(&labels))
                    .map_err(|e| DatasetError::write(&lp, e))?;
                written.push(ip);
            }
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_are_clipped_to_the_tile_or_dropped() {
        // A 1000 x 500 photo; box A (100..200, 100..200) whole in the left tile, box B
        // (450..550, 100..200) cut in half by the tile border at 500.
        let l = |b: [f32; 4]| {
            Label::from_xyxy(
                0,
                [b[0] / 1000.0, b[1] / 500.0, b[2] / 1000.0, b[3] / 500.0],
            )
        };
        let labels = [
            l([100.0, 100.0, 200.0, 200.0]),
            l([450.0, 100.0, 550.0, 200.0]),
        ];
        let left = tile_labels(&labels, (1000, 500), (0, 0, 500, 500), 0.4);
        assert_eq!(left.len(), 2);
        let a = left[0].xyxy();
        assert!(
            (a[0] - 0.2).abs() < 1e-5 && (a[2] - 0.4).abs() < 1e-5,
            "{a:?}"
        );
        let b = left[1].xyxy();
        assert!(
            (b[0] - 0.9).abs() < 1e-5 && (b[2] - 1.0).abs() < 1e-5,
            "{b:?}"
        );
        // Half of B is not enough when 60 % must be visible.
        assert_eq!(
            tile_labels(&labels, (1000, 500), (0, 0, 500, 500), 0.6).len(),
            1
        );
        // The right tile sees only B's other half.
        let right = tile_labels(&labels, (1000, 500), (500, 0, 500, 500), 0.4);
        assert_eq!(right.len(), 1);
        assert!((right[0].xyxy()[0]).abs() < 1e-5);
    }

    #[test]
    fn the_cut_is_validated() {
        let ok = TileCut {
            sides: vec![640],
            overlap: 0.2,
            out_size: 320,
            min_visible: 0.4,
            keep_empty: false,
        };
        assert!(ok.validate().is_ok());
        let bad = TileCut {
            sides: vec![],
            ..ok.clone()
        };
        assert!(bad.validate().is_err());
        let bad = TileCut {
            overlap: 0.95,
            ..ok.clone()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("tile_cut.overlap")
        );
        let bad = TileCut {
            sides: vec![8],
            ..ok
        };
        assert!(bad.validate().is_err());
    }
}
