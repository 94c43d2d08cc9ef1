//! darknet `.weights` import (issue 12): the layer table against our yolov4, round trips of a
//! tiny yolov4 of our own through our writer and reader, the `yolov4.conv.137` cut, AC-YOLO's
//! shared backbone, the class count read from the size, and truncated or garbled files.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use burn::prelude::*;
use citrus_model::nn::conv::ConvBnActConfig;
use citrus_model::weights::darknet::{self, Layer, layers};
use citrus_model::weights::{self, NamedTensor, OnMismatch, WeightsError};
use citrus_model::{Detector, ModelConfig};

/// SplitMix64: a tiny seeded generator.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    /// Uniform in `lo..hi`.
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next() >> 40) as f32 / (1u64 << 24) as f32)
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn tiny_cfg() -> ModelConfig {
    ModelConfig::from_file(root().join("tests/fixtures/darknet-yolov4-tiny.toml")).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("citrus-darknet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A net of `cfg` whose every tensor (BN statistics included) is drawn at random, so a
/// mapping that confuses any two tensors changes the outputs.
fn random_net(cfg: &ModelConfig, seed: u64) -> Detector {
    let mut model = Detector::new(cfg, &Default::default());
    let mut rng = Rng(seed);
    let tensors: Vec<NamedTensor> = weights::shapes(&model)
        .into_iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let fan_in: usize = shape.iter().skip(1).product::<usize>().max(1);
            let (lo, hi) = if name.ends_with("running_var") || name.ends_with("gamma") {
                (0.5, 1.5)
            } else if name.ends_with("weight") {
                let s = (3.0 / fan_in as f32).sqrt();
                (-s, s)
            } else {
                (-0.2, 0.2)
            };
            let values = (0..n).map(|_| rng.uniform(lo, hi)).collect();
            NamedTensor {
                name,
                shape,
                values,
            }
        })
        .collect();
    let report = weights::apply(&mut model, tensors, OnMismatch::Fail).unwrap();
    assert!(report.missing.is_empty() && report.unknown.is_empty());
    model
}

fn input(seed: u64, side: usize) -> Tensor<4> {
    let mut rng = Rng(seed);
    let v: Vec<f32> = (0..3 * side * side)
        .map(|_| rng.uniform(0.0, 1.0))
        .collect();
    Tensor::from_data(TensorData::new(v, [1, 3, side, side]), &Default::default())
}

fn max_abs_diff(a: &Detector, b: &Detector, x: Tensor<4>) -> f32 {
    a.forward(x.clone())
        .into_iter()
        .zip(b.forward(x))
        .map(|(p, q)| (p - q).abs().max().into_scalar::<f32>())
        .fold(0.0, f32::max)
}

fn by_name(model: &Detector) -> HashMap<String, NamedTensor> {
    weights::tensors_of(model)
        .unwrap()
        .into_iter()
        .map(|t| (t.name.clone(), t))
        .collect()
}

