//! The official YOLOv7 key names (WongKinYiu/yolov7's `Model`: a flat layer list, so every
//! tensor is `model.N.<module>.<param>` with N the layer's row in cfg/training/yolov7.yaml)
//! mapped onto our module paths, and the translations where the official graph differs
//! from ours (deploy graph: fused RepConv and BatchNorm, plain Detect; implicit terms).
//!
//! The numbering is width-independent (channel counts do not change the layer list). It
//! follows our structure row by row, so a depth multiplier that shortens the ELAN chains
//! gives the rows the same yaml with those chains would have; CA-YOLOv7 adds a CoordAtt row
//! after the stride-2 conv of each neck MP-2 (see [`layout`]).

use std::collections::BTreeMap;

use super::SourceTensor;
use crate::config::{Backbone, Family, ModelConfig};
use crate::weights::NamedTensor;

/// BN eps of our ConvBnAct (crates/model/src/nn/conv.rs) and of every BatchNorm2d in the
/// official Model (yolov7's `initialize_weights` sets 1e-3): the two agree, so Conv and
/// RepConv branch statistics are copied as they are.
const CONV_BN_EPS: f32 = 1e-3;
/// BN eps of our RepConv identity branch and CoordAttention BN (burn's default, 1e-5). The
/// official ones run at 1e-3 (set by `initialize_weights`), so their running variance is
/// raised by the difference: `var + 1e-3 == var' + 1e-5` keeps `bn(x)` the same.
const PLAIN_BN_EPS: f32 = 1e-5;

/// What a row of the official layer list is, for the tensors it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    /// `Conv`: `conv.weight` + `bn.*` (or, fused by `Model.fuse()`, `conv.weight` +
    /// `conv.bias`), onto our ConvBnAct.
    Conv,
    /// `SPPCSPC`: seven Convs `cv1`..`cv7`, onto our Sppcspc's fields of the same names.
    Sppcspc,
    /// `RepConv`: `rbr_dense`, `rbr_1x1`, `rbr_identity` (or fused: `rbr_reparam`).
    RepConv,
    /// CoordAtt (Hou et al.'s reference code): `conv1`, `bn1`, `conv_h`, `conv_w`.
    CoordAtt,
    /// `IDetect` (`m`, `ia`, `im`) or `Detect` (`m`), with `anchors`, `anchor_grid`.
    Detect,
}

/// One row of the official layer list that holds tensors.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Row {
    /// N in `model.N.`.
    pub index: usize,
    /// Our module path of the block (`net.Yolov7.neck.rep.0`; `head` for Detect).
    pub ours: String,
    /// What it holds.
    pub kind: Kind,
}

