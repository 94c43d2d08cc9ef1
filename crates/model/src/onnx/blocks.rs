//! One exporter per building block of [`crate::nn`], each mirroring the block's inference
//! `forward` with BatchNorm folded into the preceding conv (as [`crate::nn::fused`] does at run
//! time) and RepConv's three branches fused into one 3x3 conv (RepVGG's re-parameterisation).
//!
//! Each function takes the graph, the module and its input value, and returns its output value.

use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::nn::pool::MaxPool2d;
use burn::nn::{BatchNorm, PaddingConfig2d};
use burn::prelude::*;

use super::ExportError;
use super::graph::{Graph, float, int, ints, string};
use crate::nn::ac_fusion::{AcFusion, DeconvBnAct};
use crate::nn::act::ActKind;
use crate::nn::cbam::Cbam;
use crate::nn::conv::ConvBnAct;
use crate::nn::coord_attention::CoordAttention;
use crate::nn::csp::{CspStage, ResUnit};
use crate::nn::elan::Elan;
use crate::nn::fused::bn_affine;
use crate::nn::inverted_residual::InvertedResidual;
use crate::nn::mp::Mp;
use crate::nn::repconv::RepConv;
use crate::nn::spp::{SppBlock, Sppcspc};

/// A module's values on the host, f32.
pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().unwrap_or_default()
}

/// A convolution with BN (and anything else linear) folded in, ready to emit.
#[derive(Debug, Clone)]
pub struct FoldedConv {
    /// `[out, in / groups, kh, kw]` values.
    pub weight: Vec<f32>,
    /// Weight dims.
    pub dims: [usize; 4],
    /// One bias per output channel.
    pub bias: Vec<f32>,
    /// Strides (h, w).
    pub stride: [usize; 2],
    /// ONNX pads: top, left, bottom, right.
    pub pads: [usize; 4],
    /// Dilations (h, w).
    pub dilation: [usize; 2],
    /// Groups.
    pub groups: usize,
}

fn pads(p: &PaddingConfig2d, what: &str) -> Result<[usize; 4], ExportError> {
    match p {
        PaddingConfig2d::Explicit(t, l, b, r) => Ok([*t, *l, *b, *r]),
        PaddingConfig2d::Valid => Ok([0; 4]),
        PaddingConfig2d::Same => Err(ExportError::Unsupported(format!(
            "{what}: 'same' padding (every citrus block uses explicit padding)"
        ))),
    }
}

impl FoldedConv {
    /// The conv as it is, with a zero bias when it has none.
    pub fn new(conv: &Conv2d) -> Result<Self, ExportError> {
        let dims = conv.weight.dims();
        let bias = match &conv.bias {
            Some(b) => host(b.val()),
            None => vec![0.0; dims[0]],
        };
        Ok(Self {
            weight: host(conv.weight.val()),
            dims,
            bias,
            stride: conv.stride,
            pads: pads(&conv.padding, "conv")?,
            dilation: conv.dilation,
            groups: conv.groups,
        })
    }

    /// Folds `y * scale + shift` (per output channel) into the weights and bias.
    pub fn affine(mut self, scale: &[f32], shift: &[f32]) -> Self {
        let per: usize = self.dims[1..].iter().product();
        for (o, (s, t)) in scale.iter().zip(shift).enumerate() {
            self.weight[o * per..(o + 1) * per]
                .iter_mut()
                .for_each(|w| *w *= s);
            self.bias[o] = self.bias[o] * s + t;
        }
        self
    }

    /// Folds an inference-mode BatchNorm applied after the conv.
    pub fn bn(self, bn: &BatchNorm) -> Self {
        let (scale, shift) = bn_affine(bn);
        self.affine(&scale, &shift)
    }

    /// Adds the conv to the graph.
    pub fn emit(&self, g: &mut Graph, x: &str) -> String {
        let w = g.f32s("weight", &self.dims, &self.weight);
        let b = g.f32s("bias", &[self.dims[0]], &self.bias);
        g.op(
            "Conv",
            &[x, &w, &b],
            vec![
                ints("kernel_shape", &self.dims[2..]),
                ints("strides", &self.stride),
                ints("pads", &self.pads),
                ints("dilations", &self.dilation),
                int("group", self.groups as i64),
            ],
        )
    }
}