/// The table for `configs/yolov4.toml` at darknet's 80 classes is yolov4.cfg: 162 layers, the
/// convs at the indices darknet gives them, and every conv tensor of our yolov4 covered
/// exactly once with its shape (64,363,101 trainable parameters).
#[test]
fn yolov4_layer_table_covers_every_tensor_once() {
    let mut cfg = ModelConfig::from_file(root().join("../../configs/yolov4.toml")).unwrap();
    cfg.num_classes = 80;
    let all = layers::layers(&cfg);
    assert_eq!(all.len(), 162);
    let convs = layers::convs(&cfg);
    assert_eq!(convs.len(), 110);
    let at: HashMap<usize, &str> = convs.iter().map(|c| (c.index, c.path.as_str())).collect();
    for (index, path) in [
        (0, "net.AcYolo.backbone.stem"),
        (1, "net.AcYolo.backbone.stages.0.down"),
        (2, "net.AcYolo.backbone.stages.0.split_short"),
        (4, "net.AcYolo.backbone.stages.0.split_main"),
        (10, "net.AcYolo.backbone.stages.0.fuse"),
        (85, "net.AcYolo.backbone.stages.3.fuse"),
        (104, "net.AcYolo.backbone.stages.4.fuse"),
        (105, "net.AcYolo.neck.spp.pre.0"),
        (114, "net.AcYolo.neck.spp.post.0"),
        (117, "net.AcYolo.neck.td_reduce.0"),
        (120, "net.AcYolo.neck.td_lateral.0"),
        (136, "net.AcYolo.neck.td_block.1.convs.4"),
        (137, "net.AcYolo.neck.head_conv.0"),
        (138, "head.outs.0"),
        (141, "net.AcYolo.neck.bu_down.0"),
        (149, "head.outs.1"),
        (152, "net.AcYolo.neck.bu_down.1"),
        (160, "head.outs.2"),
    ] {
        assert_eq!(at.get(&index).copied(), Some(path), "darknet layer {index}");
    }
    assert_eq!(all[113], Layer::Route(vec![112, 110, 108, 107]));
    assert_eq!(all[9], Layer::Route(vec![8, 2]));
    assert_eq!(all[153], Layer::Route(vec![152, 116]));
    assert!(matches!(all[139], Layer::Yolo(0)) && matches!(all[161], Layer::Yolo(2)));
    assert_eq!(layers::partial_cut(&cfg), 137);
    let trainable: usize = convs.iter().map(|c| c.trainable()).sum();
    assert_eq!(trainable, 64_363_101);
    // The sizes of the released yolov4.weights and yolov4.conv.137 files, byte for byte.
    let sizes = darknet::file_sizes(&cfg);
    assert_eq!(sizes.full, 20 + 4 * (trainable + bn_stats(&convs)));
    assert_eq!(sizes.full, 257_717_640);
    assert_eq!(sizes.partial, 170_038_676);

    // Against the network itself (~64M parameters: a few seconds in release).
    let model = Detector::new(&cfg, &Default::default());
    let ours: HashMap<String, Vec<usize>> = weights::shapes(&model).into_iter().collect();
    let mut covered = HashSet::new();
    for c in &convs {
        let k = [c.filters, c.in_channels, c.size, c.size];
        let expect: Vec<(String, Vec<usize>)> = if c.batch_normalize {
            let v = |s: &str| (format!("{}.{s}", c.path), vec![c.filters]);
            vec![
                v("bn.beta"),
                v("bn.gamma"),
                v("bn.running_mean"),
                v("bn.running_var"),
                (format!("{}.conv.weight", c.path), k.to_vec()),
            ]
        } else {
            vec![
                (format!("{}.bias", c.path), vec![c.filters]),
                (format!("{}.weight", c.path), k.to_vec()),
            ]
        };
        for (name, shape) in expect {
            assert_eq!(
                ours.get(&name),
                Some(&shape),
                "{name} (darknet layer {})",
                c.index
            );
            assert!(covered.insert(name.clone()), "{name} mapped twice");
        }
    }
    let left: Vec<&String> = ours.keys().filter(|k| !covered.contains(*k)).collect();
    assert!(left.is_empty(), "tensors no darknet layer maps: {left:?}");
}

/// Rolling mean and variance: two per BN channel, in the file but not trained.
fn bn_stats(convs: &[layers::ConvLayer]) -> usize {
    convs
        .iter()
        .filter(|c| c.batch_normalize)
        .map(|c| 2 * c.filters)
        .sum()
}

/// The epsilon the variance shift assumes is the one our BatchNorm uses.
#[test]
fn bn_epsilon_is_the_networks() {
    let c = ConvBnActConfig::new(4, 8).init(&Default::default());
    assert_eq!(c.bn.epsilon, darknet::OUR_BN_EPS);
    let v = 0.25f32;
    let back = darknet::variance_to_darknet(darknet::variance_to_ours(v));
    assert!((back - v).abs() <= f32::EPSILON * v);
    // Our normalization with the shifted variance is darknet's with its own epsilon.
    let ours = (darknet::variance_to_ours(v) as f64 + darknet::OUR_BN_EPS).sqrt();
    let theirs = (v as f64 + darknet::DARKNET_BN_EPS).sqrt();
    assert!((ours - theirs).abs() < 1e-7, "{ours} vs {theirs}");
}