/// The official rows of the network `cfg` describes, or why it has no official naming.
pub(super) fn layout(cfg: &ModelConfig) -> Result<Vec<Row>, String> {
    if cfg.family != Family::Yolov7 {
        return Err(format!(
            "{} is of the AC-YOLO/YOLOv4 family, which has no official PyTorch naming \
             (import darknet weights instead)",
            cfg.name
        ));
    }
    if cfg.backbone == Backbone::Mobilenet {
        return Err(format!(
            "{} has the MobileNet backbone, which has no official PyTorch naming (only \
             yolov7.yaml's E-ELAN backbone has)",
            cfg.name
        ));
    }
    let chain = 2 * cfg.n(2); // our ELAN chain length (yolov7.yaml: 4)
    let mut rows = Vec::new();
    let mut i = 0usize;
    let push = |rows: &mut Vec<Row>, i: &mut usize, ours: String, kind| {
        rows.push(Row {
            index: *i,
            ours,
            kind,
        });
        *i += 1;
    };
    // An ELAN: two 1x1 entry convs, the chain, a Concat row (no tensors), the 1x1 out.
    let elan = |rows: &mut Vec<Row>, i: &mut usize, p: &str| {
        push(rows, i, format!("{p}.cv1"), Kind::Conv);
        push(rows, i, format!("{p}.cv2"), Kind::Conv);
        for k in 0..chain {
            push(rows, i, format!("{p}.chain.{k}"), Kind::Conv);
        }
        *i += 1; // Concat
        push(rows, i, format!("{p}.out"), Kind::Conv);
    };
    // An MP block: MP row, 1x1 after the pool, 1x1 from the input, 3x3 stride 2,
    // (CoordAtt,) Concat.
    let mp = |rows: &mut Vec<Row>, i: &mut usize, p: &str, ca: bool| {
        *i += 1; // MP
        push(rows, i, format!("{p}.pool_conv"), Kind::Conv);
        push(rows, i, format!("{p}.conv1"), Kind::Conv);
        push(rows, i, format!("{p}.conv2"), Kind::Conv);
        if ca {
            push(rows, i, format!("{p}.ca"), Kind::CoordAtt);
        }
        *i += 1; // Concat
    };
    let b = "net.Yolov7.backbone.Elan";
    for k in 0..4 {
        push(&mut rows, &mut i, format!("{b}.stem.{k}"), Kind::Conv);
    }
    elan(&mut rows, &mut i, &format!("{b}.elan1"));
    for s in 0..3 {
        mp(&mut rows, &mut i, &format!("{b}.mp.{s}"), false);
        elan(&mut rows, &mut i, &format!("{b}.elans.{s}"));
    }
    let n = "net.Yolov7.neck";
    push(&mut rows, &mut i, format!("{n}.sppcspc"), Kind::Sppcspc);
    for j in 0..2 {
        push(&mut rows, &mut i, format!("{n}.td_reduce.{j}"), Kind::Conv);
        i += 1; // Upsample
        push(&mut rows, &mut i, format!("{n}.td_lateral.{j}"), Kind::Conv);
        i += 1; // Concat
        elan(&mut rows, &mut i, &format!("{n}.td_elan.{j}"));
    }
    for j in 0..2 {
        mp(
            &mut rows,
            &mut i,
            &format!("{n}.bu_mp.{j}"),
            cfg.coord_attention,
        );
        elan(&mut rows, &mut i, &format!("{n}.bu_elan.{j}"));
    }
    for j in 0..3 {
        push(&mut rows, &mut i, format!("{n}.rep.{j}"), Kind::RepConv);
    }
    push(&mut rows, &mut i, "head".into(), Kind::Detect);
    Ok(rows)
}

/// `(our suffix, official suffix)` of every tensor of a row in the training graph, with
/// whether its BN variance needs the eps shift. `identity`: the RepConv has a BN identity
/// branch (ours has one when in == out).
fn pairs(kind: Kind, levels: usize, implicit: bool) -> Vec<(String, String, bool)> {
    let bn = |ours: &str, theirs: &str, shift: bool| {
        [
            ("gamma", "weight"),
            ("beta", "bias"),
            ("running_mean", "running_mean"),
            ("running_var", "running_var"),
        ]
        .map(|(o, t)| {
            (
                format!("{ours}.{o}"),
                format!("{theirs}.{t}"),
                shift && o == "running_var",
            )
        })
    };
    let conv = |ours: &str, theirs: &str| {
        let mut v = vec![(
            format!("{ours}.conv.weight"),
            format!("{theirs}.conv.weight"),
            false,
        )];
        v.extend(bn(&format!("{ours}.bn"), &format!("{theirs}.bn"), false));
        v
    };
    match kind {
        Kind::Conv => conv("", "")
            .into_iter()
            .map(|(o, t, s)| (o[1..].to_string(), t[1..].to_string(), s))
            .collect(),
        Kind::Sppcspc => (1..=7)
            .flat_map(|k| conv(&format!("cv{k}"), &format!("cv{k}")))
            .collect(),
        Kind::RepConv => {
            let mut v = vec![(
                "dense.conv.weight".into(),
                "rbr_dense.0.weight".into(),
                false,
            )];
            v.extend(bn("dense.bn", "rbr_dense.1", false));
            v.push(("point.conv.weight".into(), "rbr_1x1.0.weight".into(), false));
            v.extend(bn("point.bn", "rbr_1x1.1", false));
            v.extend(bn("identity", "rbr_identity", true));
            v
        }
        Kind::CoordAtt => {
            let mut v = vec![];
            for c in ["conv1", "conv_h", "conv_w"] {
                for p in ["weight", "bias"] {
                    v.push((format!("{c}.{p}"), format!("{c}.{p}"), false));
                }
            }
            v.extend(bn("bn", "bn1", true));
            v
        }
        Kind::Detect => (0..levels)
            .flat_map(|j| {
                let mut v = vec![
                    (format!("outs.{j}.weight"), format!("m.{j}.weight"), false),
                    (format!("outs.{j}.bias"), format!("m.{j}.bias"), false),
                ];
                if implicit {
                    v.push((
                        format!("implicit.{j}.add"),
                        format!("ia.{j}.implicit"),
                        false,
                    ));
                    v.push((
                        format!("implicit.{j}.mul"),
                        format!("im.{j}.implicit"),
                        false,
                    ));
                }
                v
            })
            .collect(),
    }
}

