//! `summary` on hostile configs and sizes (issue 16): refused values exit 2 with the field,
//! the value and the bound in one line, before anything is allocated.

use std::path::Path;
use std::process::Command;

fn summary(config_text: &str, args: &[&str]) -> (i32, String, String) {
    let dir = std::env::temp_dir().join(format!("citrus-summary-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(format!("c{}.toml", args.len() + config_text.len()));
    std::fs::write(&file, config_text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_summary"))
        .arg("--config")
        .arg(&file)
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn nano() -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
    )
    .unwrap()
}

#[test]
fn summary_refuses_hostile_configs_and_sizes() {
    let n = nano();
    // Out-of-memory aborts (exit 134) before; usage errors with the bound now.
    for (from, to, words) in [
        (
            "width = 0.25",
            "width = 1000",
            "model.width = 1000 is outside 0.01..=2",
        ),
        (
            "num_classes = 1",
            "num_classes = 100000000",
            "model.num_classes = 100000000 is outside 1..=10000",
        ),
    ] {
        let (code, _, err) = summary(&n.replace(from, to), &["--imgsz", "64"]);
        assert_eq!(code, 2, "{to}: {err}");
        assert!(err.contains(words), "{to}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    }
    for (imgsz, words) in [
        ("0", "--imgsz = 0 is outside 16..=8192"),
        ("1000000", "is outside 16..=8192"),
        ("40", "multiple of the model's stride 16"),
    ] {
        let (code, _, err) = summary(&n, &["--imgsz", imgsz]);
        assert_eq!(code, 2, "--imgsz {imgsz}: {err}");
        assert!(err.contains(words), "--imgsz {imgsz}: {err}");
    }
    // A config that is not TOML is a runtime error naming the file (exit 1).
    let (code, _, err) = summary("[model\nname = ", &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains(".toml"), "{err}");
    // And the shipped config still summarises, to the published count.
    let (code, out, err) = summary(&n, &["--imgsz", "640", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["params"], 850_291, "{out}");
}
