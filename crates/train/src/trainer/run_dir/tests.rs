use super::*;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-rundir-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A 3-epoch config of a tiny model, written into `run`, and a state after
/// `epochs_done` epochs whose checkpoint folder holds a real EMA file of that model.
fn fixture(run: &RunDir, epochs_done: usize) -> TrainState {
    let text = r#"
[model]
name = "tiny"
family = "ac-yolo"
num_classes = 1
act = "mish"
backbone_act = "mish"
width = 0.125
depth = 0.33
levels = [2, 3, 4]
anchors = [[[4.0, 4.0], [6.0, 6.0], [8.0, 8.0]], [[10.0, 10.0], [12.0, 12.0], [16.0, 16.0]], [[20.0, 20.0], [26.0, 26.0], [32.0, 32.0]]]

[train]
data = "synthetic"
imgsz = 64
epochs = 3
batch = 4
"#;
    let cfg: RunConfig = toml::from_str(text).unwrap();
    let hash = run.write_config(&cfg).unwrap();
    let (_, ck) = run.checkpoint(epochs_done);
    std::fs::create_dir_all(&ck).unwrap();
    for f in ["model.bpk", "optim.bpk"] {
        std::fs::write(ck.join(f), b"x").unwrap();
    }
    let device = citrus_model::device::device(None).unwrap();
    let model = citrus_model::Detector::new(&cfg.model, &device);
    checkpoint::save(&model, &ck.join("ema.safetensors"), &[]).unwrap();
    TrainState {
        epochs_done,
        steps: 0,
        ema_updates: 0,
        best_fitness: 0.0,
        best_epoch: 0,
        checkpoint: format!("ckpt/epoch-{epochs_done}"),
        anchors: cfg.model.anchors.clone(),
        num_classes: 1,
        config_hash: Some(hash),
    }
}

