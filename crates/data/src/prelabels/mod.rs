//! Pre-labels for correction: a detector's boxes written in the formats annotation tools
//! import (YOLO, COCO, Pascal VOC, labelme, CVAT for images 1.1), so that a grower corrects
//! them instead of drawing every fruit, and that this crate's readers read back with the
//! same boxes ([`crate::convert::read_any`]).
//!
//! One image's detections are a [`PreLabel`]; [`write_prelabels`] writes a whole set in one
//! [`LabelFormat`] (its doc gives each format's layout), the `write_*` functions of
//! [`write`](mod@write) one file each. Every file goes through `citrus_core::fs::write_atomic`.
//! Everything is checked before the first file is written: class ids must have a name, the
//! names must be distinct and printable, coordinates finite, the image stems distinct, no
//! output one of the inputs, and no existing file replaced unless an earlier pre-label run
//! into the same folder wrote it and it is unchanged since (the folder's record, [`MARKER`]):
//! pre-labels written into a dataset's own root never replace its ground truth
//! ([`check_prelabels_dir`] runs these checks before any detection).
//! Boxes are clipped to the image; a box with nothing left inside it is an error (the
//! predictor never returns one). A box that clipping makes the same as an earlier one of its
//! class, every corner within [`SAME_BOX_PX`] (NMS runs before the clip, so two boxes past
//! the same corner can meet there), is dropped, the earlier (higher-scored) kept: an annotator
//! has nothing to correct in it, and YOLO readers drop duplicate rows anyway.

mod guard;
pub mod write;

pub use guard::MARKER;
pub use write::{write_coco, write_cvat, write_labelme, write_voc, write_yolo};

use crate::error::DatasetError;
use crate::sample::Sample;
use crate::textfile::from_fs;
use citrus_core::fs::{
    check_output, input_metadata, open_input, sync_dir, write_atomic, write_atomic_with,
};
use citrus_core::geometry::Detection;
use guard::Plan;
use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

/// The format of a set of pre-labels: the dataset formats of [`convert`](mod@crate::convert) (the same
/// enum; `yolo|coco|voc|labelme|cvat` through `FromStr` and `Display`).
pub use crate::convert::Format as LabelFormat;

/// One image and the detector's boxes on it.
#[derive(Debug, Clone, PartialEq)]
pub struct PreLabel {
    /// The image file, as this process reaches it (the labels name it relative to their
    /// own folder, or by its file name; see [`write_prelabels`]).
    pub image: PathBuf,
    /// Width of the image in pixels, as shown (EXIF orientation applied).
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The boxes: `bbox` xyxy in the image's pixels, `class` an index into the class
    /// names, `score` written where the format has a place for it (COCO, labelme).
    pub boxes: Vec<Detection>,
}

/// Corners closer than this (pixels) make two boxes of a class one box.
pub const SAME_BOX_PX: f32 = 0.5;

/// One box as written: class, corners in pixels clipped to the image, score if known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PxBox {
    pub(crate) class: usize,
    pub(crate) xyxy: [f32; 4],
    pub(crate) score: Option<f32>,
}

/// One image's boxes, checked and clipped: what every writer formats.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Checked {
    pub(crate) image: PathBuf,
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) boxes: Vec<PxBox>,
}

impl Checked {
    /// The image's file name as UTF-8 text (what COCO, VOC and CVAT call it).
    pub(crate) fn file_name(&self) -> Result<&str, DatasetError> {
        self.image
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| DatasetError::invalid(&self.image, "the image has no UTF-8 file name"))
    }

    /// The file name without its extension: the name of its label or annotation file.
    pub(crate) fn stem(&self) -> Result<&str, DatasetError> {
        self.image
            .file_stem()
            .and_then(|n| n.to_str())
            .ok_or_else(|| DatasetError::invalid(&self.image, "the image has no UTF-8 file name"))
    }

    /// A sample read by this crate, its labels as pixel boxes without scores.
    pub(crate) fn from_sample(s: &Sample) -> Checked {
        let (w, h) = (s.width as f64, s.height as f64);
        let boxes = s
            .labels
            .iter()
            .map(|l| {
                let [x1, y1, x2, y2] = l.xyxy();
                PxBox {
                    class: l.class,
                    xyxy: [
                        (x1 as f64 * w) as f32,
                        (y1 as f64 * h) as f32,
                        (x2 as f64 * w) as f32,
                        (y2 as f64 * h) as f32,
                    ],
                    score: None,
                }
            })
            .collect();
        Checked {
            image: s.image.clone(),
            width: s.width,
            height: s.height,
            boxes,
        }
    }
}