/// The activation as ONNX ops, equal to [`ActKind::forward_generic`].
pub fn act(g: &mut Graph, kind: ActKind, x: &str) -> String {
    match kind {
        // Mish is an operator only from opset 18. x tanh(softplus(x)) = x n / (n + 2) with
        // n = e (e + 2), e = exp(x): the same function through ops ONNX Runtime vectorises
        // (its Softplus was 60 % of ac-yolo-n's time there). exp's argument is capped at 20,
        // where n / (n + 2) is already 1 in f32, so nothing overflows.
        ActKind::Mish => {
            let cap = g.scalar(20.0);
            let xc = g.op("Min", &[x, &cap], vec![]);
            let e = g.op("Exp", &[&xc], vec![]);
            let two = g.scalar(2.0);
            let e2 = g.op("Add", &[&e, &two], vec![]);
            let n = g.op("Mul", &[&e, &e2], vec![]);
            let d = g.op("Add", &[&n, &two], vec![]);
            let r = g.op("Div", &[&n, &d], vec![]);
            g.op("Mul", &[x, &r], vec![])
        }
        ActKind::Silu => {
            let s = g.op("Sigmoid", &[x], vec![]);
            g.op("Mul", &[x, &s], vec![])
        }
        ActKind::Leaky => g.op("LeakyRelu", &[x], vec![float("alpha", 0.1)]),
        ActKind::Relu => g.op("Relu", &[x], vec![]),
        ActKind::Relu6 => {
            let (lo, hi) = (g.scalar(0.0), g.scalar(6.0));
            g.op("Clip", &[x, &lo, &hi], vec![])
        }
        // x * relu6(x + 3) / 6 = x * hard_sigmoid(x) with alpha 1/6, beta 1/2.
        ActKind::HardSwish => {
            let h = g.op(
                "HardSigmoid",
                &[x],
                vec![float("alpha", 1.0 / 6.0), float("beta", 0.5)],
            );
            g.op("Mul", &[x, &h], vec![])
        }
        ActKind::Identity => x.to_string(),
    }
}

/// [`ConvBnAct`]: one conv (BN folded), then the activation.
pub fn conv_bn_act(g: &mut Graph, m: &ConvBnAct, x: &str) -> Result<String, ExportError> {
    let y = FoldedConv::new(&m.conv)?.bn(&m.bn).emit(g, x);
    Ok(act(g, m.act, &y))
}

/// A plain conv with its bias.
pub fn conv(g: &mut Graph, c: &Conv2d, x: &str) -> Result<String, ExportError> {
    Ok(FoldedConv::new(c)?.emit(g, x))
}

/// [`DeconvBnAct`]: ConvTranspose (BN folded into its weight and a bias), then the activation.
pub fn deconv_bn_act(g: &mut Graph, m: &DeconvBnAct, x: &str) -> String {
    let d: &ConvTranspose2d = &m.deconv;
    // Weight `[in, out / groups, kh, kw]`: output channel of `[i, o]` is group(i) * opg + o.
    let dims = d.weight.dims();
    let mut w = host(d.weight.val());
    let (scale, shift) = bn_affine(&m.bn);
    let (ipg, opg) = (dims[0] / d.groups.max(1), dims[1]);
    let k = dims[2] * dims[3];
    for i in 0..dims[0] {
        for o in 0..opg {
            let oc = (i / ipg) * opg + o;
            let s = scale[oc];
            let at = (i * opg + o) * k;
            w[at..at + k].iter_mut().for_each(|v| *v *= s);
        }
    }
    let bias0 = match &d.bias {
        Some(b) => host(b.val()),
        None => vec![0.0; shift.len()],
    };
    let bias: Vec<f32> = bias0
        .iter()
        .zip(&scale)
        .zip(&shift)
        .map(|((b, s), t)| b * s + t)
        .collect();
    let wn = g.f32s("weight", &dims, &w);
    let bn = g.f32s("bias", &[bias.len()], &bias);
    let [ph, pw] = d.padding;
    let y = g.op(
        "ConvTranspose",
        &[x, &wn, &bn],
        vec![
            ints("kernel_shape", &dims[2..]),
            ints("strides", &d.stride),
            ints("pads", &[ph, pw, ph, pw]),
            ints("dilations", &d.dilation),
            ints("output_padding", &d.padding_out),
            int("group", d.groups as i64),
        ],
    );
    act(g, m.act, &y)
}

