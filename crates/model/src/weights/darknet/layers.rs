//! darknet's layer list of a YOLOv4-family config, built explicitly from the structure of
//! darknet's `cfg/yolov4.cfg` (not from the order in which our modules are visited): every
//! layer with its darknet index, and for each `[convolutional]` layer our module path.
//!
//! For `configs/yolov4.toml` this is yolov4.cfg layer for layer (162 layers, 110 convs):
//! layer 0 the stem, 1-104 the five CSP stages, 105-116 SPP, 117-136 the top-down PANet path
//! (the end of `yolov4.conv.137`), then per level the head conv, the output conv and `[yolo]`,
//! with the bottom-up path between them. Other widths and depths give the same structure with
//! their channel and block counts (so a tiny net of our own can round-trip through darknet's
//! format); [`cfg_text`](crate::weights::darknet::layers::cfg_text) writes the matching darknet `.cfg`.

use crate::ac_yolo::cspdarknet::{BLOCKS, CspDarknet, STEM, WIDTHS};
use crate::ac_yolo::panet::Panet;
use crate::config::{Family, ModelConfig};
use crate::nn::act::ActKind;
use crate::nn::head::ANCHORS_PER_LEVEL;
use crate::nn::spp::SPP_KERNELS;

/// One `[convolutional]` layer and where it lives in our network.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvLayer {
    /// darknet's layer index (the position in the `.cfg`, every layer kind counted).
    pub index: usize,
    /// Our module path of the conv block (`net.AcYolo.backbone.stem`, `head.outs.0`).
    pub path: String,
    /// Input channels.
    pub in_channels: usize,
    /// Output channels (darknet's `filters`).
    pub filters: usize,
    /// Square kernel side.
    pub size: usize,
    /// Stride.
    pub stride: usize,
    /// With `batch_normalize=1` (a [`crate::nn::conv::ConvBnAct`]); without, a plain conv with
    /// a bias (the detection outputs).
    pub batch_normalize: bool,
    /// Activation after BN (`None`: darknet's `linear`).
    pub act: Option<ActKind>,
    /// The SPP conv reading darknet's `[pool13; pool9; pool5; x]` concatenation, which ours
    /// concatenates as `[x; pool5; pool9; pool13]`: its input channels are permuted on import.
    pub after_spp: bool,
}

impl ConvLayer {
    /// f32 values this layer takes in a `.weights` file.
    pub fn values(&self) -> usize {
        let per_channel = if self.batch_normalize { 4 } else { 1 };
        self.filters * (per_channel + self.in_channels * self.size * self.size)
    }

    /// The trainable parameters (weights, BN gamma and beta, or bias), as darknet counts them.
    pub fn trainable(&self) -> usize {
        let per_channel = if self.batch_normalize { 2 } else { 1 };
        self.filters * (per_channel + self.in_channels * self.size * self.size)
    }
}

/// One darknet layer.
#[derive(Debug, Clone, PartialEq)]
pub enum Layer {
    /// `[convolutional]`.
    Conv(ConvLayer),
    /// `[route] layers = ...`: absolute indices of the concatenated layers, in order.
    Route(Vec<usize>),
    /// `[shortcut] from = ...`: absolute index added to the previous layer's output.
    Shortcut(usize),
    /// `[maxpool]` with stride 1 and this size.
    MaxPool(usize),
    /// `[upsample] stride=2`.
    Upsample,
    /// `[yolo]` of a detection level (index into the config's levels, lowest first).
    Yolo(usize),
}

/// Why a config has no darknet layout.
pub fn layout_error(cfg: &ModelConfig) -> Option<String> {
    if cfg.family != Family::AcYolo {
        return Some(format!(
            "darknet weights map onto the ac-yolo family (CSPDarknet), not {:?}",
            cfg.family
        ));
    }
    None
}

/// True when the config's neck and head are yolov4.cfg's (SPP, PANet with 5-conv blocks at
/// levels 3-5, no AC network, no CBAM): then every darknet layer has a place in our network;
/// otherwise only the backbone's stem and stages are shared.
pub fn is_yolov4_layout(cfg: &ModelConfig) -> bool {
    cfg.family == Family::AcYolo
        && cfg.levels == [3, 4, 5]
        && cfg.head_convs == 5
        && !cfg.ac
        && !cfg.cbam
}