/// Our tensor name -> the official training-graph key it is read from.
pub(super) fn official_names(cfg: &ModelConfig) -> Result<BTreeMap<String, String>, String> {
    let mut out = BTreeMap::new();
    for row in layout(cfg)? {
        for (o, t, _) in pairs(row.kind, cfg.levels.len(), cfg.implicit) {
            out.insert(
                format!("{}.{o}", row.ours),
                format!("model.{}.{t}", row.index),
            );
        }
    }
    Ok(out)
}

/// The state dict being translated: tensors are taken out as they are used, so what is
/// left at the end is what the network does not have.
pub(super) struct Source {
    map: BTreeMap<String, SourceTensor>,
    out: Vec<NamedTensor>,
}

impl Source {
    fn take(&mut self, key: &str) -> Option<SourceTensor> {
        self.map.remove(key)
    }

    fn has(&self, key: &str) -> bool {
        self.map.contains_key(key)
    }

    fn put(&mut self, name: String, t: SourceTensor) {
        self.out.push(NamedTensor {
            name,
            shape: t.shape,
            values: t.values,
        });
    }

    fn put_values(&mut self, name: String, shape: Vec<usize>, values: Vec<f32>) {
        self.put(name, SourceTensor { shape, values });
    }

    /// A BatchNorm computing `x + bias` (mean 0, var 1, gamma `sqrt(1 + eps)`): where the
    /// source folded BN into a conv bias, our BN passes the conv through and adds the bias.
    fn put_bias_bn(&mut self, p: &str, bias: SourceTensor, eps: f32) {
        let c = bias.values.len();
        self.put_values(format!("{p}.gamma"), vec![c], vec![(1.0 + eps).sqrt(); c]);
        self.put(format!("{p}.beta"), bias);
        self.put_values(format!("{p}.running_mean"), vec![c], vec![0.0; c]);
        self.put_values(format!("{p}.running_var"), vec![c], vec![1.0; c]);
    }

    /// A BatchNorm whose output is 0 whatever its input (gamma 0, beta 0).
    fn put_zero_bn(&mut self, p: &str, c: usize) {
        for (k, v) in [
            ("gamma", 0.0),
            ("beta", 0.0),
            ("running_mean", 0.0),
            ("running_var", 1.0),
        ] {
            self.put_values(format!("{p}.{k}"), vec![c], vec![v; c]);
        }
    }

    /// Moves every present pair of `pairs` across, shifting BN variances where asked.
    fn copy(&mut self, ours: &str, theirs: &str, pairs: &[(String, String, bool)]) {
        for (o, t, shift) in pairs {
            if let Some(mut v) = self.take(&format!("{theirs}.{t}")) {
                if *shift {
                    v.values
                        .iter_mut()
                        .for_each(|x| *x += CONV_BN_EPS - PLAIN_BN_EPS);
                }
                self.put(format!("{ours}.{o}"), v);
            }
        }
    }
}

/// Translates an official YOLOv7 state dict (keys without any checkpoint prefix) into our
/// tensors; keys the network has no place for come back under their own names, so
/// [`crate::weights::apply`] lists them as unknown. `Err` is a reason naming the key.
pub(super) fn translate(
    map: BTreeMap<String, SourceTensor>,
    cfg: &ModelConfig,
) -> Result<Vec<NamedTensor>, String> {
    let rows = layout(cfg)?;
    // `Model.fuse()` folds every Conv's BN into a conv bias and IDetect's implicit terms into
    // its convs, but leaves `ia`/`im` in the state dict: a fused Conv says they are folded.
    let fused = map.keys().any(|k| k.ends_with(".conv.bias"));
    let mut src = Source {
        map,
        out: Vec::new(),
    };
    for row in &rows {
        let theirs = format!("model.{}", row.index);
        match row.kind {
            Kind::Conv => conv(&mut src, &row.ours, &theirs),
            Kind::Sppcspc => {
                for k in 1..=7 {
                    conv(
                        &mut src,
                        &format!("{}.cv{k}", row.ours),
                        &format!("{theirs}.cv{k}"),
                    )
                }
            }
            Kind::RepConv => repconv(&mut src, &row.ours, &theirs),
            Kind::CoordAtt => src.copy(&row.ours, &theirs, &pairs(Kind::CoordAtt, 0, false)),
            Kind::Detect => detect(&mut src, cfg, &theirs, fused)?,
        }
    }
    let Source { map, mut out } = src;
    for (name, t) in map {
        out.push(NamedTensor {
            name,
            shape: t.shape,
            values: t.values,
        });
    }
    Ok(out)
}

