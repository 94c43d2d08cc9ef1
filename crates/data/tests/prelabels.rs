//! Pre-labels for correction: a detector's boxes written in each of the five formats read
//! back through the conversion's reader with the same boxes and class names (YOLO within
//! its 6 decimals, the others within 1e-3 px), scores where the format carries them, and
//! `convert` into labelme and CVAT and back; a folder's existing files are never replaced
//! unless an earlier pre-label run into it wrote them (hostile input II: `predict
//! --save-labels ds` replaced a dataset's ground truth).

use citrus_core::geometry::Detection;
use citrus_data::convert::{ConvertOptions, Format, convert, read_any};
use citrus_data::imageio::save_rgb;
use citrus_data::prelabels::{
    LabelFormat, MARKER, PreLabel, check_prelabels_dir, write_labelme, write_prelabels,
    write_prelabels_with_inputs, write_yolo,
};
use citrus_data::sample::Dataset;
use image::RgbImage;
use std::path::{Path, PathBuf};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-prelabels-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn names() -> Vec<String> {
    ["orange", "leaf & co", "<green>"]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

fn det(class: usize, bbox: [f32; 4], score: f32) -> Detection {
    Detection { bbox, score, class }
}

/// Three photos in `photos/`: boxes of every class, boxes on each image edge (one a little
/// past it, to be clipped), a whole-image box, and a photo without boxes.
fn photo_set(d: &Path) -> Vec<PreLabel> {
    let photos = d.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    let mk = |name: &str, w: u32, h: u32| {
        let p = photos.join(name);
        save_rgb(
            &RgbImage::from_pixel(w, h, image::Rgb([30, 140, 40])),
            &p,
            90,
        )
        .unwrap();
        p
    };
    vec![
        PreLabel {
            image: mk("a.jpg", 200, 100),
            width: 200,
            height: 100,
            boxes: vec![
                det(0, [0.0, 0.0, 37.25, 20.5], 0.91),
                det(1, [150.125, 60.5, 200.0, 100.0], 0.5),
                det(2, [10.3, 20.7, 90.9, 80.1], 0.333),
                det(0, [-0.4, 40.0, 12.6, 55.55], 0.26),
            ],
        },
        PreLabel {
            image: mk("b.png", 160, 120),
            width: 160,
            height: 120,
            boxes: vec![
                det(2, [0.0, 0.0, 160.0, 120.0], 0.7),
                det(2, [33.3, 44.4, 55.5, 66.6], 0.25),
                det(0, [100.01, 5.5, 159.99, 120.3], 0.99),
            ],
        },
        PreLabel {
            image: mk("c.jpg", 64, 48),
            width: 64,
            height: 48,
            boxes: vec![],
        },
    ]
}

/// The boxes as written: clipped to the image.
fn clipped(p: &PreLabel) -> Vec<(usize, [f32; 4])> {
    let (w, h) = (p.width as f32, p.height as f32);
    p.boxes
        .iter()
        .map(|d| {
            let [x1, y1, x2, y2] = d.bbox;
            (
                d.class,
                [
                    x1.clamp(0.0, w),
                    y1.clamp(0.0, h),
                    x2.clamp(0.0, w),
                    y2.clamp(0.0, h),
                ],
            )
        })
        .collect()
}

/// Every sample of `ds` has the boxes of its pre-label (matched by file name), in order,
/// within `tol_px` pixels.
fn assert_same_boxes(ds: &Dataset, set: &[PreLabel], tol_px: f32, what: &str) {
    assert_eq!(ds.len(), set.len(), "{what}");
    for p in set {
        let name = p.image.file_name().unwrap();
        let s = ds
            .samples
            .iter()
            .find(|s| s.image.file_name() == Some(name))
            .unwrap_or_else(|| panic!("{what}: no sample for {name:?}"));
        assert_eq!((s.width, s.height), (p.width, p.height), "{what}");
        let want = clipped(p);
        assert_eq!(s.labels.len(), want.len(), "{what}: {name:?}");
        for (l, (class, b)) in s.labels.iter().zip(&want) {
            assert_eq!(l.class, *class, "{what}: {name:?}");
            let got = l.xyxy();
            let scale = [p.width, p.height, p.width, p.height].map(|v| v as f32);
            for i in 0..4 {
                let err = (got[i] * scale[i] - b[i]).abs();
                assert!(err <= tol_px, "{what}: {name:?} {got:?} vs {b:?}: {err} px");
            }
        }
    }
}

/// Reads a written set back as `convert --from FORMAT` does; no issue, all kept.
fn read_back(from: Format, input: &Path, opts: &ConvertOptions) -> Dataset {
    let mut splits = read_any(from, input, opts).unwrap();
    assert_eq!(splits.len(), 1);
    let (_, ds, r) = splits.remove(0);
    assert!(r.issues.is_empty() && r.skipped == 0, "{from}: {r}");
    assert_eq!((r.kept, r.labelled, r.boxes), (3, 2, 7), "{from}: {r}");
    ds
}

#[test]
fn every_format_reads_back_with_the_same_boxes() {
    let d = tmpdir("roundtrip");
    let set = photo_set(&d);
    let names = names();
    let photos = ConvertOptions {
        images: Some(d.join("photos")),
        ..Default::default()
    };
    let with_names = ConvertOptions {
        names: Some(names.clone()),
        ..Default::default()
    };
    for format in Format::ALL {
        let out = d.join(format!("out-{format}"));
        let files = write_prelabels(&out, format, &set, &names).unwrap();
        assert!(files.iter().all(|f| f.is_file()), "{files:?}");
        let (input, opts, tol) = match format {
            LabelFormat::Yolo => (out.join("data.yaml"), ConvertOptions::default(), 0.0),
            LabelFormat::Coco => (out.join("annotations.json"), photos.clone(), 1e-3),
            LabelFormat::Voc => (
                out.clone(),
                ConvertOptions {
                    names: Some(names.clone()),
                    ..photos.clone()
                },
                1e-3,
            ),
            LabelFormat::Labelme => (out.clone(), with_names.clone(), 1e-3),
            LabelFormat::Cvat => (out.join("annotations.xml"), photos.clone(), 1e-3),
        };
        let ds = read_back(format, &input, &opts);
        assert_eq!(ds.class_names, names, "{format}");
        if format == LabelFormat::Yolo {
            // Normalised to 6 decimals: a corner is off by at most 0.75e-6 of the side.
            for (s, p) in ds.samples.iter().zip(&set) {
                assert_same_boxes(
                    &Dataset {
                        samples: vec![s.clone()],
                        ..Default::default()
                    },
                    std::slice::from_ref(p),
                    1e-6 * p.width.max(p.height) as f32,
                    "yolo",
                );
            }
        } else {
            assert_same_boxes(&ds, &set, tol, format.name());
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn yolo_and_coco_layouts_and_scores() {
    let d = tmpdir("layout");
    let set = photo_set(&d);
    let names = names();
    // Twice: the second run finds its images linked already and writes the same files.
    write_prelabels(&d.join("yolo"), LabelFormat::Yolo, &set, &names).unwrap();
    let yolo = write_prelabels(&d.join("yolo"), LabelFormat::Yolo, &set, &names).unwrap();
    let rel: Vec<String> = yolo
        .iter()
        .map(|p| {
            p.strip_prefix(d.join("yolo"))
                .unwrap()
                .display()
                .to_string()
        })
        .collect();
    assert_eq!(
        rel,
        [
            "labels/a.txt",
            "labels/b.txt",
            "labels/c.txt",
            "classes.txt",
            "train.txt",
            "data.yaml"
        ]
    );
    let a = std::fs::read_to_string(d.join("yolo/labels/a.txt")).unwrap();
    assert!(
        a.starts_with("0 0.093125 0.102500 0.186250 0.205000\n"),
        "{a}"
    );
    assert!(
        a.lines().all(|l| l.split(' ').count() == 5),
        "no score: {a}"
    );
    assert_eq!(
        std::fs::read_to_string(d.join("yolo/labels/c.txt")).unwrap(),
        ""
    );
    assert_eq!(
        std::fs::read_to_string(d.join("yolo/classes.txt")).unwrap(),
        "orange\nleaf & co\n<green>\n"
    );
    assert!(d.join("yolo/images/b.png").is_file());
    // COCO: one file for the set, a score on each annotation.
    write_prelabels(&d.join("coco"), LabelFormat::Coco, &set, &names).unwrap();
    let coco: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("coco/annotations.json")).unwrap())
            .unwrap();
    let scores: Vec<f64> = coco["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["score"].as_f64().unwrap())
        .collect();
    let want: Vec<f64> = set
        .iter()
        .flat_map(|p| p.boxes.iter().map(|b| b.score as f64))
        .collect();
    assert_eq!(scores.len(), want.len());
    assert!(scores.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-6));
    assert_eq!(coco["images"][1]["file_name"], "b.png");
    assert_eq!(coco["categories"][2]["name"], "<green>");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn labelme_cvat_and_voc_layouts() {
    let d = tmpdir("layout2");
    let set = photo_set(&d);
    let names = names();
    // labelme: beside nothing, its image named relative to the JSON's folder.
    let lm = write_prelabels(&d.join("lm/sub"), LabelFormat::Labelme, &set, &names).unwrap();
    assert_eq!(lm[0], d.join("lm/sub/a.json"));
    let a: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&lm[0]).unwrap()).unwrap();
    assert_eq!(a["imagePath"], "../../photos/a.jpg");
    assert_eq!(
        (a["imageWidth"].as_u64(), a["imageHeight"].as_u64()),
        (Some(200), Some(100))
    );
    let shape = &a["shapes"][1];
    assert_eq!(shape["shape_type"], "rectangle");
    assert_eq!(shape["label"], "leaf & co");
    assert_eq!(
        shape["points"],
        serde_json::json!([[150.125, 60.5], [200.0, 100.0]])
    );
    assert_eq!(shape["score"].as_f64(), Some(0.5));
    // CVAT: the task's labels in <meta>, boxes marked as automatic.
    write_prelabels(&d.join("cvat"), LabelFormat::Cvat, &set, &names).unwrap();
    let x = std::fs::read_to_string(d.join("cvat/annotations.xml")).unwrap();
    for want in [
        "<version>1.1</version>",
        "<name>&lt;green&gt;</name>",
        "<image id=\"2\" name=\"c.jpg\" width=\"64\" height=\"48\">",
        "<box label=\"leaf &amp; co\" source=\"auto\" occluded=\"0\" xtl=\"150.125\" ytl=\"60.5\" xbr=\"200\" ybr=\"100\" z_order=\"0\">",
    ] {
        assert!(x.contains(want), "{want}: {x}");
    }
    // VOC: one file per image under Annotations/, 1-based pixels.
    write_prelabels(&d.join("voc"), LabelFormat::Voc, &set, &names).unwrap();
    let v = std::fs::read_to_string(d.join("voc/Annotations/a.xml")).unwrap();
    assert!(
        v.contains("<xmin>151.125</xmin>") && v.contains("<truncated>1</truncated>"),
        "{v}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bad_input_is_refused_before_any_file_is_written() {
    let d = tmpdir("refused");
    let mut set = photo_set(&d);
    let names = names();
    let out = d.join("out");
    set[1].boxes[0].class = 3;
    let e = write_prelabels(&out, LabelFormat::Coco, &set, &names)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("b.png") && e.contains("box 0: class id 3 has no name"),
        "{e}"
    );
    assert!(!out.exists());
    set[1].boxes[0].class = 0;
    let twin = PreLabel {
        image: d.join("elsewhere/a.png"),
        ..set[2].clone()
    };
    let e = write_prelabels(&out, LabelFormat::Yolo, &[set[0].clone(), twin], &names)
        .unwrap_err()
        .to_string();
    assert!(e.contains("the same file name stem as"), "{e}");
    let dup = vec!["orange".to_string(), "orange".to_string(), "x".to_string()];
    let e = write_prelabels(&out, LabelFormat::Cvat, &set, &dup)
        .unwrap_err()
        .to_string();
    assert!(e.contains("both named \"orange\""), "{e}");
    assert!(!out.exists());
    // One file at a time; an output that is an input is refused.
    let txt = d.join("one.txt");
    write_yolo(&txt, &set[0], &names).unwrap();
    assert_eq!(std::fs::read_to_string(&txt).unwrap().lines().count(), 4);
    let e = write_labelme(&set[0].image, &set[0], &names)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("a.jpg") && e.contains("refusing to overwrite"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn convert_writes_labelme_and_cvat_that_read_back() {
    let d = tmpdir("convert");
    let set = photo_set(&d);
    let names = names();
    write_prelabels(&d.join("cvat"), LabelFormat::Cvat, &set, &names).unwrap();
    let photos = ConvertOptions {
        images: Some(d.join("photos")),
        ..Default::default()
    };
    let c = convert(
        Format::Cvat,
        Format::Labelme,
        &d.join("cvat/annotations.xml"),
        &d.join("lm"),
        &photos,
    )
    .unwrap();
    assert_eq!((c.skipped, c.written), (0, 3), "{}", c.summary);
    let with_names = ConvertOptions {
        names: Some(names.clone()),
        ..Default::default()
    };
    let c = convert(
        Format::Labelme,
        Format::Cvat,
        &d.join("lm"),
        &d.join("back"),
        &with_names,
    )
    .unwrap();
    assert_eq!((c.skipped, c.written), (0, 3), "{}", c.summary);
    // Images placed in back/images/, which is where the reader looks by default.
    let ds = read_back(
        Format::Cvat,
        &d.join("back/train.xml"),
        &ConvertOptions::default(),
    );
    assert_eq!(ds.class_names, names);
    assert_same_boxes(&ds, &set, 1e-3, "cvat -> labelme -> cvat");
    // Without --names labelme's classes are its labels, sorted, and the summary says so.
    let c = convert(
        Format::Labelme,
        Format::Yolo,
        &d.join("lm"),
        &d.join("yolo"),
        &Default::default(),
    )
    .unwrap();
    assert!(
        c.summary.contains(
            "classes (the labels found, sorted by name): 0 <green>, 1 leaf & co, 2 orange"
        ),
        "{}",
        c.summary
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// Every file under `d` (relative path) with its bytes.
fn snapshot(d: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![d.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(d).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// A YOLO dataset in `ds/`: the photos in `images/`, ground truth in `labels/`, `train.txt`
/// and `data.yaml`; returns the pre-labels of its images.
fn dataset(ds: &Path) -> Vec<PreLabel> {
    let mut set = photo_set(ds);
    std::fs::rename(ds.join("photos"), ds.join("images")).unwrap();
    std::fs::create_dir_all(ds.join("labels")).unwrap();
    for p in &mut set {
        p.image = ds.join("images").join(p.image.file_name().unwrap());
        let stem = p.image.file_stem().unwrap().to_string_lossy().into_owned();
        std::fs::write(ds.join(format!("labels/{stem}.txt")), "0 0.5 0.5 0.2 0.2\n").unwrap();
    }
    std::fs::write(
        ds.join("train.txt"),
        "images/a.jpg\nimages/b.png\nimages/c.jpg\n",
    )
    .unwrap();
    std::fs::write(
        ds.join("data.yaml"),
        "train: train.txt\nnames: [orange, leaf, green]\n",
    )
    .unwrap();
    set
}

#[test]
fn a_dataset_root_is_refused_before_anything_is_written() {
    let d = tmpdir("clobber");
    let ds = d.join("ds");
    let set = dataset(&ds);
    let names = names();
    let before = snapshot(&ds);
    let words = |e: &str, file: &str| {
        assert!(
            e.contains(&ds.join(file).display().to_string())
                && e.contains("exists and was not written by an earlier pre-label run into")
                && e.contains(
                    "pre-labels never replace it; write them into an empty or new folder"
                ),
            "{file}: {e}"
        );
    };
    // predict --source ds/images --save-labels ds: the first label file is named.
    let e = write_prelabels(&ds, LabelFormat::Yolo, &set, &names)
        .unwrap_err()
        .to_string();
    words(&e, "labels/a.txt");
    // The same refusal before any detection, for a caller to run first.
    let images: Vec<PathBuf> = set.iter().map(|p| p.image.clone()).collect();
    let e = check_prelabels_dir(&ds, LabelFormat::Yolo, &images, &names, &[])
        .unwrap_err()
        .to_string();
    words(&e, "labels/a.txt");
    check_prelabels_dir(&d.join("new"), LabelFormat::Yolo, &images, &names, &[]).unwrap();
    assert!(!d.join("new").exists());
    // Without labels/, train.txt is in the way, then data.yaml; given as an input (--data)
    // the yaml is the input.
    std::fs::remove_dir_all(ds.join("labels")).unwrap();
    let before_no_labels = snapshot(&ds);
    let e = write_prelabels(&ds, LabelFormat::Yolo, &set, &names)
        .unwrap_err()
        .to_string();
    words(&e, "train.txt");
    std::fs::remove_file(ds.join("train.txt")).unwrap();
    let e = write_prelabels(&ds, LabelFormat::Yolo, &set, &names)
        .unwrap_err()
        .to_string();
    words(&e, "data.yaml");
    let yaml = ds.join("data.yaml");
    let e = write_prelabels_with_inputs(&ds, LabelFormat::Yolo, &set, &names, &[&yaml])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("data.yaml") && e.contains("refusing to overwrite"),
        "{e}"
    );
    // Each format's own files: COCO's annotations.json, labelme's per-image JSON beside the
    // images (labelme's own annotations), VOC's Annotations/, CVAT's annotations.xml.
    std::fs::write(ds.join("annotations.json"), "{}").unwrap();
    std::fs::write(ds.join("images/b.json"), "{}").unwrap();
    std::fs::create_dir_all(ds.join("Annotations")).unwrap();
    std::fs::write(ds.join("Annotations/c.xml"), "<annotation/>").unwrap();
    std::fs::write(ds.join("annotations.xml"), "<annotations/>").unwrap();
    let before_formats = snapshot(&ds);
    for (format, out, file) in [
        (LabelFormat::Coco, ds.clone(), "annotations.json"),
        (LabelFormat::Labelme, ds.join("images"), "images/b.json"),
        (LabelFormat::Voc, ds.clone(), "Annotations/c.xml"),
        (LabelFormat::Cvat, ds.clone(), "annotations.xml"),
    ] {
        let e = write_prelabels(&out, format, &set, &names)
            .unwrap_err()
            .to_string();
        words(&e, file);
    }
    assert_eq!(
        snapshot(&ds),
        before_formats,
        "nothing written, no record left"
    );
    assert!(before_no_labels.len() < before.len());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_rerun_replaces_its_own_files_but_not_a_corrected_one() {
    let d = tmpdir("rerun");
    let set = photo_set(&d);
    let names = names();
    let out = d.join("pre");
    let files = write_prelabels(&out, LabelFormat::Yolo, &set, &names).unwrap();
    assert!(out.join(MARKER).is_file());
    assert!(
        !files.contains(&out.join(MARKER)),
        "the record is not a label file"
    );
    // Into the image folder: a tree of its own beside the photos, which stay as they were.
    let photos = snapshot(&d.join("photos"));
    write_prelabels(&d.join("photos"), LabelFormat::Yolo, &set, &names).unwrap();
    let after = snapshot(&d.join("photos"));
    for f in &photos {
        assert!(after.contains(f), "{:?} changed", f.0);
    }
    // An annotator corrects a.txt; the rerun is refused and the correction kept.
    let a = out.join("labels/a.txt");
    std::fs::write(&a, "0 0.4 0.4 0.1 0.1\n").unwrap();
    let e = write_prelabels(&out, LabelFormat::Yolo, &set, &names)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("labels/a.txt") && e.contains("or was changed since"),
        "{e}"
    );
    assert_eq!(std::fs::read_to_string(&a).unwrap(), "0 0.4 0.4 0.1 0.1\n");
    // Another format into the same folder adds its files, and the first run's stay its own.
    std::fs::remove_file(&a).unwrap();
    write_prelabels(&out, LabelFormat::Coco, &set, &names).unwrap();
    write_prelabels(&out, LabelFormat::Yolo, &set, &names).unwrap();
    write_prelabels(&out, LabelFormat::Coco, &set, &names).unwrap();
    // An image of another source under images/ is not replaced either.
    let other = d.join("other");
    std::fs::create_dir_all(other.join("images")).unwrap();
    save_rgb(&RgbImage::new(8, 8), &other.join("images/a.jpg"), 90).unwrap();
    let e = write_prelabels(&other, LabelFormat::Yolo, &set, &names)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("images/a.jpg") && e.contains("empty or new folder"),
        "{e}"
    );
    assert!(!other.join("labels").exists());
    // A folder, FIFO or device in the way is refused by the output guard, without blocking.
    std::fs::remove_file(out.join("labels/b.txt")).unwrap();
    std::fs::create_dir_all(out.join("labels/b.txt")).unwrap();
    let e = write_prelabels(&out, LabelFormat::Yolo, &set, &names)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("labels/b.txt") && e.contains("is a folder"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
