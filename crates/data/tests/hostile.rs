//! Hostile input (issue 16, the data crate's cases): each test writes tiny fixture files into
//! a temp folder and asserts the error kind and the words of the message, and for the
//! `dataset` binary the exit code (0 ok, 1 runtime error or failed check, 2 usage).

use citrus_data::coco::read_coco;
use citrus_data::imageio::{DecodeError, ENV_MAX_PIXELS, ImageLimits, open_rgb, save_rgb};
use citrus_data::label::{LabelCheck, MAX_LABEL_BOXES, MAX_LABEL_BYTES};
use citrus_data::{DataConfig, DatasetError};
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-hostile-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the `dataset` binary; (exit code, stdout, stderr).
fn dataset(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dataset"));
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    let Output {
        status,
        stdout,
        stderr,
    } = c.output().unwrap();
    (
        status.code().unwrap_or(-1),
        String::from_utf8_lossy(&stdout).into_owned(),
        String::from_utf8_lossy(&stderr).into_owned(),
    )
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG of a few dozen bytes whose header claims `w` x `h` RGB pixels (the IDAT holds an
/// empty zlib stream): what a decompression bomb looks like to a header check.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let chunk = |kind: &[u8], data: &[u8]| {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        c.extend_from_slice(&body);
        c.extend_from_slice(&crc32(&body).to_be_bytes());
        c
    };
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x9C, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(chunk(b"IEND", &[]));
    png
}

/// A YOLO dataset with one good image and the given extra files; returns the data.yaml.
fn yolo_dataset(d: &Path, extra: &[(&str, &[u8])]) -> PathBuf {
    std::fs::create_dir_all(d.join("images")).unwrap();
    std::fs::create_dir_all(d.join("labels")).unwrap();
    save_rgb(
        &RgbImage::from_pixel(64, 48, image::Rgb([20, 150, 40])),
        &d.join("images/good.jpg"),
        90,
    )
    .unwrap();
    std::fs::write(d.join("labels/good.txt"), "0 0.5 0.5 0.25 0.25\n").unwrap();
    for (name, bytes) in extra {
        std::fs::write(d.join(name), bytes).unwrap();
    }
    std::fs::write(
        d.join("data.yaml"),
        "path: .\ntrain: images\nnames: [citrus]\n",
    )
    .unwrap();
    d.join("data.yaml")
}