/// Conv + BN (training and notebook-deploy graphs) or conv + bias (after `Model.fuse()`).
fn conv(src: &mut Source, ours: &str, theirs: &str) {
    let bn_key = format!("{theirs}.bn.weight");
    if !src.has(&bn_key)
        && let Some(bias) = src.take(&format!("{theirs}.conv.bias"))
    {
        src.put_bias_bn(&format!("{ours}.bn"), bias, CONV_BN_EPS);
    }
    src.take(&format!("{theirs}.bn.num_batches_tracked"));
    src.copy(ours, theirs, &pairs(Kind::Conv, 0, false));
}

/// RepConv. Fused (`rbr_reparam`: one 3x3 conv with bias, what `fuse_repvgg_block` leaves):
/// the fused conv goes into our 3x3 branch with a pass-through BN adding its bias, our 1x1
/// branch gets zero weights and our identity branch (if any) a zero BN, so the sum is the
/// fused conv's output. Unfused: branch for branch.
fn repconv(src: &mut Source, ours: &str, theirs: &str) {
    for b in ["rbr_dense.1", "rbr_1x1.1", "rbr_identity"] {
        src.take(&format!("{theirs}.{b}.num_batches_tracked"));
    }
    let Some(w) = src.take(&format!("{theirs}.rbr_reparam.weight")) else {
        src.copy(ours, theirs, &pairs(Kind::RepConv, 0, false));
        return;
    };
    // fuse_repvgg_block leaves `rbr_dense` naming the same fused conv: the same values.
    src.take(&format!("{theirs}.rbr_dense.weight"));
    src.take(&format!("{theirs}.rbr_dense.bias"));
    let (c_out, c_in) = (
        w.shape.first().copied().unwrap_or(0),
        w.shape.get(1).copied().unwrap_or(0),
    );
    src.put(format!("{ours}.dense.conv.weight"), w);
    if let Some(bias) = src.take(&format!("{theirs}.rbr_reparam.bias")) {
        src.put_bias_bn(&format!("{ours}.dense.bn"), bias, CONV_BN_EPS);
    }
    src.put_values(
        format!("{ours}.point.conv.weight"),
        vec![c_out, c_in, 1, 1],
        vec![0.0; c_out * c_in],
    );
    src.put_zero_bn(&format!("{ours}.point.bn"), c_out);
    if c_in == c_out {
        src.put_zero_bn(&format!("{ours}.identity"), c_in);
    }
}

