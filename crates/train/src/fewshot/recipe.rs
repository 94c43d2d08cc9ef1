//! The recipe's side of a few-shot study: the `[fewshot]` table of a run config and the
//! source-domain images trained beside the tiles.

use std::path::PathBuf;

use citrus_data::{Dataset, Sample};
use serde::{Deserialize, Serialize};

/// `[fewshot]` of a run config: the recipe's cut and mix, so that the README's command
/// (`fewshot --config C --data DIR --shots 3`) needs no other flag. A flag given on the
/// command line replaces the field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FewShotConfig {
    /// Tile sides the training photos are cut at (photo pixels).
    pub sides: Vec<u32>,
    /// Overlap of the training tiles.
    pub overlap: f32,
    /// Keep a box cut by a tile border when this fraction of it is inside.
    pub min_visible: f32,
    /// Also train on tiles without fruit.
    pub keep_empty: bool,
    /// With a mix: each tile listed this many times.
    pub tile_repeat: usize,
    /// Source-domain datasets trained beside the tiles (`[[fewshot.mix]]`).
    pub mix: Vec<MixSource>,
    /// Size the median labelled fruit should have at the model input, in pixels: each run's
    /// training tile sides and held-out tiling are derived from its own labelled photos
    /// ([`super::FewShot::split_tiling`]), replacing `sides` and `[train.tiling] tile`.
    /// None: the configured sides and tile as they are.
    pub fruit_px: Option<f32>,
    /// Train the mix on the grower's labelling convention: before a run trains, the start
    /// model detects its labelled photos and the mix images, and every mix box is scaled about
    /// its centre by the ratio of the two label-to-prediction size ratios
    /// ([`super::convention`]), so the source images teach the size the grower draws instead of
    /// pulling the boxes back to the source's. False: the mix's own labels.
    pub match_convention: bool,
}

impl Default for FewShotConfig {
    fn default() -> Self {
        Self {
            sides: vec![1344, 2016, 3024],
            overlap: 0.5,
            min_visible: 0.4,
            keep_empty: false,
            tile_repeat: 2,
            mix: Vec::new(),
            fruit_px: None,
            match_convention: false,
        }
    }
}

/// One `[[fewshot.mix]]` source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixSource {
    /// Its data.yaml (relative to the working directory: the repository root in the
    /// README's commands).
    pub data: PathBuf,
    /// Its split trained beside the tiles.
    #[serde(default = "default_mix_split")]
    pub split: String,
    /// Images taken, spread evenly over the split (0: all).
    #[serde(default = "default_mix_images")]
    pub images: usize,
    /// When the data.yaml is absent, train without it (said on stderr and in the report)
    /// instead of failing: for sources a grower's machine may lack.
    #[serde(default)]
    pub optional: bool,
}

fn default_mix_split() -> String {
    "train".into()
}

fn default_mix_images() -> usize {
    300
}

/// Images of another dataset added to each fold's training list, and how the tiles are
/// weighted against them.
#[derive(Debug, Clone)]
pub struct Mix {
    /// The source images (absolute paths, labels beside them in the dataset's layout) with
    /// their checked labels and sizes.
    pub samples: Vec<Sample>,
    /// Each tile is listed this many times, so a few dozen tiles are not drowned by hundreds
    /// of source images (>= 1).
    pub tile_repeat: usize,
    /// How many of `images` each source gave, in order (one entry for a single source).
    pub per_source: Vec<usize>,
}

impl Mix {
    /// `count` images spread evenly over `ds` (every `len/count`-th, so the pick is
    /// deterministic and covers the whole split); all of them when `count` is 0 or larger.
    pub fn evenly(ds: &Dataset, count: usize, tile_repeat: usize) -> Self {
        let n = ds.samples.len();
        let count = if count == 0 { n } else { count.min(n) };
        let samples: Vec<Sample> = (0..count)
            .map(|i| {
                let mut s = ds.samples[i * n / count].clone();
                s.image = std::path::absolute(&s.image).unwrap_or(s.image);
                s
            })
            .collect();
        Self {
            per_source: vec![samples.len()],
            samples,
            tile_repeat: tile_repeat.max(1),
        }
    }

    /// Several sources as one mix, their images listed in order; none when `sources` is
    /// empty. The first source's `tile_repeat` is kept (every source was built with the same).
    pub fn join(sources: Vec<Mix>) -> Option<Mix> {
        let tile_repeat = sources.first()?.tile_repeat;
        let mut out = Mix {
            samples: Vec::new(),
            tile_repeat,
            per_source: Vec::new(),
        };
        for m in sources {
            out.per_source.extend(m.per_source);
            out.samples.extend(m.samples);
        }
        Some(out)
    }
}