/// A max pool with the module's kernel, stride and padding.
pub fn max_pool(g: &mut Graph, p: &MaxPool2d, x: &str) -> Result<String, ExportError> {
    Ok(g.op(
        "MaxPool",
        &[x],
        vec![
            ints("kernel_shape", &p.kernel_size),
            ints("strides", &p.stride),
            ints("pads", &pads(&p.padding, "max pool")?),
            ints("dilations", &p.dilation),
            int("ceil_mode", p.ceil_mode as i64),
        ],
    ))
}

/// Channel concatenation.
pub fn concat(g: &mut Graph, parts: &[&str]) -> String {
    g.op("Concat", parts, vec![int("axis", 1)])
}

/// Nearest 2x upsampling ([`crate::ac_yolo::panet::upsample2`]): output pixel `i` reads input
/// pixel `floor(i / 2)`.
pub fn upsample2(g: &mut Graph, x: &str) -> String {
    let scales = g.f32s("scales", &[4], &[1.0, 1.0, 2.0, 2.0]);
    g.op(
        "Resize",
        &[x, "", &scales],
        vec![
            string("mode", "nearest"),
            string("coordinate_transformation_mode", "asymmetric"),
            string("nearest_mode", "floor"),
        ],
    )
}

/// [`Cbam`]: channel attention from global average and max pools through the shared MLP,
/// then spatial attention from the channel mean and max.
pub fn cbam(g: &mut Graph, m: &Cbam, x: &str) -> Result<String, ExportError> {
    let ch = &m.channel;
    let x1 = g.scoped("channel", |g| -> Result<String, ExportError> {
        let mlp = |g: &mut Graph, t: &str| -> Result<String, ExportError> {
            let h = conv(g, &ch.fc1, t)?;
            let h = g.op("Relu", &[&h], vec![]);
            conv(g, &ch.fc2, &h)
        };
        let avg = g.op("GlobalAveragePool", &[x], vec![]);
        let max = g.op("GlobalMaxPool", &[x], vec![]);
        let (a, b) = (mlp(g, &avg)?, mlp(g, &max)?);
        let s = g.op("Add", &[&a, &b], vec![]);
        let w = g.op("Sigmoid", &[&s], vec![]);
        Ok(g.op("Mul", &[x, &w], vec![]))
    })?;
    g.scoped("spatial", |g| {
        let keep = || vec![ints("axes", &[1]), int("keepdims", 1)];
        let mean = g.op("ReduceMean", &[&x1], keep());
        let max = g.op("ReduceMax", &[&x1], keep());
        let cat = concat(g, &[&mean, &max]);
        let a = conv(g, &m.spatial.conv, &cat)?;
        let a = g.op("Sigmoid", &[&a], vec![]);
        Ok(g.op("Mul", &[&x1, &a], vec![]))
    })
}

/// [`CoordAttention`]. The shared 1x1 conv, BN and activation act position by position, so
/// running them on each pooled direction separately equals the module's concatenate, transform
/// and split, without Split or Transpose nodes.
pub fn coord_attention(g: &mut Graph, m: &CoordAttention, x: &str) -> Result<String, ExportError> {
    let shared = FoldedConv::new(&m.conv1)?.bn(&m.bn);
    let branch = |g: &mut Graph, axis: usize, out: &Conv2d| -> Result<String, ExportError> {
        let p = g.op(
            "ReduceMean",
            &[x],
            vec![ints("axes", &[axis]), int("keepdims", 1)],
        );
        let z = shared.emit(g, &p);
        let z = act(g, m.act, &z);
        let a = conv(g, out, &z)?;
        Ok(g.op("Sigmoid", &[&a], vec![]))
    };
    // Mean over W gives [B, C, H, 1] (a_h); over H gives [B, C, 1, W] (a_w).
    let a_h = g.scoped("h", |g| branch(g, 3, &m.conv_h))?;
    let a_w = g.scoped("w", |g| branch(g, 2, &m.conv_w))?;
    let y = g.op("Mul", &[x, &a_h], vec![]);
    Ok(g.op("Mul", &[&y, &a_w], vec![]))
}