/// IDetect or Detect. Our head has implicit terms or not (`cfg.implicit`); the file may
/// have them unfolded (IDetect), folded (Detect after the reparameterisation notebook, or
/// IDetect after `Model.fuse()`) or not at all. Unfolded into a head without them: folded
/// here as the notebook does (`W' = W * im`, `b' = (b + W . ia) * im`). Folded or absent into
/// a head with them: ImplicitA 0 and ImplicitM 1 (identities).
fn detect(src: &mut Source, cfg: &ModelConfig, theirs: &str, fused: bool) -> Result<(), String> {
    check_anchors(src, cfg, theirs)?;
    for j in 0..cfg.levels.len() {
        let key = |s: &str| format!("{theirs}.{s}");
        let (w_key, ia_key, im_key) = (
            key(&format!("m.{j}.weight")),
            key(&format!("ia.{j}.implicit")),
            key(&format!("im.{j}.implicit")),
        );
        let b_key = key(&format!("m.{j}.bias"));
        let (ia, im) = (src.take(&ia_key), src.take(&im_key));
        let implicit = match (ia, im) {
            (Some(a), Some(m)) if !fused => Some((a, m)),
            (Some(_), None) | (None, Some(_)) if !fused => {
                return Err(format!(
                    "{theirs}: ImplicitA and ImplicitM of level {j} come in pairs"
                ));
            }
            _ => None,
        };
        let (Some(w), Some(b)) = (src.take(&w_key), src.take(&b_key)) else {
            continue; // apply reports the head's tensors as missing
        };
        let c_out = w.shape.first().copied().unwrap_or(0);
        let c_in = w.shape.get(1).copied().unwrap_or(0);
        let (ours_w, ours_b) = (
            format!("head.outs.{j}.weight"),
            format!("head.outs.{j}.bias"),
        );
        match (implicit, cfg.implicit) {
            (Some((a, m)), true) => {
                src.put(ours_w, w);
                src.put(ours_b, b);
                src.put(format!("head.implicit.{j}.add"), a);
                src.put(format!("head.implicit.{j}.mul"), m);
            }
            (Some((a, m)), false) => {
                if w.shape.len() != 4 || w.shape[2..] != [1, 1] {
                    return Err(format!(
                        "{w_key} has shape {:?}, not [out, in, 1, 1]",
                        w.shape
                    ));
                }
                if a.values.len() != c_in || m.values.len() != c_out || b.values.len() != c_out {
                    return Err(format!(
                        "{ia_key} {:?}, {im_key} {:?} and {b_key} {:?} do not fit {w_key} {:?}",
                        a.shape, m.shape, b.shape, w.shape
                    ));
                }
                let mut weight = w.values;
                let mut bias = b.values;
                for o in 0..c_out {
                    let row = &mut weight[o * c_in..(o + 1) * c_in];
                    let dot: f32 = row.iter().zip(&a.values).map(|(w, a)| w * a).sum();
                    bias[o] = (bias[o] + dot) * m.values[o];
                    row.iter_mut().for_each(|w| *w *= m.values[o]);
                }
                src.put_values(ours_w, w.shape, weight);
                src.put_values(ours_b, b.shape, bias);
            }
            (None, with_implicit) => {
                src.put(ours_w, w);
                src.put(ours_b, b);
                if with_implicit {
                    src.put_values(
                        format!("head.implicit.{j}.add"),
                        vec![1, c_in, 1, 1],
                        vec![0.0; c_in],
                    );
                    src.put_values(
                        format!("head.implicit.{j}.mul"),
                        vec![1, c_out, 1, 1],
                        vec![1.0; c_out],
                    );
                }
            }
        }
    }
    Ok(())
}

