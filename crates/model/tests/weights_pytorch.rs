//! PyTorch import (issue 12): the official YOLOv7 graphs written by
//! benches/weights/yolov7_fixture.py (training graph, fused deploy graph, released-style
//! pickled module; fp16) imported and run against PyTorch's own outputs; every tensor of
//! the yolov7 configs has an official name and survives a round trip through it; hostile
//! files are errors, never panics; and the `weights` binary.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use burn::prelude::*;
use burn::store::ModuleSnapshot;
use citrus_model::weights::pytorch::{self, SourceTensor};
use citrus_model::weights::{self, NamedTensor, OnMismatch, WeightsError};
use citrus_model::{Detector, ModelConfig, checkpoint, npy};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/weights")
}

fn fixture_config() -> ModelConfig {
    ModelConfig::from_file(fixtures().join("yolov7-fixture.toml")).unwrap()
}

fn config(name: &str) -> ModelConfig {
    ModelConfig::from_file(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../configs")
            .join(name),
    )
    .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-weights-pytorch-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// Imports `file` into a fresh network for `cfg` (refusing any shape mismatch) and checks
/// that every tensor was loaded and none was left over.
fn import(file: &Path, cfg: &ModelConfig) -> Detector {
    let tensors = pytorch::read(file, cfg).unwrap();
    let mut model = Detector::new(cfg, &Device::default());
    let report = weights::apply(&mut model, tensors, OnMismatch::Fail).unwrap();
    assert!(report.missing.is_empty(), "missing: {:?}", report.missing);
    assert!(report.unknown.is_empty(), "unknown: {:?}", report.unknown);
    model
}

/// Max abs difference between our raw head maps on the fixture input and PyTorch's
/// `{prefix}_out{i}.npy` ([B, 3, H, W, 5 + nc], ours are [B, 3 * (5 + nc), H, W]).
fn max_diff_to_pytorch(model: &Detector, prefix: &str) -> f32 {
    let input = npy::read(&fixtures().join("input.npy")).unwrap();
    let x = Tensor::<4>::from_data(
        TensorData::new(input.data, input.shape.clone()),
        &Device::default(),
    );
    let outs = model.forward(x);
    assert_eq!(outs.len(), 3);
    let mut worst = 0.0f32;
    for (i, out) in outs.into_iter().enumerate() {
        let [b, c, h, w] = out.dims();
        let ours: Vec<f32> = out.into_data().try_into_vec_as::<f32>().unwrap();
        let theirs = npy::read(&fixtures().join(format!("{prefix}_out{i}.npy"))).unwrap();
        let no = c / 3;
        assert_eq!(theirs.shape, [b, 3, h, w, no], "level {i}");
        for a in 0..3 {
            for k in 0..no {
                for y in 0..h {
                    for xx in 0..w {
                        let o = ours[((a * no + k) * h + y) * w + xx];
                        let t = theirs.data[((a * h + y) * w + xx) * no + k];
                        worst = worst.max((o - t).abs());
                    }
                }
            }
        }
    }
    worst
}

#[test]
fn training_graph_matches_pytorch() {
    let cfg = fixture_config();
    let model = import(&fixtures().join("yolov7_train.pt"), &cfg);
    let d = max_diff_to_pytorch(&model, "train");
    println!("training graph (IDetect, RepConv branches): max abs diff {d:e}");
    assert!(d < 1e-4, "{d}");
}

#[test]
fn fused_deploy_graph_matches_pytorch() {
    let cfg = fixture_config();
    let model = import(&fixtures().join("yolov7_deploy.pt"), &cfg);
    let d = max_diff_to_pytorch(&model, "deploy");
    println!("deploy graph (rbr_reparam, BN folded, Detect): max abs diff {d:e}");
    assert!(d < 1e-4, "{d}");
    // The fused RepConv sits in our 3x3 branch; the 1x1 branch is zero.
    let point = model
        .collect(None, None, false)
        .into_iter()
        .find(|t| t.name == "net.Yolov7.neck.rep.0.point.conv.weight")
        .unwrap();
    let v = burn::store::bridge::to_data(&point).unwrap();
    assert!(v.iter::<f32>().all(|x| x == 0.0));
}

#[test]
fn released_checkpoint_with_a_pickled_module_matches_pytorch() {
    let cfg = fixture_config();
    let model = import(&fixtures().join("yolov7_released.pt"), &cfg);
    let d = max_diff_to_pytorch(&model, "released");
    println!("released-style checkpoint (pickled deploy Model): max abs diff {d:e}");
    assert!(d < 1e-4, "{d}");
}

#[test]
fn implicit_terms_fold_into_a_head_without_them() {
    let mut cfg = fixture_config();
    cfg.implicit = false;
    let model = import(&fixtures().join("yolov7_train.pt"), &cfg);
    let d = max_diff_to_pytorch(&model, "train");
    println!("training graph into a head without implicit terms: max abs diff {d:e}");
    assert!(d < 1e-4, "{d}");
}

/// A SafeTensors file of `tensors`: f64 for every third tensor, f32 otherwise.
fn write_safetensors(path: &Path, tensors: &BTreeMap<String, SourceTensor>) {
    let mut header = serde_json::Map::new();
    let mut data = Vec::new();
    for (i, (name, t)) in tensors.iter().enumerate() {
        let start = data.len();
        let dtype = if i % 3 == 0 {
            t.values
                .iter()
                .for_each(|&v| data.extend((v as f64).to_le_bytes()));
            "F64"
        } else {
            t.values.iter().for_each(|v| data.extend(v.to_le_bytes()));
            "F32"
        };
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": dtype, "shape": t.shape, "data_offsets": [start, data.len()]}),
        );
    }
    let header = serde_json::to_vec(&header).unwrap();
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend(header);
    bytes.extend(data);
    std::fs::write(path, bytes).unwrap();
}