/// The yolov4.cfg-structured twin of `cfg`: its width, depth, activations, classes, anchors
/// and decoding with yolov4's levels and neck. A darknet file is laid out by the twin; a
/// config that is not yolov4-shaped (AC-YOLO) shares the twin's backbone stages.
pub fn twin(cfg: &ModelConfig) -> ModelConfig {
    let mut t = cfg.clone();
    if !is_yolov4_layout(cfg) {
        t.levels = vec![3, 4, 5];
        t.head_convs = 5;
        t.ac = false;
        t.cbam = false;
        t.act = ActKind::Leaky;
        if t.anchors.len() != 3 {
            t.anchors = vec![[[1.0, 1.0]; 3]; 3];
        }
        t.scale_x_y.clear();
    }
    t
}

struct Builder {
    layers: Vec<Layer>,
}

impl Builder {
    fn next(&self) -> usize {
        self.layers.len()
    }

    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        path: String,
        in_channels: usize,
        filters: usize,
        size: usize,
        stride: usize,
        act: ActKind,
    ) -> usize {
        let index = self.next();
        self.layers.push(Layer::Conv(ConvLayer {
            index,
            path,
            in_channels,
            filters,
            size,
            stride,
            batch_normalize: true,
            act: Some(act),
            after_spp: false,
        }));
        index
    }

    fn push(&mut self, l: Layer) -> usize {
        self.layers.push(l);
        self.next() - 1
    }

    /// A PANet block of `n` alternating 1x1 (to `c`) and 3x3 (to `2c`) convs.
    fn stack(&mut self, path: &str, c_in: usize, c: usize, n: usize, act: ActKind) -> usize {
        let mut i = c_in;
        let mut last = 0;
        for k in 0..n {
            let (size, o) = if k % 2 == 0 { (1, c) } else { (3, 2 * c) };
            last = self.conv(format!("{path}.convs.{k}"), i, o, size, 1, act);
            i = o;
        }
        last
    }
}

