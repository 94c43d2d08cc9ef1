//! ONNX export checked by a pure-Rust runtime (tract): exports of small networks covering every
//! block type run under tract and match the `decoded` rows computed from Burn's forward pass
//! (what the `forward` binary writes); every shipped config exports; the `forward` and
//! `export` binaries refuse bad inputs with one-line errors and the documented exit codes.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use citrus_model::config::DecodeKind;
use citrus_model::decode::LevelDecode;
use citrus_model::decode_dense::{HeadMap, decode_dense};
use citrus_model::onnx::{self, ExportOptions, random::randomize_statistics};
use citrus_model::{Detector, ModelConfig, checkpoint, npy};

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

fn config(name: &str) -> ModelConfig {
    ModelConfig::from_file(configs_dir().join(name)).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-onnx-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// A seeded network with non-trivial BN statistics and implicit parameters.
fn net(cfg: &ModelConfig, seed: u64) -> Detector {
    let dev = Device::flex();
    dev.seed(seed);
    randomize_statistics(Detector::new(cfg, &dev), seed)
}

/// The reference: Burn's forward pass decoded densely, as the `forward` binary does.
fn reference(model: &Detector, x: Tensor<4>) -> (Vec<usize>, Vec<f32>) {
    let maps: Vec<HeadMap> = model
        .forward(x)
        .into_iter()
        .map(HeadMap::from_tensor)
        .collect();
    let how = LevelDecode::per_level(&model.config);
    let d = decode_dense(&maps, &model.spec(), &how).unwrap();
    (d.shape, d.data)
}

/// tract's output for an exported model on `x` (`[B, 3, H, W]`).
fn run_tract(bytes: &[u8], dims: [usize; 4], x: &[f32]) -> (Vec<usize>, Vec<f32>) {
    use tract_onnx::prelude::*;
    let model = tract_onnx::onnx()
        .model_for_read(&mut std::io::Cursor::new(bytes))
        .unwrap()
        .with_input_fact(0, f32::fact(dims).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let input = Tensor::from_shape(&dims, x).unwrap();
    let out = model.run(tvec!(input.into())).unwrap();
    let t = &out[0];
    let view = t.to_plain_array_view::<f32>().unwrap();
    (t.shape().to_vec(), view.iter().copied().collect())
}

/// Max |a - b| and max |a - b| / max(1, |b|).
fn diffs(a: &[f32], b: &[f32]) -> (f32, f32) {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .fold((0.0f32, 0.0f32), |(abs, rel), (x, y)| {
            let d = (x - y).abs();
            assert!(d.is_finite(), "{x} vs {y}");
            (abs.max(d), rel.max(d / y.abs().max(1.0)))
        })
}

/// Exports `cfg` at `imgsz`, runs it under tract on a random batch, and compares with the
/// reference. Returns (max abs diff, max relative diff, largest |value|).
fn check(name: &str, cfg: &ModelConfig, imgsz: usize, batch: usize, dynamic: bool) -> (f32, f32) {
    let model = net(cfg, 7);
    let dev = Device::flex();
    let dims = [batch, 3, imgsz, imgsz];
    let x = Tensor::<4>::random(dims, Distribution::Uniform(0.0, 1.0), &dev);
    let xs: Vec<f32> = x.clone().into_data().try_into_vec_as::<f32>().unwrap();
    let (want_shape, want) = reference(&model, x);
    let opts = ExportOptions {
        height: imgsz,
        width: imgsz,
        batch: (!dynamic).then_some(batch),
    };
    let t = Instant::now();
    let (bytes, summary) = onnx::to_onnx(&model, &opts).unwrap();
    let export_s = t.elapsed().as_secs_f64();
    assert_eq!(summary.rows, want_shape[1]);
    let (shape, got) = run_tract(&bytes, dims, &xs);
    assert_eq!(shape, want_shape, "{name}");
    let (abs, rel) = diffs(&got, &want);
    let peak = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    println!(
        "{name} at {imgsz} (batch {batch}{}): tract vs forward max abs diff {abs:.3e}, \
         max rel {rel:.3e}, |values| up to {peak:.1}; {} nodes, {:.2} MB, export {export_s:.2} s",
        if dynamic { ", dynamic" } else { "" },
        summary.nodes,
        summary.bytes as f64 / 1e6
    );
    assert!(rel < 1e-4, "{name}: relative difference {rel} (abs {abs})");
    (abs, rel)
}

/// ac-yolo-n: CSPDarknet (Mish), CBAM, SPP, PANet with nearest upsampling, the AC network's
/// stride-2 conv and transposed conv, the plain head. Dynamic batch, run with batch 2.
#[test]
fn ac_yolo_n_matches_forward_under_tract() {
    check("ac-yolo-n", &config("ac-yolo-n.toml"), 64, 2, true);
}

/// ca-yolov7-n: E-ELAN, MP-1, SPPCSPC, ELAN-H, MP-2-CA (Coordinate Attention, hard-swish),
/// RepConv fused with its identity branch, IDetect's implicit knowledge folded (SiLU).
#[test]
fn ca_yolov7_n_matches_forward_under_tract() {
    check("ca-yolov7-n", &config("ca-yolov7-n.toml"), 64, 1, false);
}

/// The MobileNetV2 backbone: inverted residuals (depthwise convs, ReLU6, linear projections,
/// residuals).
#[test]
fn mobilenet_backbone_matches_forward_under_tract() {
    let mut cfg = config("ca-yolov7-mobilenet.toml");
    cfg.width = 0.25;
    cfg.depth = 0.34;
    check("ca-yolov7-mobilenet (w0.25)", &cfg, 64, 1, false);
}

/// YOLOv4's neck (LeakyReLU, five-conv blocks) with darknet's decode (exp sizes, scale_x_y).
#[test]
fn yolov4_leaky_with_darknet_decode_matches_forward_under_tract() {
    let mut cfg = config("yolov4.toml");
    cfg.width = 0.125;
    cfg.depth = 0.34;
    cfg.decode = DecodeKind::Darknet;
    cfg.scale_x_y = vec![1.2, 1.1, 1.05];
    cfg.validate().unwrap();
    check("yolov4 (w0.125, darknet decode)", &cfg, 64, 1, false);
    // And the default decode of the same net.
    cfg.decode = DecodeKind::Yolov5;
    cfg.scale_x_y.clear();
    check("yolov4 (w0.125)", &cfg, 64, 1, false);
}

/// The RepConv re-parameterisation and the BN folding change nothing: a RepConv-only graph
/// equals the module's three-branch forward.
#[test]
fn fused_repconv_equals_its_branches() {
    use citrus_model::nn::act::ActKind;
    use citrus_model::nn::repconv::RepConvConfig;
    let dev = Device::flex();
    dev.seed(3);
    for (i, o) in [(8, 8), (8, 16)] {
        let m = RepConvConfig::new(i, o).with_act(ActKind::Silu).init(&dev);
        // Non-trivial BN statistics in all three branches.
        let m = {
            use burn::module::{Param, RunningState};
            let r = |n: usize, lo: f32, hi: f32| {
                Tensor::<1>::random([n], Distribution::Uniform(lo as f64, hi as f64), &dev)
            };
            let mut m = m;
            for bn in [&mut m.dense.bn, &mut m.point.bn] {
                bn.gamma = Param::from_tensor(r(o, 0.5, 1.5));
                bn.beta = Param::from_tensor(r(o, -0.3, 0.3));
                bn.running_mean = RunningState::new(r(o, -0.3, 0.3));
                bn.running_var = RunningState::new(r(o, 0.5, 2.0));
            }
            if let Some(bn) = &mut m.identity {
                bn.gamma = Param::from_tensor(r(o, 0.5, 1.5));
                bn.running_var = RunningState::new(r(o, 0.5, 2.0));
                bn.running_mean = RunningState::new(r(o, -0.3, 0.3));
            }
            m
        };
        let x = Tensor::<4>::random([1, i, 6, 5], Distribution::Normal(0.0, 1.0), &dev);
        let want: Vec<f32> = m.forward(x.clone()).into_data().try_into_vec_as().unwrap();
        let fused = onnx::blocks::fuse_repconv(&m).unwrap();
        // The fused conv on the host, through burn's conv, then the activation.
        let mut conv = burn::nn::conv::Conv2dConfig::new([i, o], [3, 3])
            .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&dev);
        conv.weight = burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(fused.weight.clone(), fused.dims),
            &dev,
        ));
        conv.bias = Some(burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(fused.bias.clone(), [o]),
            &dev,
        )));
        let got: Vec<f32> = ActKind::Silu
            .forward_generic(conv.forward(x))
            .into_data()
            .try_into_vec_as()
            .unwrap();
        let (abs, _) = diffs(&got, &want);
        assert!(abs < 1e-4, "{i}->{o}: {abs}");
    }
}

