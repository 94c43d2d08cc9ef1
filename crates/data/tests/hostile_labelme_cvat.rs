//! Hostile input for the labelme and CVAT readers, as `hostile.rs` does for the others:
//! malformed JSON and XML, boxes outside the image, negative sizes, missing images, files
//! that are not regular or too large. Each case asserts what was done and that the message
//! names the file (and, for XML, the line).

use citrus_data::cvat::read_cvat;
use citrus_data::imageio::save_rgb;
use citrus_data::label::{LabelCheck, MAX_LABEL_BOXES};
use citrus_data::labelme::read_labelme;
use citrus_data::{CheckReport, DatasetError};
use image::RgbImage;
use std::path::{Path, PathBuf};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-hostile-lc-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `d/img/a.jpg`, 200x100.
fn image(d: &Path) -> PathBuf {
    std::fs::create_dir_all(d.join("img")).unwrap();
    let p = d.join("img/a.jpg");
    save_rgb(&RgbImage::new(200, 100), &p, 90).unwrap();
    p
}

fn labelme(image: &str, size: &str, shapes: &str) -> String {
    format!("{{\"imagePath\": \"{image}\", {size}\n \"shapes\": [{shapes}]}}")
}

const RECT: &str =
    r#"{"label": "orange", "points": [[10, 10], [50, 40]], "shape_type": "rectangle"}"#;
const SIZE: &str = r#""imageWidth": 200, "imageHeight": 100,"#;

/// Reads the one file `name` holding `text` in a fresh folder of `d`: the report.
fn read_one_labelme(d: &Path, name: &str, text: &str) -> CheckReport {
    let ann = d.join("ann");
    let _ = std::fs::remove_dir_all(&ann);
    std::fs::create_dir_all(&ann).unwrap();
    std::fs::write(ann.join(name), text).unwrap();
    let names = vec!["orange".to_string()];
    read_labelme(&ann, Some(&names), &LabelCheck::default())
        .unwrap()
        .1
}

