//! Property tests of the label, data.yaml, COCO JSON, VOC XML, labelme JSON and CVAT XML
//! parsers: arbitrary bytes,
//! and valid files with random byte edits, never panic, and every error names its file.
//! Case counts are small so the whole file runs in a few seconds in CI.

use citrus_data::coco::read_coco;
use citrus_data::cvat::read_cvat;
use citrus_data::label::{LabelCheck, parse_labels};
use citrus_data::labelme::read_labelme;
use citrus_data::voc::read_voc;
use citrus_data::{DataConfig, Label};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 256,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// `seed` with `edits` applied: (position, byte, kind) replaces, inserts or deletes a byte.
fn mutate(seed: &str, edits: &[(usize, u8, u8)]) -> String {
    let mut b = seed.as_bytes().to_vec();
    for &(pos, byte, kind) in edits {
        let at = if b.is_empty() { 0 } else { pos % (b.len() + 1) };
        match kind % 3 {
            0 if at < b.len() => b[at] = byte,
            1 => b.insert(at, byte),
            _ if at < b.len() => {
                b.remove(at);
            }
            _ => {}
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec(any::<(usize, u8, u8)>(), 0..12)
}

/// A fresh folder per test (tests of one binary run in parallel).
fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-prop-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const LABELS: &str = "0 0.5 0.5 0.2 0.1\n1 0.25 0.75 0.1 0.1\n0 0.1 0.2 0.3 0.2 0.3 0.6 0.1 0.6\n";
const YAML: &str =
    "path: ds\ntrain: [train.txt, more]\nval: images/val\nnc: 2\nnames:\n  0: apple\n  1: pear\n";
const COCO: &str = r#"{"images": [{"id": 1, "file_name": "a.png", "width": 40, "height": 30}],
 "categories": [{"id": 1, "name": "orange"}],
 "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [2, 3, 10, 8], "iscrowd": 0}]}"#;
const VOC: &str = "<annotation>\n<filename>a.png</filename>\n<size><width>40</width><height>30</height></size>\n<object><name>orange</name><difficult>0</difficult><bndbox><xmin>3</xmin><ymin>4</ymin><xmax>12</xmax><ymax>11</ymax></bndbox></object>\n</annotation>\n";

const LABELME: &str = r#"{"imagePath": "a.png", "imageWidth": 40, "imageHeight": 30,
 "shapes": [{"label": "orange", "points": [[2, 3], [12, 11]], "shape_type": "rectangle"},
            {"label": "orange", "points": [[20, 3], [30, 3], [25, 9]]}]}"#;
const CVAT: &str = "<annotations>\n<meta><task><labels><label><name>orange</name></label></labels></task></meta>\n<image id=\"0\" name=\"a.png\" width=\"40\" height=\"30\">\n<box label=\"orange\" xtl=\"2\" ytl=\"3\" xbr=\"12\" ybr=\"11\"/>\n</image>\n</annotations>\n";

fn labels_of(text: &str) -> (Vec<Label>, usize, bool) {
    let mut issues = Vec::new();
    let p = parse_labels(
        text,
        Path::new("l.txt"),
        2,
        640,
        480,
        &LabelCheck::default(),
        &mut issues,
    );
    // Every issue names the file and a line of it.
    let lines = text.lines().count();
    for i in &issues {
        assert_eq!(i.file, Path::new("l.txt"));
        assert!(i.line.is_some_and(|l| l >= 1 && l <= lines), "{i}");
    }
    (p.labels, issues.len(), p.reject)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn label_parser_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let _ = labels_of(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn mutated_labels_never_panic(e in edits()) {
        let _ = labels_of(&mutate(LABELS, &e));
    }

    /// A valid row round-trips through `to_row` and the parser within the 6 decimals written.
    #[test]
    fn valid_rows_round_trip(class in 0usize..2, cx in 0.2f32..0.8, cy in 0.2f32..0.8,
                             w in 0.01f32..0.3, h in 0.01f32..0.3) {
        let l = Label { class, cx, cy, w, h };
        let (got, issues, reject) = labels_of(&format!("{}\n", l.to_row()));
        prop_assert_eq!((issues, reject, got.len()), (0, false, 1));
        let g = got[0];
        prop_assert_eq!(g.class, class);
        for (a, b) in [(g.cx, cx), (g.cy, cy), (g.w, w), (g.h, h)] {
            prop_assert!((a - b).abs() < 2e-6, "{:?} vs {:?}", g, l);
        }
    }

    #[test]
    fn yaml_parser_never_panics(e in edits(), junk in prop::collection::vec(any::<u8>(), 0..200)) {
        let yaml = Path::new("/d/data.yaml");
        for text in [mutate(YAML, &e), String::from_utf8_lossy(&junk).into_owned()] {
            if let Err(err) = DataConfig::from_yaml_str(&text, yaml) {
                prop_assert!(err.to_string().contains("/d/data.yaml"), "{}", err);
            }
        }
    }
}

proptest! {
    // These write a file per case: fewer cases.
    #![proptest_config(ProptestConfig { cases: 96, ..config() })]

    #[test]
    fn coco_reader_never_panics(e in edits(), junk in prop::collection::vec(any::<u8>(), 0..200)) {
        let d = tmpdir("coco");
        image::RgbImage::new(40, 30).save(d.join("a.png")).unwrap();
        let json = d.join("ann.json");
        for text in [mutate(COCO, &e), String::from_utf8_lossy(&junk).into_owned()] {
            std::fs::write(&json, &text).unwrap();
            if let Err(err) = read_coco(&json, &d, &LabelCheck::default()) {
                prop_assert!(err.to_string().contains("ann.json"), "{}", err);
            }
        }
    }

    #[test]
    fn voc_reader_never_panics(e in edits(), junk in prop::collection::vec(any::<u8>(), 0..200)) {
        let d = tmpdir("voc");
        image::RgbImage::new(40, 30).save(d.join("a.png")).unwrap();
        let xml = d.join("a.xml");
        for text in [mutate(VOC, &e), String::from_utf8_lossy(&junk).into_owned()] {
            std::fs::write(&xml, &text).unwrap();
            match read_voc(&d, &d, None, &LabelCheck::default()) {
                // Garbage skips its image; it never becomes an image without boxes unless
                // the file really has no usable object (none, or only difficult ones).
                Ok((ds, r)) => {
                    let background = ds.samples.first().is_some_and(|s| s.labels.is_empty());
                    prop_assert!(
                        !background || !text.contains("<object") || text.contains("<difficult>1"),
                        "{:?} became a background: {}", text, r
                    );
                }
                Err(err) => prop_assert!(err.to_string().contains(d.to_str().unwrap()), "{}", err),
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..config() })]

    #[test]
    fn labelme_reader_never_panics(e in edits(), junk in prop::collection::vec(any::<u8>(), 0..200)) {
        let d = tmpdir("labelme");
        image::RgbImage::new(40, 30).save(d.join("a.png")).unwrap();
        let json = d.join("a.json");
        for text in [mutate(LABELME, &e), String::from_utf8_lossy(&junk).into_owned()] {
            std::fs::write(&json, &text).unwrap();
            // One file per image: whatever is wrong is an issue of it, never an error.
            let (_, r) = read_labelme(&d, None, &LabelCheck::default()).unwrap();
            prop_assert_eq!(r.images, 1);
            prop_assert!(r.issues.iter().all(|i| i.file.starts_with(&d)), "{}", r);
        }
    }

    #[test]
    fn cvat_reader_never_panics(e in edits(), junk in prop::collection::vec(any::<u8>(), 0..200)) {
        let d = tmpdir("cvat");
        image::RgbImage::new(40, 30).save(d.join("a.png")).unwrap();
        let xml = d.join("annotations.xml");
        for text in [mutate(CVAT, &e), String::from_utf8_lossy(&junk).into_owned()] {
            std::fs::write(&xml, &text).unwrap();
            match read_cvat(&xml, &d, None, &LabelCheck::default()) {
                Ok((_, r)) => prop_assert!(
                    r.issues.iter().all(|i| i.file.starts_with(&d)), "{}", r
                ),
                Err(err) => prop_assert!(err.to_string().contains("annotations.xml"), "{}", err),
            }
        }
    }
}

#[test]
fn the_seeds_are_valid() {
    let (labels, issues, reject) = labels_of(LABELS);
    assert_eq!((labels.len(), issues, reject), (3, 0, false));
    DataConfig::from_yaml_str(YAML, Path::new("/d/data.yaml")).unwrap();
    let d = tmpdir("seeds");
    image::RgbImage::new(40, 30).save(d.join("a.png")).unwrap();
    std::fs::write(d.join("ann.json"), COCO).unwrap();
    let (ds, r) = read_coco(&d.join("ann.json"), &d, &LabelCheck::default()).unwrap();
    assert!(r.issues.is_empty() && ds.num_boxes() == 1, "{r}");
    std::fs::write(d.join("a.xml"), VOC).unwrap();
    let (ds, r) = read_voc(&d, &d, None, &LabelCheck::default()).unwrap();
    assert!(r.issues.is_empty() && ds.num_boxes() == 1, "{r}");
    let lm = d.join("labelme");
    std::fs::create_dir_all(&lm).unwrap();
    std::fs::write(lm.join("a.json"), LABELME.replace("a.png", "../a.png")).unwrap();
    let (ds, r) = read_labelme(&lm, None, &LabelCheck::default()).unwrap();
    assert!(r.issues.is_empty() && ds.num_boxes() == 2, "{r}");
    std::fs::write(d.join("annotations.xml"), CVAT).unwrap();
    let (ds, r) = read_cvat(&d.join("annotations.xml"), &d, None, &LabelCheck::default()).unwrap();
    assert!(r.issues.is_empty() && ds.num_boxes() == 1, "{r}");
    let _ = std::fs::remove_dir_all(&d);
}
