//! The Burn-free `coco_eval` binary, run as a user would: the same table and JSON as
//! `eval --coco-gt` (crates/train/tests/eval_cli.rs), the same exit codes.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use citrus_metrics::CocoStats;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/coco")
        .join(name)
}

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-coco-eval-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn coco_eval() -> Command {
    Command::new(env!("CARGO_BIN_EXE_coco_eval"))
}

#[test]
fn writes_pycocotools_numbers() {
    let out = tmp_dir("ok").join("sub/metrics.json");
    let o = coco_eval()
        .arg("--coco-gt")
        .arg(fixture("case00_gt.json"))
        .arg("--coco-dt")
        .arg(fixture("case00_dt.json"))
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8(o.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 12);
    let theirs: CocoStats =
        serde_json::from_str(&std::fs::read_to_string(fixture("case00_expected.json")).unwrap())
            .unwrap();
    let ours: CocoStats = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for (a, b) in ours.to_array().iter().zip(theirs.to_array()) {
        assert!((a - b).abs() <= 1e-12, "{a} vs {b}");
    }
    // pycocotools' table to the digit.
    for (line, want) in stdout.lines().zip(theirs.to_array()) {
        assert_eq!(
            line.rsplit(" = ").next().unwrap(),
            format!("{want:.3}"),
            "{line}"
        );
    }
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("annotations"),
        "the count line goes to stderr"
    );
}

#[test]
fn errors_exit_1_and_usage_exits_2() {
    let dir = tmp_dir("err");
    let bad = dir.join("bad_dt.json");
    std::fs::write(
        &bad,
        r#"[{"image_id": 123456, "category_id": 1, "bbox": [0,0,1,1], "score": 0.5}]"#,
    )
    .unwrap();
    let o = coco_eval()
        .arg("--coco-gt")
        .arg(fixture("case00_gt.json"))
        .arg("--coco-dt")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error: ") && err.contains("bad_dt.json") && err.contains("123456"),
        "{err}"
    );

    let o = coco_eval()
        .arg("--coco-gt")
        .arg(dir.join("missing.json"))
        .arg("--coco-dt")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.json"));

    let o = coco_eval()
        .arg("--coco-gt")
        .arg(fixture("case00_gt.json"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--coco-dt"));
}

/// A FIFO as ground truth is refused before it is opened (opening it would block until a
/// writer comes): exit 1 at once, naming the path.
#[cfg(unix)]
#[test]
fn fifo_is_refused_without_blocking() {
    let fifo = tmp_dir("fifo").join("gt.fifo");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success(), "mkfifo failed");
    let mut child = coco_eval()
        .arg("--coco-gt")
        .arg(&fifo)
        .arg("--coco-dt")
        .arg(fixture("case00_dt.json"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("coco_eval blocked on the FIFO");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let o = child.wait_with_output().unwrap();
    assert_eq!(status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!(
            "{} is a device, FIFO or socket, not a regular file",
            fifo.display()
        )),
        "{err}"
    );
}