#[test]
fn labelme_garbage_skips_its_image_and_names_the_file() {
    let d = tmpdir("labelme");
    image(&d);
    let good = labelme("../img/a.jpg", SIZE, RECT);
    let r = read_one_labelme(&d, "a.json", &good);
    assert!(r.issues.is_empty() && r.kept == 1 && r.boxes == 1, "{r}");
    let far = r#"{"label": "orange", "points": [[150, 10], [900, 50]], "shape_type": "rectangle"}"#;
    let cases: Vec<(String, &str)> = vec![
        (
            "{\"imagePath\": \"../img/a.jpg\",\n\"shapes\": [\n{\"label\": ".into(),
            "a.json:3: invalid JSON: EOF while parsing",
        ),
        (
            "[1, 2]".into(),
            "a.json: not a labelme file: expected an object",
        ),
        (
            labelme("../img/a.jpg", SIZE, far),
            "a.json: shapes[0]: box (150, 10, 900, 50) far outside the 200x100 image",
        ),
        (
            labelme(
                "../img/a.jpg",
                r#""imageWidth": -200, "imageHeight": 100,"#,
                RECT,
            ),
            "a.json: not a labelme file: `imageWidth` must be a whole number from 1, found a number -200",
        ),
        (
            labelme(
                "../img/a.jpg",
                r#""imageWidth": 100, "imageHeight": 100,"#,
                RECT,
            ),
            "say 100x100 but",
        ),
        (
            labelme("../img/nope.jpg", SIZE, RECT),
            "img/nope.jpg: unreadable image",
        ),
        (
            labelme(
                "../img/a.jpg",
                SIZE,
                r#"{"label": "orange", "points": [[1, 2]], "shape_type": "rectangle"}"#,
            ),
            "a.json: shapes[0]: a rectangle needs `points` of 2 finite [x, y] pairs, found [[1,2]]",
        ),
        (
            labelme("../img/a.jpg", SIZE, &RECT.replace("orange", "oragne")),
            "a.json: shapes[0]: label \"oragne\" not in [\"orange\"]",
        ),
        (
            labelme("", SIZE, RECT),
            "a.json: not a labelme file: `imagePath` must be a file name",
        ),
    ];
    for (text, want) in &cases {
        let r = read_one_labelme(&d, "a.json", text);
        assert_eq!((r.kept, r.skipped), (0, 1), "{text}: {r}");
        let all = r.to_string();
        assert!(
            all.contains(want) && all.contains("(sample skipped)"),
            "{want}: {all}"
        );
    }
    // A shape count past the bound is refused before any shape is checked.
    let many = vec![RECT; MAX_LABEL_BOXES + 1].join(",");
    let r = read_one_labelme(&d, "a.json", &labelme("../img/a.jpg", SIZE, &many));
    assert!(r.to_string().contains("10001 shapes, over 10000"), "{r}");
    // A folder without labelme files is an error naming it.
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = read_labelme(&empty, None, &LabelCheck::default()).unwrap_err();
    assert!(e.to_string().contains("empty: no .json files"), "{e}");
    #[cfg(unix)]
    if Path::new("/dev/zero").exists() {
        // A label file linked to /dev/zero is refused, not read forever.
        let ann = d.join("ann");
        std::os::unix::fs::symlink("/dev/zero", ann.join("z.json")).unwrap();
        let (_, r) = read_labelme(&ann, None, &LabelCheck::default()).unwrap();
        assert!(
            r.to_string()
                .contains("z.json: is a device, FIFO or socket"),
            "{r}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

fn cvat(images: &str) -> String {
    format!(
        "<?xml version=\"1.0\"?>\n<annotations>\n<meta><task><labels><label><name>orange</name></label></labels></task></meta>\n{images}</annotations>\n"
    )
}

const BOX: &str = r#"<box label="orange" xtl="10" ytl="10" xbr="50" ybr="40"/>"#;

fn read_one_cvat(d: &Path, text: &str) -> Result<CheckReport, DatasetError> {
    let xml = d.join("annotations.xml");
    std::fs::write(&xml, text).unwrap();
    read_cvat(&xml, &d.join("img"), None, &LabelCheck::default()).map(|(_, r)| r)
}

#[test]
fn cvat_image_problems_skip_the_image_with_its_line() {
    let d = tmpdir("cvat");
    image(&d);
    let img = |attrs: &str, boxes: &str| {
        format!("<image id=\"0\" name=\"a.jpg\" {attrs}>\n{boxes}\n</image>\n")
    };
    let size = "width=\"200\" height=\"100\"";
    let r = read_one_cvat(&d, &cvat(&img(size, BOX))).unwrap();
    assert!(r.issues.is_empty() && r.kept == 1 && r.boxes == 1, "{r}");
    // Per image: the sample is skipped, the issue names the XML's line.
    let rotated = BOX.replace("/>", " rotation=\"30\"/>");
    let cases: Vec<(String, &str)> = vec![
        (
            img(
                size,
                r#"<box label="orange" xtl="150" ytl="10" xbr="900" ybr="50"/>"#,
            ),
            "annotations.xml:5: box (150, 10, 900, 50) far outside the 200x100 image",
        ),
        (
            img("width=\"-200\" height=\"100\"", BOX),
            "annotations.xml:4: <image> width=\"-200\" is not an image size",
        ),
        (
            img(
                size,
                r#"<box label="orange" xtl="50" ytl="10" xbr="10" ybr="40"/>"#,
            ),
            "annotations.xml:5: inverted box: xbr 10 < xtl 50",
        ),
        (
            img(size, &rotated),
            "annotations.xml:5: rotated box (rotation \"30\")",
        ),
        (
            img("width=\"100\" height=\"100\"", BOX),
            "annotations.xml:4: <image> says 100x100 but",
        ),
        (
            img(size, &BOX.replace("xtl=\"10\"", "xtl=\"ten\"")),
            "annotations.xml:5: <box> needs numeric xtl, ytl, xbr, ybr",
        ),
        (
            img(size, &BOX.replace("orange", "oragne")),
            "annotations.xml:5: label \"oragne\" not in [\"orange\"]",
        ),
        (
            img(size, BOX).replace("a.jpg", "nope.jpg"),
            "img/nope.jpg: unreadable image",
        ),
    ];
    for (images, want) in &cases {
        let r = read_one_cvat(&d, &cvat(images)).unwrap();
        assert_eq!((r.kept, r.skipped), (0, 1), "{images}: {r}");
        let all = r.to_string();
        assert!(
            all.contains(want) && all.contains("(sample skipped)"),
            "{want}: {all}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn cvat_file_problems_are_errors_naming_file_and_line() {
    let d = tmpdir("cvat-file");
    image(&d);
    let img = |attrs: &str, boxes: &str| {
        format!("<image id=\"0\" name=\"a.jpg\" {attrs}>\n{boxes}\n</image>\n")
    };
    let size = "width=\"200\" height=\"100\"";
    // For the file: an error naming it (and the line where there is one).
    let twice = format!(
        "{}{}",
        img(size, BOX),
        img(size, "").replace("id=\"0\"", "id=\"1\"")
    );
    let files: Vec<(String, &str)> = vec![
        (
            cvat(&img(size, BOX)).replace("</image>", "</img>"),
            "annotations.xml:6: invalid XML: ",
        ),
        (
            cvat(&img(size, BOX)).replace("</annotations>\n", ""),
            "annotations.xml:7: invalid XML: the file ends inside <annotations>",
        ),
        (
            "<annotation><image/></annotation>".into(),
            "annotations.xml:1: invalid XML: expected one <annotations> root element",
        ),
        (
            "not xml at all".into(),
            "invalid XML: text outside the <annotations> element",
        ),
        (
            "".into(),
            "annotations.xml: invalid XML: no <annotations> element",
        ),
        (
            cvat(&twice),
            "<image> on line 7 has name \"a.jpg\", the same as the one on line 4",
        ),
    ];
    for (text, want) in &files {
        let e = read_one_cvat(&d, text).unwrap_err();
        assert!(e.to_string().contains(want), "{want}: {e}");
    }
    // Over the box bound: skipped without keeping the rest in memory.
    let many = vec![BOX; MAX_LABEL_BOXES + 1].join("\n");
    let r = read_one_cvat(&d, &cvat(&img(size, &many))).unwrap();
    assert!(r.to_string().contains("10001 boxes, over 10000"), "{r}");
    #[cfg(unix)]
    if Path::new("/dev/zero").exists() {
        let z = d.join("zero.xml");
        std::os::unix::fs::symlink("/dev/zero", &z).unwrap();
        let e = read_cvat(&z, &d, None, &LabelCheck::default()).unwrap_err();
        assert!(
            e.to_string()
                .contains("zero.xml: is a device, FIFO or socket"),
            "{e}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