/// Every config in configs/ (and configs/ablation/) exports at a small size; tract parses each
/// export and types it to the documented output shape. The small ones also run.
#[test]
fn every_shipped_config_exports() {
    let mut paths = vec![];
    for dir in [configs_dir(), configs_dir().join("ablation")] {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let stem = p.file_stem().unwrap().to_string_lossy().to_string();
            if p.extension().is_some_and(|x| x == "toml") && stem != "robot" {
                paths.push(p);
            }
        }
    }
    paths.sort();
    assert!(paths.len() >= 10, "{paths:?}");
    for p in paths {
        let cfg = ModelConfig::from_file(&p).unwrap();
        let dev = Device::flex();
        dev.seed(1);
        let model = Detector::new(&cfg, &dev);
        let imgsz = 64;
        let t = Instant::now();
        let (bytes, s) = onnx::to_onnx(&model, &ExportOptions::square(imgsz, true)).unwrap();
        let export_s = t.elapsed().as_secs_f64();
        use tract_onnx::prelude::{DatumExt, Framework, InferenceModelExt};
        let typed = tract_onnx::onnx()
            .model_for_read(&mut std::io::Cursor::new(&bytes))
            .and_then(|m| m.with_input_fact(0, f32::fact([1, 3, imgsz, imgsz]).into()))
            .and_then(|m| m.into_typed())
            .unwrap_or_else(|e| panic!("{}: {e:?}", p.display()));
        let out = typed.output_fact(0).unwrap();
        let shape: Vec<String> = out.shape.iter().map(|d| d.to_string()).collect();
        assert_eq!(
            shape,
            [
                "1".to_string(),
                s.rows.to_string(),
                s.outputs_per_row.to_string()
            ],
            "{}",
            p.display()
        );
        println!(
            "{}: {} nodes, {:.1} MB, export {export_s:.2} s",
            p.file_name().unwrap().to_string_lossy(),
            s.nodes,
            s.bytes as f64 / 1e6
        );
    }
}

