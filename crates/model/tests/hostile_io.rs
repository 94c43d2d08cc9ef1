//! The model binaries' file edges under hostile paths (reliability III): FIFOs and folders
//! as inputs are refused before opening (no hang), outputs never replace an input or a
//! device node, the forward pass is sized against the memory budget before it runs, and an
//! overflowing forward pass is an error instead of an all-NaN file. Each case asserts the exit
//! code and the words of the one-line message.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use citrus_model::npy;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-hostile-io-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// Runs a binary, killing it (and failing) if it is still running after 60 s: a hang is
/// what these tests exist to catch, and it must not hang the suite.
fn run(bin: &str, args: &[&str], env: &[(&str, &str)]) -> Output {
    let exe = match bin {
        "export" => env!("CARGO_BIN_EXE_export"),
        "forward" => env!("CARGO_BIN_EXE_forward"),
        "summary" => env!("CARGO_BIN_EXE_summary"),
        _ => env!("CARGO_BIN_EXE_weights"),
    };
    let mut child = Command::new(exe)
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("{bin} {args:?} still running after 60 s: it hangs");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn expect(out: &Output, code: i32, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{err}");
    assert!(
        err.starts_with("error: ") && err.trim_end().lines().count() == 1,
        "not one error line: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "{err:?} lacks {n:?}");
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A seeded random ac-yolo-n checkpoint, written by `export --save-weights`.
fn weights() -> PathBuf {
    let w = tmp("n.safetensors");
    if !w.exists() {
        let cfg = root().join("configs/ac-yolo-n.toml");
        let out = run(
            "export",
            &[
                "--config",
                s(&cfg),
                "--imgsz",
                "64",
                "--save-weights",
                s(&w),
                "--out",
                s(&tmp("n.onnx")),
            ],
            &[],
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    w
}

fn fifo(name: &str) -> Option<PathBuf> {
    let p = tmp(name);
    let _ = std::fs::remove_file(&p);
    let ok = Command::new("mkfifo")
        .arg(&p)
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        citrus_core::skip_test("hostile_io fifo cases", "mkfifo is not available");
        return None;
    }
    Some(p)
}

#[test]
fn fifos_and_folders_as_inputs_are_refused_without_hanging() {
    let Some(f) = fifo("pipe") else { return };
    let w = weights();
    let x = tmp("x.npy");
    npy::write(&x, &[1, 3, 64, 64], &vec![0.5; 3 * 64 * 64]).unwrap();
    let cfg = root().join("configs/ac-yolo-n.toml");
    let d = tmp("out");
    let onnx = tmp("m.onnx");
    let imported = tmp("imported.safetensors");
    let fifo_words = ["pipe", "is a device, FIFO or socket, not a regular file"];
    let cases: Vec<(&str, Vec<&str>)> = vec![
        (
            "forward",
            vec!["--weights", s(&w), "--input", s(&f), "--out-dir", s(&d)],
        ),
        (
            "forward",
            vec!["--weights", s(&f), "--input", s(&x), "--out-dir", s(&d)],
        ),
        ("export", vec!["--config", s(&f), "--out", s(&onnx)]),
        ("export", vec!["--weights", s(&f), "--out", s(&onnx)]),
        ("summary", vec!["--config", s(&f)]),
    ];
    for (bin, args) in &cases {
        expect(&run(bin, args, &[]), 1, &fifo_words);
    }
    // PyTorch names exist for the YOLOv7 family only; darknet reads AC-YOLO.
    let v7 = root().join("configs/ca-yolov7-n.toml");
    for (format, config) in [("pytorch", &v7), ("darknet", &cfg)] {
        let args = [
            "import",
            "--format",
            format,
            "--config",
            s(config),
            "--input",
            s(&f),
            "--out",
            s(&imported),
        ];
        expect(&run("weights", &args, &[]), 1, &fifo_words);
    }
    // A folder is named as one.
    let out = run("summary", &["--config", s(d.parent().unwrap())], &[]);
    expect(&out, 1, &["is a folder, not a regular file"]);
}

#[test]
fn outputs_never_replace_inputs_or_device_nodes() {
    let w = weights();
    let before = std::fs::read(&w).unwrap();
    let cfg = root().join("configs/ac-yolo-n.toml");
    let refused = "refusing to overwrite it";
    // export --weights W --out W
    let out = run(
        "export",
        &["--weights", s(&w), "--imgsz", "64", "--out", s(&w)],
        &[],
    );
    expect(&out, 2, &[refused, "n.safetensors"]);
    // The same file through another name.
    let other = tmp(".").join("n.safetensors");
    let out = run(
        "export",
        &["--weights", s(&w), "--imgsz", "64", "--out", s(&other)],
        &[],
    );
    expect(&out, 2, &[refused]);
    // export --save-weights X --out X
    let x = tmp("both.bin");
    let out = run(
        "export",
        &[
            "--config",
            s(&cfg),
            "--imgsz",
            "64",
            "--save-weights",
            s(&x),
            "--out",
            s(&x),
        ],
        &[],
    );
    expect(&out, 2, &[refused, "both.bin"]);
    assert!(!x.exists(), "nothing written");
    // weights import --input X --out X
    let out = run(
        "weights",
        &[
            "import",
            "--format",
            "pytorch",
            "--config",
            s(&cfg),
            "--input",
            s(&w),
            "--out",
            s(&w),
        ],
        &[],
    );
    expect(&out, 2, &[refused]);
    assert_eq!(std::fs::read(&w).unwrap(), before, "the input is unchanged");
    // Device nodes stay device nodes.
    for dev in ["/dev/full", "/dev/null"] {
        if !Path::new(dev).exists() {
            continue;
        }
        let out = run(
            "export",
            &["--weights", s(&w), "--imgsz", "64", "--out", dev],
            &[],
        );
        expect(&out, 2, &[dev, "exists and is a device, FIFO or socket"]);
        assert!(!std::fs::metadata(dev).unwrap().is_file(), "{dev} replaced");
    }
}

#[test]
fn forward_is_sized_before_it_runs_and_refuses_overflow() {
    let w = weights();
    let x = tmp("big.npy");
    npy::write(&x, &[2, 3, 64, 64], &vec![0.5; 2 * 3 * 64 * 64]).unwrap();
    let d = tmp("fwd");
    let args = ["--weights", s(&w), "--input", s(&x), "--out-dir", s(&d)];
    // A budget far below the pass: refused by name before any work.
    let out = run("forward", &args, &[("CITRUS_MAX_TENSOR_BYTES", "1000000")]);
    expect(
        &out,
        1,
        &[
            "the forward pass over",
            "big.npy",
            "over the memory budget of 1000000 bytes",
        ],
    );
    // Under the default budget the same input runs.
    assert!(run("forward", &args, &[]).status.success());
    // Finite values near f32's limit overflow inside the network.
    let huge = tmp("huge.npy");
    npy::write(&huge, &[1, 3, 64, 64], &vec![3.0e38; 3 * 64 * 64]).unwrap();
    let out = run(
        "forward",
        &[
            "--weights",
            s(&w),
            "--input",
            s(&huge),
            "--out-dir",
            s(&tmp("fwd-huge")),
        ],
        &[],
    );
    expect(
        &out,
        1,
        &["huge.npy", "decoded values are not finite", "3e38"],
    );
    assert!(!tmp("fwd-huge").join("decoded.npy").exists());
}