/// Write a random tiny yolov4 with our writer, read it into a fresh net: the same tensors
/// (the variance through darknet's epsilon and back to within an ulp) and the same outputs.
#[test]
fn round_trip_gives_identical_outputs() {
    let cfg = tiny_cfg();
    let a = random_net(&cfg, 1);
    let path = tmp("round-trip.weights");
    darknet::write(&a, &path).unwrap();
    let sizes = darknet::file_sizes(&cfg);
    assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, sizes.full);
    let mut b = Detector::new(&cfg, &Default::default());
    assert!(
        max_abs_diff(&a, &b, input(7, 64)) > 1e-2,
        "fresh net already agrees"
    );
    let tensors = darknet::read(&path, &cfg).unwrap();
    let report = weights::apply(&mut b, tensors, OnMismatch::Fail).unwrap();
    assert!(report.missing.is_empty(), "{:?}", report.missing);
    assert!(report.unknown.is_empty() && report.skipped.is_empty());
    let (ta, tb) = (by_name(&a), by_name(&b));
    assert_eq!(report.loaded.len(), ta.len());
    for (name, t) in &ta {
        let u = &tb[name];
        assert_eq!(t.shape, u.shape, "{name}");
        for (x, y) in t.values.iter().zip(&u.values) {
            if name.ends_with("running_var") {
                assert!(
                    (x - y).abs() <= 2.0 * f32::EPSILON * x.abs(),
                    "{name}: {x} vs {y}"
                );
            } else {
                assert_eq!(x.to_bits(), y.to_bits(), "{name}");
            }
        }
    }
    let d = max_abs_diff(&a, &b, input(7, 64));
    assert!(d < 1e-5, "outputs differ by {d}");
    // Writing the imported net again gives the same file but for variance rounding.
    let again = darknet::to_bytes(&b).unwrap();
    assert_eq!(again.len(), sizes.full);
}

/// A file cut exactly at the `yolov4.conv.137` boundary loads the backbone, SPP and the
/// top-down path; the head convs and the bottom-up path are missing.
#[test]
fn conv137_cut_loads_what_it_has() {
    let cfg = tiny_cfg();
    let a = random_net(&cfg, 2);
    let bytes = darknet::to_bytes(&a).unwrap();
    let sizes = darknet::file_sizes(&cfg);
    let path = tmp("tiny.conv.cut");
    std::fs::write(&path, &bytes[..sizes.partial]).unwrap();
    let mut b = Detector::new(&cfg, &Default::default());
    let report = weights::apply(
        &mut b,
        darknet::read(&path, &cfg).unwrap(),
        OnMismatch::Fail,
    )
    .unwrap();
    assert!(report.unknown.is_empty());
    let after: HashSet<String> = layers::convs(&cfg)
        .iter()
        .filter(|c| c.index >= sizes.cut)
        .map(|c| c.path.clone())
        .collect();
    assert!(after.iter().any(|p| p.ends_with("head_conv.0")));
    assert!(!report.missing.is_empty());
    for m in &report.missing {
        let module = m.rsplit_once('.').unwrap().0;
        let module = module
            .strip_suffix(".bn")
            .or(module.strip_suffix(".conv"))
            .unwrap_or(module);
        assert!(after.contains(module), "{m} missing but before the cut");
    }
    let (ta, tb) = (by_name(&a), by_name(&b));
    for name in &report.loaded {
        if !name.ends_with("running_var") {
            assert_eq!(ta[name].values, tb[name].values, "{name}");
        }
    }
}

/// AC-YOLO (levels 2-4, AC, CBAM, 3-conv blocks) takes the stem and CSP stages 1-4 from a
/// yolov4 file of its width; darknet's other layers come back as unknown `darknet.<index>`.
#[test]
fn ac_yolo_takes_the_shared_backbone_stages() {
    let tiny = tiny_cfg();
    let a = random_net(&tiny, 3);
    let path = tmp("for-ac-yolo.weights");
    darknet::write(&a, &path).unwrap();
    let text = std::fs::read_to_string(root().join("../../configs/ac-yolo-n.toml"))
        .unwrap()
        .replace("width = 0.25", "width = 0.0625")
        .replace("depth = 0.33", "depth = 0.01")
        .replace("num_classes = 1", "num_classes = 2");
    let cfg = ModelConfig::from_toml(&text).unwrap();
    let mut b = Detector::new(&cfg, &Default::default());
    let tensors = darknet::read(&path, &cfg).unwrap();
    let report = weights::apply(&mut b, tensors, OnMismatch::Fail).unwrap();
    let bb = "net.AcYolo.backbone.";
    assert!(
        report.loaded.iter().all(|n| n.starts_with(bb)),
        "{:?}",
        report.loaded
    );
    let backbone = weights::shapes(&b)
        .into_iter()
        .filter(|(n, _)| n.starts_with(bb))
        .count();
    assert_eq!(
        report.loaded.len(),
        backbone,
        "every backbone tensor loaded"
    );
    assert!(report.unknown.iter().all(|n| n.starts_with("darknet.")));
    let index = |path: &str| {
        let c = layers::convs(&tiny)
            .into_iter()
            .find(|c| c.path.ends_with(path));
        format!("darknet.{}", c.unwrap().index)
    };
    assert!(report.unknown.contains(&index("spp.pre.0")));
    assert!(report.unknown.contains(&index("stages.4.down")), "stage 5");
    assert!(report.unknown.contains(&index("head.outs.2")));
    let unshared = layers::convs(&tiny)
        .iter()
        .filter(|c| !layers::shared(&cfg, c))
        .count();
    assert_eq!(
        report.unknown.len(),
        unshared,
        "one unknown per darknet layer"
    );
    // The conv.137 cut holds every stage too.
    let cut = tmp("for-ac-yolo.conv.cut");
    let sizes = darknet::file_sizes(&tiny);
    std::fs::write(&cut, &std::fs::read(&path).unwrap()[..sizes.partial]).unwrap();
    let mut c = Detector::new(&cfg, &Default::default());
    let r = weights::apply(&mut c, darknet::read(&cut, &cfg).unwrap(), OnMismatch::Fail).unwrap();
    assert_eq!(r.loaded, report.loaded);
    let (ta, tb) = (by_name(&a), by_name(&b));
    for name in report.loaded.iter().filter(|n| !n.ends_with("running_var")) {
        assert_eq!(ta[name].values, tb[name].values, "{name}");
    }
}

