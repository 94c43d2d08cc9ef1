//! The text of each pre-label format, and one public function per format that writes one
//! file of it (an image's label file, or the set's one file for COCO and CVAT). Pixel
//! coordinates are written as the shortest decimal that reads back as the same `f32`, so
//! COCO, VOC, labelme and CVAT boxes read back exactly (YOLO's normalised rows keep their
//! customary 6 decimals).

use super::{Checked, PreLabel, Unique, check_names, check_prelabel, check_set, put, relative_to};
use crate::error::DatasetError;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// A label file of the YOLO format: `class cx cy w h`, normalised, 6 decimals.
pub(crate) fn yolo_text(c: &Checked) -> String {
    let (w, h) = (c.width as f64, c.height as f64);
    let mut s = String::new();
    for b in &c.boxes {
        let [x1, y1, x2, y2] = b.xyxy.map(f64::from);
        let _ = writeln!(
            s,
            "{} {:.6} {:.6} {:.6} {:.6}",
            b.class,
            (x1 + x2) / 2.0 / w,
            (y1 + y2) / 2.0 / h,
            (x2 - x1) / w,
            (y2 - y1) / h
        );
    }
    s
}

#[derive(Serialize)]
struct CocoOut<'a> {
    images: Vec<CocoImageOut<'a>>,
    annotations: Vec<CocoAnnOut>,
    categories: Vec<CocoCatOut<'a>>,
}

#[derive(Serialize)]
struct CocoImageOut<'a> {
    id: u64,
    file_name: &'a str,
    width: u32,
    height: u32,
}

#[derive(Serialize)]
struct CocoAnnOut {
    id: u64,
    image_id: u64,
    category_id: u64,
    bbox: [f32; 4],
    area: f32,
    iscrowd: u8,
    #[serde(skip_serializing_if = "Option::is_none")]
    score: Option<f32>,
}

#[derive(Serialize)]
struct CocoCatOut<'a> {
    id: u64,
    name: &'a str,
    supercategory: &'a str,
}

/// One COCO detection JSON for the set: image ids from 1 in set order, category id =
/// class + 1, `file_name` the image's file name, `bbox` [x, y, w, h] in pixels.
pub(crate) fn coco_text(
    set: &[Checked],
    names: &[String],
    json: &Path,
) -> Result<String, DatasetError> {
    let mut out = CocoOut {
        images: Vec::with_capacity(set.len()),
        annotations: Vec::new(),
        categories: names
            .iter()
            .enumerate()
            .map(|(i, n)| CocoCatOut {
                id: i as u64 + 1,
                name: n,
                supercategory: "",
            })
            .collect(),
    };
    for (i, c) in set.iter().enumerate() {
        let image_id = i as u64 + 1;
        out.images.push(CocoImageOut {
            id: image_id,
            file_name: c.file_name()?,
            width: c.width,
            height: c.height,
        });
        for b in &c.boxes {
            let [x1, y1, x2, y2] = b.xyxy;
            let (bw, bh) = (x2 - x1, y2 - y1);
            out.annotations.push(CocoAnnOut {
                id: out.annotations.len() as u64 + 1,
                image_id,
                category_id: b.class as u64 + 1,
                bbox: [x1, y1, bw, bh],
                area: bw * bh,
                iscrowd: 0,
                score: b.score,
            });
        }
    }
    let mut text = serde_json::to_string(&out).map_err(|e| DatasetError::write(json, e))?;
    text.push('\n');
    Ok(text)
}

fn esc(s: &str) -> String {
    quick_xml::escape::escape(s).into_owned()
}

/// One Pascal VOC annotation: 1-based pixel corners (`xmin` = x1 + 1) with decimals.
pub(crate) fn voc_text(c: &Checked, names: &[String]) -> Result<String, DatasetError> {
    let mut x = String::from("<annotation>\n");
    let _ = writeln!(x, "  <filename>{}</filename>", esc(c.file_name()?));
    let _ = writeln!(
        x,
        "  <size>\n    <width>{}</width>\n    <height>{}</height>\n    <depth>3</depth>\n  </size>\n  <segmented>0</segmented>",
        c.width, c.height
    );
    let (w, h) = (c.width as f32, c.height as f32);
    for b in &c.boxes {
        let [x1, y1, x2, y2] = b.xyxy;
        let at_border = x1 <= 0.0 || y1 <= 0.0 || x2 >= w || y2 >= h;
        let one = |v: f32| (v as f64 + 1.0) as f32;
        let _ = writeln!(
            x,
            "  <object>\n    <name>{}</name>\n    <pose>Unspecified</pose>\n    <truncated>{}</truncated>\n    <difficult>0</difficult>\n    <bndbox>\n      <xmin>{}</xmin>\n      <ymin>{}</ymin>\n      <xmax>{}</xmax>\n      <ymax>{}</ymax>\n    </bndbox>\n  </object>",
            esc(&names[b.class]),
            at_border as u8,
            one(x1),
            one(y1),
            one(x2),
            one(y2)
        );
    }
    x.push_str("</annotation>\n");
    Ok(x)
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct LabelmeOut<'a> {
    version: &'a str,
    flags: serde_json::Map<String, serde_json::Value>,
    shapes: Vec<LabelmeShapeOut<'a>>,
    image_path: String,
    image_data: Option<()>,
    image_height: u32,
    image_width: u32,
}

