//! Pascal VOC XML (`Annotations/NAME.xml` with `<object><name>`, `<bndbox>` in 1-based
//! pixels, beside `JPEGImages/`): read with line numbers in every issue, and write.

use crate::error::DatasetError;
use crate::imageio::{ImageLimits, check_image_with};
use crate::label::{BoxCheck, BoxOutcome, Label, LabelCheck, check_box};
use crate::report::{Action, CheckReport, Issue};
use crate::sample::{Dataset, Sample};
use crate::textfile::read_bytes;
use quick_xml::Reader;
use quick_xml::events::Event;
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// One `<object>` as read, with the line it starts on.
#[derive(Debug, Default, Clone)]
struct VocObject {
    line: usize,
    name: Option<String>,
    difficult: bool,
    bndbox: [Option<String>; 4],
}

/// One annotation file as read.
#[derive(Debug, Default)]
struct VocFile {
    filename: Option<String>,
    size: (Option<String>, Option<String>),
    objects: Vec<VocObject>,
}

/// A parsed file, or the line (0: none) and text of its XML error.
type Parsed = Result<VocFile, (usize, String)>;

fn line_of(text: &str, pos: usize) -> usize {
    text.as_bytes()[..pos.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Parses the fields the detector needs; an XML error is returned with its line (0 when
/// the file has none to point at). A file must hold one complete `<annotation>` element: a
/// truncated file (an element never closed) or a file that is not XML at all is an error,
/// never an image without boxes.
fn parse_xml(text: &str) -> Parsed {
    let mut r = Reader::from_str(text);
    r.config_mut().trim_text(true);
    let mut out = VocFile::default();
    let mut path: Vec<String> = Vec::new();
    // Line of each open element, for "never closed" errors.
    let mut opened: Vec<usize> = Vec::new();
    let mut obj: Option<VocObject> = None;
    let mut root_closed = false;
    loop {
        let ev = r.read_event();
        // Position just past the event: its own line (the one before may be whitespace).
        let pos = (r.buffer_position() as usize).saturating_sub(1);
        match ev {
            Err(e) => return Err((line_of(text, r.error_position() as usize), e.to_string())),
            Ok(Event::Eof) => break,
            Ok(Event::Start(e)) => {
                let name = String::from_utf8_lossy(e.local_name().as_ref()).into_owned();
                if path.is_empty() && (root_closed || name != "annotation") {
                    return Err((
                        line_of(text, pos),
                        format!("expected one <annotation> root element, found <{name}>"),
                    ));
                }
                opened.push(line_of(text, pos));
                if name == "object" && path.last().map(String::as_str) == Some("annotation") {
                    obj = Some(VocObject {
                        line: line_of(text, pos),
                        ..Default::default()
                    });
                }
                path.push(name);
            }
            Ok(Event::End(_)) => {
                opened.pop();
                if path.pop().as_deref() == Some("object")
                    && let Some(o) = obj.take()
                {
                    out.objects.push(o);
                }
                root_closed |= path.is_empty();
            }
            Ok(Event::Text(t)) => {
                let v = t
                    .unescape()
                    .map_err(|e| (line_of(text, pos), e.to_string()))?
                    .trim()
                    .to_string();
                if path.is_empty() && !v.is_empty() {
                    return Err((
                        line_of(text, pos),
                        "text outside the <annotation> element (not a VOC XML file?)".into(),
                    ));
                }
                let p: Vec<&str> = path.iter().map(String::as_str).collect();
                match p.as_slice() {
                    ["annotation", "filename"] => out.filename = Some(v),
                    ["annotation", "size", "width"] => out.size.0 = Some(v),
                    ["annotation", "size", "height"] => out.size.1 = Some(v),
                    ["annotation", "object", "name"] => {
                        if let Some(o) = obj.as_mut() {
                            o.name = Some(v)
                        }
                    }
                    ["annotation", "object", "difficult"] => {
                        if let Some(o) = obj.as_mut() {
                            o.difficult = v == "1"
                        }
                    }
                    ["annotation", "object", "bndbox", field] => {
                        let i = ["xmin", "ymin", "xmax", "ymax"]
                            .iter()
                            .position(|f| f == field);
                        if let (Some(o), Some(i)) = (obj.as_mut(), i) {
                            o.bndbox[i] = Some(v);
                        }
                    }
                    _ => {}
                }
            }
            Ok(_) => {}
        }
    }
    if let (Some(open), Some(line)) = (path.last(), opened.last()) {
        return Err((
            line_of(text, text.len()),
            format!("the file ends inside <{open}> (opened on line {line}): truncated?"),
        ));
    }
    if !root_closed {
        return Err((
            0,
            "no <annotation> element (empty or not a VOC XML file)".into(),
        ));
    }
    Ok(out)
}

/// The `*.xml` files directly in `annotations`, sorted; none is an error.
fn xml_files(annotations: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(annotations)
        .map_err(|e| DatasetError::read(annotations, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("xml")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DatasetError::invalid(
            annotations,
            "no .xml files in this folder",
        ));
    }
    Ok(files)
}

/// Reads and parses every file in parallel; a file that cannot be read is an XML error
/// without a line (it skips its sample like any other).
fn parse_files(files: &[PathBuf]) -> Vec<(PathBuf, Parsed)> {
    files
        .par_iter()
        .map(|f| {
            let r = match read_bytes(f) {
                Ok(b) => parse_xml(&String::from_utf8_lossy(&b)),
                Err(DatasetError::Read { err, .. }) => Err((0, format!("cannot read: {err}"))),
                Err(DatasetError::Invalid { message, .. }) => Err((0, message)),
                Err(e) => Err((0, e.to_string())),
            };
            (f.clone(), r)
        })
        .collect()
}

/// The classes: `class_names` when given, else every object name found, sorted by name.
fn class_list(class_names: Option<&[String]>, parsed: &[(PathBuf, Parsed)]) -> Vec<String> {
    match class_names {
        Some(n) => n.to_vec(),
        None => {
            let set: BTreeSet<String> = parsed
                .iter()
                .filter_map(|(_, r)| r.as_ref().ok())
                .flat_map(|v| v.objects.iter().filter_map(|o| o.name.clone()))
                .collect();
            set.into_iter().collect()
        }
    }
}

/// A VOC number: text that parses as a finite `f64`.
fn parse_num(s: &Option<String>) -> Option<f64> {
    s.as_deref()
        .and_then(|t| t.parse::<f64>().ok())
        .filter(|v| v.is_finite())
}

/// One annotation file checked against its image.
struct FileCheck {
    /// The sample, `None` when it is skipped.
    sample: Option<Sample>,
    /// Its issues, in file order.
    issues: Vec<Issue>,
    /// Some object was repaired.
    fixed: bool,
}

/// What one file needs besides itself: where its image lies and what its objects are
/// checked against.
struct FileContext<'a> {
    images_dir: &'a Path,
    limits: &'a ImageLimits,
    names: &'a [String],
    check: &'a LabelCheck,
}

/// Checks one parsed file: its image (decodable, the size `<size>` says, else a warning),
/// then its objects; `difficult` counts the objects left out as difficult.
fn check_file(file: &Path, v: &VocFile, cx: &FileContext, difficult: &mut usize) -> FileCheck {
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let image = cx
        .images_dir
        .join(v.filename.clone().unwrap_or_else(|| format!("{stem}.jpg")));
    let mut iss = Vec::new();
    let Some((w, h)) = check_image_with(&image, false, cx.limits, &mut iss) else {
        return FileCheck {
            sample: None,
            issues: iss,
            fixed: false,
        };
    };
    if let (Some(sw), Some(sh)) = (parse_num(&v.size.0), parse_num(&v.size.1))
        && (sw as u32, sh as u32) != (w, h)
        && sw > 0.0
    {
        iss.push(Issue::new(
            file,
            None,
            format!(
                "<size> says {sw}x{sh} but {} is {w}x{h}; using the image",
                image.display()
            ),
            Action::Warned,
        ));
    }
    let (mut reject, mut fixed) = (false, false);
    let mut labels: Vec<Label> = Vec::new();
    for o in &v.objects {
        if o.difficult {
            *difficult += 1;
            continue;
        }
        let verdict = object_label(file, o, (w, h), cx, &mut iss);
        let Some(l) = verdict.apply(&mut fixed, &mut reject) else {
            continue;
        };
        if labels.contains(&l) {
            iss.push(Issue::new(
                file,
                Some(o.line),
                "duplicate box removed",
                Action::Fixed,
            ));
            fixed = true;
            continue;
        }
        labels.push(l);
    }
    FileCheck {
        sample: (!reject).then_some(Sample {
            image,
            width: w,
            height: h,
            labels,
        }),
        issues: iss,
        fixed,
    }
}

/// Checks one (not difficult) object of a `w` x `h` image: its name against the classes,
/// its box against the image; every problem is pushed to `iss`.
fn object_label(
    file: &Path,
    o: &VocObject,
    (w, h): (u32, u32),
    cx: &FileContext,
    iss: &mut Vec<Issue>,
) -> BoxOutcome {
    let line = Some(o.line);
    let skip = |msg: String| Issue::new(file, line, msg, Action::Skipped);
    let Some(name) = &o.name else {
        iss.push(skip("object without <name>".into()));
        return BoxOutcome::Rejected;
    };
    let names = cx.names;
    let Some(class) = names.iter().position(|n| n == name) else {
        iss.push(skip(format!("class {name:?} not in {names:?}")));
        return BoxOutcome::Rejected;
    };
    let nums: Vec<Option<f64>> = o.bndbox.iter().map(parse_num).collect();
    let [Some(x1), Some(y1), Some(x2), Some(y2)] = nums[..] else {
        iss.push(skip(format!(
            "<bndbox> needs numeric xmin, ymin, xmax, ymax, found {:?}",
            o.bndbox
        )));
        return BoxOutcome::Rejected;
    };
    if x2 < x1 || y2 < y1 {
        // Corners the wrong way round: which pair is wrong cannot be told.
        iss.push(skip(format!(
            "inverted box: xmax {x2} < xmin {x1} or ymax {y2} < ymin {y1}"
        )));
        return BoxOutcome::Rejected;
    }
    if x2 == x1 || y2 == y1 {
        iss.push(Issue::new(
            file,
            line,
            format!("zero-size box ({x1}, {y1}, {x2}, {y2}) dropped"),
            Action::Fixed,
        ));
        return BoxOutcome::Dropped;
    }
    // VOC pixels are 1-based; ultralytics' conversion subtracts 1 from both corners.
    let (fw, fh) = (w as f64, h as f64);
    let b = [
        ((x1 - 1.0) / fw) as f32,
        ((y1 - 1.0) / fh) as f32,
        ((x2 - 1.0) / fw) as f32,
        ((y2 - 1.0) / fh) as f32,
    ];
    match check_box(b, w, h, cx.check) {
        BoxCheck::Ok(b) => BoxOutcome::Kept(Label::from_xyxy(class, b)),
        BoxCheck::Clipped(b) => {
            iss.push(Issue::new(
                file,
                line,
                "box slightly outside the image, clipped",
                Action::Fixed,
            ));
            BoxOutcome::Clipped(Label::from_xyxy(class, b))
        }
        BoxCheck::Far(_) => {
            iss.push(skip(format!(
                "box ({x1}, {y1}, {x2}, {y2}) far outside the {w}x{h} image"
            )));
            BoxOutcome::Rejected
        }
        BoxCheck::TooSmall(wp, hp) => {
            iss.push(Issue::new(
                file,
                line,
                format!("box {wp:.2} x {hp:.2} px dropped as zero-size"),
                Action::Fixed,
            ));
            BoxOutcome::Dropped
        }
    }
}

/// Counts one checked file into `report` and keeps its sample.
fn tally(report: &mut CheckReport, samples: &mut Vec<Sample>, c: FileCheck) {
    report.issues.extend(c.issues);
    let Some(s) = c.sample else {
        report.skipped += 1;
        return;
    };
    report.kept += 1;
    report.fixed += c.fixed as usize;
    report.boxes += s.labels.len();
    if s.labels.is_empty() {
        report.backgrounds += 1;
    } else {
        report.labelled += 1;
    }
    samples.push(s);
}

/// Reads every `*.xml` under `annotations` with images in `images_dir`. Classes are the
/// object names found, sorted by name, unless `class_names` is given: then those are the
/// classes in that order and any other name is an issue that skips its sample (never a
/// silent class 0). Objects marked difficult are left out as ultralytics' VOC conversion
/// does. A file that is truncated or not VOC XML skips its sample.
pub fn read_voc(
    annotations: &Path,
    images_dir: &Path,
    class_names: Option<&[String]>,
    check: &LabelCheck,
) -> Result<(Dataset, CheckReport), DatasetError> {
    let files = xml_files(annotations)?;
    let limits = ImageLimits::from_env()?;
    let parsed = parse_files(&files);
    let names = class_list(class_names, &parsed);
    let mut report = CheckReport {
        split: annotations.display().to_string(),
        ..Default::default()
    };
    let cx = FileContext {
        images_dir,
        limits: &limits,
        names: &names,
        check,
    };
    let mut samples = Vec::new();
    let mut difficult = 0;
    for (file, r) in parsed {
        report.images += 1;
        let checked = match r {
            Ok(v) => check_file(&file, &v, &cx, &mut difficult),
            Err((line, msg)) => FileCheck {
                sample: None,
                issues: vec![Issue::new(
                    &file,
                    (line > 0).then_some(line),
                    format!("invalid XML: {msg}"),
                    Action::Skipped,
                )],
                fixed: false,
            },
        };
        tally(&mut report, &mut samples, checked);
    }
    if difficult > 0 {
        report
            .notes
            .push(format!("{difficult} objects marked difficult left out"));
    }
    Ok((
        Dataset {
            split: "train".into(),
            root: images_dir.to_path_buf(),
            class_names: names,
            samples,
        },
        report,
    ))
}

fn esc(s: &str) -> String {
    quick_xml::escape::escape(s).into_owned()
}

/// Writes one VOC annotation for `s` whose image file is called `file_name`. A label whose
/// class has no name is an error (a VOC object is identified by its name only).
pub fn write_voc_xml(
    s: &Sample,
    class_names: &[String],
    file_name: &str,
    path: &Path,
) -> Result<(), DatasetError> {
    let mut x = String::from("<annotation>\n");
    x.push_str(&format!("  <filename>{}</filename>\n", esc(file_name)));
    x.push_str(&format!("  <size>\n    <width>{}</width>\n    <height>{}</height>\n    <depth>3</depth>\n  </size>\n", s.width, s.height));
    for l in &s.labels {
        let [x1, y1, x2, y2] = l.xyxy();
        let (w, h) = (s.width as f32, s.height as f32);
        // Back to 1-based pixels, rounded as VOC tools expect integers.
        let c = |v: f32, m: f32| ((v * m).round() + 1.0).clamp(1.0, m + 1.0) as i64;
        let name = class_names.get(l.class).ok_or_else(|| {
            DatasetError::invalid(
                &s.image,
                format!(
                    "class id {} has no name (the dataset names {} classes)",
                    l.class,
                    class_names.len()
                ),
            )
        })?;
        x.push_str(&format!(
            "  <object>\n    <name>{}</name>\n    <difficult>0</difficult>\n    <bndbox>\n      <xmin>{}</xmin>\n      <ymin>{}</ymin>\n      <xmax>{}</xmax>\n      <ymax>{}</ymax>\n    </bndbox>\n  </object>\n",
            esc(name),
            c(x1, w),
            c(y1, h),
            c(x2, w),
            c(y2, h)
        ));
    }
    x.push_str("</annotation>\n");
    std::fs::write(path, x).map_err(|e| DatasetError::write(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imageio::save_rgb;
    use image::RgbImage;

    #[test]
    fn reads_with_lines_and_round_trips() {
        let d = crate::testutil::tmpdir("voc");
        let (ann, img) = (d.join("Annotations"), d.join("JPEGImages"));
        std::fs::create_dir_all(&ann).unwrap();
        std::fs::create_dir_all(&img).unwrap();
        for n in ["a", "b", "c", "e"] {
            save_rgb(&RgbImage::new(200, 100), &img.join(format!("{n}.jpg")), 90).unwrap();
        }
        let obj = |name: &str, b: &str| {
            format!(
                "<object><name>{name}</name><difficult>0</difficult><bndbox>{b}</bndbox></object>\n"
            )
        };
        let bb = |a: i32, b: i32, c: i32, d: i32| {
            format!("<xmin>{a}</xmin><ymin>{b}</ymin><xmax>{c}</xmax><ymax>{d}</ymax>")
        };
        std::fs::write(
            ann.join("a.xml"),
            format!("<annotation>\n<filename>a.jpg</filename>\n<size><width>200</width><height>100</height></size>\n{}{}{}</annotation>", obj("orange", &bb(11, 21, 61, 51)), obj("leaf &amp; co", &bb(1, 1, 200, 100)), "<object><name>orange</name><difficult>1</difficult><bndbox><xmin>1</xmin><ymin>1</ymin><xmax>5</xmax><ymax>5</ymax></bndbox></object>\n"),
        )
        .unwrap();
        std::fs::write(
            ann.join("b.xml"),
            format!(
                "<annotation>\n<filename>b.jpg</filename>\n{}</annotation>",
                obj("orange", "<xmin>x</xmin>")
            ),
        )
        .unwrap();
        std::fs::write(
            ann.join("c.xml"),
            "<annotation>\n<filename>c.jpg</filename>\n<object><name>orange</name>\n</annotation>",
        )
        .unwrap();
        std::fs::write(
            ann.join("e.xml"),
            format!(
                "<annotation>\n<filename>e.jpg</filename>\n\n{}</annotation>",
                obj("orange", &bb(150, 10, 800, 50))
            ),
        )
        .unwrap();
        let (ds, r) = read_voc(&ann, &img, None, &LabelCheck::default()).unwrap();
        println!("{r}");
        assert_eq!(ds.class_names, vec!["leaf & co", "orange"]);
        assert_eq!((r.images, r.kept, r.skipped), (4, 1, 3));
        let text = r.to_string();
        for want in [
            "b.xml:3: <bndbox> needs numeric",
            "c.xml:",
            "invalid XML",
            "e.xml:4: box",
            "1 objects marked difficult",
        ] {
            assert!(text.contains(want), "{want}: {text}");
        }
        let a = &ds.samples[0];
        assert_eq!(a.labels.len(), 2);
        let o = a.labels.iter().find(|l| l.class == 1).unwrap();
        assert!(
            (o.xyxy()[0] - 0.05).abs() < 1e-6 && (o.xyxy()[2] - 0.3).abs() < 1e-6,
            "{o:?}"
        );
        // Write and read back.
        let out = d.join("out");
        std::fs::create_dir_all(&out).unwrap();
        write_voc_xml(a, &ds.class_names, "a.jpg", &out.join("a.xml")).unwrap();
        let (back, r2) =
            read_voc(&out, &img, Some(&ds.class_names), &LabelCheck::default()).unwrap();
        assert!(r2.issues.is_empty(), "{r2}");
        assert_eq!(back.samples[0].labels, a.labels);
        let _ = std::fs::remove_dir_all(&d);
    }
}
