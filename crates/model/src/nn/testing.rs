//! Helpers for the blocks' unit tests: set hand-chosen weights, read tensors back.

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::prelude::*;

/// Replaces a conv's weight (flattened in `[out, in, kh, kw]` order) and bias.
pub fn set_conv(mut conv: Conv2d, w: &[f32], b: Option<&[f32]>, device: &Device) -> Conv2d {
    let shape = conv.weight.dims();
    conv.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(w.to_vec(), shape),
        device,
    ));
    conv.bias = b.map(|b| {
        Param::from_tensor(Tensor::from_data(
            TensorData::new(b.to_vec(), [b.len()]),
            device,
        ))
    });
    conv
}

pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().unwrap()
}