#[derive(Serialize)]
struct LabelmeShapeOut<'a> {
    label: &'a str,
    points: [[f32; 2]; 2],
    group_id: Option<()>,
    description: &'a str,
    shape_type: &'a str,
    flags: serde_json::Map<String, serde_json::Value>,
    mask: Option<()>,
    #[serde(skip_serializing_if = "Option::is_none")]
    score: Option<f32>,
}

/// The labelme version written: labelme warns (and still opens the file) when its major
/// version differs.
const LABELME_VERSION: &str = "5.4.1";

/// One labelme file to be stored in the folder `json_dir`: `imagePath` relative to it.
pub(crate) fn labelme_text(
    json_dir: &Path,
    c: &Checked,
    names: &[String],
) -> Result<String, DatasetError> {
    let out = LabelmeOut {
        version: LABELME_VERSION,
        flags: Default::default(),
        shapes: c
            .boxes
            .iter()
            .map(|b| LabelmeShapeOut {
                label: &names[b.class],
                points: [[b.xyxy[0], b.xyxy[1]], [b.xyxy[2], b.xyxy[3]]],
                group_id: None,
                description: "",
                shape_type: "rectangle",
                flags: Default::default(),
                mask: None,
                score: b.score,
            })
            .collect(),
        image_path: relative_to(&c.image, json_dir)?,
        image_data: None,
        image_height: c.height,
        image_width: c.width,
    };
    let mut text = serde_json::to_string_pretty(&out)
        .map_err(|e| DatasetError::invalid(&c.image, e.to_string()))?;
    text.push('\n');
    Ok(text)
}

/// Label colours of the CVAT task, by class (CVAT wants one; these are easy to tell apart).
const CVAT_COLOURS: [&str; 8] = [
    "#fa8c16", "#52c41a", "#1890ff", "#eb2f96", "#fadb14", "#722ed1", "#13c2c2", "#f5222d",
];

/// One CVAT for images 1.1 file for the set: the task's labels in `<meta>` (what CVAT needs
/// to import it), then an `<image>` per image (ids from 0 in set order) with its boxes.
pub(crate) fn cvat_text(set: &[Checked], names: &[String]) -> Result<String, DatasetError> {
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<annotations>\n");
    x.push_str("  <version>1.1</version>\n  <meta>\n    <task>\n");
    let _ = writeln!(
        x,
        "      <name>citrus pre-labels</name>\n      <size>{}</size>\n      <mode>annotation</mode>\n      <overlap>0</overlap>\n      <labels>",
        set.len()
    );
    for (i, n) in names.iter().enumerate() {
        let _ = writeln!(
            x,
            "        <label>\n          <name>{}</name>\n          <color>{}</color>\n          <type>rectangle</type>\n          <attributes>\n          </attributes>\n        </label>",
            esc(n),
            CVAT_COLOURS[i % CVAT_COLOURS.len()]
        );
    }
    x.push_str("      </labels>\n    </task>\n  </meta>\n");
    for (i, c) in set.iter().enumerate() {
        let _ = writeln!(
            x,
            "  <image id=\"{i}\" name=\"{}\" width=\"{}\" height=\"{}\">",
            esc(c.file_name()?),
            c.width,
            c.height
        );
        for b in &c.boxes {
            let [x1, y1, x2, y2] = b.xyxy;
            let _ = writeln!(
                x,
                "    <box label=\"{}\" source=\"auto\" occluded=\"0\" xtl=\"{x1}\" ytl=\"{y1}\" xbr=\"{x2}\" ybr=\"{y2}\" z_order=\"0\">\n    </box>",
                esc(&names[b.class])
            );
        }
        x.push_str("  </image>\n");
    }
    x.push_str("</annotations>\n");
    Ok(x)
}