fn sorted(mut t: Vec<NamedTensor>) -> Vec<NamedTensor> {
    t.sort_by(|a, b| a.name.cmp(&b.name));
    t
}

#[test]
fn safetensors_with_pytorch_names_read_as_the_pickle_does() {
    let cfg = fixture_config();
    let pt = fixtures().join("yolov7_train.pt");
    let mut dict = pytorch::read_state_dict(&pt).unwrap();
    assert!(dict.contains_key("model.105.ia.0.implicit"));
    let file = tmp("train.safetensors");
    write_safetensors(&file, &dict);
    let from_pt = sorted(pytorch::read(&pt, &cfg).unwrap());
    assert_eq!(sorted(pytorch::read(&file, &cfg).unwrap()), from_pt);

    // A key the network has no place for is reported as unknown, by its own name.
    dict.insert(
        "model.106.m.0.weight".into(),
        SourceTensor {
            shape: vec![2],
            values: vec![1.0, 2.0],
        },
    );
    write_safetensors(&file, &dict);
    let mut model = Detector::new(&cfg, &Device::default());
    let report = weights::apply(
        &mut model,
        pytorch::read(&file, &cfg).unwrap(),
        OnMismatch::Fail,
    )
    .unwrap();
    assert_eq!(report.unknown, ["model.106.m.0.weight"]);
    assert!(
        report
            .lines()
            .contains(&"unknown model.106.m.0.weight".to_string())
    );
}

#[test]
fn a_mismatching_tensor_is_named_with_both_shapes() {
    let pt = fixtures().join("yolov7_train.pt");
    let mut cfg = fixture_config();
    cfg.num_classes = 3;
    let mut model = Detector::new(&cfg, &Device::default());
    let e = weights::apply(
        &mut model,
        pytorch::read(&pt, &cfg).unwrap(),
        OnMismatch::Fail,
    )
    .unwrap_err();
    let WeightsError::ShapeMismatch {
        name,
        expected,
        found,
    } = &e
    else {
        panic!("{e}");
    };
    assert!(
        name.starts_with("head.") && name != "head.implicit.0.add",
        "{e}"
    );
    assert_ne!(expected, found);
    // Another width: the stem's conv differs already.
    cfg = fixture_config();
    cfg.width = 0.125;
    let mut model = Detector::new(&cfg, &Device::default());
    let e = weights::apply(
        &mut model,
        pytorch::read(&pt, &cfg).unwrap(),
        OnMismatch::Fail,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains(
            "stem.3.conv.weight: the network has shape [16, 8, 3, 3], the weights [8, 8, 3, 3]"
        ),
        "{e}"
    );
}