/// [`AcFusion`]: `[target; from below; from above]`, a side left out when absent.
pub fn ac_fusion(
    g: &mut Graph,
    m: &AcFusion,
    target: &str,
    below: Option<&str>,
    above: Option<&str>,
) -> Result<String, ExportError> {
    let mut parts = vec![target.to_string()];
    if let (Some(c), Some(x)) = (&m.from_below, below) {
        parts.push(g.scoped("from_below", |g| conv_bn_act(g, c, x))?);
    }
    if let (Some(d), Some(x)) = (&m.from_above, above) {
        parts.push(g.scoped("from_above", |g| deconv_bn_act(g, d, x)));
    }
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    Ok(concat(g, &refs))
}

/// Runs `convs` in a chain, scoping each as `name.i`.
pub fn chain(
    g: &mut Graph,
    name: &str,
    convs: &[ConvBnAct],
    x: &str,
) -> Result<String, ExportError> {
    let mut y = x.to_string();
    for (i, c) in convs.iter().enumerate() {
        y = g.scoped(&format!("{name}.{i}"), |g| conv_bn_act(g, c, &y))?;
    }
    Ok(y)
}

/// Scoped [`conv_bn_act`].
pub fn cba(g: &mut Graph, name: &str, m: &ConvBnAct, x: &str) -> Result<String, ExportError> {
    g.scoped(name, |g| conv_bn_act(g, m, x))
}

/// [`ResUnit`]: `x + cv2(cv1(x))`.
pub fn res_unit(g: &mut Graph, m: &ResUnit, x: &str) -> Result<String, ExportError> {
    let h = cba(g, "cv1", &m.cv1, x)?;
    let h = cba(g, "cv2", &m.cv2, &h)?;
    Ok(g.op("Add", &[x, &h], vec![]))
}

/// [`CspStage`].
pub fn csp_stage(g: &mut Graph, m: &CspStage, x: &str) -> Result<String, ExportError> {
    let x = cba(g, "down", &m.down, x)?;
    let short = cba(g, "split_short", &m.split_short, &x)?;
    let mut main = cba(g, "split_main", &m.split_main, &x)?;
    for (i, b) in m.blocks.iter().enumerate() {
        main = g.scoped(&format!("blocks.{i}"), |g| res_unit(g, b, &main))?;
    }
    let main = cba(g, "post", &m.post, &main)?;
    let cat = concat(g, &[&main, &short]);
    cba(g, "fuse", &m.fuse, &cat)
}

/// `[x; pool5(x); pool9(x); pool13(x)]`.
fn pyramid(g: &mut Graph, pools: &[MaxPool2d], x: &str) -> Result<String, ExportError> {
    let mut parts = vec![x.to_string()];
    for (i, p) in pools.iter().enumerate() {
        parts.push(g.scoped(&format!("pools.{i}"), |g| max_pool(g, p, x))?);
    }
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    Ok(concat(g, &refs))
}

/// [`SppBlock`].
pub fn spp_block(g: &mut Graph, m: &SppBlock, x: &str) -> Result<String, ExportError> {
    let y = chain(g, "pre", &m.pre, x)?;
    let y = pyramid(g, &m.pools, &y)?;
    chain(g, "post", &m.post, &y)
}

/// [`Sppcspc`].
pub fn sppcspc(g: &mut Graph, m: &Sppcspc, x: &str) -> Result<String, ExportError> {
    let x1 = cba(g, "cv1", &m.cv1, x)?;
    let x1 = cba(g, "cv3", &m.cv3, &x1)?;
    let x1 = cba(g, "cv4", &m.cv4, &x1)?;
    let y1 = pyramid(g, &m.pools, &x1)?;
    let y1 = cba(g, "cv5", &m.cv5, &y1)?;
    let y1 = cba(g, "cv6", &m.cv6, &y1)?;
    let y2 = cba(g, "cv2", &m.cv2, x)?;
    let cat = concat(g, &[&y1, &y2]);
    cba(g, "cv7", &m.cv7, &cat)
}

