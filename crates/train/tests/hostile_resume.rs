//! Interrupted and tampered runs (issue 39): a signal at the worst instants (inside the
//! first save, before the first save) leaves a run that `--resume` continues to the same
//! final weights as a straight run; a run folder whose files disagree, a `--config` beside
//! `--resume`, and a step too large for the memory budget are refused before any work, with
//! the exit code and words checked here. `benches/reliability/sigint.sh` signals at many
//! random instants (too long for CI).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::TINY_MODEL as MODEL;

fn tmp_dir(name: &str) -> PathBuf {
    common::tmp_dir("hostile-resume", name)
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

/// A 2-epoch run config on the shared dataset (`extra` lines added to `[train]`).
fn config_text(extra: &str) -> String {
    format!(
        r#"{MODEL}
[train]
name = "h"
data = "{}"
imgsz = 64
epochs = 2
batch = 4
nbs = 4
warmup_epochs = 0.0
close_mosaic = 0
cache_images = false
patience = 0
seed = 7
{extra}

[augment]
mosaic = 0.0
"#,
        dataset().display()
    )
}

fn train_cmd(cwd: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_train"));
    c.current_dir(cwd).env("RUST_BACKTRACE", "1").args(args);
    c
}

struct Outcome {
    code: i32,
    stderr: String,
}

fn train_bin(cwd: &Path, args: &[&str]) -> Outcome {
    let o = train_cmd(cwd, args).output().unwrap();
    Outcome {
        code: o.status.code().unwrap_or(-1),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

fn assert_refused(o: &Outcome, code: i32, words: &[&str]) {
    assert_eq!(o.code, code, "exit code; stderr:\n{}", o.stderr);
    for w in words {
        assert!(o.stderr.contains(w), "no {w:?} in:\n{}", o.stderr);
    }
    assert!(!o.stderr.contains("panicked"), "{}", o.stderr);
    assert!(!o.stderr.contains("ShapeMismatch"), "{}", o.stderr);
}

/// A folder with `c.toml`; a straight run of it is in `runs/h` when `run` is set.
fn fixture(case: &str, run: bool) -> PathBuf {
    let dir = tmp_dir(case);
    std::fs::write(dir.join("c.toml"), config_text("")).unwrap();
    if run {
        let o = train_bin(&dir, &["--config", "c.toml", "--runs", "runs"]);
        assert_eq!(o.code, 0, "{}", o.stderr);
    }
    dir
}

/// The tensors of a SafeTensors file byte for byte, and its header as JSON (its metadata
/// table's order is a hash map's, so the raw header bytes may differ run to run).
fn weights(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (header, bytes[8 + n..].to_vec())
}

/// Sends SIGINT to a child (std has no signal API; `kill` is POSIX).
fn sigint(child: &Child) {
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -INT failed");
}

fn wait_for(path: &Path, child: &mut Child) {
    let start = Instant::now();
    while !path.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "train exited before {}",
            path.display()
        );
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no {}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Interrupts a 2-epoch run once `marker` (relative to its run folder) exists, checks the
/// interruption's exit code and message, resumes it to the end, and compares its final
/// weights with the straight run's.
fn interrupt_then_resume(case: &str, marker: &str, pause_ms: &str, saved: &str) {
    let straight = fixture(&format!("{case}-straight"), true);
    let dir = fixture(case, false);
    let mut child = train_cmd(&dir, &["--config", "c.toml", "--runs", "runs"])
        .env(citrus_train::trainer::interrupt::SAVE_PAUSE_ENV, pause_ms)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(&dir.join("runs/h").join(marker), &mut child);
    sigint(&child);
    let o = child.wait_with_output().unwrap();
    let o = Outcome {
        code: o.status.code().unwrap_or(-1),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    };
    assert_refused(&o, 130, &[saved, "--resume runs/h"]);
    assert!(dir.join("runs/h/state.json").is_file());
    let o = train_bin(&dir, &["--resume", "runs/h"]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    for f in ["weights/last.safetensors", "weights/best.safetensors"] {
        let (a, b) = (
            weights(&straight.join("runs/h").join(f)),
            weights(&dir.join("runs/h").join(f)),
        );
        assert!(a == b, "{case}: {f} differs from the straight run's");
    }
    for d in [straight, dir] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn a_signal_inside_the_first_save_finishes_it_and_the_run_resumes_to_the_same_weights() {
    // The reported instant: epoch 1's checkpoint in place, state.json not yet pointing at it.
    interrupt_then_resume(
        "in-save",
        "ckpt/epoch-1",
        "3000",
        "interrupted with 1 epochs saved",
    );
}

#[test]
fn a_signal_before_the_first_save_leaves_a_run_that_resumes_to_the_same_weights() {
    // state.json is written when the run starts; the signal lands in setup or epoch 1.
    // Epoch 1 may be saved before the signal lands: either way the run resumes.
    interrupt_then_resume("before-save", "state.json", "0", "interrupted with");
}

#[test]
fn a_swapped_config_is_refused_before_any_data_is_made() {
    let dir = fixture("swap", true);
    // Another model on a synthetic orchard that resuming must not generate.
    let swapped = config_text("")
        .replace("width = 0.125", "width = 0.25")
        .replace(
            &format!("data = \"{}\"", dataset().display()),
            "data = \"synthetic\"\nsynth = { dir = \"made\", images = 600 }",
        );
    std::fs::write(dir.join("runs/h/config.toml"), swapped).unwrap();
    let t = Instant::now();
    let o = train_bin(&dir, &["--resume", "runs/h"]);
    assert_refused(
        &o,
        1,
        &[
            "runs/h/config.toml",
            "differs from the config this run started with",
        ],
    );
    assert_eq!(o.stderr.trim().lines().count(), 1, "{}", o.stderr);
    assert!(!dir.join("made").exists(), "resume generated a dataset");
    assert!(t.elapsed() < Duration::from_secs(30), "{:?}", t.elapsed());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_state_claiming_more_epochs_than_the_config_is_refused() {
    let dir = fixture("state", true);
    let path = dir.join("runs/h/state.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut state: serde_json::Value = serde_json::from_str(&text).unwrap();
    state["epochs_done"] = 99_999_999_999u64.into();
    std::fs::write(&path, state.to_string()).unwrap();
    let o = train_bin(&dir, &["--resume", "runs/h"]);
    assert_refused(
        &o,
        1,
        &[
            "runs/h/state.json",
            "epochs_done = 99999999999 is more than the 2 epochs",
        ],
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn config_with_resume_is_a_usage_error() {
    let dir = tmp_dir("config-resume");
    let o = train_bin(&dir, &["--resume", "runs/h", "--config", "other.toml"]);
    assert_refused(&o, 2, &["--config", "--resume", "cannot be used with"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_step_over_the_memory_budget_is_refused_before_allocating() {
    let dir = tmp_dir("memory");
    let text = config_text("")
        .replace("imgsz = 64", "imgsz = 8192")
        .replace("batch = 4", "batch = 2");
    std::fs::write(dir.join("c.toml"), text).unwrap();
    let o = train_cmd(&dir, &["--config", "c.toml", "--runs", "runs"])
        .env(citrus_core::memory::ENV, (8u64 << 30).to_string())
        .output()
        .unwrap();
    let o = Outcome {
        code: o.status.code().unwrap_or(-1),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    };
    assert_refused(
        &o,
        2,
        &[
            "train.batch = 2",
            "train.imgsz = 8192",
            "memory budget of 8589934592 bytes",
            "CITRUS_MAX_TENSOR_BYTES",
        ],
    );
    assert!(!dir.join("runs").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