/// Checks `p` against `names` and clips its boxes to the image (see the module doc).
pub(crate) fn check_prelabel(p: &PreLabel, names: &[String]) -> Result<Checked, DatasetError> {
    let bad = |m: String| DatasetError::invalid(&p.image, m);
    if p.width == 0 || p.height == 0 {
        return Err(bad(format!(
            "image size {}x{}: pre-labels need the image's size",
            p.width, p.height
        )));
    }
    let (w, h) = (p.width as f32, p.height as f32);
    let mut boxes = Vec::with_capacity(p.boxes.len());
    for (k, d) in p.boxes.iter().enumerate() {
        if d.class >= names.len() {
            return Err(bad(format!(
                "box {k}: class id {} has no name ({} class names given)",
                d.class,
                names.len()
            )));
        }
        if !d.bbox.iter().all(|v| v.is_finite()) || !d.score.is_finite() {
            return Err(bad(format!(
                "box {k}: {:?} with score {} is not finite",
                d.bbox, d.score
            )));
        }
        let [x1, y1, x2, y2] = d.bbox;
        let c = [
            x1.clamp(0.0, w),
            y1.clamp(0.0, h),
            x2.clamp(0.0, w),
            y2.clamp(0.0, h),
        ];
        if c[2] <= c[0] || c[3] <= c[1] {
            return Err(bad(format!(
                "box {k}: {:?} has nothing inside the {}x{} image (inverted or wholly outside)",
                d.bbox, p.width, p.height
            )));
        }
        let same = |b: &PxBox| {
            b.class == d.class
                && b.xyxy
                    .iter()
                    .zip(&c)
                    .all(|(u, v)| (u - v).abs() < SAME_BOX_PX)
        };
        if boxes.iter().any(same) {
            continue;
        }
        boxes.push(PxBox {
            class: d.class,
            xyxy: c,
            score: Some(d.score),
        });
    }
    Ok(Checked {
        image: p.image.clone(),
        width: p.width,
        height: p.height,
        boxes,
    })
}

/// Class names every format can carry and read back as they are: not empty, no leading or
/// trailing space (XML readers trim text), no control character (one name per line in
/// `classes.txt`), and no two alike (VOC, labelme and CVAT name a box's class by name).
pub(crate) fn check_names(names: &[String], dir: &Path) -> Result<(), DatasetError> {
    let bad = |m: String| DatasetError::invalid(dir, m);
    let mut seen: HashMap<&str, usize> = HashMap::new();
    for (i, n) in names.iter().enumerate() {
        if n.trim().is_empty() || n.trim() != n || n.chars().any(char::is_control) {
            return Err(bad(format!(
                "class name {i} {n:?} cannot be written: it must be printable text without \
                 leading or trailing space"
            )));
        }
        if let Some(j) = seen.insert(n, i) {
            return Err(bad(format!(
                "classes {j} and {i} are both named {n:?}: the formats name classes by name"
            )));
        }
    }
    Ok(())
}

/// What must tell the images of a set apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Unique {
    /// The file stem: the name of each image's own label file.
    Stem,
    /// The file name: what a set's one file names each image by.
    Name,
}

/// `names` and every pre-label checked, and no two images alike by `unique`; `out` is the
/// output the names are checked for.
pub(crate) fn check_set(
    out: &Path,
    set: &[PreLabel],
    names: &[String],
    unique: Unique,
) -> Result<Vec<Checked>, DatasetError> {
    check_names(names, out)?;
    let checked = set
        .iter()
        .map(|p| check_prelabel(p, names))
        .collect::<Result<Vec<_>, _>>()?;
    let mut seen: HashMap<&str, &Path> = HashMap::new();
    for c in &checked {
        let (key, what) = match unique {
            Unique::Stem => (c.stem()?, "file name stem"),
            Unique::Name => (c.file_name()?, "file name"),
        };
        c.file_name()?;
        if let Some(first) = seen.insert(key, &c.image) {
            return Err(DatasetError::invalid(
                &c.image,
                format!(
                    "the same {what} as {}: the labels could not tell the two apart",
                    first.display()
                ),
            ));
        }
    }
    Ok(checked)
}

