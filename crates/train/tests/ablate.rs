//! The ablation runner end to end on a tiny budget: the CA-YOLOv7 table (YOLOv7,
//! CA-YOLOv7, CA-YOLOv7-MobileNet at nano scale, the yolov7 family training with OTA) on a
//! small synthetic orchard at 64 px, two epochs, two seeds, through the `ablate` binary.
//! One run is interrupted beforehand (stopped after its first epoch, as a killed session
//! leaves it) and must be resumed in place, not retrained; a second call must retrain
//! nothing; the tables must hold every row with its mean and spread over the seeds.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use citrus_train::ablation::{AblationOptions, Table, row_config, table_runs};
use citrus_train::trainer::{TrainOptions, train};
use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The base config of the tiny runs: small batches, no mosaic, the test split kept.
fn base(dir: &Path) -> PathBuf {
    let path = dir.join("base.toml");
    let text = format!(
        r#"{}
[train]
batch = 4
nbs = 4
optimizer = "adamw"
lr0 = 0.004
warmup_epochs = 0.0
close_mosaic = 0
patience = 0
seed = 0
cache_images = true

[augment]
mosaic = 0.0
"#,
        common::TINY_MODEL
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn ablate(args: &[&str], opts: &AblationOptions) -> (String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .args(args)
        .arg("--data")
        .arg(&opts.data)
        .arg("--base")
        .arg(&opts.base)
        .arg("--configs")
        .arg(&opts.configs)
        .arg("--runs")
        .arg(&opts.runs)
        .arg("--out")
        .arg(&opts.out)
        .output()
        .unwrap();
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "ablate failed:\n{err}");
    (out, err)
}

fn csv_rows(run: &Path) -> usize {
    std::fs::read_to_string(run.join("results.csv"))
        .unwrap()
        .lines()
        .count()
        - 1
}

#[test]
fn ca_yolov7_table_trains_resumes_and_reports() {
    let tmp = common::tmp_dir("ablate", "table");
    let synth = citrus_data::synth::write_dataset(
        &tmp.join("data"),
        &citrus_data::synth::SynthOptions {
            images: 12,
            seed: 7,
            val_fraction: 0.25,
            test_fraction: 0.25,
            ..Default::default()
        },
    )
    .unwrap();
    let opts = AblationOptions {
        table: Table::CaYolov7,
        configs: root().join("configs"),
        base: base(&tmp),
        data: synth.yaml.display().to_string(),
        imgsz: 64,
        epochs: 2,
        seeds: 2,
        runs: tmp.join("runs"),
        out: tmp.join("out"),
        device: None,
        only: vec![],
        sets: vec![],
    };
    // An interrupted run: row 2 (CA-YOLOv7), seed 1, stopped after epoch 1 of 2.
    let row = Table::CaYolov7.rows()[1];
    let cfg = row_config(&opts, &row, 1).unwrap();
    let interrupted = train(
        cfg,
        None,
        &TrainOptions {
            runs_root: table_runs(&opts),
            stop_after: Some(1),
            device: None,
        },
    )
    .unwrap();
    assert_eq!(interrupted.epochs_run, 1);
    let run = table_runs(&opts).join("ca-yolov7-s1");
    assert_eq!(interrupted.run_dir, run);

    let args = [
        "--table",
        "ca-yolov7",
        "--imgsz",
        "64",
        "--epochs",
        "2",
        "--seeds",
        "2",
    ];
    let (stdout, stderr) = ablate(&args, &opts);
    assert!(
        stderr.contains("ca-yolov7 CA-YOLOv7 (seed 1): resuming"),
        "{stderr}"
    );
    assert_eq!(stderr.matches(": training").count(), 5, "{stderr}");
    assert_eq!(
        csv_rows(&run),
        2,
        "the interrupted run resumed to its 2 epochs"
    );
    let runs: Vec<_> = std::fs::read_dir(table_runs(&opts))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(runs.len(), 6, "one folder per row and seed: {runs:?}");

    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(opts.out.join("ca-yolov7.json")).unwrap())
            .unwrap();
    let rows = json["rows"].as_array().unwrap();
    let keys: Vec<&str> = rows.iter().map(|r| r["key"].as_str().unwrap()).collect();
    assert_eq!(keys, ["yolov7", "ca-yolov7", "ca-yolov7-mobilenet"]);
    assert_eq!(json["seeds"], serde_json::json!([0, 1]));
    let mut params = Vec::new();
    for r in rows {
        let runs = r["runs"].as_array().unwrap();
        assert_eq!(runs.len(), 2);
        for k in ["precision", "recall", "map50", "map50_95"] {
            let vals: Vec<f64> = runs
                .iter()
                .map(|x| x["metrics"][k].as_f64().unwrap())
                .collect();
            assert!(
                vals.iter().all(|v| (0.0..=1.0).contains(v)),
                "{k}: {vals:?}"
            );
            let st = &r["stats"][k];
            let mean = (vals[0] + vals[1]) / 2.0;
            let std = (vals[0] - vals[1]).abs() / 2f64.sqrt();
            assert!((st["mean"].as_f64().unwrap() - mean).abs() < 1e-12, "{st}");
            assert!((st["std"].as_f64().unwrap() - std).abs() < 1e-12, "{st}");
        }
        for k in ["ap_small", "ar_small"] {
            let v = r["stats"][k]["mean"].as_f64().unwrap();
            assert!(v == -1.0 || (0.0..=1.0).contains(&v), "{k} {v}");
        }
        for k in ["params", "gflops", "train_images_per_s"] {
            assert!(r["stats"][k]["mean"].as_f64().unwrap() > 0.0, "{k}: {r}");
        }
        params.push(r["stats"]["params"]["mean"].as_f64().unwrap());
    }
    // Coordinate Attention adds parameters; the MobileNet backbone is a different network.
    assert!(
        params[1] > params[0] && params[2] != params[1],
        "{params:?}"
    );
    let md = std::fs::read_to_string(opts.out.join("ca-yolov7.md")).unwrap();
    assert_eq!(stdout.lines().next(), md.lines().next());
    for label in [
        "| YOLOv7 |",
        "| CA-YOLOv7 |",
        "| CA-YOLOv7-MobileNet |",
        "mAP50-95",
        "APs",
        "±",
    ] {
        assert!(md.contains(label), "{label} missing:\n{md}");
    }

    // Again: nothing is retrained, the tables are the same.
    let mtime = |p: &Path| {
        std::fs::metadata(p.join("results.csv"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let before = mtime(&run);
    let (_, stderr) = ablate(&args, &opts);
    assert_eq!(stderr.matches("not retrained").count(), 6, "{stderr}");
    assert!(!stderr.contains(": training"), "{stderr}");
    assert_eq!(mtime(&run), before);
    assert_eq!(
        std::fs::read_to_string(opts.out.join("ca-yolov7.md")).unwrap(),
        md
    );

    // Another budget in the same runs folder is refused, not mixed in.
    let o = Command::new(env!("CARGO_BIN_EXE_ablate"))
        .args(["--table", "ca-yolov7", "--imgsz", "64", "--epochs", "3"])
        .arg("--data")
        .arg(&opts.data)
        .arg("--base")
        .arg(&opts.base)
        .arg("--configs")
        .arg(&opts.configs)
        .arg("--runs")
        .arg(&opts.runs)
        .arg("--out")
        .arg(&opts.out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("other settings"), "{err}");
    std::fs::remove_dir_all(&tmp).unwrap();
}

/// Usage errors exit 2 and name the flag; a size no row's stride divides names the row; an
/// unknown `--rows` key names the table's keys.
#[test]
fn bad_flags_are_usage_errors() {
    let tmp = common::tmp_dir("ablate", "usage");
    let run = |extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_ablate"))
            .args(extra)
            .arg("--base")
            .arg(base(&tmp))
            .arg("--configs")
            .arg(root().join("configs"))
            .arg("--runs")
            .arg(tmp.join("runs"))
            .arg("--out")
            .arg(tmp.join("out"))
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let common = ["--data", "synthetic", "--epochs", "1"];
    let (code, err) = run(&[&["--table", "yolov9", "--imgsz", "64"], &common[..]].concat());
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--table") && err.contains("ac-yolo or ca-yolov7"),
        "{err}"
    );
    let (code, err) = run(&[&["--table", "ac-yolo", "--imgsz", "48"], &common[..]].concat());
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("row yolov4") && err.contains("stride 32"),
        "{err}"
    );
    let (code, err) = run(&[
        "--table",
        "ac-yolo",
        "--imgsz",
        "64",
        "--data",
        "synthetic",
        "--epochs",
        "0",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--epochs"), "{err}");
    let (code, err) = run(&[
        &[
            "--table",
            "ca-yolov7",
            "--imgsz",
            "64",
            "--rows",
            "ca-yolov7,yolov4",
        ],
        &common[..],
    ]
    .concat());
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--rows") && err.contains("\"yolov4\"") && err.contains("ca-yolov7-mobilenet"),
        "{err}"
    );
    // A misspelt --set key is refused by the config schema, before any training.
    let (code, err) = run(&[
        &[
            "--table",
            "ca-yolov7",
            "--imgsz",
            "64",
            "--set",
            "loss.assigne=yolov5",
        ],
        &common[..],
    ]
    .concat());
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("assigne") && err.contains("--set"), "{err}");
    assert!(!tmp.join("runs").exists() && !tmp.join("out").exists());
    std::fs::remove_dir_all(&tmp).unwrap();
}

