//! The activation kind, a config value: its own module so the generic activations (`act`)
//! and the fused inference pass (`fused`) both depend on it and not on each other.

use serde::{Deserialize, Serialize};

/// Which non-linearity a block applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ActKind {
    /// `x * tanh(softplus(x))` (AC-YOLO, YOLOv4's backbone).
    #[default]
    Mish,
    /// LeakyReLU with darknet's slope 0.1.
    Leaky,
    /// `x * sigmoid(x)` (YOLOv7).
    Silu,
    /// `max(x, 0)`.
    Relu,
    /// `min(max(x, 0), 6)` (MobileNetV2).
    Relu6,
    /// `x * relu6(x + 3) / 6` (MobileNetV3).
    HardSwish,
    /// No activation.
    Identity,
}

impl ActKind {
    /// Every activation, for tests that cover them all.
    pub const ALL: [ActKind; 7] = [
        ActKind::Mish,
        ActKind::Leaky,
        ActKind::Silu,
        ActKind::Relu,
        ActKind::Relu6,
        ActKind::HardSwish,
        ActKind::Identity,
    ];
}
