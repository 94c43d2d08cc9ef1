//! Exporters of the two families' bodies, the detection head (IDetect's implicit knowledge
//! folded into the output conv) and the dense decode, each mirroring its module's `forward`.

use super::ExportError;
use super::blocks::{
    FoldedConv, ac_fusion, cba, cbam, chain, concat, csp_stage, elan, host, inverted_residual, mp,
    repconv, spp_block, sppcspc, upsample2,
};
use super::graph::{Graph, int, ints};
use crate::ac_yolo::AcYolo;
use crate::ac_yolo::cspdarknet::CspDarknet;
use crate::ac_yolo::panet::{ConvStack, Panet};
use crate::decode::LevelDecode;
use crate::detector::{Detector, HeadSpec, Net};
use crate::nn::head::DetectHead;
use crate::yolov7::Yolov7;
use crate::yolov7::backbone::{ElanBackbone, MobileNet, Yolov7Backbone};
use crate::yolov7::neck::Yolov7Neck;

type R<T> = Result<T, ExportError>;

fn conv_stack(g: &mut Graph, m: &ConvStack, x: &str) -> R<String> {
    chain(g, "convs", &m.convs, x)
}

/// [`CspDarknet`]: every stage output, level 1 first.
pub fn cspdarknet(g: &mut Graph, m: &CspDarknet, x: &str) -> R<Vec<String>> {
    let mut x = cba(g, "stem", &m.stem, x)?;
    let mut outs = vec![];
    for (i, s) in m.stages.iter().enumerate() {
        x = g.scoped(&format!("stages.{i}"), |g| csp_stage(g, s, &x))?;
        outs.push(x.clone());
    }
    Ok(outs)
}

/// [`Panet`]: the head inputs, lowest level first.
pub fn panet(g: &mut Graph, m: &Panet, feats: &[String]) -> R<Vec<String>> {
    let n = m.levels.len();
    let mut c: Vec<String> = m.levels.iter().map(|&l| feats[l - 1].clone()).collect();
    if let Some(b) = &m.cbam {
        c[0] = g.scoped("cbam", |g| cbam(g, b, &c[0]))?;
    }
    let mut td = vec![String::new(); n];
    td[n - 1] = g.scoped("spp", |g| spp_block(g, &m.spp, &c[n - 1]))?;
    for (j, i) in (0..n - 1).rev().enumerate() {
        let r = cba(g, &format!("td_reduce.{j}"), &m.td_reduce[j], &td[i + 1])?;
        let up = upsample2(g, &r);
        let lat = cba(g, &format!("td_lateral.{j}"), &m.td_lateral[j], &c[i])?;
        let cat = concat(g, &[&lat, &up]);
        td[i] = g.scoped(&format!("td_block.{j}"), |g| {
            conv_stack(g, &m.td_block[j], &cat)
        })?;
    }
    let mut p = vec![td[0].clone()];
    for i in 1..n {
        let down = cba(
            g,
            &format!("bu_down.{}", i - 1),
            &m.bu_down[i - 1],
            &p[i - 1],
        )?;
        let cat = concat(g, &[&down, &td[i]]);
        p.push(g.scoped(&format!("bu_block.{}", i - 1), |g| {
            conv_stack(g, &m.bu_block[i - 1], &cat)
        })?);
    }
    (0..n)
        .map(|i| {
            let x = match m.ac.get(i) {
                Some(f) => g.scoped(&format!("ac.{i}"), |g| {
                    ac_fusion(
                        g,
                        f,
                        &p[i],
                        (i > 0).then(|| p[i - 1].as_str()),
                        p.get(i + 1).map(String::as_str),
                    )
                })?,
                None => p[i].clone(),
            };
            cba(g, &format!("head_conv.{i}"), &m.head_conv[i], &x)
        })
        .collect()
}

/// [`AcYolo`]: backbone then neck.
pub fn ac_yolo(g: &mut Graph, m: &AcYolo, x: &str) -> R<Vec<String>> {
    let feats = g.scoped("backbone", |g| cspdarknet(g, &m.backbone, x))?;
    g.scoped("neck", |g| panet(g, &m.neck, &feats))
}

