//! The model's TOML configuration: one file per variant in `configs/`, read from its
//! `[model]` table (the same file carries the `[train]` table the trainer reads).
//!
//! Every architectural change of the two papers is a switch here, so the ablations (YOLOv4,
//! +AC, +AC+Mish, ...) and the plain baselines are configurations, not copies of code.
//!
//! [`ModelConfig::validate`] is the one check of a model description, run wherever one enters
//! the program (a config file, a checkpoint's metadata): it bounds every size-like field, so a
//! description that passes builds a network without panicking or exhausting memory.

use std::path::{Path, PathBuf};

use citrus_core::bounds::{self, BoundsError, MAX_CLASSES, MAX_IMGSZ};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::nn::act::ActKind;

/// Largest channel multiplier (`width`): YOLOv5x/YOLOv8x use 1.25; 2.0 already makes the
/// full AC-YOLO about 4x its size.
pub const MAX_WIDTH: f64 = 2.0;
/// Largest block-count multiplier (`depth`): YOLOv5x uses 1.33.
pub const MAX_DEPTH: f64 = 3.0;
/// Smallest `width` and `depth`: below it every layer is already at its floor (8 channels,
/// one block).
pub const MIN_SCALE: f64 = 0.01;

/// Network family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// YOLOv4 and AC-YOLO: CSPDarknet, SPP, PANet, optional AC network and CBAM.
    AcYolo,
    /// YOLOv7 and CA-YOLOv7: E-ELAN (or MobileNet) backbone, SPPCSPC, ELAN-H neck, MP-2(-CA).
    Yolov7,
}

/// Backbone of the YOLOv7 family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Backbone {
    /// E-ELAN (YOLOv7, CA-YOLOv7).
    #[default]
    Elan,
    /// MobileNet (the lightweight CA-YOLOv7 variant).
    Mobilenet,
}

fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}
fn three() -> usize {
    3
}
fn one_class() -> usize {
    1
}

/// Largest darknet `scale_x_y` accepted (darknet's configs use 1.0 to 2.0).
pub const MAX_SCALE_X_Y: f64 = 4.0;

/// How the head's raw maps become boxes (see [`crate::decode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DecodeKind {
    /// YOLOv5/v7: `cx = (2 sigmoid(tx) - 0.5 + gx) * stride`, `w = (2 sigmoid(tw))^2 * anchor`;
    /// the parameterization the loss trains.
    #[default]
    Yolov5,
    /// darknet's `[yolo]` layer: `cx = (s sigmoid(tx) - (s - 1) / 2 + gx) * stride` with the
    /// level's `scale_x_y` s, `w = exp(tw) * anchor` (so imported darknet weights detect as
    /// darknet does).
    Darknet,
}

impl DecodeKind {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// `[model]` table of a config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Human-readable variant name (`ac-yolo-n`, ...), stored in checkpoints.
    pub name: String,
    /// Network family.
    pub family: Family,
    /// Number of classes, `1..=MAX_CLASSES`.
    #[serde(default = "one_class")]
    pub num_classes: usize,
    /// Channel multiplier (YOLOv5-style width_multiple; channels rounded up to 8).
    #[serde(default = "one")]
    pub width: f64,
    /// Block-count multiplier (depth_multiple; at least one block).
    #[serde(default = "one")]
    pub depth: f64,
    /// Activation of the neck and head (AC-YOLO: Mish instead of YOLOv4's LeakyReLU).
    pub act: ActKind,
    /// Activation of the backbone (CSPDarknet: Mish; YOLOv7: SiLU; MobileNet: ReLU6).
    pub backbone_act: ActKind,
    /// Pyramid levels with a detection output, lowest first: level l has stride 2^l.
    /// AC-YOLO: [2, 3, 4]; YOLOv4 and YOLOv7: [3, 4, 5].
    pub levels: Vec<usize>,
    /// AC-YOLO family: the AC context-fusion network at each detection level.
    #[serde(default)]
    pub ac: bool,
    /// AC-YOLO family: CBAM on the lowest level's backbone features before fusion.
    #[serde(default)]
    pub cbam: bool,
    /// AC-YOLO family: convs per PANet block (YOLOv4: 5; AC-YOLO: 3).
    #[serde(default = "three")]
    pub head_convs: usize,
    /// YOLOv7 family: backbone choice.
    #[serde(default)]
    pub backbone: Backbone,
    /// YOLOv7 family: Coordinate Attention in the neck's MP-2 modules (CA-YOLOv7).
    #[serde(default)]
    pub coord_attention: bool,
    /// YOLOv7 family: IDetect's implicit knowledge (ImplicitA before, ImplicitM after).
    #[serde(default = "yes")]
    pub implicit: bool,
    /// Anchors `[w, h]` in input pixels, three per level, lowest level first.
    pub anchors: Vec<[[f32; 2]; 3]>,
    /// Box decoding of the head (default `yolov5`). Left out of serialized configs when it is
    /// the default, so configs and checkpoints written before it existed read and write
    /// unchanged.
    #[serde(default, skip_serializing_if = "DecodeKind::is_default")]
    pub decode: DecodeKind,
    /// `decode = "darknet"` only: darknet's `scale_x_y` per level, lowest first (yolov4.cfg:
    /// 1.2, 1.1, 1.05); empty means 1.0 at every level (darknet's default).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scale_x_y: Vec<f32>,
}

