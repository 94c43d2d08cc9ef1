//! Freezing the first backbone stages while fine-tuning (`[train] freeze`, `freeze_epochs`):
//! their parameters stop requiring gradients, so backward skips them and the optimizer, which
//! only updates parameters that have a gradient, leaves them (and their momentum) alone.
//! BatchNorm running statistics still follow the new data, as in ultralytics' `freeze`.

use burn::module::{ModuleMapper, Param};
use burn::prelude::*;
use citrus_model::Detector;

/// Whether the parameter at `path` (segments of our module path, enum variants dropped)
/// belongs to the stem or the first `stages` stages of the backbone.
pub fn is_frozen(path: &[&str], stages: usize) -> bool {
    if stages == 0 {
        return false;
    }
    match path {
        ["net", "backbone", "stem", ..] => true,
        // CSPDarknet's CSP stages; E-ELAN's ELAN blocks and the MP-1 before each; MobileNet's
        // inverted-residual blocks.
        [
            "net",
            "backbone",
            "stages" | "elans" | "mp" | "blocks",
            i,
            ..,
        ] => i.parse::<usize>().is_ok_and(|i| i < stages),
        _ => false,
    }
}

/// Sets `require_grad` of every float parameter by [`is_frozen`].
struct Freeze {
    path: Vec<String>,
    stages: usize,
    /// Parameters frozen by this pass.
    frozen: usize,
}

impl ModuleMapper for Freeze {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        // Enum variants (`AcYolo`, `Elan`, ...) are not part of the paths users see.
        if !container_type.starts_with("Enum:") {
            self.path.push(name.to_string());
        } else {
            self.path.push(String::new());
        }
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path: Vec<&str> = self
            .path
            .iter()
            .map(String::as_str)
            .filter(|s| !s.is_empty())
            .collect();
        let frozen = is_frozen(&path, self.stages);
        self.frozen += frozen as usize;
        param.set_require_grad(!frozen)
    }
}

/// `model` with the stem and the first `stages` backbone stages frozen (0: everything
/// trains), and the number of tensors frozen.
pub fn freeze(model: Detector, stages: usize) -> (Detector, usize) {
    let mut mapper = Freeze {
        path: Vec::new(),
        stages,
        frozen: 0,
    };
    let model = model.map(&mut mapper);
    (model, mapper.frozen)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_are_counted_from_the_stem() {
        assert!(is_frozen(&["net", "backbone", "stem", "conv", "weight"], 1));
        assert!(is_frozen(
            &["net", "backbone", "stages", "0", "x", "weight"],
            1
        ));
        assert!(!is_frozen(
            &["net", "backbone", "stages", "1", "x", "weight"],
            1
        ));
        assert!(is_frozen(&["net", "backbone", "elans", "1", "weight"], 2));
        assert!(!is_frozen(&["net", "neck", "stages", "0", "weight"], 9));
        assert!(!is_frozen(&["head", "convs", "0", "weight"], 9));
        assert!(!is_frozen(&["net", "backbone", "stem", "weight"], 0));
    }
}