/// yolov4.weights has 80 classes; read with a config of another class count, the output
/// convs carry the file's shape, so `apply` skips (fine-tuning) or refuses them.
#[test]
fn class_count_comes_from_the_file_size() {
    let tiny = tiny_cfg();
    let path = tmp("two-classes.weights");
    darknet::write(&random_net(&tiny, 4), &path).unwrap();
    let mut cfg = tiny.clone();
    cfg.num_classes = 5;
    let tensors = darknet::read(&path, &cfg).unwrap();
    let out0 = tensors
        .iter()
        .find(|t| t.name == "head.outs.0.weight")
        .unwrap();
    assert_eq!(out0.shape[0], 3 * (5 + 2));
    let mut b = Detector::new(&cfg, &Default::default());
    let e = weights::apply(&mut b, tensors.clone(), OnMismatch::Fail).unwrap_err();
    assert!(e.to_string().contains("head.outs.0"), "{e}");
    let report = weights::apply(&mut b, tensors, OnMismatch::Skip).unwrap();
    assert_eq!(report.skipped.len(), 6, "{:?}", report.skipped);
    assert!(
        report
            .skipped
            .iter()
            .all(|s| s.name.starts_with("head.outs."))
    );
}

/// The older header with a 32-bit `seen` (version 0.1) reads the same tensors.
#[test]
fn u32_seen_header_reads_the_same() {
    let cfg = tiny_cfg();
    let bytes = darknet::to_bytes(&random_net(&cfg, 5)).unwrap();
    let mut old = Vec::new();
    for v in [0i32, 1, 0, 1234] {
        old.extend_from_slice(&v.to_le_bytes());
    }
    old.extend_from_slice(&bytes[20..]);
    let p = Path::new("old.weights");
    let h = darknet::parse_header(p, &old).unwrap();
    assert_eq!((h.len, h.seen), (16, 1234));
    assert_eq!(
        darknet::parse(p, &cfg, &old).unwrap(),
        darknet::parse(p, &cfg, &bytes).unwrap()
    );
}

fn read_err(path: &Path, bytes: &[u8], cfg: &ModelConfig, what: &str) -> String {
    std::fs::write(path, bytes).unwrap();
    let r = std::panic::catch_unwind(|| darknet::read(path, cfg));
    let r = r.unwrap_or_else(|_| panic!("the reader panicked on {what}"));
    let e = r.expect_err(what).to_string();
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        e.contains(&name),
        "{what}: error does not name the file: {e}"
    );
    assert!(e.len() < 1000, "{what}: {e}");
    e
}