/// Our tensors of a seeded network, written under the official names, come back into a
/// fresh network value for value (CA and RepConv identity BNs with the eps shift undone).
fn round_trip(cfg: &ModelConfig) {
    let names = pytorch::official_names(cfg).unwrap();
    let model = Detector::new(cfg, &Device::default());
    let snapshots = model.collect(None, None, false);
    let mut dict = BTreeMap::new();
    let mut want = BTreeMap::new();
    for t in &snapshots {
        let key = names
            .get(&t.name)
            .unwrap_or_else(|| panic!("{}: no official name for {}", cfg.name, t.name));
        let data = burn::store::bridge::to_data(t).unwrap();
        let mut values: Vec<f32> = data.iter::<f32>().collect();
        // Vary the running statistics so a swapped mean and variance would show.
        if t.name.ends_with("running_var") || t.name.ends_with("running_mean") {
            values
                .iter_mut()
                .enumerate()
                .for_each(|(i, v)| *v += 0.01 * i as f32);
        }
        want.insert(t.name.clone(), values.clone());
        if key.ends_with("running_var") && (key.contains("rbr_identity") || key.contains(".bn1.")) {
            values.iter_mut().for_each(|v| *v -= 1e-3 - 1e-5);
        }
        let shape = t.shape.to_vec();
        dict.insert(key.clone(), SourceTensor { shape, values });
    }
    assert_eq!(
        dict.len(),
        snapshots.len(),
        "{}: two tensors share a name",
        cfg.name
    );
    let file = tmp(&format!("{}.safetensors", cfg.name));
    write_safetensors(&file, &dict);
    let got = pytorch::read(&file, cfg).unwrap();
    let mut fresh = Detector::new(cfg, &Device::default());
    let report = weights::apply(&mut fresh, got.clone(), OnMismatch::Fail).unwrap();
    assert!(
        report.missing.is_empty() && report.unknown.is_empty(),
        "{:?}",
        report.lines()
    );
    for t in got {
        let w = &want[&t.name];
        let worst = t
            .values
            .iter()
            .zip(w)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "{}: {} differs by {worst}", cfg.name, t.name);
    }
}

#[test]
fn every_tensor_of_the_yolov7_configs_round_trips_through_its_official_name() {
    let mut yolov7 = config("yolov7.toml");
    yolov7.width = 0.125;
    round_trip(&yolov7);
    let mut ca = config("ca-yolov7.toml");
    ca.width = 0.125;
    round_trip(&ca);
    round_trip(&config("ca-yolov7-n.toml"));
    let mut no_implicit = fixture_config();
    no_implicit.implicit = false;
    round_trip(&no_implicit);
}

#[test]
fn configs_without_an_official_naming_are_refused() {
    let pt = fixtures().join("yolov7_train.pt");
    for (cfg, words) in [
        ("ac-yolo-n.toml", "darknet"),
        ("ca-yolov7-mobilenet.toml", "MobileNet"),
    ] {
        let e = pytorch::read(&pt, &config(cfg)).unwrap_err().to_string();
        assert!(e.contains(words) && e.contains("yolov7_train.pt"), "{e}");
    }
}

/// Seeded positions for byte flips.
fn positions(len: usize, n: usize) -> Vec<usize> {
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % len as u64) as usize
        })
        .collect()
}

/// Truncations of `good` are errors; byte flips are errors or a readable file, never a
/// panic. Returns how many flips were refused.
fn hostile(good: &Path, cfg: &ModelConfig) -> usize {
    let bytes = std::fs::read(good).unwrap();
    let name = good.file_name().unwrap().to_string_lossy().into_owned();
    let bad = tmp(&format!("bad-{name}"));
    let len = bytes.len();
    for cut in [
        0,
        1,
        7,
        9,
        30,
        100,
        1000,
        len / 3,
        len / 2,
        len - 200,
        len - 22,
        len - 1,
    ] {
        std::fs::write(&bad, &bytes[..cut]).unwrap();
        let e = pytorch::read(&bad, cfg).unwrap_err();
        assert!(
            matches!(e, WeightsError::Format { .. }),
            "{name} cut at {cut}: {e}"
        );
        let msg = e.to_string();
        assert!(msg.contains("bad-") && !msg.contains('\n'), "{msg}");
    }
    let mut refused = 0;
    for (k, pos) in positions(len, 40).into_iter().enumerate() {
        let mut b = bytes.clone();
        b[pos] ^= 1 << (k % 8) | 0x10;
        std::fs::write(&bad, &b).unwrap();
        if let Err(e) = pytorch::read(&bad, cfg) {
            assert!(!e.to_string().contains('\n'), "{e}");
            refused += 1;
        }
    }
    refused
}