/// Writes pre-labels for every image of `set` into the folder `dir` (created if needed) in
/// `format`, and returns the files written, in order. `names` are the class names, index =
/// class id. Layouts (STEM and NAME: the image's file stem and name, unique in the set):
///
/// - yolo: `labels/STEM.txt` (`class cx cy w h`, normalised, 6 decimals; an empty file for
///   an image without boxes), the image hard-linked (else copied) to `images/NAME` so that
///   ultralytics' images-to-labels rule finds the labels, `classes.txt` (one name a line:
///   labelImg, Label Studio), `train.txt` (the image list) and `data.yaml`, which
///   `dataset check DIR/data.yaml` and `convert --from yolo` read. No score.
/// - coco: `annotations.json`: one COCO detection file for the set, `file_name` = NAME,
///   category ids = class + 1, `score` on each annotation. Read with the image folder
///   (`convert --from coco --images FOLDER`).
/// - voc: `Annotations/STEM.xml`: one Pascal VOC file per image (`<filename>` NAME, 1-based
///   `<bndbox>` in pixels with decimals, `<truncated>` 1 at the image border). No score.
///   Read with the image folder and the class names, which VOC files do not list
///   (`convert --from voc --input DIR --images FOLDER --names A,B`).
/// - labelme: `STEM.json`: one labelme file per image, `imagePath` relative to `dir` (the
///   image stays where it is), `shape_type: "rectangle"` shapes of two points, `score` on
///   each shape (as X-AnyLabeling writes it). Read with `convert --from labelme --input DIR`
///   (give `--names` to keep the class order; labelme files carry no class list).
/// - cvat: `annotations.xml`: one CVAT for images 1.1 file for the set, the task's labels in
///   `<meta>` (class order), `<image name=NAME>` with `<box source="auto">`. No score. Read
///   with `convert --from cvat --input DIR/annotations.xml --images FOLDER`.
///
/// `dir` also gets [`MARKER`], the record of what pre-label runs wrote there. An existing
/// file in the way that no earlier run into `dir` wrote, or that changed since (a corrected
/// label, a dataset's own `labels/`, `data.yaml` or `train.txt`), is refused before anything
/// is written ([`DatasetError::WouldReplace`], naming the first one): write into an empty or
/// new folder. Rerunning into a folder of one's own output replaces its files.
pub fn write_prelabels(
    dir: &Path,
    format: LabelFormat,
    set: &[PreLabel],
    names: &[String],
) -> Result<Vec<PathBuf>, DatasetError> {
    write_prelabels_with_inputs(dir, format, set, names, &[])
}

/// [`write_prelabels`] for a command with other inputs besides the images (the `--data`
/// yaml the class names came from): no file written may be one of `inputs`.
pub fn write_prelabels_with_inputs(
    dir: &Path,
    format: LabelFormat,
    set: &[PreLabel],
    names: &[String],
    inputs: &[&Path],
) -> Result<Vec<PathBuf>, DatasetError> {
    let checked = check_set(dir, set, names, Unique::Stem)?;
    let plan = plan(dir, format, &checked, names)?;
    let mut all: Vec<&Path> = set.iter().map(|p| p.image.as_path()).collect();
    all.extend_from_slice(inputs);
    // Nothing is written before every output is checked.
    let marker = guard::check(dir, &plan, &all)?;
    for d in &plan.dirs {
        mkdir(d)?;
    }
    let mut written = Vec::new();
    let mut write_all = || -> Result<(), DatasetError> {
        for (src, dst) in &plan.images {
            if link_image(src, dst, &all)? {
                written.push(dst.clone());
            }
        }
        for (path, text) in &plan.texts {
            put(path, text, &all)?;
            written.push(path.clone());
        }
        Ok(())
    };
    let done = write_all();
    // What was written is recorded even when a later write failed, so that a rerun may
    // replace it.
    let recorded = guard::record(dir, marker, &written);
    done?;
    recorded?;
    Ok(plan.texts.into_iter().map(|(p, _)| p).collect())
}

/// The checks of [`write_prelabels_with_inputs`] that need no detections, for a caller to
/// run before detecting (a refusal after the model ran would waste the run): the class
/// names, the image stems, and every file the set of `images` would write into `dir`
/// against the inputs and what `dir` holds. Writes nothing.
pub fn check_prelabels_dir(
    dir: &Path,
    format: LabelFormat,
    images: &[PathBuf],
    names: &[String],
    inputs: &[&Path],
) -> Result<(), DatasetError> {
    let set: Vec<PreLabel> = images
        .iter()
        .map(|image| PreLabel {
            image: image.clone(),
            width: 1,
            height: 1,
            boxes: Vec::new(),
        })
        .collect();
    let checked = check_set(dir, &set, names, Unique::Stem)?;
    let plan = plan(dir, format, &checked, names)?;
    let mut all: Vec<&Path> = images.iter().map(PathBuf::as_path).collect();
    all.extend_from_slice(inputs);
    guard::check(dir, &plan, &all).map(|_| ())
}