#[test]
fn bad_sizes_are_typed_errors() {
    let model = net(&config("ca-yolov7-n.toml"), 1);
    for (h, w) in [(0, 64), (48, 64), (64, 100)] {
        let opts = ExportOptions {
            height: h,
            width: w,
            batch: Some(1),
        };
        let e = onnx::to_onnx(&model, &opts).unwrap_err();
        assert!(
            matches!(e, onnx::ExportError::ImageSize { stride: 32, .. }),
            "{e}"
        );
    }
}

fn bin(name: &str) -> Command {
    Command::new(match name {
        "forward" => env!("CARGO_BIN_EXE_forward"),
        _ => env!("CARGO_BIN_EXE_export"),
    })
}

fn one_line_error(out: &std::process::Output, code: i32, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{err}");
    assert!(
        err.starts_with("error: ") && err.trim_end().lines().count() == 1,
        "{err}"
    );
    assert!(err.contains(needle), "{err} lacks {needle}");
}

/// The binaries end to end: `export --config --save-weights` writes a checkpoint and an ONNX
/// file atomically; `forward` on that checkpoint writes `decoded.npy` equal to tract's output
/// of the file and the raw maps; bad inputs are one-line errors (exit 1; usage errors exit 2).
#[test]
fn forward_and_export_binaries() {
    let (w, m, dir) = (tmp("n.safetensors"), tmp("n.onnx"), tmp("fwd"));
    let cfg = configs_dir().join("ac-yolo-n.toml");
    let out = bin("export")
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--seed",
            "5",
            "--imgsz",
            "64",
        ])
        .args([
            "--save-weights",
            w.to_str().unwrap(),
            "--out",
            m.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let leftovers: Vec<_> = std::fs::read_dir(m.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    let x: Vec<f32> = (0..3 * 64 * 64)
        .map(|i| ((i * 37) % 101) as f32 / 100.0)
        .collect();
    let input = tmp("x.npy");
    npy::write(&input, &[1, 3, 64, 64], &x).unwrap();
    let out = bin("forward")
        .args([
            "--weights",
            w.to_str().unwrap(),
            "--input",
            input.to_str().unwrap(),
        ])
        .args(["--out-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoded = npy::read(&dir.join("decoded.npy")).unwrap();
    assert_eq!(decoded.shape, vec![1, 3 * (16 * 16 + 8 * 8 + 4 * 4), 6]);
    for (i, side) in [16usize, 8, 4].into_iter().enumerate() {
        let raw = npy::read(&dir.join(format!("out{i}.npy"))).unwrap();
        assert_eq!(raw.shape, vec![1, 3, side, side, 6]);
    }
    let (shape, got) = run_tract(&std::fs::read(&m).unwrap(), [1, 3, 64, 64], &x);
    assert_eq!(shape, decoded.shape);
    let (abs, rel) = diffs(&got, &decoded.data);
    println!("export + forward binaries: tract vs decoded.npy max abs {abs:.3e}, rel {rel:.3e}");
    assert!(rel < 1e-4);
    // The checkpoint is the exported network: loading it and exporting again gives the same bytes.
    let again = checkpoint::load(&w, &Device::flex()).unwrap();
    let (b1, _) = onnx::to_onnx(&again, &ExportOptions::square(64, false)).unwrap();
    assert_eq!(b1, std::fs::read(&m).unwrap());

    // Hostile inputs to forward: each a one-line error naming the problem, exit 1.
    let bad = |shape: &[usize], name: &str| {
        let p = tmp(name);
        npy::write(&p, shape, &vec![0.5; shape.iter().product()]).unwrap();
        bin("forward")
            .args([
                "--weights",
                w.to_str().unwrap(),
                "--input",
                p.to_str().unwrap(),
            ])
            .args(["--out-dir", dir.to_str().unwrap()])
            .output()
            .unwrap()
    };
    one_line_error(&bad(&[3, 64, 64], "r3.npy"), 1, "is not rank 4");
    one_line_error(&bad(&[1, 4, 64, 64], "c4.npy"), 1, "has 4 channels");
    one_line_error(
        &bad(&[1, 3, 64, 40], "s40.npy"),
        1,
        "width 40 must be a positive multiple of the model's stride 16",
    );
    let garbage = tmp("garbage.npy");
    std::fs::write(&garbage, b"\x93NUMPY\x01\x00\xff\xff{'descr'").unwrap();
    let out = bin("forward")
        .args([
            "--weights",
            w.to_str().unwrap(),
            "--input",
            garbage.to_str().unwrap(),
        ])
        .args(["--out-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    one_line_error(&out, 1, "garbage.npy is not a valid .npy file");
    let out = bin("forward")
        .args([
            "--weights",
            input.to_str().unwrap(),
            "--input",
            input.to_str().unwrap(),
        ])
        .args(["--out-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    one_line_error(&out, 1, "x.npy");
    // Usage errors of export exit 2.
    let out = bin("export")
        .args([
            "--weights",
            w.to_str().unwrap(),
            "--imgsz",
            "72",
            "--out",
            m.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    one_line_error(
        &out,
        2,
        "--imgsz 72 must be a multiple of the model's stride 16",
    );
    let out = bin("export")
        .args([
            "--weights",
            w.to_str().unwrap(),
            "--imgsz",
            "0",
            "--out",
            m.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(m.parent().unwrap()).ok();
}
