//! Command-line options shared by `predict`, `eval` and `deploy simulate`, so the panorama
//! mode is spelled the same everywhere.

use std::path::Path;
use std::str::FromStr;

use citrus_model::checkpoint;
use clap::Args;

use crate::error::InferError;
use crate::merge::{MatchMetric, MergeConfig, Postprocess};
use crate::tiling::TileConfig;

/// Panorama-mode options (all but `--tile` are used only with `--tile`).
#[derive(Args, Debug, Clone)]
pub struct TileArgs {
    /// Detect in tiles of this side (px of the photo; each letterboxed to the model's input
    /// size) and merge the boxes; `auto`: the tiling the checkpoint records (`citrus.tiling`).
    #[arg(long, value_name = "PX|auto")]
    pub tile: Option<TileSide>,
    /// Overlap of neighbouring tiles, a fraction of the tile side [default: 0.2, or the
    /// checkpoint's with `--tile auto`].
    #[arg(long)]
    pub overlap: Option<f32>,
    /// How boxes of one fruit from several tiles are combined: nms, nmm or greedy-nmm.
    #[arg(long, default_value = "greedy-nmm", value_parser = parse_postprocess)]
    pub merge: Postprocess,
    /// Box matching for the merge: iou, or ios (intersection over the smaller box).
    #[arg(long = "match", default_value = "ios", value_parser = parse_metric)]
    pub match_metric: MatchMetric,
    /// Boxes match when the metric is above this.
    #[arg(long, default_value_t = 0.5)]
    pub match_thresh: f32,
    /// Merge boxes of different classes too.
    #[arg(long)]
    pub class_agnostic: bool,
    /// Also merge boxes found in the same tile (SAHI does; by default only boxes seen from
    /// different tiles merge, since NMS inside a tile already separated its fruit).
    #[arg(long)]
    pub merge_within_tiles: bool,
    /// Grow unions from every matched box, as SAHI does (by default only boxes cut by an
    /// inner tile border are united; a box whole inside its tile is kept as found).
    #[arg(long)]
    pub union_all: bool,
    /// Also detect the whole image at the model size (fruit larger than a tile; on by
    /// default with `--tile auto` when the checkpoint asks for it).
    #[arg(long)]
    pub full_pass: bool,
    /// Tile sides used: the tile, half of it, ... (this many scales, merged together; default
    /// 1, or the checkpoint's with `--tile auto`).
    #[arg(long)]
    pub tile_scales: Option<u32>,
    /// Tiles per forward pass.
    #[arg(long, default_value_t = 1)]
    pub tile_batch: usize,
}

/// `--tile`: a side in pixels, or `auto`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TileSide {
    /// The tiling recorded in the checkpoint's metadata.
    Auto,
    /// Tiles of this many pixels.
    Px(u32),
}

impl FromStr for TileSide {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "auto" {
            return Ok(Self::Auto);
        }
        s.parse()
            .map(Self::Px)
            .map_err(|_| format!("{s:?} is neither a tile side in pixels nor `auto`"))
    }
}

fn parse_postprocess(s: &str) -> Result<Postprocess, String> {
    s.parse().map_err(|e: InferError| e.to_string())
}

fn parse_metric(s: &str) -> Result<MatchMetric, String> {
    s.parse().map_err(|e: InferError| e.to_string())
}

impl TileArgs {
    /// The tile settings, or `None` without `--tile`; checked. `--tile auto` reads the
    /// tiling recorded in `weights` (an error naming the file when it records none).
    pub fn config(&self, weights: &Path) -> Result<Option<TileConfig>, InferError> {
        let base = match self.tile {
            None => return Ok(None),
            Some(TileSide::Px(px)) => TileConfig::new(px, 0.2),
            Some(TileSide::Auto) => {
                let Some(h) = checkpoint::tiling_hint(weights)? else {
                    return Err(InferError::NoTiling {
                        path: weights.to_path_buf(),
                    });
                };
                TileConfig::from_hint(&h)
            }
        };
        // The flags given override the checkpoint's (or the defaults).
        let cfg = TileConfig {
            overlap: self.overlap.unwrap_or(base.overlap),
            full_pass: self.full_pass || base.full_pass,
            scales: self.tile_scales.unwrap_or(base.scales),
            batch: self.tile_batch,
            merge: MergeConfig {
                postprocess: self.merge,
                metric: self.match_metric,
                threshold: self.match_thresh,
                class_agnostic: self.class_agnostic,
                cross_tile_only: !self.merge_within_tiles,
                cut_aware: !self.union_all,
            },
            ..base
        };
        cfg.validate()?;
        Ok(Some(cfg))
    }
}