/// The folders, images and files `format` writes for `checked` into `dir` (the layouts of
/// [`write_prelabels`]).
fn plan(
    dir: &Path,
    format: LabelFormat,
    checked: &[Checked],
    names: &[String],
) -> Result<Plan, DatasetError> {
    let mut plan = Plan {
        dirs: vec![dir.to_path_buf()],
        ..Plan::default()
    };
    match format {
        LabelFormat::Yolo => {
            let (img_dir, lbl_dir) = (dir.join("images"), dir.join("labels"));
            plan.dirs.extend([img_dir.clone(), lbl_dir.clone()]);
            let mut list = String::new();
            for c in checked {
                let name = c.file_name()?;
                plan.images.push((c.image.clone(), img_dir.join(name)));
                let txt = lbl_dir.join(format!("{}.txt", c.stem()?));
                plan.texts.push((txt, write::yolo_text(c)));
                list.push_str(&format!("images/{name}\n"));
            }
            let text: String = names.iter().map(|n| format!("{n}\n")).collect();
            plan.texts.push((dir.join("classes.txt"), text));
            plan.texts.push((dir.join("train.txt"), list));
            let yaml = dir.join("data.yaml");
            let text = crate::config::data_yaml_text(
                &yaml,
                &[("train", "train.txt")],
                names,
                "Pre-labels written by citrus for correction",
            )?;
            plan.texts.push((yaml, text));
        }
        LabelFormat::Coco => {
            let json = dir.join("annotations.json");
            let text = write::coco_text(checked, names, &json)?;
            plan.texts.push((json, text));
        }
        LabelFormat::Voc => {
            let ann = dir.join("Annotations");
            plan.dirs.push(ann.clone());
            for c in checked {
                let xml = ann.join(format!("{}.xml", c.stem()?));
                plan.texts.push((xml, write::voc_text(c, names)?));
            }
        }
        LabelFormat::Labelme => {
            for c in checked {
                let json = dir.join(format!("{}.json", c.stem()?));
                plan.texts.push((json, write::labelme_text(dir, c, names)?));
            }
        }
        LabelFormat::Cvat => {
            let xml = dir.join("annotations.xml");
            plan.texts.push((xml, write::cvat_text(checked, names)?));
        }
    }
    Ok(plan)
}

pub(crate) fn mkdir(d: &Path) -> Result<(), DatasetError> {
    std::fs::create_dir_all(d).map_err(|e| DatasetError::write(d, e))
}

/// Writes `text` to `path` atomically, never over one of `inputs`.
pub(crate) fn put(path: &Path, text: &str, inputs: &[&Path]) -> Result<(), DatasetError> {
    check_output(path, inputs).map_err(|e| DatasetError::output(path, e))?;
    write_atomic(path, text.as_bytes()).map_err(|e| DatasetError::output(path, e))
}

/// Whether the existing paths `a` and `b` are one file (a hard link of it, from an earlier
/// run, counts).
pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (std::fs::metadata(a), std::fs::metadata(b)) {
            (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let canon = |p: &Path| std::fs::canonicalize(p).ok();
        canon(b).is_some_and(|c| canon(a) == Some(c))
    }
}