#[test]
fn truncated_or_garbled_files_are_errors_not_panics() {
    let cfg = fixture_config();
    let pt = hostile(&fixtures().join("yolov7_deploy.pt"), &cfg);
    let released = hostile(&fixtures().join("yolov7_released.pt"), &cfg);
    let st = tmp("deploy.safetensors");
    write_safetensors(
        &st,
        &pytorch::read_state_dict(&fixtures().join("yolov7_deploy.pt")).unwrap(),
    );
    let safetensors = hostile(&st, &cfg);
    println!(
        "byte flips refused: .pt {pt}/40, released {released}/40, .safetensors {safetensors}/40"
    );
    // Most flips land in tensor data, which the zip checksums catch.
    assert!(pt > 20 && released > 20, "{pt} {released}");

    for (what, bytes) in [
        ("empty", Vec::new()),
        ("junk", b"hello, not weights at all".to_vec()),
        ("huge header", [&u64::MAX.to_le_bytes()[..], b"{}"].concat()),
    ] {
        let f = tmp(what);
        std::fs::write(&f, bytes).unwrap();
        let e = pytorch::read(&f, &cfg).unwrap_err();
        assert!(matches!(e, WeightsError::Format { .. }), "{what}: {e}");
    }
    let e = pytorch::read(&tmp("absent.pt"), &cfg).unwrap_err();
    assert!(matches!(e, WeightsError::Io { .. }), "{e}");
    let e = pytorch::read(&std::env::temp_dir(), &cfg).unwrap_err();
    assert!(e.to_string().contains("not a regular file"), "{e}");
    // A pickle the reader cannot walk (a list at the root) says how to convert it.
    let f = tmp("list.pt");
    std::fs::write(&f, b"\x80\x02]q\x00.").unwrap();
    let e = pytorch::read(&f, &cfg).unwrap_err().to_string();
    assert!(
        e.contains("cannot walk its pickle") && e.contains("state_dict()"),
        "{e}"
    );
    // A state_dict without YOLOv7 keys says how to convert a checkpoint.
    let f = tmp("other.safetensors");
    let mut other = BTreeMap::new();
    other.insert(
        "encoder.weight".to_string(),
        SourceTensor {
            shape: vec![1],
            values: vec![0.0],
        },
    );
    write_safetensors(&f, &other);
    let e = pytorch::read(&f, &cfg).unwrap_err().to_string();
    assert!(
        e.contains("encoder.weight") && e.contains("state_dict()"),
        "{e}"
    );
}

fn weights_bin(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_weights"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn the_weights_binary_imports_lists_and_refuses_partial_files() {
    let cfg = fixtures().join("yolov7-fixture.toml");
    let cfg = cfg.to_str().unwrap();
    let out = tmp("imported.safetensors");
    let pt = fixtures().join("yolov7_train.pt");
    let args = |input: &Path, out: &Path| {
        vec![
            "import".to_string(),
            "--format".into(),
            "pytorch".into(),
            "--config".into(),
            cfg.into(),
            "--input".into(),
            input.to_string_lossy().into_owned(),
            "--out".into(),
            out.to_string_lossy().into_owned(),
        ]
    };
    let a = args(&pt, &out);
    let (code, stdout, stderr) = weights_bin(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 0, "{stdout}{stderr}");
    assert!(stdout.contains("missing 0, unknown 0"), "{stdout}");
    let loaded = checkpoint::load(&out, &Device::default()).unwrap();
    let d = max_diff_to_pytorch(&loaded, "train");
    assert!(d < 1e-4, "{d}");

    // Without the head: refused (exit 1, nothing written), unless --partial.
    let mut dict = pytorch::read_state_dict(&pt).unwrap();
    dict.retain(|k, _| !k.starts_with("model.105.m."));
    let partial = tmp("partial.safetensors");
    write_safetensors(&partial, &dict);
    let out2 = tmp("partial-out.safetensors");
    let a = args(&partial, &out2);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let (code, stdout, stderr) = weights_bin(&a);
    assert_eq!(code, 1, "{stdout}{stderr}");
    assert!(stdout.contains("missing head.outs.0.bias"), "{stdout}");
    assert!(stderr.contains("--partial") && !out2.exists(), "{stderr}");
    let (code, _, stderr) = weights_bin(&[&a[..], &["--partial"]].concat());
    assert_eq!(code, 0, "{stderr}");
    assert!(out2.exists());

    // A garbled input is one error line, exit 1.
    let junk = tmp("junk.pt");
    std::fs::write(&junk, b"PK\x03\x04 not really a zip").unwrap();
    let a = args(&junk, &out2);
    let (code, _, stderr) = weights_bin(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 1, "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");

    let (code, stdout, _) = weights_bin(&["list", "--config", cfg]);
    assert_eq!(code, 0);
    assert!(
        stdout.contains(
            "net.Yolov7.neck.rep.0.dense.conv.weight\t[16, 8, 3, 3]\tmodel.102.rbr_dense.0.weight"
        ),
        "{stdout}"
    );
}
