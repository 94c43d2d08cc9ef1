//! CVAT for images 1.1 XML (one `annotations.xml` for a task: the labels in `<meta>`, then
//! `<image id name width height>` elements holding `<box label xtl ytl xbr ybr>` in pixels):
//! read with line numbers in every issue. Boxes are what this reads; other shapes
//! (polygons, points, masks, ...) and tracks (video annotations) are left out and counted
//! in a note.

use crate::corners::corner_outcome;
use crate::error::DatasetError;
use crate::imageio::{ImageLimits, check_image_with};
use crate::label::{BoxOutcome, Label, LabelCheck, MAX_LABEL_BOXES};
use crate::report::{Action, CheckReport, Issue};
use crate::sample::{Dataset, Sample};
use crate::textfile::read_text;
use quick_xml::Reader;
use quick_xml::events::{BytesStart, Event};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

/// One `<box>` as read, with its line.
#[derive(Debug, Default, Clone)]
struct CvatBox {
    line: usize,
    label: Option<String>,
    /// xtl, ytl, xbr, ybr as written.
    corners: [Option<String>; 4],
    rotation: Option<String>,
}

/// One `<image>` as read, with its line.
#[derive(Debug, Default, Clone)]
struct CvatImage {
    line: usize,
    id: Option<String>,
    name: Option<String>,
    width: Option<String>,
    height: Option<String>,
    /// At most [`MAX_LABEL_BOXES`]; the rest are only counted in `over`.
    boxes: Vec<CvatBox>,
    over: usize,
    /// Element names of the shapes other than boxes.
    others: Vec<String>,
}

/// The file as read.
#[derive(Debug, Default)]
struct CvatFile {
    /// The labels of `<meta>`, in their order.
    labels: Vec<String>,
    images: Vec<CvatImage>,
    tracks: usize,
}

/// Line numbers of byte positions, counted forward from the last position asked (events
/// come in order), so a large file is not rescanned from its start for every element.
struct Lines<'t> {
    text: &'t [u8],
    pos: usize,
    line: usize,
}

impl Lines<'_> {
    fn at(&mut self, pos: usize) -> usize {
        let pos = pos.min(self.text.len());
        if pos < self.pos {
            (self.pos, self.line) = (0, 1);
        }
        self.line += self.text[self.pos..pos]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        self.pos = pos;
        self.line
    }
}

/// The parse state: the open elements (name and line), the image being read, the file.
#[derive(Default)]
struct Walk {
    path: Vec<(String, usize)>,
    image: Option<CvatImage>,
    file: CvatFile,
    root_closed: bool,
}

/// An XML problem: line (0: none) and words.
type XmlError = (usize, String);

/// The attributes of `e`, unescaped, by local name.
fn attributes(e: &BytesStart, line: usize) -> Result<HashMap<String, String>, XmlError> {
    let mut out = HashMap::new();
    for a in e.attributes() {
        let a = a.map_err(|err| (line, err.to_string()))?;
        let v = a.unescape_value().map_err(|err| (line, err.to_string()))?;
        let k = String::from_utf8_lossy(a.key.local_name().as_ref()).into_owned();
        out.insert(k, v.into_owned());
    }
    Ok(out)
}

impl Walk {
    fn at(&self, names: &[&str]) -> bool {
        self.path.len() == names.len() && self.path.iter().zip(names).all(|((p, _), n)| p == n)
    }

