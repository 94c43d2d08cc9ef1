//! Panorama mode (AC-YOLO paper, as SAHI's sliced prediction): a large image is cut into
//! tiles of the model's input size that overlap by a fraction, each tile is detected at full
//! resolution, the boxes are shifted back into the whole image, an optional full-image pass
//! at the model size adds the fruit larger than a tile, and [`merge`](mod@crate::merge) joins the boxes of one
//! fruit cut by tile borders.
//!
//! With `scales` > 1 the image is also cut at half the tile side (and half again ...), every
//! scale's boxes merged together: a fruit too small in the coarse tiles is seen twice as
//! large in the finer ones (SAHI's multi-scale slicing; the AC-YOLO paper's sub-images are one
//! scale).
//!
//! Tiles are cut from the original pixels, so a tile box maps back by an integer shift; the
//! detector letterboxes each tile to its input size (a tile larger than the input size is
//! seen downscaled: how a model trained on downscaled photos sees a whole tree).

use citrus_core::Detection;
use citrus_core::bounds::{self, MAX_IMGSZ, MAX_TILE_SCALES};
use citrus_model::checkpoint::TilingHint;
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::InferError;
use crate::merge::{MergeConfig, merge_tiles};

pub use citrus_core::tiles::{Tile, tile_starts, tiles};

/// Something that finds boxes in an image, in that image's pixels. The [`Predictor`]
/// letterboxes each image to its input size; tests use plain functions of the pixels.
///
/// [`Predictor`]: super::predictor::Predictor
pub trait ImageDetector {
    /// Detects one image; boxes in its pixels, best first.
    fn detect(&mut self, img: &RgbImage) -> Result<Vec<Detection>, InferError>;

    /// Detects several images; a model runs them as one batch.
    fn detect_many(&mut self, imgs: &[RgbImage]) -> Result<Vec<Vec<Detection>>, InferError> {
        imgs.iter().map(|i| self.detect(i)).collect()
    }
}

/// A function of the pixels, with any error type (`anyhow::Error`, [`InferError`], ...): its
/// error comes back as [`InferError::Detector`].
impl<F, E> ImageDetector for F
where
    F: FnMut(&RgbImage) -> Result<Vec<Detection>, E>,
    E: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    fn detect(&mut self, img: &RgbImage) -> Result<Vec<Detection>, InferError> {
        self(img).map_err(|e| InferError::Detector(e.into()))
    }
}

/// Settings of the panorama mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TileConfig {
    /// Tile side in the image's pixels (the model's input size sees tiles at full
    /// resolution; a larger side sees them downscaled to it).
    pub tile: u32,
    /// Overlap of neighbouring tiles, a fraction of the tile side in `0..1`.
    pub overlap: f32,
    /// Also detect the whole image letterboxed to the model size (fruit larger than a tile).
    pub full_pass: bool,
    /// Tile sides used: `tile`, `tile / 2`, ... (this many, 1 to [`MAX_TILE_SCALES`]).
    #[serde(default = "one_scale")]
    pub scales: u32,
    /// Tiles per forward pass.
    pub batch: usize,
    /// How the boxes of one fruit seen from several tiles are matched and merged.
    pub merge: MergeConfig,
}

impl TileConfig {
    /// Tiles of `tile` px overlapping by `overlap`, one per pass, default merging.
    pub fn new(tile: u32, overlap: f32) -> Self {
        Self {
            tile,
            overlap,
            full_pass: false,
            scales: 1,
            batch: 1,
            merge: MergeConfig::default(),
        }
    }

    /// The tiling a checkpoint records (one pass per tile, default merging).
    pub fn from_hint(h: &TilingHint) -> Self {
        Self {
            full_pass: h.full_pass,
            scales: h.scales,
            ..Self::new(h.tile, h.overlap)
        }
    }

