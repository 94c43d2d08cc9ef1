//! Hostile input II (issue 39), the data crate's binaries: a deeply nested data.yaml that
//! once ran `dataset check` for minutes, a label coordinate of 1e308 reported as "not a
//! finite number", and `anchors` skipping a sample without naming it. Each case asserts the
//! exit code and the words of the message.

use citrus_data::imageio::save_rgb;
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-hostile2-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs a binary of this crate; (exit code, stdout, stderr, seconds).
fn run(bin: &str, args: &[&str]) -> (i32, String, String, Duration) {
    let t = Instant::now();
    let o = Command::new(bin).args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        t.elapsed(),
    )
}

/// Four good images with a box each and `bad.jpg`, whose label is `bad_label`.
fn dataset(d: &Path, bad_label: &str) -> PathBuf {
    std::fs::create_dir_all(d.join("images")).unwrap();
    std::fs::create_dir_all(d.join("labels")).unwrap();
    for (name, wh) in [
        ("a", "0.25 0.25"),
        ("b", "0.3 0.2"),
        ("c", "0.4 0.5"),
        ("e", "0.1 0.15"),
        ("bad", ""),
    ] {
        save_rgb(
            &RgbImage::from_pixel(64, 48, image::Rgb([20, 150, 40])),
            &d.join(format!("images/{name}.jpg")),
            90,
        )
        .unwrap();
        std::fs::write(
            d.join(format!("labels/{name}.txt")),
            format!("0 0.5 0.5 {wh}\n"),
        )
        .unwrap();
    }
    std::fs::write(d.join("labels/bad.txt"), bad_label).unwrap();
    let yaml = d.join("data.yaml");
    std::fs::write(&yaml, "path: .\ntrain: images\nnames: [citrus]\n").unwrap();
    yaml
}

#[test]
fn a_deeply_nested_data_yaml_is_refused_at_once() {
    let d = tmpdir("deep");
    let yaml = d.join("data.yaml");
    // 300 kB of unclosed brackets: over 30 s in the YAML parser before.
    std::fs::write(&yaml, format!("path: {}\n", "[".repeat(300_000))).unwrap();
    let (code, _, err, took) = run(
        env!("CARGO_BIN_EXE_dataset"),
        &["check", yaml.to_str().unwrap()],
    );
    assert_eq!(code, 1, "{err}");
    assert!(took < Duration::from_secs(5), "{took:?}");
    assert_eq!(
        err,
        format!(
            "error: {}:1:70: invalid YAML: nested more than 64 levels deep (brackets `[` and \
             `{{`); a data.yaml needs 3, and deeper nesting is refused before parsing\n",
            yaml.display()
        )
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_coordinate_beyond_f32_is_named_and_anchors_names_what_it_skips() {
    let d = tmpdir("anchors");
    let yaml = dataset(&d, "0 1e308 0.5 0.1 0.1\n");
    let yaml_s = yaml.to_str().unwrap();
    let issue = format!(
        "{}:1: coordinate \"1e308\" is beyond the range of an f32 (+-3.4e38), far outside \
         [0, 1] (sample skipped)",
        d.join("labels/bad.txt").display()
    );
    let (code, out, _, _) = run(env!("CARGO_BIN_EXE_dataset"), &["check", yaml_s]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains(&issue), "{out}");
    // anchors skips the sample, as training does, and now says which and why.
    let args = [
        "--data",
        yaml_s,
        "--n",
        "3",
        "--generations",
        "10",
        "--restarts",
        "2",
    ];
    let (code, out, err, _) = run(env!("CARGO_BIN_EXE_anchors"), &args);
    assert_eq!(code, 0, "{err}");
    assert_eq!(err, format!("warning: {issue}\n"));
    assert!(
        out.contains("5 images, 4 kept") && out.contains("1 skipped"),
        "{out}"
    );
    // --json keeps stdout one object; the warning is on stderr.
    let mut json_args = args.to_vec();
    json_args.push("--json");
    let (code, out, err, _) = run(env!("CARGO_BIN_EXE_anchors"), &json_args);
    assert_eq!(code, 0, "{err}");
    assert!(
        serde_json::from_str::<serde_json::Value>(&out).is_ok(),
        "{out}"
    );
    assert!(err.contains("bad.txt:1: coordinate \"1e308\""), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