/// Places the image `src` at `dst`: nothing when `dst` is that file already (`false`), else
/// a hard link moved into place, else an atomic copy (`true`). `src` must be a regular file
/// (the input guard: a FIFO would block the copy).
fn link_image(src: &Path, dst: &Path, inputs: &[&Path]) -> Result<bool, DatasetError> {
    input_metadata(src).map_err(|e| from_fs(src, e))?;
    if same_file(src, dst) {
        return Ok(false);
    }
    check_output(dst, inputs).map_err(|e| DatasetError::output(dst, e))?;
    let name = dst
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let tmp = dst.with_file_name(format!(".{name}.{}.link.tmp", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    if std::fs::hard_link(src, &tmp).is_ok() {
        if let Err(e) = std::fs::rename(&tmp, dst) {
            let _ = std::fs::remove_file(&tmp);
            return Err(DatasetError::write(dst, e));
        }
        let dir = dst.parent().unwrap_or(Path::new("."));
        return sync_dir(dir)
            .map(|()| true)
            .map_err(|e| DatasetError::output(dst, e));
    }
    let mut file = open_input(src, u64::MAX).map_err(|e| from_fs(src, e))?;
    write_atomic_with(dst, |w| std::io::copy(&mut file, w).map(|_| ()))
        .map(|()| true)
        .map_err(|e| DatasetError::output(dst, e))
}

/// `path` relative to the folder `base`, with `/` between components (labelme's
/// `imagePath`); `..` where `path` lies outside `base`. Both are resolved first (symlinks,
/// `.` and `..`), so two spellings of one folder give the plain relative name.
pub(crate) fn relative_to(path: &Path, base: &Path) -> Result<String, DatasetError> {
    let (p, b) = (
        crate::convert::resolved(path),
        crate::convert::resolved(base),
    );
    let pc: Vec<Component> = p.components().collect();
    let bc: Vec<Component> = b.components().collect();
    let common = pc.iter().zip(&bc).take_while(|(x, y)| x == y).count();
    if common == 0 {
        // Nothing shared (another drive): the absolute path.
        return p
            .to_str()
            .map(str::to_string)
            .ok_or_else(|| DatasetError::invalid(path, "the image path is not UTF-8"));
    }
    let mut parts: Vec<&str> = vec![".."; bc.len() - common];
    for c in &pc[common..] {
        parts.push(
            c.as_os_str()
                .to_str()
                .ok_or_else(|| DatasetError::invalid(path, "the image path is not UTF-8"))?,
        );
    }
    Ok(parts.join("/"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(class: usize, bbox: [f32; 4]) -> Detection {
        Detection {
            bbox,
            score: 0.5,
            class,
        }
    }

    #[test]
    fn boxes_are_clipped_and_bad_input_named() {
        let names = vec!["orange".to_string()];
        let mut p = PreLabel {
            image: PathBuf::from("/p/a.jpg"),
            width: 100,
            height: 50,
            boxes: vec![det(0, [-3.0, 10.0, 120.0, 50.5])],
        };
        let c = check_prelabel(&p, &names).unwrap();
        assert_eq!(c.boxes[0].xyxy, [0.0, 10.0, 100.0, 50.0]);
        // Two boxes past the same corner meet there: one is kept, the first; another class
        // on the same corners is its own box.
        let two = vec!["orange".to_string(), "leaf".to_string()];
        p.boxes = vec![
            det(0, [90.0, 40.0, 130.0, 60.0]),
            det(0, [90.0, 40.0, 110.0, 55.0]),
            det(1, [90.0, 40.0, 120.0, 70.0]),
        ];
        let c = check_prelabel(&p, &two).unwrap();
        let kept: Vec<(usize, [f32; 4])> = c.boxes.iter().map(|b| (b.class, b.xyxy)).collect();
        assert_eq!(
            kept,
            [
                (0, [90.0, 40.0, 100.0, 50.0]),
                (1, [90.0, 40.0, 100.0, 50.0])
            ]
        );
        for (b, want) in [
            (
                det(1, [1.0, 1.0, 5.0, 5.0]),
                "box 0: class id 1 has no name",
            ),
            (det(0, [1.0, f32::NAN, 5.0, 5.0]), "is not finite"),
            (det(0, [5.0, 1.0, 1.0, 5.0]), "inverted or wholly outside"),
            (
                det(0, [101.0, 1.0, 150.0, 5.0]),
                "inverted or wholly outside",
            ),
        ] {
            p.boxes = vec![b];
            let e = check_prelabel(&p, &names).unwrap_err().to_string();
            assert!(e.contains("/p/a.jpg") && e.contains(want), "{e}");
        }
        p.width = 0;
        assert!(check_prelabel(&p, &names).is_err());
        let d = Path::new("/out");
        for bad in [vec!["a", "a"], vec![" a"], vec![""], vec!["a\nb"]] {
            let n: Vec<String> = bad.iter().map(|s| s.to_string()).collect();
            assert!(check_names(&n, d).is_err(), "{n:?}");
        }
        check_names(&["leaf & co".into(), "<orange>".into()], d).unwrap();
    }

    #[test]
    fn relative_paths_climb_out_of_the_base() {
        let r = |p: &str, b: &str| relative_to(Path::new(p), Path::new(b)).unwrap();
        assert_eq!(r("/a/b/c.jpg", "/a/b"), "c.jpg");
        assert_eq!(r("/a/img/c.jpg", "/a/out/labels"), "../../img/c.jpg");
        assert_eq!(r("/a/./b/../b/c.jpg", "/a/b"), "c.jpg");
    }
}
