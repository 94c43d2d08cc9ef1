//! bf16 products on the convolution fast path, against fp32 convolutions of pre-rounded
//! operands (the definition of bf16 inputs with f32 accumulation). Its own test binary: the
//! precision is process-wide, so no other test may run beside it.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;
use citrus_model::nn::conv_train::{applies, conv2d};
use citrus_model::precision::{self, Precision, round_bf16};

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().unwrap()
}

fn round<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    let shape = t.shape();
    let v: Vec<f32> = to_vec(t.clone()).into_iter().map(round_bf16).collect();
    Tensor::from_data(TensorData::new(v, shape), &t.device())
}

/// Largest |a - b| over max |b|.
fn rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

#[test]
fn bf16_convs_round_their_operands_forward_and_backward() {
    let device = Device::flex();
    device.seed(7);
    let ad = device.clone().autodiff();
    // 3x3 stride 2 with padding (the im2col path) and 1x1 stride 1 (the input used directly).
    for (cin, cout, k, s, p) in [(5, 7, 3, 2, 1), (6, 4, 1, 1, 0)] {
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_bias(true)
            .init(&ad);
        let x = Tensor::<4>::random([2, cin, 9, 11], Distribution::Normal(0.0, 1.0), &ad);
        let geom = applies(&conv, &x).expect("the fast path applies");
        let out_shape = conv2d(&conv, x.clone(), geom).dims();
        let r = Tensor::<4>::random(out_shape, Distribution::Normal(0.0, 1.0), &ad);

        // bf16: the fast path rounds x, w (forward), and dy with x or w (backward).
        precision::set(Precision::Bf16);
        let xb = x.clone().require_grad();
        let yb = conv2d(&conv, xb.clone(), geom);
        let gb = (yb.clone() * r.clone()).sum().backward();
        precision::set(Precision::Fp32);

        // Reference: fp32 on operands rounded by hand; the cotangent dy = r rounded too.
        let mut conv_r = conv.clone();
        conv_r.weight = conv_r.weight.map(|w| round(w).require_grad());
        let xr = round(x.clone()).require_grad();
        let yr = conv2d(&conv_r, xr.clone(), geom);
        let gr = (yr.clone() * round(r.clone())).sum().backward();
        // Plain fp32, to see the rounding matter at all.
        let yf = conv2d(&conv, x.clone(), geom);

        let what = format!("{cin}->{cout} k{k} s{s}");
        let (vb, vr, vf) = (to_vec(yb), to_vec(yr), to_vec(yf));
        assert!(
            rel_diff(&vb, &vr) < 1e-5,
            "{what}: forward {}",
            rel_diff(&vb, &vr)
        );
        let d = rel_diff(&vb, &vf);
        assert!(d > 1e-4 && d < 2e-2, "{what}: bf16 against fp32 {d}");

        let gw_b = to_vec(conv.weight.grad(&gb).unwrap());
        let gw_r = to_vec(conv_r.weight.grad(&gr).unwrap());
        assert!(rel_diff(&gw_b, &gw_r) < 1e-5, "{what}: weight grad");
        let gx_b = to_vec(xb.grad(&gb).unwrap());
        let gx_r = to_vec(xr.grad(&gr).unwrap());
        assert!(rel_diff(&gx_b, &gx_r) < 1e-5, "{what}: input grad");
    }
    // On the CPU backend both precisions are accepted (off it bf16 is an error; no other
    // backend is compiled into the tests).
    assert!(precision::set_for(Precision::Fp32, &device).is_ok());
    assert!(precision::set_for(Precision::Bf16, &device).is_ok());
    precision::set(Precision::Fp32);
}