/// Truncated, oversized and garbled files: errors naming the file and the byte offset (and
/// the layer where there is one), never a panic.
#[test]
fn truncated_and_garbled_files_are_errors() {
    let cfg = tiny_cfg();
    let good = darknet::to_bytes(&random_net(&cfg, 6)).unwrap();
    let sizes = darknet::file_sizes(&cfg);
    let path = tmp("bad.weights");
    let convs = layers::convs(&cfg);
    let c0 = &convs[0];
    // (cut length, what the message says)
    let cases: Vec<(usize, &str)> = vec![
        (0, "too short for a darknet header"),
        (11, "too short for a darknet header"),
        (19, "too short for a darknet header"),
        (
            20,
            "ends at byte 20, inside darknet layer 0 (net.AcYolo.backbone.stem), its biases",
        ),
        (21, "ends at byte 21, inside darknet layer 0"),
        (20 + 4 * (4 * c0.filters + 3), "its weights at bytes"),
        (20 + 4 * c0.values(), "ends at byte"),
        (sizes.partial - 1, "inside darknet layer"),
        (sizes.partial + 4, "inside darknet layer"),
        (sizes.full - 4, "(head.outs.2), its weights"),
    ];
    for (len, want) in cases {
        let e = read_err(&path, &good[..len], &cfg, &format!("a cut at {len}"));
        assert!(e.contains(want), "cut at {len}: {e}");
    }
    let e = read_err(
        &path,
        &good[..20 + 4 * c0.values()],
        &cfg,
        "a cut after layer 0",
    );
    assert!(
        e.contains("after darknet layer 0 (net.AcYolo.backbone.stem)"),
        "{e}"
    );
    let mut long = good.clone();
    long.extend_from_slice(&[0; 8]);
    let e = read_err(&path, &long, &cfg, "8 trailing bytes");
    assert!(e.contains("8 bytes after the last layer"), "{e}");
    long.pop();
    let e = read_err(&path, &long, &cfg, "7 trailing bytes");
    assert!(e.contains("bytes after the last layer"), "{e}");
    // A NaN in layer 1's weights, a negative variance in layer 0, a negative version.
    let w1 = 20 + 4 * c0.values() + 4 * 4 * convs[1].filters + 8;
    let mut bad = good.clone();
    bad[w1..w1 + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = read_err(&path, &bad, &cfg, "a NaN");
    assert!(
        e.contains(&format!("byte {w1}: NaN in darknet layer 1")) && e.contains("its weights"),
        "{e}"
    );
    let v0 = 20 + 4 * 3 * c0.filters + 4;
    let mut bad = good.clone();
    bad[v0..v0 + 4].copy_from_slice(&(-1.0f32).to_le_bytes());
    let e = read_err(&path, &bad, &cfg, "a negative variance");
    assert!(
        e.contains(&format!(
            "byte {v0}: negative variance -1 in darknet layer 0"
        )),
        "{e}"
    );
    let mut bad = good.clone();
    bad[0..4].copy_from_slice(&(-3i32).to_le_bytes());
    let e = read_err(&path, &bad, &cfg, "a negative version");
    assert!(e.contains("not a darknet .weights file"), "{e}");
    // Not a file; no file; a config of another family.
    let dir = tmp("a-directory.weights");
    std::fs::create_dir_all(&dir).unwrap();
    let e = darknet::read(&dir, &cfg).unwrap_err().to_string();
    assert!(e.contains("a-directory.weights"), "{e}");
    let e = darknet::read(&tmp("absent.weights"), &cfg).unwrap_err();
    assert!(matches!(e, WeightsError::Io { .. }) && e.to_string().contains("absent.weights"));
    let v7 = ModelConfig::from_file(root().join("../../configs/yolov7.toml")).unwrap();
    std::fs::write(&path, &good).unwrap();
    let e = darknet::read(&path, &v7).unwrap_err().to_string();
    assert!(e.contains("ac-yolo family"), "{e}");
    assert!(darknet::to_bytes(&Detector::new(&v7, &Default::default())).is_err());

    // Seeded mutations: cuts anywhere and overwritten bytes. Never a panic; a cut file is
    // always an error (a cut is never at the conv.137 boundary or the end here).
    let mut rng = Rng(42);
    for _ in 0..150 {
        let len = rng.below(good.len());
        if len == sizes.partial {
            continue;
        }
        read_err(&path, &good[..len], &cfg, &format!("a cut at {len}"));
    }
    for _ in 0..60 {
        let mut bad = good.clone();
        for _ in 0..1 + rng.below(8) {
            let at = rng.below(bad.len());
            bad[at] = rng.next() as u8;
        }
        std::fs::write(&path, &bad).unwrap();
        let r = std::panic::catch_unwind(|| darknet::read(&path, &cfg));
        if let Err(e) = r.expect("the reader panicked on overwritten bytes") {
            assert!(e.to_string().contains("bad.weights"), "{e}");
        }
    }
}