/// [`ElanBackbone`]: the maps at strides 8, 16, 32.
pub fn elan_backbone(g: &mut Graph, m: &ElanBackbone, x: &str) -> R<Vec<String>> {
    let mut x = chain(g, "stem", &m.stem, x)?;
    x = g.scoped("elan1", |g| elan(g, &m.elan1, &x))?;
    let mut outs = vec![];
    for (i, (p, e)) in m.mp.iter().zip(&m.elans).enumerate() {
        let y = g.scoped(&format!("mp.{i}"), |g| mp(g, p, &x))?;
        x = g.scoped(&format!("elans.{i}"), |g| elan(g, e, &y))?;
        outs.push(x.clone());
    }
    Ok(outs)
}

/// [`MobileNet`]: the maps at strides 8, 16, 32.
pub fn mobilenet(g: &mut Graph, m: &MobileNet, x: &str) -> R<Vec<String>> {
    let mut x = cba(g, "stem", &m.stem, x)?;
    let mut outs = vec![];
    for (i, b) in m.blocks.iter().enumerate() {
        x = g.scoped(&format!("blocks.{i}"), |g| inverted_residual(g, b, &x))?;
        if m.taps.contains(&i) {
            outs.push(x.clone());
        }
    }
    Ok(outs)
}

/// [`Yolov7Neck`]: the head inputs, stride 8 first.
pub fn yolov7_neck(g: &mut Graph, m: &Yolov7Neck, feats: &[String]) -> R<Vec<String>> {
    let top = g.scoped("sppcspc", |g| sppcspc(g, &m.sppcspc, &feats[2]))?;
    let mut td = vec![top];
    for (j, i) in [1usize, 0].into_iter().enumerate() {
        let r = cba(g, &format!("td_reduce.{j}"), &m.td_reduce[j], &td[j])?;
        let up = upsample2(g, &r);
        let lat = cba(g, &format!("td_lateral.{j}"), &m.td_lateral[j], &feats[i])?;
        let cat = concat(g, &[&lat, &up]);
        td.push(g.scoped(&format!("td_elan.{j}"), |g| elan(g, &m.td_elan[j], &cat))?);
    }
    let mut p = vec![td[2].clone()];
    for j in 0..2 {
        let down = g.scoped(&format!("bu_mp.{j}"), |g| mp(g, &m.bu_mp[j], &p[j]))?;
        let cat = concat(g, &[&down, &td[1 - j]]);
        p.push(g.scoped(&format!("bu_elan.{j}"), |g| elan(g, &m.bu_elan[j], &cat))?);
    }
    p.iter()
        .zip(&m.rep)
        .enumerate()
        .map(|(i, (x, r))| g.scoped(&format!("rep.{i}"), |g| repconv(g, r, x)))
        .collect()
}

/// [`Yolov7`]: backbone then neck.
pub fn yolov7(g: &mut Graph, m: &Yolov7, x: &str) -> R<Vec<String>> {
    let feats = g.scoped("backbone", |g| match &m.backbone {
        Yolov7Backbone::Elan(b) => elan_backbone(g, b, x),
        Yolov7Backbone::Mobilenet(b) => mobilenet(g, b, x),
    })?;
    g.scoped("neck", |g| yolov7_neck(g, &m.neck, &feats))
}

/// The head's output conv of `level` with IDetect's implicit knowledge folded in:
/// `conv(x + a) * m` is a 1x1 conv with weight `W m` and bias `(b + W a) m` (exact, as a 1x1
/// conv has no padding for the constant offset to reach).
pub fn head_conv(head: &DetectHead, level: usize) -> R<FoldedConv> {
    let mut c = FoldedConv::new(&head.outs[level])?;
    if let Some(im) = head.implicit.get(level) {
        let (a, m) = (host(im.add.val()), host(im.mul.val()));
        let [o, i, kh, kw] = c.dims;
        if kh * kw != 1 || a.len() != i || m.len() != o {
            return Err(ExportError::Unsupported(format!(
                "implicit knowledge on a {kh}x{kw} head conv {o}x{i}"
            )));
        }
        let shift: Vec<f32> = (0..o)
            .map(|oc| (0..i).map(|ic| c.weight[oc * i + ic] * a[ic]).sum::<f32>())
            .collect();
        for (b, s) in c.bias.iter_mut().zip(&shift) {
            *b += s;
        }
        c = c.affine(&m, &vec![0.0; o]);
    }
    Ok(c)
}

