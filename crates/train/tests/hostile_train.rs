//! Hostile input to training and checkpoints (issue 16): every case is a tiny fixture written
//! here, run through the `train` binary (exit code and the words of its message) or the
//! library (the typed error). Most fail at load; the two that train do so for a few seconds.
//!
//! Exit codes of `train`: 2 for a usage error (a flag or config value out of bounds, a
//! config that disagrees with its dataset), 1 for a runtime error (missing data, I/O).

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use citrus_model::checkpoint::{self, CheckpointError};
use citrus_model::{Detector, ModelConfig};
use citrus_train::config::{RunConfig, RunConfigError};
use citrus_train::trainer::{TrainOptions, Trainer};
use serde_json::Value;

use common::TINY_MODEL as MODEL;

/// A whole run config on `data`, with `train_extra` lines added to `[train]` and `tables`
/// appended.
fn config_text(data: &str, train_extra: &str, tables: &str) -> String {
    format!(
        r#"{MODEL}
[train]
name = "h"
data = "{data}"
imgsz = 64
epochs = 1
batch = 4
nbs = 4
warmup_epochs = 0.0
close_mosaic = 0
cache_images = false
patience = 0
{train_extra}

[augment]
mosaic = 0.0
{tables}"#
    )
}

fn tmp_dir(name: &str) -> PathBuf {
    common::tmp_dir("hostile", name)
}

/// The shared 8-image synthetic orchard (6 train, 2 val), written once per test binary.
fn dataset() -> &'static Path {
    static YAML: OnceLock<PathBuf> = OnceLock::new();
    YAML.get_or_init(|| {
        let root = tmp_dir("data");
        citrus_data::synth::write_dataset(
            &root.join("ds"),
            &citrus_data::synth::SynthOptions {
                images: 8,
                seed: 4,
                val_fraction: 0.25,
                test_fraction: 0.0,
                ..Default::default()
            },
        )
        .unwrap()
        .yaml
    })
}

struct Outcome {
    code: i32,
    stderr: String,
}