#[test]
fn runaway_label_files_are_refused_at_once() {
    // Before: 10 million rows took 4 min 49 s, 4.65 GB and printed 859 MB of warnings.
    let d = tmpdir("runaway");
    let rows = "0 0.5 0.5 0.25 0.25\n".repeat(2 * MAX_LABEL_BOXES);
    let yaml = yolo_dataset(&d, &[("labels/good.txt", rows.as_bytes())]);
    let (code, out, err) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        out.contains("labels/good.txt:10001: more than 10000 boxes")
            && out.contains("(sample skipped)"),
        "{out}"
    );
    assert_eq!(
        out.lines().filter(|l| l.contains("good.txt")).count(),
        1,
        "{out}"
    );
    // Over the byte bound (a sparse file: nothing is written): refused from its size.
    let f = std::fs::File::create(d.join("labels/good.txt")).unwrap();
    f.set_len(MAX_LABEL_BYTES + 1).unwrap();
    drop(f);
    let (code, out, _) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains(&format!(
            "labels/good.txt: unreadable label file: file is {} bytes, over the limit of {MAX_LABEL_BYTES} bytes",
            MAX_LABEL_BYTES + 1
        )),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn png_bomb_is_refused_from_its_header() {
    let d = tmpdir("bomb");
    let bomb = png_claiming(60000, 60000);
    assert!(bomb.len() < 80, "{} bytes", bomb.len());
    let yaml = yolo_dataset(&d, &[("images/bomb.png", &bomb)]);
    // Before: exit 0 (the header was never bounded), then 11.6 GB in training.
    let (code, out, err) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        out.contains("bomb.png")
            && out.contains("60000x60000")
            && out.contains("over the limit of 178956970 pixels")
            && out.contains(ENV_MAX_PIXELS),
        "{out}"
    );
    assert!(err.contains("1 samples skipped"), "{err}");
    // The decode every crate uses refuses it before allocating.
    let e = open_rgb(&d.join("images/bomb.png")).unwrap_err();
    assert!(
        matches!(
            e,
            DecodeError::TooManyPixels {
                width: 60000,
                height: 60000,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("bomb.png"), "{e}");
    // The limit is configurable, and a bad setting is an error naming the variable.
    let small = [(ENV_MAX_PIXELS, "1000")];
    let (code, out, _) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &small);
    assert_eq!(code, 1);
    assert!(
        out.contains("good.jpg") && out.contains("over the limit of 1000 pixels"),
        "{out}"
    );
    let (code, _, err) = dataset(
        &["check", yaml.to_str().unwrap(), "--no-cache"],
        &[(ENV_MAX_PIXELS, "lots")],
    );
    assert_eq!(code, 1);
    assert!(
        err.contains("CITRUS_MAX_IMAGE_PIXELS = \"lots\" is not a positive whole number"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn byte_limit_and_non_files_are_refused() {
    let d = tmpdir("bytes");
    let yaml = yolo_dataset(&d, &[]);
    let (code, out, _) = dataset(
        &["check", yaml.to_str().unwrap(), "--no-cache"],
        &[("CITRUS_MAX_IMAGE_BYTES", "100")],
    );
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("over the limit of 100 bytes"), "{out}");
    // Before: a .jpg linked to /dev/zero made predict read 5.9 GB in 8 s.
    #[cfg(unix)]
    if Path::new("/dev/zero").exists() {
        let link = d.join("images/zero.jpg");
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        let e = open_rgb(&link).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::NotAFile {
                    kind: "a device, FIFO or socket",
                    ..
                }
            ),
            "{e}"
        );
        // A label file linked to /dev/zero is refused too, not read forever.
        std::os::unix::fs::symlink("/dev/zero", d.join("labels/zero.txt")).unwrap();
        let (code, out, _) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
        assert_eq!(code, 1);
        assert!(
            out.contains("images/zero.jpg: unreadable image: is a device, FIFO or socket"),
            "{out}"
        );
        std::fs::remove_file(&link).unwrap();
        save_rgb(&RgbImage::new(32, 32), &link, 90).unwrap();
        let (_, out, _) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
        assert!(
            out.contains("labels/zero.txt: unreadable label file: is a device, FIFO or socket"),
            "{out}"
        );
    }
    // A FIFO would block a plain open until a writer comes.
    let fifo = d.join("fifo.png");
    if Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        let e = open_rgb(&fifo).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::NotAFile {
                    kind: "a device, FIFO or socket",
                    ..
                }
            ),
            "{e}"
        );
    } else {
        citrus_core::skip_test("fifo image", "mkfifo is not available");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn truncated_jpeg_fails_the_check_and_the_decode() {
    let d = tmpdir("trunc");
    let full = d.join("full.jpg");
    let img = RgbImage::from_fn(80, 60, |x, y| image::Rgb([(x * 3) as u8, (y * 4) as u8, 9]));
    save_rgb(&img, &full, 90).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let yaml = yolo_dataset(&d, &[("images/cut.jpg", &bytes[..bytes.len() * 2 / 3])]);
    // Before: kept with a warning by check, decoded with grey filler and no word elsewhere.
    let (code, out, _) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("cut.jpg: truncated JPEG"), "{out}");
    let e = open_rgb(&d.join("images/cut.jpg")).unwrap_err();
    assert!(
        matches!(e, DecodeError::Truncated { format: "JPEG", .. }),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn negative_box_width_is_rejected_with_file_and_line() {
    let d = tmpdir("negw");
    let img = {
        let p = d.join("tmp.jpg");
        save_rgb(&RgbImage::new(64, 64), &p, 90).unwrap();
        std::fs::read(&p).unwrap()
    };
    let yaml = yolo_dataset(
        &d,
        &[
            ("images/neg.jpg", &img),
            ("labels/neg.txt", b"0 0.5 0.5 0.2 0.2\n0 0.5 0.5 -0.2 0.1\n"),
        ],
    );
    // Before: "fixed" (the row dropped, the sample kept).
    let (code, out, _) = dataset(&["check", yaml.to_str().unwrap(), "--no-cache"], &[]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("labels/neg.txt:2: negative box size (w -0.2, h 0.1)")
            && out.contains("(sample skipped)"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn coco_duplicate_ids_and_broken_json_are_named() {
    let root = tmpdir("coco");
    let d = root.join("in");
    std::fs::create_dir_all(&d).unwrap();
    save_rgb(&RgbImage::new(50, 40), &d.join("a.png"), 90).unwrap();
    let json = d.join("ann.json");
    std::fs::write(
        &json,
        r#"{"images": [{"id": 1, "file_name": "a.png"}],
            "categories": [{"id": 1, "name": "orange"}],
            "annotations": [{"id": 3, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5]},
                            {"id": 3, "image_id": 1, "category_id": 1, "bbox": [9, 9, 5, 5]}]}"#,
    )
    .unwrap();
    // Before: accepted.
    let e = read_coco(&json, &d, &LabelCheck::default()).unwrap_err();
    assert!(matches!(e, DatasetError::Invalid { .. }), "{e}");
    assert!(
        e.to_string()
            .contains("annotations[1] has annotation id 3, the same as annotations[0]"),
        "{e}"
    );
    let out = root.join("out");
    let (code, _, err) = dataset(
        &[
            "convert",
            "--from",
            "coco",
            "--to",
            "yolo",
            "--input",
            json.to_str().unwrap(),
            "--output",
            out.to_str().unwrap(),
            "--images",
            d.to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("ann.json") && err.contains("annotation id 3"),
        "{err}"
    );
    // Before: "expected a sequence at line 1 column 0"-style messages without the file.
    for (text, want) in [
        (
            r#"{"images": {"id": 1}}"#,
            "`images` must be a list of image entries, found an object",
        ),
        (
            r#"{"images": [{"id": 1, "file_name": 7}]}"#,
            "images[0]: `file_name` must be a string, found a number 7",
        ),
        (
            "{\"images\": [\n  {\"id\": 1,\n",
            "ann.json:3: invalid JSON: EOF while parsing a value",
        ),
    ] {
        std::fs::write(&json, text).unwrap();
        let e = read_coco(&json, &d, &LabelCheck::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("ann.json") && e.contains(want), "{text}: {e}");
    }
    let e = read_coco(&json, &d, &LabelCheck::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated?"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn broken_yaml_names_the_file_and_what_is_wrong() {
    let d = tmpdir("yaml");
    let p = d.join("data.yaml");
    for (text, want) in [
        ("train: a\nnames: [a\n", "data.yaml:3:1: invalid YAML"),
        (
            "train: a\nnames: 7\n",
            "`names` must be a mapping or a list, found a number",
        ),
        (
            "- train\n- val\n",
            "expected a mapping with `path`, `train`, `val`, `names`, found a list",
        ),
        (
            "train: {a: 1}\nnames: [a]\n",
            "`train` must be a folder, list file or list of them, found a mapping",
        ),
    ] {
        std::fs::write(&p, text).unwrap();
        let e = DataConfig::from_yaml(&p).unwrap_err().to_string();
        assert!(e.contains("data.yaml") && e.contains(want), "{text:?}: {e}");
    }
    let (code, _, err) = dataset(&["check", p.to_str().unwrap()], &[]);
    assert_eq!(code, 1);
    assert!(
        err.starts_with("error: ") && err.contains("data.yaml"),
        "{err}"
    );
    let (code, _, err) = dataset(&["check", d.join("nope.yaml").to_str().unwrap()], &[]);
    assert_eq!(code, 1);
    assert!(
        err.contains("cannot read") && err.contains("nope.yaml"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// A VOC folder: `Annotations/` with the given files, `JPEGImages/` with an image per stem.
fn voc_dataset(d: &Path, files: &[(&str, &str)]) {
    std::fs::create_dir_all(d.join("Annotations")).unwrap();
    std::fs::create_dir_all(d.join("JPEGImages")).unwrap();
    for (name, xml) in files {
        std::fs::write(d.join("Annotations").join(name), xml).unwrap();
        let stem = Path::new(name).file_stem().unwrap().to_str().unwrap();
        save_rgb(
            &RgbImage::new(100, 80),
            &d.join(format!("JPEGImages/{stem}.jpg")),
            90,
        )
        .unwrap();
    }
}

fn voc_object(name: &str) -> String {
    format!(
        "<object><name>{name}</name><bndbox><xmin>10</xmin><ymin>10</ymin><xmax>40</xmax>\
         <ymax>30</ymax></bndbox></object>"
    )
}

#[test]
fn voc_convert_reports_garbage_and_unknown_classes() {
    let d = tmpdir("voc");
    let good = format!(
        "<annotation>\n<filename>a.jpg</filename>\n{}\n</annotation>",
        voc_object("orange")
    );
    let typo = format!(
        "<annotation>\n<filename>c.jpg</filename>\n{}\n</annotation>",
        voc_object("oragne")
    );
    voc_dataset(
        &d.join("voc"),
        &[
            ("a.xml", &good),
            (
                "b.xml",
                "<annotation>\n<filename>b.jpg</filename>\n<object><name>orange</name>",
            ),
            ("c.xml", &typo),
            ("d.xml", "this is not xml at all"),
        ],
    );
    let convert = |out: &str, extra: &[&str]| {
        let mut args = vec!["convert", "--from", "voc", "--to", "yolo", "--input"];
        let input = d.join("voc");
        let output = d.join(out);
        let (i, o) = (
            input.to_str().unwrap().to_string(),
            output.to_str().unwrap().to_string(),
        );
        args.push(&i);
        args.push("--output");
        args.push(&o);
        args.extend_from_slice(extra);
        dataset(&args, &[])
    };
    // Before: b and d became empty label files counted as backgrounds, exit 0.
    let (code, out, err) = convert("yolo", &[]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        out.contains("b.xml:3: invalid XML: the file ends inside <object>")
            && out.contains("d.xml:1: invalid XML: text outside the <annotation> element"),
        "{out}"
    );
    assert!(
        err.contains("2 samples skipped") && err.contains("2 written"),
        "{err}"
    );
    // Without names the classes are the names found, sorted, and said so.
    assert!(
        out.contains("classes (the object names found, sorted by name): 0 oragne, 1 orange"),
        "{out}"
    );
    // With names, an unknown name is an error for its sample, never class 0.
    let (code, out, err) = convert("yolo2", &["--names", "orange,leaf"]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(out.contains("c.xml:3: class \"oragne\" not in"), "{out}");
    assert!(out.contains("classes: 0 orange, 1 leaf"), "{out}");
    let labels = std::fs::read_to_string(d.join("yolo2/labels/a.txt")).unwrap();
    assert!(labels.starts_with("0 "), "{labels}");
    assert!(!d.join("yolo2/labels/c.txt").exists());
    let (code, _, err) = dataset(
        &[
            "convert", "--from", "coco", "--to", "yolo", "--input", "x.json", "--output", "y",
            "--names", "a",
        ],
        &[],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--names applies to --from voc, labelme or cvat only"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn convert_refuses_to_write_into_its_input() {
    let d = tmpdir("into");
    let yaml = yolo_dataset(&d.join("ds"), &[]);
    let before = std::fs::read(&yaml).unwrap();
    for out in [d.join("ds"), d.join("ds/converted"), d.join("ds/../ds")] {
        let (code, _, err) = dataset(
            &[
                "convert",
                "--from",
                "yolo",
                "--to",
                "yolo",
                "--input",
                yaml.to_str().unwrap(),
                "--output",
                out.to_str().unwrap(),
            ],
            &[],
        );
        assert_eq!(code, 2, "{}: {err}", out.display());
        assert!(err.contains("is inside the input"), "{err}");
    }
    // Before: data.yaml overwritten. Now untouched, and nothing was created.
    assert_eq!(std::fs::read(&yaml).unwrap(), before);
    assert!(!d.join("ds/converted").exists());
    // Elsewhere it works and exits 0.
    let (code, out, err) = dataset(
        &[
            "convert",
            "--from",
            "yolo",
            "--to",
            "coco",
            "--input",
            yaml.to_str().unwrap(),
            "--output",
            d.join("coco").to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(code, 0, "{out}{err}");
    assert!(d.join("coco/train.json").is_file());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn symlink_loop_in_an_image_folder_terminates() {
    let d = tmpdir("loop");
    let yaml = yolo_dataset(&d, &[]);
    #[cfg(unix)]
    std::os::unix::fs::symlink(d.join("images"), d.join("images/again")).unwrap();
    let (ds, r) = DataConfig::from_yaml(&yaml)
        .unwrap()
        .split("train")
        .unwrap();
    assert_eq!((ds.len(), r.skipped), (1, 0), "{r}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn default_limits_are_documented_values() {
    let l = ImageLimits::default();
    assert_eq!(l.max_pixels, 2 * 89_478_485, "twice PIL's bomb threshold");
    assert_eq!(l.max_bytes, 512 << 20);
}

#[test]
fn labelme_and_cvat_convert_report_and_exit_like_voc() {
    let root = tmpdir("lmcvat");
    let d = root.join("in");
    std::fs::create_dir_all(d.join("ann")).unwrap();
    save_rgb(&RgbImage::new(100, 80), &d.join("a.jpg"), 90).unwrap();
    let shape = |label: &str| {
        format!(
            r#"{{"imagePath": "../a.jpg", "shapes": [{{"label": "{label}", "shape_type": "rectangle", "points": [[10, 10], [40, 30]]}}]}}"#
        )
    };
    std::fs::write(d.join("ann/a.json"), shape("orange")).unwrap();
    std::fs::write(d.join("ann/b.json"), shape("oragne")).unwrap();
    let run = |from: &str, input: &Path, out: &str, extra: &[&str]| {
        let (i, o) = (input.to_str().unwrap(), root.join(out));
        let mut args = vec!["convert", "--from", from, "--to", "yolo", "--input", i];
        args.extend(["--output", o.to_str().unwrap()]);
        args.extend_from_slice(extra);
        dataset(&args, &[])
    };
    let (code, out, err) = run("labelme", &d.join("ann"), "y1", &["--names", "orange"]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        out.contains("b.json: shapes[0]: label \"oragne\" not in [\"orange\"] (sample skipped)"),
        "{out}"
    );
    assert!(
        err.contains("1 samples skipped") && err.contains("1 written"),
        "{err}"
    );
    let (code, _, err) = run("labelme", &d.join("ann"), "y2", &["--images", "x"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--images does not apply to --from labelme"),
        "{err}"
    );
    std::fs::write(
        d.join("annotations.xml"),
        "<annotations>\n<image id=\"0\" name=\"a.jpg\" width=\"100\" height=\"80\">\n\
         <box label=\"orange\" xtl=\"10\" ytl=\"10\" xbr=\"40\" ybr=\"30\"/>\n</image>\n</annotations>\n",
    )
    .unwrap();
    let (code, out, err) = run("cvat", &d, "y3", &[]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains("note: no labels in <meta>: the classes are the box labels found")
            && out.contains("classes: 0 orange"),
        "{out}"
    );
    let labels = std::fs::read_to_string(root.join("y3/labels/a.txt")).unwrap();
    assert_eq!(labels, "0 0.250000 0.250000 0.300000 0.250000\n");
    std::fs::write(d.join("annotations.xml"), "<annotations>\n<image>\n").unwrap();
    let (code, _, err) = run("cvat", &d.join("annotations.xml"), "y4", &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("annotations.xml:3: invalid XML: the file ends inside <image>"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