/// One level's dense rows `[B, A * H * W, 5 + nc]` from its raw map `[B, A * (5 + nc), H, W]`,
/// the arithmetic of [`LevelDecode::cxcywh`] and [`crate::decode_dense::decode_dense`].
pub fn decode_level(
    g: &mut Graph,
    x: &str,
    spec: &HeadSpec,
    level: usize,
    how: LevelDecode,
    hw: [usize; 2],
) -> String {
    let (na, no) = (spec.anchors_per_level(), spec.outputs_per_anchor());
    let [h, w] = hw;
    let stride = spec.strides[level] as f32;
    let shape = g.i64s(
        "shape",
        &[5],
        &[-1, na as i64, no as i64, h as i64, w as i64],
    );
    let r = g.op("Reshape", &[x, &shape], vec![]);
    let t = g.op("Transpose", &[&r], vec![ints("perm", &[0, 1, 3, 4, 2])]);
    let split = g.i64s("split", &[3], &[2, 2, no as i64 - 4]);
    let parts = g.op_n("Split", &[&t, &split], 3, vec![int("axis", 4)]);
    let (txy, twh, tconf) = (&parts[0], &parts[1], &parts[2]);
    // Cell offsets (gx, gy) as [1, 1, H, W, 2].
    let grid: Vec<f32> = (0..h * w)
        .flat_map(|c| [(c % w) as f32, (c / w) as f32])
        .collect();
    let grid = g.f32s("grid", &[1, 1, h, w, 2], &grid);
    let anchors: Vec<f32> = spec.anchors[level].iter().flatten().copied().collect();
    let anchors = g.f32s("anchors", &[1, na, 1, 1, 2], &anchors);
    let sxy = g.op("Sigmoid", &[txy], vec![]);
    // Term for term as the host decode, so the rounding matches too.
    let (scale, off) = match how {
        LevelDecode::Yolov5 => (2.0, 0.5),
        LevelDecode::Darknet { scale_x_y: s } => (s, (s - 1.0) / 2.0),
    };
    let (sc, of, st) = (g.scalar(scale), g.scalar(off), g.scalar(stride));
    let xy = g.op("Mul", &[&sxy, &sc], vec![]);
    let xy = g.op("Sub", &[&xy, &of], vec![]);
    let xy = g.op("Add", &[&xy, &grid], vec![]);
    let xy = g.op("Mul", &[&xy, &st], vec![]);
    let wh = match how {
        LevelDecode::Yolov5 => {
            let s = g.op("Sigmoid", &[twh], vec![]);
            let two = g.scalar(2.0);
            let s2 = g.op("Mul", &[&s, &two], vec![]);
            g.op("Mul", &[&s2, &s2], vec![])
        }
        LevelDecode::Darknet { .. } => {
            // decode.rs clamps the exponent at 20 (a huge but finite box).
            let cap = g.scalar(20.0);
            let t = g.op("Min", &[twh, &cap], vec![]);
            g.op("Exp", &[&t], vec![])
        }
    };
    let wh = g.op("Mul", &[&wh, &anchors], vec![]);
    let conf = g.op("Sigmoid", &[tconf], vec![]);
    let cat = g.op("Concat", &[&xy, &wh, &conf], vec![int("axis", 4)]);
    let rows = g.i64s("rows", &[3], &[-1, (na * h * w) as i64, no as i64]);
    g.op("Reshape", &[&cat, &rows], vec![])
}

/// The whole detector: `images` `[B, 3, H, W]` -> `decoded` `[B, N, 5 + nc]`.
pub fn detector(g: &mut Graph, d: &Detector, images: &str, hw: [usize; 2]) -> R<String> {
    let feats = g.scoped("net", |g| match &d.net {
        Net::AcYolo(n) => ac_yolo(g, n, images),
        Net::Yolov7(n) => yolov7(g, n, images),
    })?;
    let spec = d.spec();
    let how = LevelDecode::per_level(&d.config);
    let mut levels = vec![];
    for (i, f) in feats.iter().enumerate() {
        let s = spec.strides[i];
        let y = g.scoped(&format!("head.outs.{i}"), |g| {
            head_conv(&d.head, i).map(|c| c.emit(g, f))
        })?;
        levels.push(g.scoped(&format!("decode.{i}"), |g| {
            decode_level(g, &y, &spec, i, how[i], [hw[0] / s, hw[1] / s])
        }));
    }
    let refs: Vec<&str> = levels.iter().map(String::as_str).collect();
    Ok(g.op("Concat", &refs, vec![int("axis", 1)]))
}
