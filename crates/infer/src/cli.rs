//! Command-line options shared by `predict`, `eval` and `deploy simulate`, so the panorama
//! mode is spelled the same everywhere.

use anyhow::Result;
use clap::Args;

use crate::merge::{MatchMetric, MergeConfig, Postprocess};
use crate::tiling::TileConfig;

/// Panorama-mode options (all but `--tile` are used only with `--tile`).
#[derive(Args, Debug, Clone)]
pub struct TileArgs {
    /// Detect in tiles of this side (px; the model's input size) and merge the boxes.
    #[arg(long, value_name = "PX")]
    pub tile: Option<u32>,
    /// Overlap of neighbouring tiles, a fraction of the tile side.
    #[arg(long, default_value_t = 0.2)]
    pub overlap: f32,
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
    /// Also detect the whole image at the model size (fruit larger than a tile).
    #[arg(long)]
    pub full_pass: bool,
    /// Tiles per forward pass.
    #[arg(long, default_value_t = 1)]
    pub tile_batch: usize,
}

fn parse_postprocess(s: &str) -> Result<Postprocess, String> {
    s.parse().map_err(|e: anyhow::Error| e.to_string())
}

fn parse_metric(s: &str) -> Result<MatchMetric, String> {
    s.parse().map_err(|e: anyhow::Error| e.to_string())
}

impl TileArgs {
    /// The tile settings, or `None` without `--tile`; checked.
    pub fn config(&self) -> Result<Option<TileConfig>> {
        let Some(tile) = self.tile else {
            return Ok(None);
        };
        let cfg = TileConfig {
            tile,
            overlap: self.overlap,
            full_pass: self.full_pass,
            batch: self.tile_batch,
            merge: MergeConfig {
                postprocess: self.merge,
                metric: self.match_metric,
                threshold: self.match_thresh,
                class_agnostic: self.class_agnostic,
                cross_tile_only: !self.merge_within_tiles,
                cut_aware: !self.union_all,
            },
        };
        cfg.validate()?;
        Ok(Some(cfg))
    }
}