fn train_bin(cwd: &Path, args: &[&str]) -> Outcome {
    let o = Command::new(env!("CARGO_BIN_EXE_train"))
        .current_dir(cwd)
        // Errors are one line even when a backtrace is asked for.
        .env("RUST_BACKTRACE", "1")
        .args(args)
        .output()
        .unwrap();
    Outcome {
        code: o.status.code().unwrap_or(-1),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Entries under `dir` (0 when it does not exist).
fn entries(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.count())
}

/// Writes `text` as a config in a fresh folder, runs `train --config` on it with `--runs`
/// there plus `extra` flags, and checks the exit code, the message, and that no run folder
/// was left behind.
fn refused(case: &str, text: &str, extra: &[&str], code: i32, words: &[&str]) -> String {
    let dir = tmp_dir(case);
    std::fs::write(dir.join("c.toml"), text).unwrap();
    let mut args = vec!["--config", "c.toml", "--runs", "runs"];
    args.extend_from_slice(extra);
    let o = train_bin(&dir, &args);
    assert_eq!(o.code, code, "{case}: exit code; stderr:\n{}", o.stderr);
    for w in words {
        assert!(o.stderr.contains(w), "{case}: no {w:?} in:\n{}", o.stderr);
    }
    assert!(!o.stderr.contains("panicked"), "{case}: {}", o.stderr);
    assert!(
        !o.stderr.to_lowercase().contains("backtrace"),
        "{case}: {}",
        o.stderr
    );
    assert_eq!(
        entries(&dir.join("runs")),
        0,
        "{case}: a run folder was left behind"
    );
    std::fs::remove_dir_all(&dir).unwrap();
    o.stderr
}

#[test]
fn non_finite_and_out_of_range_hyper_parameters_are_usage_errors() {
    // Validation runs before the data is touched: a missing dataset proves it.
    let data = "missing/data.yaml";
    let cases: [(&str, &str, &str, &[&str]); 7] = [
        (
            "momentum",
            "momentum = nan",
            "",
            &["train.momentum = NaN is not a finite number"],
        ),
        (
            "lr0",
            "lr0 = 1e30",
            "",
            &["train.lr0 = 1000000000000000000000000000000 is outside"],
        ),
        (
            "ema",
            "ema_decay = 2.0",
            "",
            &["train.ema_decay = 2 is outside 0..=1"],
        ),
        (
            "val-iou",
            "val_iou = 5.0",
            "",
            &["train.val_iou = 5 is outside 0..=1"],
        ),
        (
            "max-det",
            "max_det = 0",
            "",
            &["train.max_det = 0 is outside 1..="],
        ),
        (
            "box-gain",
            "",
            "[loss]\nbox_gain = nan\n",
            &["loss.box_gain = NaN is not a finite number"],
        ),
        (
            "balance",
            "",
            "[loss]\nbalance = [4.0, 1.0]\n",
            &["loss.balance", "2 weights for 3 levels"],
        ),
    ];
    for (case, train_extra, tables, words) in cases {
        let e = refused(case, &config_text(data, train_extra, tables), &[], 2, words);
        assert!(
            e.contains("c.toml"),
            "{case}: the message names the file: {e}"
        );
    }
    let text = config_text(data, "", "").replace("mosaic = 0.0", "mosaic = nan");
    refused("augment", &text, &[], 2, &["augment.mosaic"]);
}

#[test]
fn model_configs_that_would_panic_or_exhaust_memory_are_usage_errors() {
    let data = "missing/data.yaml";
    let base = config_text(data, "", "");
    let cases = [
        (
            "levels",
            "levels = [2, 3, 4]",
            "levels = [9]",
            "model.levels: [9]: each level must be in 1..=5",
        ),
        (
            "width",
            "width = 0.125",
            "width = 1000.0",
            "model.width = 1000 is outside 0.01..=2",
        ),
        (
            "classes",
            "num_classes = 1",
            "num_classes = 100000000",
            "model.num_classes = 100000000 is outside 1..=10000",
        ),
    ];
    for (case, from, to, words) in cases {
        refused(case, &base.replacen(from, to, 1), &[], 2, &[words]);
    }
}

#[test]
fn names_and_flags_that_escape_or_do_nothing_are_usage_errors() {
    let yaml = dataset().display().to_string();
    let good = config_text(&yaml, "", "");
    refused(
        "name-flag",
        &good,
        &["--name", "../../x"],
        2,
        &["--name", "one folder name"],
    );
    let in_file = good.replace("name = \"h\"", "name = \"../x\"");
    refused(
        "name-cfg",
        &in_file,
        &[],
        2,
        &["train.name", "one folder name"],
    );
    refused(
        "stop-after",
        &good,
        &["--stop-after", "0"],
        2,
        &["--stop-after", "0"],
    );
    refused(
        "epochs",
        &good,
        &["--epochs", "0"],
        2,
        &["--epochs = 0 is outside 1..="],
    );

    // The library refuses a zero `stop_after` too, as a settings error.
    let root = tmp_dir("stop-after-lib");
    let opts = TrainOptions {
        runs_root: root.join("runs"),
        stop_after: Some(0),
        ..Default::default()
    };
    let cfg: RunConfig = toml::from_str(&good).unwrap();
    let e = citrus_train::trainer::train(cfg, None, &opts).unwrap_err();
    assert!(
        matches!(e, citrus_train::Error::Config(RunConfigError::Value(_))),
        "{e:?}"
    );
    assert!(e.to_string().starts_with("stop_after: 0 would stop"), "{e}");
    assert_eq!(entries(&root.join("runs")), 0);
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_class_count_the_dataset_contradicts_is_an_error_naming_both() {
    let yaml = dataset().display().to_string();
    let text = config_text(&yaml, "", "").replace("num_classes = 1", "num_classes = 3");
    refused(
        "class-count",
        &text,
        &[],
        2,
        &["model.num_classes = 3", "names 1 classes", "data.yaml"],
    );
}

#[test]
fn a_failed_start_leaves_no_run_folder() {
    let text = config_text("missing/data.yaml", "", "");
    refused("bad-data", &text, &[], 1, &["missing/data.yaml"]);
}

#[test]
fn resume_removes_what_a_crash_left() {
    let dir = tmp_dir("resume");
    let yaml = dataset().display().to_string();
    std::fs::write(
        dir.join("c.toml"),
        config_text(&yaml, "", "").replace("epochs = 1", "epochs = 2"),
    )
    .unwrap();
    let o = train_bin(
        &dir,
        &["--config", "c.toml", "--runs", "runs", "--stop-after", "1"],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let run = dir.join("runs/h");
    // What kills during a save leave: temp files beside the run's files (config.tmp is
    // never written again, so only the cleanup can remove it) and a half-written epoch
    // folder that the resumed epoch would otherwise reuse.
    let leftovers = [
        run.join("config.tmp"),
        run.join("weights/best.safetensors.tmp"),
        run.join("ckpt/epoch-1/ema.safetensors.tmp"),
        run.join("ckpt/epoch-2/junk.bin"),
        run.join("ckpt/epoch-2/model.bpk.tmp"),
    ];
    for p in &leftovers {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, b"partial").unwrap();
    }
    let o = train_bin(&dir, &["--resume", "runs/h"]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    for p in &leftovers {
        assert!(!p.exists(), "{} survived the resume", p.display());
    }
    assert!(run.join("ckpt/epoch-2/ema.safetensors").exists());
    let csv = std::fs::read_to_string(run.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Multiplies every float parameter by NaN.
struct Poison;

impl ModuleMapper for Poison {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, t, mapper) = param.consume();
        Param::from_mapped_value(id, t * f32::NAN, mapper)
    }
}

#[test]
fn a_run_whose_losses_stay_non_finite_stops_with_an_error() {
    let root = tmp_dir("diverge");
    let text =
        config_text(&dataset().display().to_string(), "batch = 1", "").replace("batch = 4\n", "");
    let cfg: RunConfig = toml::from_str(&text).unwrap();
    let opts = TrainOptions {
        runs_root: root.join("runs"),
        ..Default::default()
    };
    let (trainer, model) = Trainer::setup(cfg, None, &opts).unwrap();
    let e = trainer.fit(model.map(&mut Poison)).unwrap_err().to_string();
    assert!(
        e.contains("6 batches in a row had a non-finite loss"),
        "{e}"
    );
    assert_eq!(
        entries(&root.join("runs")),
        0,
        "the failed run left its folder"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

fn tiny_model() -> Detector {
    Detector::new(&ModelConfig::from_toml(MODEL).unwrap(), &Device::flex())
}

/// Rewrites a SafeTensors file: `edit` gets the metadata and the tensors (header entry
/// without offsets, bytes) by name, and the file is written back with fresh offsets.
fn rebuild(
    src: &Path,
    dst: &Path,
    edit: impl FnOnce(&mut serde_json::Map<String, Value>, &mut BTreeMap<String, (Value, Vec<u8>)>),
) {
    let bytes = std::fs::read(src).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Map<String, Value> = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    let mut meta = header["__metadata__"].as_object().unwrap().clone();
    let mut tensors = BTreeMap::new();
    for (name, t) in header.iter().filter(|(k, _)| *k != "__metadata__") {
        let o = t["data_offsets"].as_array().unwrap();
        let (a, b) = (
            o[0].as_u64().unwrap() as usize,
            o[1].as_u64().unwrap() as usize,
        );
        let mut entry = t.clone();
        entry.as_object_mut().unwrap().remove("data_offsets");
        tensors.insert(name.clone(), (entry, data[a..b].to_vec()));
    }
    edit(&mut meta, &mut tensors);
    let mut out_header = serde_json::Map::new();
    out_header.insert("__metadata__".into(), Value::Object(meta));
    let mut out_data = Vec::new();
    for (name, (mut entry, b)) in tensors {
        let start = out_data.len();
        out_data.extend_from_slice(&b);
        entry["data_offsets"] = serde_json::json!([start, out_data.len()]);
        out_header.insert(name, entry);
    }
    let h = serde_json::to_vec(&out_header).unwrap();
    let mut file = (h.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(&h);
    file.extend_from_slice(&out_data);
    std::fs::write(dst, file).unwrap();
}

/// The checkpoint's model config, edited.
fn with_config(meta: &mut serde_json::Map<String, Value>, edit: impl FnOnce(&mut ModelConfig)) {
    let key = "citrus.model_config";
    let mut cfg: ModelConfig = serde_json::from_str(meta[key].as_str().unwrap()).unwrap();
    edit(&mut cfg);
    meta.insert(
        key.into(),
        Value::String(serde_json::to_string(&cfg).unwrap()),
    );
}

#[test]
fn damaged_checkpoints_are_short_typed_errors() {
    let dir = tmp_dir("ckpt");
    let good = dir.join("good.safetensors");
    checkpoint::save(&tiny_model(), &good, &[]).unwrap();
    let device = Device::flex();
    let load = |p: &Path| checkpoint::load(p, &device).map(|_| ()).unwrap_err();

    // A tensor missing: named by its own name.
    let p = dir.join("missing.safetensors");
    let mut dropped = String::new();
    rebuild(&good, &p, |_, t| {
        dropped = t.keys().nth(7).unwrap().clone();
        t.remove(&dropped);
    });
    match load(&p) {
        CheckpointError::MissingTensor { tensor, .. } => assert_eq!(tensor, dropped),
        e => panic!("{e}"),
    }

    // A shape mismatch: one short line with the tensor and both shapes.
    let p = dir.join("shape.safetensors");
    rebuild(&good, &p, |m, _| with_config(m, |c| c.num_classes = 2));
    let e = load(&p);
    assert!(matches!(e, CheckpointError::ShapeMismatch { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("has shape [") && msg.contains("but the model expects ["),
        "{msg}"
    );
    assert!(msg.len() < 300 && !msg.contains('\n'), "{msg}");

    // Metadata that would panic the network builder: refused by the config's validation.
    let p = dir.join("levels.safetensors");
    rebuild(&good, &p, |m, _| with_config(m, |c| c.levels = vec![9]));
    let e = load(&p);
    assert!(matches!(e, CheckpointError::BadConfig { .. }), "{e}");
    assert!(e.to_string().contains("model.levels: [9]"), "{e}");

    // NaN weights: refused on load, naming the tensor.
    let p = dir.join("nan.safetensors");
    let mut poisoned = String::new();
    rebuild(&good, &p, |_, t| {
        let (name, (_, b)) = t.iter_mut().nth(3).unwrap();
        b[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        poisoned = name.clone();
    });
    match load(&p) {
        CheckpointError::NonFinite { tensor, .. } => assert_eq!(tensor, poisoned),
        e => panic!("{e}"),
    }

    // Truncated and garbled files.
    let bytes = std::fs::read(&good).unwrap();
    let p = dir.join("cut.safetensors");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert!(
        load(&p)
            .to_string()
            .contains("cut.safetensors is truncated")
    );
    let p = dir.join("garbled.safetensors");
    let mut g = bytes.clone();
    g[8..40].fill(b'#');
    std::fs::write(&p, &g).unwrap();
    let e = load(&p);
    assert!(matches!(e, CheckpointError::Format { .. }), "{e}");

    // NaN weights are refused on save too, and nothing is written.
    let p = dir.join("never.safetensors");
    let e = checkpoint::save(&tiny_model().map(&mut Poison), &p, &[]).unwrap_err();
    assert!(matches!(e, CheckpointError::NonFiniteSave { .. }), "{e}");
    assert!(!p.exists() && !p.with_extension("safetensors.tmp").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A FIFO as `--config` is refused before it is opened (an open would wait for a writer),
/// naming the path; a folder likewise. Both are the invocation's fault: exit 2.
#[test]
fn a_fifo_or_folder_as_config_is_refused_without_blocking() {
    let dir = tmp_dir("fifo-config");
    let fifo = dir.join("c.toml");
    if !Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        citrus_core::skip_test("fifo config", "mkfifo is not available");
        return;
    }
    let cases = [
        ("c.toml", "is a device, FIFO or socket, not a regular file"),
        (".", "is a folder, not a regular file"),
    ];
    for (path, words) in cases {
        // A watchdog: the binary must answer, not block on the FIFO.
        let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
            .current_dir(&dir)
            .args(["--config", path, "--runs", "runs"])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let t0 = std::time::Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > std::time::Duration::from_secs(60) {
                child.kill().unwrap();
                panic!("train --config {path} blocked");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
        assert_eq!(status.code(), Some(2), "{path}: {stderr}");
        assert!(stderr.contains(words), "{path}: {stderr}");
        assert_eq!(
            entries(&dir.join("runs")),
            0,
            "{path}: a run folder was made"
        );
    }
}