/// Why a model config could not be read.
#[derive(Debug, Error)]
pub enum ModelConfigError {
    /// The file could not be read.
    #[error("cannot read config {}", path.display())]
    Read {
        /// The config file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not a regular file, too large, or not UTF-8.
    #[error(transparent)]
    File(#[from] citrus_core::fs::FsError),
    /// The TOML does not parse or does not match the schema (unknown field, wrong type).
    #[error("{0}")]
    Parse(String),
    /// A value is out of bounds.
    #[error(transparent)]
    Invalid(#[from] BoundsError),
    /// One of the above, in this file.
    #[error("invalid config {}", path.display())]
    InFile {
        /// The config file.
        path: PathBuf,
        /// What is wrong with it.
        #[source]
        source: Box<ModelConfigError>,
    },
}

impl ModelConfigError {
    /// The config parsed but holds a refused value (a [`BoundsError`]), possibly inside
    /// [`ModelConfigError::InFile`]: the user's to fix, so binaries exit 2 on it.
    pub fn is_refused_value(&self) -> bool {
        match self {
            Self::Invalid(_) => true,
            Self::InFile { source, .. } => source.is_refused_value(),
            _ => false,
        }
    }

    /// As a binary reports it: a refused value is a usage error (exit 2), the rest are
    /// runtime errors (exit 1); the message is the whole chain on one line.
    pub fn into_cli(self) -> anyhow::Error {
        if self.is_refused_value() {
            citrus_core::cli::usage(format!("{:#}", anyhow::Error::new(self)))
        } else {
            self.into()
        }
    }
}

/// A TOML error as one line: `line L, column C: message` (toml's own `Display` spans several
/// lines with a source excerpt).
pub fn toml_error_line(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!("line {line}, column {column}: {msg}")
        }
        None => msg,
    }
}

#[derive(Deserialize)]
struct ConfigFile {
    model: ModelConfig,
}

impl ModelConfig {
    /// Reads the `[model]` table of a TOML file (other tables are left to their readers):
    /// a regular file of at most `citrus_core::fs::MAX_CONFIG_BYTES`.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, ModelConfigError> {
        let path = path.as_ref();
        let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)
            .map_err(|e| {
                e.or_io(|source| ModelConfigError::Read {
                    path: path.to_path_buf(),
                    source,
                })
            })?;
        Self::parse(&text).map_err(|e| ModelConfigError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        })
    }

    /// Parses the `[model]` table of a TOML text and validates it.
    pub fn from_toml(text: &str) -> Result<Self, ModelConfigError> {
        Self::parse(text)
    }

    fn parse(text: &str) -> Result<Self, ModelConfigError> {
        let file: ConfigFile =
            toml::from_str(text).map_err(|e| ModelConfigError::Parse(toml_error_line(text, &e)))?;
        file.model.validate()?;
        Ok(file.model)
    }

    /// Checks every field against the bounds a network can be built with; the error names
    /// the field (`model.width`), its value and the allowed range.
    pub fn validate(&self) -> Result<(), BoundsError> {
        let (lo, hi) = match self.family {
            Family::AcYolo => (1, 5),
            Family::Yolov7 => (3, 5),
        };
        let family = match self.family {
            Family::AcYolo => "ac-yolo",
            Family::Yolov7 => "yolov7",
        };
        bounds::rule(
            "model.levels",
            !self.levels.is_empty() && self.levels.windows(2).all(|w| w[1] == w[0] + 1),
            format!("{:?}: must be consecutive and increasing", self.levels),
        )?;
        bounds::rule(
            "model.levels",
            self.levels.iter().all(|l| (lo..=hi).contains(l)),
            format!(
                "{:?}: each level must be in {lo}..={hi} for {family}",
                self.levels
            ),
        )?;
        bounds::rule(
            "model.levels",
            self.family != Family::Yolov7 || self.levels == [3, 4, 5],
            format!(
                "{:?}: the yolov7 family detects at levels [3, 4, 5]",
                self.levels
            ),
        )?;
        bounds::rule(
            "model.anchors",
            self.anchors.len() == self.levels.len(),
            format!(
                "{} anchor triples for {} levels (one triple per level)",
                self.anchors.len(),
                self.levels.len()
            ),
        )?;
        for &v in self.anchors.iter().flatten().flatten() {
            bounds::float32_in("model.anchors", v, 0.0, MAX_IMGSZ as f64)?;
            bounds::rule(
                "model.anchors",
                v > 0.0,
                format!("{v}: anchors must be positive"),
            )?;
        }
        bounds::in_range("model.num_classes", self.num_classes as u64, 1, MAX_CLASSES)?;
        bounds::float_in("model.width", self.width, MIN_SCALE, MAX_WIDTH)?;
        bounds::float_in("model.depth", self.depth, MIN_SCALE, MAX_DEPTH)?;
        bounds::rule(
            "model.head_convs",
            self.head_convs == 3 || self.head_convs == 5,
            format!("{}: must be 3 (AC-YOLO) or 5 (YOLOv4)", self.head_convs),
        )?;
        match self.decode {
            DecodeKind::Yolov5 => bounds::rule(
                "model.scale_x_y",
                self.scale_x_y.is_empty(),
                format!(
                    "{:?}: only decode = \"darknet\" reads scale_x_y (yolov5's is fixed at 2)",
                    self.scale_x_y
                ),
            )?,
            DecodeKind::Darknet => {
                bounds::rule(
                    "model.scale_x_y",
                    self.scale_x_y.is_empty() || self.scale_x_y.len() == self.levels.len(),
                    format!(
                        "{} values for {} levels (one per level, or none for 1.0)",
                        self.scale_x_y.len(),
                        self.levels.len()
                    ),
                )?;
                for &s in &self.scale_x_y {
                    bounds::float32_in("model.scale_x_y", s, 1.0, MAX_SCALE_X_Y)?;
                }
            }
        }
        Ok(())
    }

    /// darknet's `scale_x_y` of each level, lowest first (1.0 where the config gives none).
    pub fn scale_x_y_per_level(&self) -> Vec<f32> {
        if self.scale_x_y.is_empty() {
            vec![1.0; self.levels.len()]
        } else {
            self.scale_x_y.clone()
        }
    }

    /// Scaled channel count: `ceil(c * width / 8) * 8`, at least 8.
    pub fn ch(&self, c: usize) -> usize {
        (((c as f64 * self.width) / 8.0).ceil() as usize * 8).max(8)
    }

    /// Scaled block count: `round(n * depth)`, at least 1.
    pub fn n(&self, n: usize) -> usize {
        ((n as f64 * self.depth).round() as usize).max(1)
    }

    /// Stride of each detection level, lowest level first.
    pub fn strides(&self) -> Vec<usize> {
        self.levels.iter().map(|&l| 1 << l).collect()
    }

    /// The network's total downsampling: an input side must be a multiple of it.
    pub fn max_stride(&self) -> usize {
        1 << self
            .levels
            .iter()
            .max()
            .copied()
            .unwrap_or(5)
            .max(match self.family {
                Family::AcYolo => 0,
                Family::Yolov7 => 5,
            })
    }

    /// Values per anchor in the head's output: box (4), objectness, class scores.
    pub fn outputs_per_anchor(&self) -> usize {
        5 + self.num_classes
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_config_parses() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") && p.file_name().unwrap() != "robot.toml"
            {
                ModelConfig::from_file(&p).unwrap();
                n += 1;
            }
        }
        assert!(
            n >= 7,
            "expected the seven model configs in {}",
            dir.display()
        );
    }

    #[test]
    fn bad_configs_are_errors() {
        let base = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo.toml"),
        )
        .unwrap();
        assert!(ModelConfig::from_toml(&base).is_ok());
        let bad = base.replace("levels = [2, 3, 4]", "levels = [2, 4]");
        assert!(ModelConfig::from_toml(&bad).is_err());
        let bad = base.replace("head_convs = 3", "head_convs = 4");
        assert!(ModelConfig::from_toml(&bad).is_err());
        assert!(ModelConfig::from_toml("[model]\nname = 1").is_err());
    }

    /// The decode option defaults to today's decoding and stays out of serialized configs, so
    /// checkpoints written before it and after it carry the same config text.
    #[test]
    fn decode_option_defaults_and_round_trips() {
        let base = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/yolov4.toml"),
        )
        .unwrap();
        let c = ModelConfig::from_toml(&base).unwrap();
        assert_eq!(c.decode, DecodeKind::Yolov5);
        assert!(c.scale_x_y.is_empty());
        let json = serde_json::to_string(&c).unwrap();
        assert!(
            !json.contains("decode") && !json.contains("scale_x_y"),
            "{json}"
        );
        let text = base.replace(
            "head_convs = 5",
            "head_convs = 5\ndecode = \"darknet\"\nscale_x_y = [1.2, 1.1, 1.05]",
        );
        let d = ModelConfig::from_toml(&text).unwrap();
        assert_eq!(d.decode, DecodeKind::Darknet);
        assert_eq!(d.scale_x_y_per_level(), vec![1.2, 1.1, 1.05]);
        let back: ModelConfig = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
        assert_eq!(back, d);
    }

    #[test]
    fn scaling_rounds_like_yolov5() {
        let mut c = ModelConfig::from_toml(
            &std::fs::read_to_string(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo.toml"),
            )
            .unwrap(),
        )
        .unwrap();
        c.width = 0.25;
        c.depth = 0.33;
        assert_eq!(c.ch(64), 16);
        assert_eq!(c.ch(20), 8);
        assert_eq!(c.n(8), 3);
        assert_eq!(c.n(1), 1);
    }

    #[test]
    fn out_of_bounds_fields_name_field_value_and_bound() {
        let base = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo.toml"),
        )
        .unwrap();
        let err = |from: &str, to: &str| {
            assert!(base.contains(from), "{from}");
            ModelConfig::from_toml(&base.replacen(from, to, 1))
                .unwrap_err()
                .to_string()
        };
        let e = err("levels = [2, 3, 4]", "levels = [9]");
        assert!(e.contains("model.levels") && e.contains("1..=5"), "{e}");
        let e = err("width = 1.0", "width = 1000.0");
        assert_eq!(e, "model.width = 1000 is outside 0.01..=2");
        let e = err("num_classes = 1", "num_classes = 100000000");
        assert_eq!(e, "model.num_classes = 100000000 is outside 1..=10000");
        let e = err("width = 1.0", "width = nan");
        assert_eq!(e, "model.width = NaN is not a finite number");
        let e = err("[[6.0, 8.0]", "[[inf, 8.0]");
        assert!(e.contains("model.anchors is infinite"), "{e}");
        // 1e308 is finite but beyond f32: said so, not "not a finite number".
        let e = err("[[6.0, 8.0]", "[[1e308, 8.0]");
        assert!(e.contains("beyond the range of an f32"), "{e}");
        let e = err(
            "head_convs = 3",
            "head_convs = 3\nscale_x_y = [1.2, 1.1, 1.05]",
        );
        assert!(
            e.contains("model.scale_x_y") && e.contains("darknet"),
            "{e}"
        );
        let e = err(
            "head_convs = 3",
            "head_convs = 3\ndecode = \"darknet\"\nscale_x_y = [1.2]",
        );
        assert!(
            e.contains("model.scale_x_y") && e.contains("1 values for 3"),
            "{e}"
        );
        let e = err(
            "head_convs = 3",
            "head_convs = 3\ndecode = \"darknet\"\nscale_x_y = [1.2, 9.0, 1.0]",
        );
        assert_eq!(e, "model.scale_x_y = 9 is outside 1..=4");
        let e = err("head_convs = 3", "head_convs = 3\ndecode = \"yolov3\"");
        assert!(e.contains("yolov3"), "{e}");
        let e = err("name = ", "nmae = ");
        assert!(e.starts_with("line ") && e.contains("nmae"), "{e}");
    }
}
