//! Non-trivial BatchNorm statistics and implicit parameters for checking an export without
//! trained weights: at initialisation BN is nearly the identity (mean 0, variance 1) and
//! ImplicitA/M are 0 and 1, so folding them would go untested.

use burn::module::{ModuleMapper, Param};
use burn::prelude::*;

use crate::detector::Detector;

/// Replaces every BN `gamma`, `beta`, `running_mean`, `running_var` and every implicit `add`,
/// `mul` with seeded uniform values in ranges trained nets show (variances 0.5..2, scales
/// 0.5..1.5, shifts within 0.3), leaving the conv weights as they are.
pub fn randomize_statistics(model: Detector, seed: u64) -> Detector {
    let mut m = Randomizer {
        path: vec![],
        state: seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1,
    };
    model.map(&mut m)
}

struct Randomizer {
    path: Vec<String>,
    state: u64,
}

impl Randomizer {
    /// xorshift64*: uniform in `lo..hi`.
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        let u = (self.state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * u
    }
}

impl ModuleMapper for Randomizer {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let range = match self.path.last().map(String::as_str) {
            Some("gamma") => (0.5, 1.5),
            Some("beta") => (-0.3, 0.3),
            Some("running_mean") => (-0.3, 0.3),
            Some("running_var") => (0.5, 2.0),
            Some("add") => (-0.2, 0.2),
            Some("mul") => (0.8, 1.2),
            _ => return param,
        };
        let shape = param.dims();
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| self.uniform(range.0, range.1)).collect();
        param.map(|t| Tensor::from_data(TensorData::new(values, shape), &t.device()))
    }
}
