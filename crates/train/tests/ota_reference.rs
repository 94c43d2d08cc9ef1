//! The OTA assignment and loss against the numpy reference of
//! `benches/loss/ota_reference.py` on its hand cases (`fixtures/ota_reference.json`): the
//! matched `(image, anchor, gy, gx, target)` tuples of every level, in order, and the box,
//! objectness and class losses and the total. The script's cases include dynamic k above 1,
//! candidates two boxes take (resolved to the cheaper box), candidates matched to another
//! box than the one that generated them, P2-P4 strides, three classes, label smoothing and
//! an image without boxes. When numpy is there, the script is re-run and must write the
//! committed fixture.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::prelude::*;
use citrus_model::HeadSpec;
use citrus_train::loss::{Assigner, LossSettings, Target, YoloLoss, ota};
use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ota_reference.json")
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn u(v: &Value) -> usize {
    v.as_u64().unwrap() as usize
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| f(x) as f32).collect()
}

fn spec(case: &Value) -> HeadSpec {
    let anchors = case["anchors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|lvl| {
            let a: Vec<[f32; 2]> = lvl
                .as_array()
                .unwrap()
                .iter()
                .map(|p| [f(&p[0]) as f32, f(&p[1]) as f32])
                .collect();
            [a[0], a[1], a[2]]
        })
        .collect();
    HeadSpec {
        strides: case["strides"].as_array().unwrap().iter().map(u).collect(),
        anchors,
        num_classes: u(&case["num_classes"]),
    }
}

fn targets(case: &Value) -> Vec<Target> {
    case["targets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| Target {
            batch_index: u(&t["image"]),
            class: u(&t["class"]),
            cx: f(&t["cx"]) as f32,
            cy: f(&t["cy"]) as f32,
            w: f(&t["w"]) as f32,
            h: f(&t["h"]) as f32,
        })
        .collect()
}

fn maps(case: &Value, device: &Device) -> Vec<Tensor<4>> {
    case["maps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let s: Vec<usize> = m["shape"].as_array().unwrap().iter().map(u).collect();
            let data = TensorData::new(floats(&m["values"]), [s[0], s[1], s[2], s[3]]);
            Tensor::<4>::from_data(data, device)
        })
        .collect()
}

fn settings(case: &Value) -> LossSettings {
    let s = &case["settings"];
    LossSettings {
        assigner: Assigner::Ota,
        box_gain: f(&s["box_gain"]) as f32,
        obj_gain: f(&s["obj_gain"]) as f32,
        cls_gain: f(&s["cls_gain"]) as f32,
        anchor_t: f(&s["anchor_t"]) as f32,
        balance: floats(&s["balance"]),
        iou_ratio: f(&s["iou_ratio"]) as f32,
        label_smoothing: f(&s["label_smoothing"]) as f32,
        detach_alpha: true,
    }
}

#[test]
fn ota_matches_and_losses_equal_the_reference() {
    let text = std::fs::read_to_string(fixture()).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    let cases = doc["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    let device = Device::flex();
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let (spec, targets, maps) = (spec(case), targets(case), maps(case, &device));
        let got = ota::assign(&spec, &maps, &targets, 4.0);
        let want = case["matches"].as_array().unwrap();
        assert_eq!(got.len(), want.len(), "{name}: levels");
        for (lvl, (g, w)) in got.iter().zip(want).enumerate() {
            let g: Vec<[usize; 5]> = g
                .iter()
                .map(|m| {
                    assert_eq!(m.level, lvl);
                    assert_eq!(m.slot.class, targets[m.target].class);
                    [m.slot.batch, m.slot.anchor, m.slot.gj, m.slot.gi, m.target]
                })
                .collect();
            let w: Vec<[usize; 5]> = w
                .as_array()
                .unwrap()
                .iter()
                .map(|m| ["image", "anchor", "gy", "gx", "target"].map(|k| u(&m[k])))
                .collect();
            assert_eq!(
                g, w,
                "{name}: level {lvl} matches (image, anchor, gy, gx, target)"
            );
        }
        let imgsz = u(&case["grids"][0][0]) * spec.strides[0];
        let loss = YoloLoss::with_settings(spec.clone(), settings(case), imgsz);
        let out = loss.forward(maps, &targets);
        let want = &case["loss"];
        for (part, got) in [
            ("box", out.box_loss as f64),
            ("obj", out.obj_loss as f64),
            ("cls", out.cls_loss as f64),
            ("total", out.total.into_scalar::<f32>() as f64),
        ] {
            let w = f(&want[part]);
            assert!(
                (got - w).abs() <= 1e-6 + 1e-4 * w.abs(),
                "{name}: {part} loss {got} vs reference {w}"
            );
        }
        eprintln!("{name}: matches and losses equal the reference");
    }
}

/// The committed fixture is what the script writes (skipped without numpy).
#[test]
fn fixture_is_what_the_script_writes() {
    let py = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let has_numpy = Command::new(&py)
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_numpy {
        citrus_core::skip_test(
            "fixture_is_what_the_script_writes",
            &format!("`{py} -c \"import numpy\"` fails (set PYTHON to a Python with numpy)"),
        );
        return;
    }
    let out = std::env::temp_dir().join(format!("citrus-ota-ref-{}.json", std::process::id()));
    let o = Command::new(&py)
        .arg(root().join("benches/loss/ota_reference.py"))
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let fresh = std::fs::read_to_string(&out).unwrap();
    std::fs::remove_file(&out).unwrap();
    let committed = std::fs::read_to_string(fixture()).unwrap();
    let (a, b): (Value, Value) = (
        serde_json::from_str(&fresh).unwrap(),
        serde_json::from_str(&committed).unwrap(),
    );
    assert!(
        a == b,
        "re-run benches/loss/ota_reference.py: the fixture is stale"
    );
}