    /// The tile side of each scale, coarsest first.
    pub fn sides(&self) -> impl Iterator<Item = u32> + '_ {
        (0..self.scales).map(|i| self.tile >> i)
    }

    /// Checks the tile side (32 px up to `MAX_IMGSZ`, the finest scale's too), the scales (1
    /// to [`MAX_TILE_SCALES`]), the overlap (a fraction in `0..1`) and the batch (1 to 256 tiles
    /// per pass).
    pub fn validate(&self) -> Result<(), InferError> {
        bounds::in_range("tile", u64::from(self.tile), 32, MAX_IMGSZ)?;
        bounds::in_range("tile scales", u64::from(self.scales), 1, MAX_TILE_SCALES)?;
        let finest = self.tile >> (self.scales - 1);
        if finest < 32 {
            return Err(InferError::TileTooFine {
                tile: self.tile,
                scales: self.scales,
                finest,
            });
        }
        if !(0.0..1.0).contains(&self.overlap) {
            return Err(InferError::Overlap(self.overlap));
        }
        bounds::in_range("tile batch", self.batch, 1, 256)?;
        self.merge.validate()
    }
}

fn one_scale() -> u32 {
    1
}

/// A box within this fraction of the tile side (at least 2 px) of an inner tile border is
/// taken as cut by it.
pub const CUT_MARGIN: f32 = 0.01;

/// Is a box found in `tile` (tile pixels) cut by one of the tile's borders that lies inside
/// the `width` x `height` image?
pub fn is_cut(t: &Tile, b: &[f32; 4], width: u32, height: u32) -> bool {
    let m = (CUT_MARGIN * t.width.max(t.height) as f32).max(2.0);
    (t.x > 0 && b[0] <= m)
        || (t.y > 0 && b[1] <= m)
        || (t.x + t.width < width && b[2] >= t.width as f32 - m)
        || (t.y + t.height < height && b[3] >= t.height as f32 - m)
}

/// Shifts a box found in `tile` into whole-image pixels.
pub fn to_image(t: &Tile, d: Detection) -> Detection {
    let (x, y) = (t.x as f32, t.y as f32);
    Detection {
        bbox: [d.bbox[0] + x, d.bbox[1] + y, d.bbox[2] + x, d.bbox[3] + y],
        ..d
    }
}

/// What a tiled detection found, before and after merging.
#[derive(Debug, Clone)]
pub struct TiledResult {
    /// Merged boxes in whole-image pixels, best first.
    pub detections: Vec<Detection>,
    /// All boxes before merging (tiles, then the full pass), whole-image pixels.
    pub raw: Vec<Detection>,
    /// For each raw box, the tile it came from (`tiles` for the full pass).
    pub sources: Vec<usize>,
    /// For each raw box, whether an inner tile border cuts it ([`is_cut`]).
    pub cut: Vec<bool>,
    /// Number of tiles cut from the image (all scales).
    pub tiles: usize,
}

/// Detects `img` whole, or in tiles when `tile` is given.
pub fn detect_image(
    det: &mut dyn ImageDetector,
    img: &RgbImage,
    tile: Option<&TileConfig>,
) -> Result<Vec<Detection>, InferError> {
    match tile {
        Some(t) => Ok(detect_tiled(det, img, t)?.detections),
        None => det.detect(img),
    }
}