#[test]
fn names_are_one_component_and_never_reused() {
    let root = tmp("names");
    let a = RunDir::create(&root, "exp").unwrap();
    let b = RunDir::create(&root, "exp").unwrap();
    assert_eq!(a.path(), root.join("exp"));
    assert_eq!(b.path(), root.join("exp2"));
    // A probe name nothing else uses, so a stray `/tmp/x` cannot fail the check below.
    let probe = format!("citrus-escape-probe-{}", std::process::id());
    let escape = format!("../../{probe}");
    for bad in [escape.as_str(), "a/b", "..", ".", "", "/abs"] {
        let e = RunDir::create(&root, bad).unwrap_err().to_string();
        assert!(e.contains("train.name"), "{bad}: {e}");
    }
    // Nothing was made where the escaping name points, nor on the way there.
    assert!(root.ancestors().take(3).all(|d| !d.join(&probe).exists()));
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn open_removes_what_an_interruption_left() {
    let root = tmp("open");
    let run = RunDir::create(&root, "r").unwrap();
    let row = |epoch| EpochRow {
        epoch,
        losses: [0.1, 0.2, 0.3],
        precision: 0.5,
        recall: 0.5,
        map50: 0.5,
        map50_95: 0.25,
        lr: 0.01,
        epoch_s: 1.0,
        images_per_s: 2.0,
        val_s: 0.5,
        val_images_per_s: 4.0,
    };
    for e in 1..=3 {
        // Skip plotting noise: write rows directly.
        let p = run.results_csv();
        let mut text = std::fs::read_to_string(&p).unwrap_or(format!("{CSV_HEADER}\n"));
        text.push_str(&row(e).to_csv());
        text.push('\n');
        std::fs::write(&p, text).unwrap();
    }
    for e in [2, 3] {
        let (_, full) = run.checkpoint(e);
        std::fs::create_dir_all(&full).unwrap();
        std::fs::write(full.join("ema.safetensors.tmp"), b"x").unwrap();
    }
    std::fs::create_dir_all(run.path().join("weights")).unwrap();
    std::fs::write(run.path().join("weights/last.safetensors.tmp"), b"x").unwrap();
    std::fs::write(run.path().join("state.tmp"), b"x").unwrap();
    let st = fixture(&run, 2);
    run.write_state(&st).unwrap();

    let (run, s) = RunDir::open(run.path()).unwrap();
    assert_eq!(s.epochs_done, 2);
    let csv = std::fs::read_to_string(run.results_csv()).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(run.checkpoint(2).1.is_dir() && !run.checkpoint(3).1.exists());
    assert!(!run.checkpoint(2).1.join("ema.safetensors.tmp").exists());
    assert!(!run.path().join("weights/last.safetensors.tmp").exists());
    assert!(!run.path().join("state.tmp").exists());
    std::fs::remove_dir_all(&root).unwrap();
}

/// A run whose files were tampered with after epoch 1 of 3: each disagreement is a
/// [`ResumeError`] naming the file, found before the run folder is touched.
#[test]
fn open_refuses_files_that_disagree() {
    let root = tmp("disagree");
    let run = RunDir::create(&root, "r").unwrap();
    let good = fixture(&run, 1);
    let row = "1,0.1,0.1,0.1,0.5,0.5,0.5,0.25,0.01,1.0,2.0,0.5,4.0";
    let csv = format!("{CSV_HEADER}\n{row}\n");
    std::fs::write(run.results_csv(), &csv).unwrap();
    let refuse = |edit: &dyn Fn(&mut TrainState), file: &str, words: &str| {
        let mut s = good.clone();
        edit(&mut s);
        run.write_state(&s).unwrap();
        let e = RunDir::open(run.path()).unwrap_err();
        let Error::Resume(r) = &e else {
            panic!("{e:?}")
        };
        assert!(r.path.ends_with(file), "{e}");
        assert!(e.to_string().contains(words), "{e}");
    };
    refuse(
        &|s| s.epochs_done = 99_999_999_999,
        "state.json",
        "epochs_done = 99999999999 is more than the 3 epochs",
    );
    refuse(
        &|s| s.checkpoint = "../../x".into(),
        "state.json",
        "checkpoint = \"../../x\"",
    );
    refuse(
        &|s| s.best_epoch = 2,
        "state.json",
        "best_epoch = 2 is after epochs_done = 1",
    );
    refuse(&|s| s.num_classes = 5, "state.json", "num_classes = 5");
    refuse(
        &|s| s.config_hash = Some("0".into()),
        "config.toml",
        "differs from the config",
    );
    // Two epochs done but one row; a checkpoint of another width.
    let (_, ck2) = run.checkpoint(2);
    std::fs::create_dir_all(&ck2).unwrap();
    for f in ["model.bpk", "optim.bpk", "ema.safetensors"] {
        std::fs::copy(run.checkpoint(1).1.join(f), ck2.join(f)).unwrap();
    }
    refuse(
        &|s| {
            s.epochs_done = 2;
            s.checkpoint = "ckpt/epoch-2".into();
        },
        "results.csv",
        "holds 1 rows where state.json says epochs 1 to 2 are done",
    );
    // The file repeated three times (header and row each time): refused, not resumed with
    // three rows of epoch 1.
    std::fs::write(run.results_csv(), csv.repeat(3)).unwrap();
    refuse(
        &|_| {},
        "results.csv",
        "holds 5 rows where state.json says epochs 1 to 1 are done",
    );
    std::fs::write(run.results_csv(), &csv).unwrap();
    let mut wide = crate::config::RunConfig::from_file(run.config_path()).unwrap();
    wide.model.width = 0.25;
    let device = citrus_model::device::device(None).unwrap();
    let other = citrus_model::Detector::new(&wide.model, &device);
    checkpoint::save(&other, &run.checkpoint(1).1.join("ema.safetensors"), &[]).unwrap();
    refuse(&|_| {}, "ema.safetensors", "model.width = 0.25 where");
    // Nothing was cleaned up by the refused opens: the extra checkpoint is still there.
    assert!(ck2.is_dir());
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn csv_row_format_is_stable() {
    let r = EpochRow {
        epoch: 3,
        losses: [0.123456, 0.5, 1.0],
        precision: 0.9,
        recall: 0.8,
        map50: 0.7,
        map50_95: 0.6,
        lr: 0.0012346,
        epoch_s: 12.34,
        images_per_s: 5.678,
        val_s: 3.21,
        val_images_per_s: 59.81,
    };
    assert_eq!(
        r.to_csv(),
        "3,0.12346,0.50000,1.00000,0.90000,0.80000,0.70000,0.60000,0.001235,12.3,5.68,3.2,59.81"
    );
}