/// [`Elan`]: `out(cat[kept chain outputs, last first; cv2(x); cv1(x)])`.
pub fn elan(g: &mut Graph, m: &Elan, x: &str) -> Result<String, ExportError> {
    let a = cba(g, "cv1", &m.cv1, x)?;
    let b = cba(g, "cv2", &m.cv2, x)?;
    let n = m.chain.len();
    let mut parts = Vec::with_capacity(n + 2);
    let mut y = b.clone();
    for (i, c) in m.chain.iter().enumerate() {
        y = cba(g, &format!("chain.{i}"), c, &y)?;
        if (n - 1 - i).is_multiple_of(m.keep_every.max(1)) {
            parts.push(y.clone());
        }
    }
    parts.reverse();
    parts.push(b);
    parts.push(a);
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    let cat = concat(g, &refs);
    cba(g, "out", &m.out, &cat)
}

/// [`Mp`]: `cat[ca(conv2(conv1(x))); pool_conv(maxpool(x))]`.
pub fn mp(g: &mut Graph, m: &Mp, x: &str) -> Result<String, ExportError> {
    let pooled = g.scoped("pool", |g| max_pool(g, &m.pool, x))?;
    let pooled = cba(g, "pool_conv", &m.pool_conv, &pooled)?;
    let c = cba(g, "conv1", &m.conv1, x)?;
    let mut c = cba(g, "conv2", &m.conv2, &c)?;
    if let Some(ca) = &m.ca {
        c = g.scoped("ca", |g| coord_attention(g, ca, &c))?;
    }
    Ok(concat(g, &[&c, &pooled]))
}

/// [`RepConv`] re-parameterised: the 1x1 branch padded to the 3x3 centre and the BN identity
/// branch as a centre tap, all summed into the 3x3 conv, then the activation.
pub fn repconv(g: &mut Graph, m: &RepConv, x: &str) -> Result<String, ExportError> {
    let y = fuse_repconv(m)?.emit(g, x);
    Ok(act(g, m.act, &y))
}

/// The single 3x3 conv equal to [`RepConv`]'s three branches at inference.
pub fn fuse_repconv(m: &RepConv) -> Result<FoldedConv, ExportError> {
    let mut dense = FoldedConv::new(&m.dense.conv)?.bn(&m.dense.bn);
    let point = FoldedConv::new(&m.point.conv)?.bn(&m.point.bn);
    let [o, i, kh, kw] = dense.dims;
    if point.dims != [o, i, 1, 1] || dense.pads != [kh / 2, kw / 2, kh / 2, kw / 2] {
        return Err(ExportError::Unsupported(format!(
            "RepConv with branches {:?} and {:?}",
            dense.dims, point.dims
        )));
    }
    let centre = |oc: usize, ic: usize| ((oc * i + ic) * kh + kh / 2) * kw + kw / 2;
    for oc in 0..o {
        for ic in 0..i {
            dense.weight[centre(oc, ic)] += point.weight[oc * i + ic];
        }
        dense.bias[oc] += point.bias[oc];
    }
    if let Some(bn) = &m.identity {
        let (scale, shift) = bn_affine(bn);
        for c in 0..o.min(i) {
            dense.weight[centre(c, c)] += scale[c];
            dense.bias[c] += shift[c];
        }
    }
    Ok(dense)
}

/// [`InvertedResidual`]: expand, depthwise, linear projection, and the residual when kept.
pub fn inverted_residual(
    g: &mut Graph,
    m: &InvertedResidual,
    x: &str,
) -> Result<String, ExportError> {
    let mut y = x.to_string();
    if let Some(e) = &m.expand {
        y = cba(g, "expand", e, &y)?;
    }
    let y = cba(g, "depthwise", &m.depthwise, &y)?;
    let y = cba(g, "project", &m.project, &y)?;
    Ok(if m.residual {
        g.op("Add", &[x, &y], vec![])
    } else {
        y
    })
}