/// darknet's layers for the yolov4-structured [`twin`] of `cfg`, in `.cfg` order.
pub fn layers(cfg: &ModelConfig) -> Vec<Layer> {
    let cfg = &twin(cfg);
    let mut b = Builder { layers: vec![] };
    let bb = "net.AcYolo.backbone";
    let nk = "net.AcYolo.neck";
    let act = cfg.backbone_act;
    b.conv(format!("{bb}.stem"), 3, cfg.ch(STEM), 3, 1, act);
    // The five CSP stages (yolov4.cfg layers 1-104): down, the shortcut path's 1x1, a route
    // back to the down conv, the main path's 1x1, the residual units, the transition 1x1,
    // the route [transition; shortcut path] (our `cat([main, short])`), the fusing 1x1.
    let mut c_in = cfg.ch(STEM);
    let mut stage_out = vec![];
    for (i, (&width, &blocks)) in WIDTHS.iter().zip(&BLOCKS).enumerate() {
        let p = format!("{bb}.stages.{i}");
        let c = cfg.ch(width);
        let part = if i == 0 { c } else { c / 2 };
        let hidden = if i == 0 { c / 2 } else { part };
        let down = b.conv(format!("{p}.down"), c_in, c, 3, 2, act);
        let short = b.conv(format!("{p}.split_short"), c, part, 1, 1, act);
        b.push(Layer::Route(vec![down]));
        let mut x = b.conv(format!("{p}.split_main"), c, part, 1, 1, act);
        for u in 0..cfg.n(blocks) {
            b.conv(format!("{p}.blocks.{u}.cv1"), part, hidden, 1, 1, act);
            b.conv(format!("{p}.blocks.{u}.cv2"), hidden, part, 3, 1, act);
            x = b.push(Layer::Shortcut(x));
        }
        let post = b.conv(format!("{p}.post"), part, part, 1, 1, act);
        b.push(Layer::Route(vec![post, short]));
        stage_out.push(b.conv(format!("{p}.fuse"), 2 * part, c, 1, 1, act));
        c_in = c;
    }
    debug_assert_eq!(c_in, CspDarknet::channels(cfg, 5));
    // SPP (105-116): darknet routes [pool13; pool9; pool5; x], ours [x; pool5; pool9; pool13].
    let act = cfg.act;
    let w = |l| Panet::width(cfg, l);
    let (w3, w4, w5) = (w(3), w(4), w(5));
    b.conv(format!("{nk}.spp.pre.0"), c_in, w5, 1, 1, act);
    b.conv(format!("{nk}.spp.pre.1"), w5, 2 * w5, 3, 1, act);
    let x = b.conv(format!("{nk}.spp.pre.2"), 2 * w5, w5, 1, 1, act);
    let mut pools = vec![];
    for (k, &size) in SPP_KERNELS.iter().enumerate() {
        if k > 0 {
            b.push(Layer::Route(vec![x]));
        }
        pools.push(b.push(Layer::MaxPool(size)));
    }
    pools.reverse();
    pools.push(x);
    b.push(Layer::Route(pools));
    let post0 = b.conv(format!("{nk}.spp.post.0"), 4 * w5, w5, 1, 1, act);
    if let Some(Layer::Conv(c)) = b.layers.get_mut(post0) {
        c.after_spp = true;
    }
    b.conv(format!("{nk}.spp.post.1"), w5, 2 * w5, 3, 1, act);
    let spp_out = b.conv(format!("{nk}.spp.post.2"), 2 * w5, w5, 1, 1, act);
    // Top-down (117-136): reduce + upsample, route to the backbone stage, lateral 1x1, route
    // [lateral; upsampled] (our `cat([lat, up])`), the 5-conv block.
    let mut td = vec![spp_out];
    for (j, level) in [4, 3].into_iter().enumerate() {
        let (wl, wa, bc) = (w(level), w(level + 1), CspDarknet::channels(cfg, level));
        b.conv(format!("{nk}.td_reduce.{j}"), wa, wl, 1, 1, act);
        let up = b.push(Layer::Upsample);
        b.push(Layer::Route(vec![stage_out[level - 1]]));
        let lat = b.conv(format!("{nk}.td_lateral.{j}"), bc, wl, 1, 1, act);
        b.push(Layer::Route(vec![lat, up]));
        td.push(b.stack(&format!("{nk}.td_block.{j}"), 2 * wl, wl, 5, act));
    }
    // Detection levels lowest first (137-161): head conv, output conv, [yolo]; between them
    // the bottom-up path: route back to the level's block, stride-2 conv, route
    // [down; top-down map] (our `cat([down, td])`), the 5-conv block.
    let no = ANCHORS_PER_LEVEL * cfg.outputs_per_anchor();
    let widths = [w3, w4, w5];
    let mut p = td[2];
    for lvl in 0..3 {
        if lvl > 0 {
            b.push(Layer::Route(vec![p]));
            let i = lvl - 1;
            let down = b.conv(
                format!("{nk}.bu_down.{i}"),
                widths[i],
                widths[lvl],
                3,
                2,
                act,
            );
            b.push(Layer::Route(vec![down, td[2 - lvl]]));
            p = b.stack(
                &format!("{nk}.bu_block.{i}"),
                2 * widths[lvl],
                widths[lvl],
                5,
                act,
            );
        }
        let wl = widths[lvl];
        b.conv(format!("{nk}.head_conv.{lvl}"), wl, 2 * wl, 3, 1, act);
        let index = b.next();
        b.layers.push(Layer::Conv(ConvLayer {
            index,
            path: format!("head.outs.{lvl}"),
            in_channels: 2 * wl,
            filters: no,
            size: 1,
            stride: 1,
            batch_normalize: false,
            act: None,
            after_spp: false,
        }));
        b.push(Layer::Yolo(lvl));
    }
    b.layers
}

/// The conv layers of [`layers`], in file order.
pub fn convs(cfg: &ModelConfig) -> Vec<ConvLayer> {
    layers(cfg)
        .into_iter()
        .filter_map(|l| match l {
            Layer::Conv(c) => Some(c),
            _ => None,
        })
        .collect()
}

/// darknet's index of the first layer after the `yolov4.conv.137` cut: the first head conv
/// (137 for yolov4; everything before it is the backbone, SPP and the top-down path).
pub fn partial_cut(cfg: &ModelConfig) -> usize {
    convs(cfg)
        .iter()
        .find(|c| c.path.ends_with("head_conv.0"))
        .map_or(0, |c| c.index)
}