/// The file's anchors (`anchor_grid` in pixels, else `anchors` in grid units) must be the
/// config's: the weights were trained to them, and our anchors live in the config.
fn check_anchors(src: &mut Source, cfg: &ModelConfig, theirs: &str) -> Result<(), String> {
    let strides = cfg.strides();
    let grid = src.take(&format!("{theirs}.anchor_grid"));
    let units = src.take(&format!("{theirs}.anchors"));
    let (key, pixels) = match (grid, units) {
        (Some(g), _) => (format!("{theirs}.anchor_grid"), g.values),
        (None, Some(u)) => {
            // [nl, na, 2] in units of each level's stride.
            let per_level = u.values.len() / strides.len().max(1);
            let v = u
                .values
                .iter()
                .enumerate()
                .map(|(i, a)| a * strides.get(i / per_level.max(1)).copied().unwrap_or(1) as f32)
                .collect();
            (format!("{theirs}.anchors"), v)
        }
        (None, None) => return Ok(()),
    };
    let want: Vec<f32> = cfg.anchors.iter().flatten().flatten().copied().collect();
    let same = pixels.len() == want.len()
        && pixels
            .iter()
            .zip(&want)
            .all(|(a, b)| (a - b).abs() <= 1e-3 * b.abs().max(1.0));
    if same {
        return Ok(());
    }
    let found: Vec<String> = pixels
        .chunks(2)
        .map(|p| format!("{:?}", p))
        .collect::<Vec<_>>();
    Err(format!(
        "{key} holds the anchors [{}] (pixels, lowest level first) but the config's are \
         {:?}: set the config's anchors to the file's",
        found.join(", "),
        cfg.anchors
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yolov7() -> ModelConfig {
        let text = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/yolov7.toml"),
        )
        .unwrap();
        ModelConfig::from_toml(&text).unwrap()
    }

    #[test]
    fn rows_follow_yolov7_yaml() {
        let rows = layout(&yolov7()).unwrap();
        let at = |i: usize| rows.iter().find(|r| r.index == i).map(|r| r.ours.as_str());
        let b = "net.Yolov7.backbone.Elan";
        assert_eq!(at(0), Some(format!("{b}.stem.0").as_str()));
        assert_eq!(at(11), Some(format!("{b}.elan1.out").as_str()));
        assert_eq!(at(10), None); // Concat
        assert_eq!(at(13), Some(format!("{b}.mp.0.pool_conv").as_str()));
        assert_eq!(at(15), Some(format!("{b}.mp.0.conv2").as_str()));
        assert_eq!(at(50), Some(format!("{b}.elans.2.out").as_str()));
        assert_eq!(at(51), Some("net.Yolov7.neck.sppcspc"));
        assert_eq!(at(54), Some("net.Yolov7.neck.td_lateral.0"));
        assert_eq!(at(63), Some("net.Yolov7.neck.td_elan.0.out"));
        assert_eq!(at(79), Some("net.Yolov7.neck.bu_mp.0.conv2"));
        assert_eq!(at(101), Some("net.Yolov7.neck.bu_elan.1.out"));
        assert_eq!(at(104), Some("net.Yolov7.neck.rep.2"));
        assert_eq!(
            rows.last().map(|r| (r.index, r.kind)),
            Some((105, Kind::Detect))
        );
        let mut cfg = yolov7();
        cfg.coord_attention = true;
        let rows = layout(&cfg).unwrap();
        let ca: Vec<usize> = rows
            .iter()
            .filter(|r| r.kind == Kind::CoordAtt)
            .map(|r| r.index)
            .collect();
        assert_eq!(ca, [80, 94]);
        assert_eq!(rows.last().unwrap().index, 107);
    }

    #[test]
    fn implicit_terms_fold_as_the_notebook_does() {
        let mut cfg = yolov7();
        cfg.implicit = false;
        cfg.levels = vec![3];
        cfg.anchors.truncate(1);
        let t = |shape: Vec<usize>, values: Vec<f32>| SourceTensor { shape, values };
        let mut map = BTreeMap::new();
        // 2 outputs, 3 inputs.
        map.insert(
            "model.105.m.0.weight".into(),
            t(vec![2, 3, 1, 1], vec![1., 2., 3., 4., 5., 6.]),
        );
        map.insert("model.105.m.0.bias".into(), t(vec![2], vec![0.5, -1.0]));
        map.insert(
            "model.105.ia.0.implicit".into(),
            t(vec![1, 3, 1, 1], vec![0.1, 0.2, 0.3]),
        );
        map.insert(
            "model.105.im.0.implicit".into(),
            t(vec![1, 2, 1, 1], vec![2.0, 0.5]),
        );
        let mut src = Source { map, out: vec![] };
        detect(&mut src, &cfg, "model.105", false).unwrap();
        let get = |n: &str| src.out.iter().find(|t| t.name == n).unwrap().values.clone();
        assert_eq!(get("head.outs.0.weight"), [2., 4., 6., 2., 2.5, 3.]);
        // b0 = (0.5 + 0.1 + 0.4 + 0.9) * 2 = 3.8; b1 = (-1 + 0.4 + 1.0 + 1.8) * 0.5 = 1.1.
        let b = get("head.outs.0.bias");
        assert!(
            (b[0] - 3.8).abs() < 1e-5 && (b[1] - 1.1).abs() < 1e-5,
            "{b:?}"
        );
        assert!(src.map.is_empty());
    }

    #[test]
    fn other_anchors_are_refused_with_the_files() {
        let cfg = yolov7();
        let mut map = BTreeMap::new();
        let mut anchors: Vec<f32> = cfg.anchors.iter().flatten().flatten().copied().collect();
        anchors[0] = 10.0;
        map.insert(
            "model.105.anchor_grid".into(),
            SourceTensor {
                shape: vec![3, 1, 3, 1, 1, 2],
                values: anchors,
            },
        );
        let mut src = Source { map, out: vec![] };
        let e = check_anchors(&mut src, &cfg, "model.105").unwrap_err();
        assert!(
            e.contains("[10.0, 16.0]") && e.contains("anchor_grid"),
            "{e}"
        );
        // In grid units: P3's first anchor 12x16 is 1.5x2 at stride 8.
        let mut units: Vec<f32> = vec![];
        for (l, s) in cfg.anchors.iter().zip([8.0f32, 16.0, 32.0]) {
            units.extend(l.iter().flatten().map(|a| a / s));
        }
        src.map.insert(
            "model.105.anchors".into(),
            SourceTensor {
                shape: vec![3, 3, 2],
                values: units,
            },
        );
        check_anchors(&mut src, &cfg, "model.105").unwrap();
    }
}