/// The AC-YOLO table at one seed and one epoch: its four rows, in the paper's order, and
/// one seed's table has no spread column.
#[test]
fn ac_yolo_table_runs_every_row() {
    let tmp = common::tmp_dir("ablate", "ac-yolo");
    let synth = citrus_data::synth::write_dataset(
        &tmp.join("data"),
        &citrus_data::synth::SynthOptions {
            images: 8,
            seed: 3,
            val_fraction: 0.25,
            test_fraction: 0.25,
            ..Default::default()
        },
    )
    .unwrap();
    let opts = AblationOptions {
        table: Table::AcYolo,
        configs: root().join("configs"),
        base: base(&tmp),
        data: synth.yaml.display().to_string(),
        imgsz: 64,
        epochs: 1,
        seeds: 1,
        runs: tmp.join("runs"),
        out: tmp.join("out"),
        device: None,
        only: vec![],
        sets: vec![],
    };
    let (stdout, _) = ablate(
        &["--table", "ac-yolo", "--imgsz", "64", "--epochs", "1"],
        &opts,
    );
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(opts.out.join("ac-yolo.json")).unwrap())
            .unwrap();
    let labels: Vec<&str> = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["label"].as_str().unwrap())
        .collect();
    assert_eq!(
        labels,
        ["YOLOv4", "+AC", "+AC +Mish", "AC-YOLO (+CBAM, P2-P4)"]
    );
    // The AC network adds parameters; P2-P4 with 3-conv blocks is a different network.
    let params: Vec<f64> = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["stats"]["params"]["mean"].as_f64().unwrap())
        .collect();
    assert!(
        params[1] > params[0] && params[2] == params[1],
        "{params:?}"
    );
    assert!(
        stdout.contains("| +AC +Mish |") && !stdout.contains('±'),
        "{stdout}"
    );
    std::fs::remove_dir_all(&tmp).unwrap();
}