/// True when our network built from `cfg` has darknet conv `layer` at its path with its shape:
/// every layer for a yolov4-shaped config; the stem and the stages up to the deepest level
/// otherwise (AC-YOLO shares CSPDarknet's stages 1-4 with yolov4).
pub fn shared(cfg: &ModelConfig, layer: &ConvLayer) -> bool {
    if is_yolov4_layout(cfg) {
        return true;
    }
    let deepest = cfg.levels.last().copied().unwrap_or(0);
    let bb = "net.AcYolo.backbone.";
    match layer.path.strip_prefix(bb) {
        Some("stem") => true,
        Some(rest) => rest
            .strip_prefix("stages.")
            .and_then(|r| r.split('.').next())
            .and_then(|s| s.parse::<usize>().ok())
            .is_some_and(|s| s < deepest),
        None => false,
    }
}

/// darknet's name of an activation, where darknet has it.
pub fn act_name(act: Option<ActKind>) -> Option<&'static str> {
    Some(match act {
        None | Some(ActKind::Identity) => "linear",
        Some(ActKind::Mish) => "mish",
        Some(ActKind::Leaky) => "leaky",
        Some(ActKind::Silu) => "swish",
        Some(ActKind::Relu) => "relu",
        Some(_) => return None,
    })
}

/// darknet's `.cfg` text of `cfg`'s yolov4-structured layout at an `imgsz` input, so darknet
/// (or OpenCV's darknet reader) can run weights written by
/// [`super::write`]. `None` when `cfg` has no darknet form (another family, an
/// activation darknet lacks, or a config that is not yolov4-shaped).
pub fn cfg_text(cfg: &ModelConfig, imgsz: usize) -> Option<String> {
    if layout_error(cfg).is_some() || !is_yolov4_layout(cfg) {
        return None;
    }
    let rel = |from: usize, to: usize| to as i64 - from as i64;
    let mut out = format!(
        "# written by citrus for {}: darknet's yolov4.cfg structure\n[net]\nbatch=1\n\
         subdivisions=1\nwidth={imgsz}\nheight={imgsz}\nchannels=3\n",
        cfg.name
    );
    let anchors: Vec<String> = cfg
        .anchors
        .iter()
        .flatten()
        .map(|a| format!("{},{}", a[0], a[1]))
        .collect();
    let scales = cfg.scale_x_y_per_level();
    for (i, l) in layers(cfg).iter().enumerate() {
        // The comment names our module path of each conv (the layer table, readable).
        let ours = match l {
            Layer::Conv(c) => format!(" {}", c.path),
            _ => String::new(),
        };
        out.push_str(&format!("\n# {i}{ours}\n"));
        match l {
            Layer::Conv(c) => {
                out.push_str("[convolutional]\n");
                if c.batch_normalize {
                    out.push_str("batch_normalize=1\n");
                }
                out.push_str(&format!(
                    "filters={}\nsize={}\nstride={}\npad=1\nactivation={}\n",
                    c.filters,
                    c.size,
                    c.stride,
                    act_name(c.act)?
                ));
            }
            Layer::Route(from) => {
                let v: Vec<String> = from.iter().map(|&f| rel(i, f).to_string()).collect();
                out.push_str(&format!("[route]\nlayers={}\n", v.join(",")));
            }
            Layer::Shortcut(from) => out.push_str(&format!(
                "[shortcut]\nfrom={}\nactivation=linear\n",
                rel(i, *from)
            )),
            Layer::MaxPool(size) => out.push_str(&format!("[maxpool]\nstride=1\nsize={size}\n")),
            Layer::Upsample => out.push_str("[upsample]\nstride=2\n"),
            Layer::Yolo(lvl) => {
                let mask: Vec<String> = (0..ANCHORS_PER_LEVEL)
                    .map(|a| (lvl * ANCHORS_PER_LEVEL + a).to_string())
                    .collect();
                out.push_str(&format!(
                    "[yolo]\nmask={}\nanchors={}\nclasses={}\nnum={}\nscale_x_y={}\n",
                    mask.join(","),
                    anchors.join(","),
                    cfg.num_classes,
                    anchors.len(),
                    scales[*lvl]
                ));
            }
        }
    }
    Some(out)
}