/// Detects `img` tile by tile (and whole with `full_pass`) and merges the boxes.
pub fn detect_tiled(
    det: &mut dyn ImageDetector,
    img: &RgbImage,
    cfg: &TileConfig,
) -> Result<TiledResult, InferError> {
    cfg.validate()?;
    let grid: Vec<Tile> = cfg
        .sides()
        .flat_map(|side| tiles(img.width(), img.height(), side, cfg.overlap))
        .collect();
    let (mut raw, mut sources, mut cut) = (Vec::new(), Vec::new(), Vec::new());
    let (w, h) = (img.width(), img.height());
    for (c, chunk) in grid.chunks(cfg.batch).enumerate() {
        let crops: Vec<RgbImage> = chunk
            .iter()
            .map(|t| image::imageops::crop_imm(img, t.x, t.y, t.width, t.height).to_image())
            .collect();
        let found = det.detect_many(&crops)?;
        if found.len() != chunk.len() {
            return Err(InferError::TileCount {
                results: found.len(),
                tiles: chunk.len(),
            });
        }
        for (k, (t, ds)) in chunk.iter().zip(found).enumerate() {
            sources.extend(std::iter::repeat_n(c * cfg.batch + k, ds.len()));
            cut.extend(ds.iter().map(|d| is_cut(t, &d.bbox, w, h)));
            raw.extend(ds.into_iter().map(|d| to_image(t, d)));
        }
    }
    // The whole image at model size: one tile is already the whole image when it fits.
    if cfg.full_pass && grid.len() > 1 {
        let whole = det.detect(img)?;
        sources.extend(std::iter::repeat_n(grid.len(), whole.len()));
        cut.extend(std::iter::repeat_n(false, whole.len()));
        raw.extend(whole);
    }
    let detections = merge_tiles(&raw, &sources, &cut, &cfg.merge);
    Ok(TiledResult {
        detections,
        raw,
        sources,
        cut,
        tiles: grid.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_row_major_and_clipped_to_small_images() {
        let g = tiles(1000, 500, 640, 0.2);
        assert_eq!(g.len(), 2);
        assert_eq!(
            g[1],
            Tile {
                x: 360,
                y: 0,
                width: 640,
                height: 500
            }
        );
        assert_eq!(tiles(4032, 3024, 640, 0.2).len(), 8 * 6);
    }

    #[test]
    fn only_inner_borders_cut() {
        // Tile at the image's left and top border of a 1000x1000 image.
        let t = Tile {
            x: 0,
            y: 0,
            width: 640,
            height: 640,
        };
        assert!(!is_cut(&t, &[0.0, 0.0, 50.0, 50.0], 1000, 1000));
        assert!(is_cut(&t, &[600.0, 10.0, 640.0, 50.0], 1000, 1000));
        assert!(is_cut(&t, &[10.0, 600.0, 50.0, 635.0], 1000, 1000));
        // The last tile: its right and bottom borders are the image's.
        let t = Tile {
            x: 360,
            y: 360,
            width: 640,
            height: 640,
        };
        assert!(!is_cut(&t, &[600.0, 600.0, 640.0, 640.0], 1000, 1000));
        assert!(is_cut(&t, &[1.0, 100.0, 50.0, 150.0], 1000, 1000));
    }

    #[test]
    fn shift_is_exact_and_bad_settings_are_errors() {
        let t = Tile {
            x: 512,
            y: 1024,
            width: 640,
            height: 640,
        };
        let d = Detection {
            bbox: [0.5, 1.25, 10.0, 639.75],
            score: 0.5,
            class: 0,
        };
        assert_eq!(to_image(&t, d).bbox, [512.5, 1025.25, 522.0, 1663.75]);
        let mut f = |_: &RgbImage| -> Result<Vec<Detection>, InferError> { Ok(vec![]) };
        let img = RgbImage::new(100, 100);
        let e = detect_tiled(&mut f, &img, &TileConfig::new(640, 1.0)).unwrap_err();
        assert!(matches!(e, InferError::Overlap(o) if o == 1.0), "{e}");
        let e = detect_tiled(&mut f, &img, &TileConfig::new(8, 0.2)).unwrap_err();
        assert!(matches!(e, InferError::Bounds(_)), "{e}");
        assert_eq!(e.to_string(), "tile = 8 is outside 32..=8192");
        let fine = TileConfig {
            scales: 3,
            ..TileConfig::new(64, 0.2)
        };
        let e = fine.validate().unwrap_err();
        assert_eq!(
            e.to_string(),
            "tile 64 at 3 scales halves to 16 px, under 32"
        );
        // A closure's own error comes back as the detector's, with its text.
        let mut failing = |_: &RgbImage| -> Result<Vec<Detection>, std::io::Error> {
            Err(std::io::Error::other("camera unplugged"))
        };
        let e = detect_image(&mut failing, &img, None).unwrap_err();
        assert!(matches!(e, InferError::Detector(_)), "{e:?}");
        assert_eq!(e.to_string(), "camera unplugged");
    }
}