    /// An element starts (`empty`: and ends, `<x/>`).
    fn open(&mut self, e: &BytesStart, line: usize, empty: bool) -> Result<(), XmlError> {
        let name = String::from_utf8_lossy(e.local_name().as_ref()).into_owned();
        if self.path.is_empty() && (self.root_closed || name != "annotations") {
            return Err((
                line,
                format!(
                    "expected one <annotations> root element (CVAT for images 1.1), found <{name}>"
                ),
            ));
        }
        if self.at(&["annotations"]) && name == "image" {
            let mut a = attributes(e, line)?;
            let im = CvatImage {
                line,
                id: a.remove("id"),
                name: a.remove("name"),
                width: a.remove("width"),
                height: a.remove("height"),
                ..Default::default()
            };
            if empty {
                self.file.images.push(im);
            } else {
                self.image = Some(im);
            }
        } else if self.at(&["annotations"]) && name == "track" {
            self.file.tracks += 1;
        } else if self.at(&["annotations", "image"])
            && let Some(im) = self.image.as_mut()
        {
            if name == "box" && im.boxes.len() >= MAX_LABEL_BOXES {
                im.over += 1;
            } else if name == "box" {
                let mut a = attributes(e, line)?;
                let corners = ["xtl", "ytl", "xbr", "ybr"].map(|k| a.remove(k));
                im.boxes.push(CvatBox {
                    line,
                    label: a.remove("label"),
                    corners,
                    rotation: a.remove("rotation"),
                });
            } else if name != "tag" {
                im.others.push(name.clone());
            }
        }
        if empty {
            self.root_closed |= self.path.is_empty();
        } else {
            self.path.push((name, line));
        }
        Ok(())
    }

    fn close(&mut self) {
        if self.path.pop().is_some_and(|(n, _)| n == "image")
            && self.at(&["annotations"])
            && let Some(im) = self.image.take()
        {
            self.file.images.push(im);
        }
        self.root_closed |= self.path.is_empty();
    }

    /// Text inside an element: a label name of `<meta>` is kept.
    fn text(&mut self, v: &str, line: usize) -> Result<(), XmlError> {
        if self.path.is_empty() && !v.is_empty() {
            return Err((
                line,
                "text outside the <annotations> element (not a CVAT XML file?)".into(),
            ));
        }
        let n = self.path.len();
        let is_label_name = n >= 5
            && self.path[1].0 == "meta"
            && ["labels", "label", "name"]
                .iter()
                .zip(&self.path[n - 3..])
                .all(|(want, (p, _))| p == want);
        if is_label_name && !self.file.labels.iter().any(|l| l == v) {
            self.file.labels.push(v.to_string());
        }
        Ok(())
    }
}

/// Parses the fields this reader needs. The file must hold one complete `<annotations>`
/// element: a truncated file or one that is not XML is an error, never a set without boxes.
fn parse_xml(text: &str) -> Result<CvatFile, XmlError> {
    let mut r = Reader::from_str(text);
    r.config_mut().trim_text(true);
    let mut lines = Lines {
        text: text.as_bytes(),
        pos: 0,
        line: 1,
    };
    let mut w = Walk::default();
    loop {
        let ev = r.read_event();
        // Position just past the event: its own line (the one before may be whitespace).
        let line = lines.at((r.buffer_position() as usize).saturating_sub(1));
        match ev {
            Err(e) => return Err((lines.at(r.error_position() as usize), e.to_string())),
            Ok(Event::Eof) => break,
            Ok(Event::Start(e)) => w.open(&e, line, false)?,
            Ok(Event::Empty(e)) => w.open(&e, line, true)?,
            Ok(Event::End(_)) => w.close(),
            Ok(Event::Text(t)) => {
                let v = t.unescape().map_err(|e| (line, e.to_string()))?;
                w.text(v.trim(), line)?;
            }
            Ok(_) => {}
        }
    }
    if let Some((open, opened)) = w.path.last() {
        return Err((
            lines.at(text.len()),
            format!("the file ends inside <{open}> (opened on line {opened}): truncated?"),
        ));
    }
    if !w.root_closed {
        return Err((
            0,
            "no <annotations> element (empty or not a CVAT XML file)".into(),
        ));
    }
    Ok(w.file)
}