/// Checks one pre-label and `names` (see the [module doc](super)); `out` is the file.
fn checked_one(p: &PreLabel, names: &[String], out: &Path) -> Result<Checked, DatasetError> {
    check_names(names, out)?;
    check_prelabel(p, names)
}

/// Writes the YOLO label file `label_file` for `p` (no score; see [`super::write_prelabels`]
/// for where ultralytics looks for it).
pub fn write_yolo(label_file: &Path, p: &PreLabel, names: &[String]) -> Result<(), DatasetError> {
    let c = checked_one(p, names, label_file)?;
    put(label_file, &yolo_text(&c), &[&p.image])
}

/// Writes one COCO JSON `json` for the images of `set` (`file_name`: each image's file name,
/// so the names must differ), with a `score` on each annotation.
pub fn write_coco(json: &Path, set: &[PreLabel], names: &[String]) -> Result<(), DatasetError> {
    let checked = check_set(json, set, names, Unique::Name)?;
    let inputs: Vec<&Path> = set.iter().map(|p| p.image.as_path()).collect();
    put(json, &coco_text(&checked, names, json)?, &inputs)
}

/// Writes the Pascal VOC annotation `xml` for `p` (no score).
pub fn write_voc(xml: &Path, p: &PreLabel, names: &[String]) -> Result<(), DatasetError> {
    let c = checked_one(p, names, xml)?;
    put(xml, &voc_text(&c, names)?, &[&p.image])
}

/// Writes the labelme file `json` for `p`: `imagePath` relative to the folder of `json`,
/// rectangles with their `score`.
pub fn write_labelme(json: &Path, p: &PreLabel, names: &[String]) -> Result<(), DatasetError> {
    let c = checked_one(p, names, json)?;
    let dir = match json.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    put(json, &labelme_text(dir, &c, names)?, &[&p.image])
}

/// Writes one CVAT for images 1.1 file `xml` for the images of `set` (`name`: each image's
/// file name, so the names must differ; no score).
pub fn write_cvat(xml: &Path, set: &[PreLabel], names: &[String]) -> Result<(), DatasetError> {
    let checked = check_set(xml, set, names, Unique::Name)?;
    let inputs: Vec<&Path> = set.iter().map(|p| p.image.as_path()).collect();
    put(xml, &cvat_text(&checked, names)?, &inputs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prelabels::PxBox;
    use std::path::PathBuf;

    fn one() -> Checked {
        Checked {
            image: PathBuf::from("/img/a&b.jpg"),
            width: 200,
            height: 100,
            boxes: vec![PxBox {
                class: 1,
                xyxy: [0.0, 10.5, 200.0, 40.25],
                score: Some(0.75),
            }],
        }
    }

    #[test]
    fn texts_carry_the_boxes_as_given() {
        let names = vec!["leaf".to_string(), "or<ange".to_string()];
        let c = one();
        assert_eq!(yolo_text(&c), "1 0.500000 0.253750 1.000000 0.297500\n");
        let coco = coco_text(std::slice::from_ref(&c), &names, Path::new("a.json")).unwrap();
        assert!(
            coco.contains(
                r#""bbox":[0.0,10.5,200.0,29.75],"area":5950.0,"iscrowd":0,"score":0.75"#
            ),
            "{coco}"
        );
        let voc = voc_text(&c, &names).unwrap();
        assert!(voc.contains("<filename>a&amp;b.jpg</filename>"), "{voc}");
        assert!(
            voc.contains("<name>or&lt;ange</name>") && voc.contains("<truncated>1</truncated>")
        );
        assert!(
            voc.contains("<xmin>1</xmin>") && voc.contains("<ymax>41.25</ymax>"),
            "{voc}"
        );
        let lm = labelme_text(Path::new("/img/labels"), &c, &names).unwrap();
        assert!(lm.contains("\"imagePath\": \"../a&b.jpg\""), "{lm}");
        assert!(lm.contains("\"shape_type\": \"rectangle\"") && lm.contains("\"score\": 0.75"));
        let cvat = cvat_text(&[c], &names).unwrap();
        assert!(
            cvat.contains(r#"<box label="or&lt;ange" source="auto" occluded="0" xtl="0" ytl="10.5" xbr="200" ybr="40.25""#),
            "{cvat}"
        );
        assert!(cvat.contains("<name>leaf</name>") && cvat.contains("name=\"a&amp;b.jpg\""));
    }
}