/// Refuses two `<image>`s of one id or one name: which boxes belong where would be a guess.
fn check_unique(xml: &Path, f: &CvatFile) -> Result<(), DatasetError> {
    for (what, key) in [("id", 0), ("name", 1)] {
        let mut first: HashMap<&str, usize> = HashMap::new();
        for im in &f.images {
            let v = if key == 0 { &im.id } else { &im.name };
            if let Some(v) = v
                && let Some(before) = first.insert(v, im.line)
            {
                return Err(DatasetError::invalid(
                    xml,
                    format!(
                        "<image> on line {} has {what} {v:?}, the same as the one on line \
                         {before}: image {what}s must be unique",
                        im.line
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// What every image is checked with.
struct Context<'a> {
    xml: &'a Path,
    images_dir: &'a Path,
    limits: &'a ImageLimits,
    names: &'a [String],
    check: &'a LabelCheck,
}

/// One image checked: its sample (`None`: skipped), its issues, whether a box was repaired.
type ImageCheck = (Option<Sample>, Vec<Issue>, bool);

/// An image side as written: a whole number from 1, `None` when absent.
fn side(v: &Option<String>, key: &str) -> Result<Option<u32>, String> {
    match v {
        None => Ok(None),
        Some(s) => match s.trim().parse::<u32>() {
            Ok(n) if n >= 1 => Ok(Some(n)),
            _ => Err(format!(
                "<image> {key}={s:?} is not an image size (a whole number from 1)"
            )),
        },
    }
}

/// Checks one `<image>`: its attributes, its file (decodable, of the size written), then
/// each of its boxes.
fn check_image(im: &CvatImage, cx: &Context) -> ImageCheck {
    let mut iss = Vec::new();
    let skip = |iss: &mut Vec<Issue>, m: String| {
        iss.push(Issue::new(cx.xml, Some(im.line), m, Action::Skipped));
        (None, std::mem::take(iss), false)
    };
    let Some(name) = &im.name else {
        return skip(&mut iss, "<image> without a name".into());
    };
    let size = match side(&im.width, "width").and_then(|w| Ok(w.zip(side(&im.height, "height")?))) {
        Ok(s) => s,
        Err(m) => return skip(&mut iss, m),
    };
    let path = cx.images_dir.join(name);
    let Some((w, h)) = check_image_with(&path, false, cx.limits, &mut iss) else {
        return (None, iss, false);
    };
    if let Some((sw, sh)) = size
        && (sw, sh) != (w, h)
    {
        // Boxes are in the written size's pixels: another real size makes them unreliable.
        let m = format!("<image> says {sw}x{sh} but {} is {w}x{h}", path.display());
        return skip(&mut iss, m);
    }
    if im.over > 0 {
        let m = format!(
            "{} boxes, over {MAX_LABEL_BOXES}, the most one image may hold",
            im.boxes.len() + im.over
        );
        return skip(&mut iss, m);
    }
    let (mut reject, mut fixed) = (false, false);
    let mut labels: Vec<Label> = Vec::new();
    for b in &im.boxes {
        let mut push = |m: String, a| iss.push(Issue::new(cx.xml, Some(b.line), m, a));
        let verdict = box_outcome(b, (w, h), cx, &mut push);
        let Some(l) = verdict.apply(&mut fixed, &mut reject) else {
            continue;
        };
        if labels.contains(&l) {
            push("duplicate box removed".into(), Action::Fixed);
            fixed = true;
            continue;
        }
        labels.push(l);
    }
    if reject {
        return (None, iss, false);
    }
    let sample = Sample {
        image: path,
        width: w,
        height: h,
        labels,
    };
    (Some(sample), iss, fixed)
}

/// Checks one `<box>` of a `w` x `h` image: its label, numbers, rotation and corners.
fn box_outcome(
    b: &CvatBox,
    (w, h): (u32, u32),
    cx: &Context,
    push: &mut dyn FnMut(String, Action),
) -> BoxOutcome {
    let Some(label) = &b.label else {
        push("<box> without a label".into(), Action::Skipped);
        return BoxOutcome::Rejected;
    };
    let names = cx.names;
    let Some(class) = names.iter().position(|n| n == label) else {
        push(format!("label {label:?} not in {names:?}"), Action::Skipped);
        return BoxOutcome::Rejected;
    };
    let num = |s: &Option<String>| {
        s.as_deref()
            .and_then(|t| t.trim().parse::<f64>().ok())
            .filter(|v| v.is_finite())
    };
    let [Some(x1), Some(y1), Some(x2), Some(y2)] = b.corners.each_ref().map(num) else {
        push(
            format!(
                "<box> needs numeric xtl, ytl, xbr, ybr, found {:?}",
                b.corners
            ),
            Action::Skipped,
        );
        return BoxOutcome::Rejected;
    };
    if let Some(r) = &b.rotation
        && r.trim().parse::<f64>().ok() != Some(0.0)
    {
        push(
            format!("rotated box (rotation {r:?}): only upright boxes are read"),
            Action::Skipped,
        );
        return BoxOutcome::Rejected;
    }
    if x2 < x1 || y2 < y1 {
        push(
            format!("inverted box: xbr {x2} < xtl {x1} or ybr {y2} < ytl {y1}"),
            Action::Skipped,
        );
        return BoxOutcome::Rejected;
    }
    corner_outcome(class, [x1, y1, x2, y2], (w, h), cx.check, "box", push)
}

/// The classes and, when they are not `<meta>`'s, a note saying where they came from.
fn class_list(class_names: Option<&[String]>, f: &CvatFile) -> (Vec<String>, Option<String>) {
    if let Some(n) = class_names {
        return (n.to_vec(), None);
    }
    if !f.labels.is_empty() {
        return (f.labels.clone(), None);
    }
    let found: BTreeSet<String> = f
        .images
        .iter()
        .flat_map(|im| im.boxes.iter().filter_map(|b| b.label.clone()))
        .collect();
    let note = "no labels in <meta>: the classes are the box labels found, sorted by name";
    (found.into_iter().collect(), Some(note.to_string()))
}

/// The notes on what was left out: tracks and shapes other than boxes.
fn left_out_notes(f: &CvatFile, notes: &mut Vec<String>) {
    if f.tracks > 0 {
        notes.push(format!(
            "{} tracks (video annotations) left out: export the task as CVAT for images",
            f.tracks
        ));
    }
    let mut others: BTreeMap<&str, usize> = BTreeMap::new();
    for o in f.images.iter().flat_map(|im| &im.others) {
        *others.entry(o).or_default() += 1;
    }
    if !others.is_empty() {
        let listed: Vec<String> = others.iter().map(|(k, n)| format!("{n} {k}")).collect();
        notes.push(format!(
            "shapes other than boxes left out: {}",
            listed.join(", ")
        ));
    }
}

/// Reads a CVAT for images 1.1 XML whose image `name`s are relative to `images_dir`.
/// Classes are `class_names` when given, else the labels of `<meta>` in their order, else
/// (a file without them) the box labels found, sorted by name; a box of any other label
/// skips its image (never a silent class 0). Per-image problems are issues naming the line
/// of the `<image>` or `<box>`; an image whose size differs from the one written is
/// skipped. Errors when the file is unreadable, not XML or truncated (with its line), not
/// an `<annotations>` file, or repeats an image id or name.
pub fn read_cvat(
    xml: &Path,
    images_dir: &Path,
    class_names: Option<&[String]>,
    check: &LabelCheck,
) -> Result<(Dataset, CheckReport), DatasetError> {
    let text = read_text(xml)?;
    let file = parse_xml(&text).map_err(|(line, message)| DatasetError::Syntax {
        path: xml.to_path_buf(),
        line: (line > 0).then_some(line),
        column: None,
        format: "XML",
        message,
    })?;
    drop(text);
    check_unique(xml, &file)?;
    let limits = ImageLimits::from_env()?;
    let (names, note) = class_list(class_names, &file);
    let mut report = CheckReport {
        split: xml.display().to_string(),
        notes: note.into_iter().collect(),
        ..Default::default()
    };
    left_out_notes(&file, &mut report.notes);
    let cx = Context {
        xml,
        images_dir,
        limits: &limits,
        names: &names,
        check,
    };
    let results: Vec<ImageCheck> = file
        .images
        .par_iter()
        .map(|im| check_image(im, &cx))
        .collect();
    let mut samples = Vec::new();
    for (s, iss, fixed) in results {
        report.images += 1;
        report.issues.extend(iss);
        let Some(s) = s else {
            report.skipped += 1;
            continue;
        };
        report.kept += 1;
        report.fixed += fixed as usize;
        report.boxes += s.labels.len();
        if s.labels.is_empty() {
            report.backgrounds += 1;
        } else {
            report.labelled += 1;
        }
        samples.push(s);
    }
    let dataset = Dataset {
        split: "train".into(),
        root: images_dir.to_path_buf(),
        class_names: names,
        samples,
    };
    Ok((dataset, report))
}

/// The image folder of a CVAT export: `images/` beside the XML when there is one (CVAT's
/// "export with images"), else the XML's own folder.
pub fn default_images_dir(xml: &Path) -> PathBuf {
    let dir = match xml.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if dir.join("images").is_dir() {
        dir.join("images")
    } else {
        dir
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imageio::save_rgb;
    use image::RgbImage;

    #[test]
    fn reads_boxes_with_lines_and_meta_label_order() {
        let d = crate::testutil::tmpdir("cvat");
        save_rgb(&RgbImage::new(200, 100), &d.join("a.jpg"), 90).unwrap();
        save_rgb(&RgbImage::new(200, 100), &d.join("b.jpg"), 90).unwrap();
        let xml = d.join("annotations.xml");
        std::fs::write(
            &xml,
            r#"<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta><task><labels>
    <label><name>orange</name><attributes><attribute><name>ripe</name></attribute></attributes></label>
    <label><name>leaf &amp; co</name></label>
  </labels></task></meta>
  <image id="0" name="a.jpg" width="200" height="100">
    <box label="leaf &amp; co" occluded="0" xtl="10" ytl="20" xbr="60.5" ybr="50"></box>
    <box label="orange" xtl="0" ytl="0" xbr="200" ybr="100"/>
    <polygon label="orange" points="1,1;5,5;1,5"/>
  </image>
  <image id="1" name="b.jpg" width="200" height="100">
    <box label="orange" xtl="50" ytl="20" xbr="10" ybr="50"/>
  </image>
  <image id="2" name="c.jpg" width="200" height="100"/>
</annotations>
"#,
        )
        .unwrap();
        let (ds, r) = read_cvat(&xml, &d, None, &LabelCheck::default()).unwrap();
        assert_eq!(ds.class_names, vec!["orange", "leaf & co"]);
        assert_eq!((r.images, r.kept, r.skipped), (3, 1, 2), "{r}");
        let text = r.to_string();
        for want in [
            "annotations.xml:14: inverted box: xbr 10 < xtl 50",
            "c.jpg: unreadable image",
            "note: shapes other than boxes left out: 1 polygon",
        ] {
            assert!(text.contains(want), "{want}: {text}");
        }
        let l = &ds.samples[0].labels;
        assert_eq!((l[0].class, l[1].class), (1, 0));
        assert!((l[0].xyxy()[2] - 0.3025).abs() < 1e-6, "{:?}", l[0]);
        std::fs::write(&xml, "<annotations>\n<image id=\"0\" name=\"a.jpg\">\n").unwrap();
        let e = read_cvat(&xml, &d, None, &LabelCheck::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("annotations.xml:3: invalid XML: the file ends inside <image>"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
