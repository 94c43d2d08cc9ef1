//! Conversion between YOLO (data.yaml + labels), COCO JSON, Pascal VOC XML, labelme JSON
//! and CVAT for images 1.1 XML. Every read goes through the format's checks (reported like
//! `dataset check`); images are hard-linked into the output when possible, else copied, so
//! the output stands alone.

use crate::coco::{read_coco, write_coco};
use crate::config::{DataConfig, write_data_yaml};
use crate::cvat::{default_images_dir, read_cvat};
use crate::error::DatasetError;
use crate::label::{LabelCheck, format_labels};
use crate::labelme::read_labelme;
use crate::prelabels::write::{cvat_text, labelme_text};
use crate::prelabels::{Checked, check_names, put};
use crate::report::CheckReport;
use crate::sample::Dataset;
use crate::voc::{read_voc, write_voc_xml};
use std::collections::HashSet;
use std::fmt;
use std::path::{Component, Path, PathBuf};
use std::str::FromStr;

/// A dataset format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// ultralytics YOLO: data.yaml, `images/`, `labels/*.txt`.
    Yolo,
    /// COCO detection JSON.
    Coco,
    /// Pascal VOC XML (`Annotations/`, `JPEGImages/`).
    Voc,
    /// labelme JSON, one file per image (`imagePath` relative to it).
    Labelme,
    /// CVAT for images 1.1 XML (`annotations.xml`, images in `images/` or beside it).
    Cvat,
}

impl Format {
    /// Every format, in the order they are listed to users.
    pub const ALL: [Format; 5] = [
        Format::Yolo,
        Format::Coco,
        Format::Voc,
        Format::Labelme,
        Format::Cvat,
    ];

    /// The lower-case name (`yolo`, `coco`, `voc`, `labelme`, `cvat`), as parsed by
    /// [`FromStr`].
    pub fn name(self) -> &'static str {
        match self {
            Format::Yolo => "yolo",
            Format::Coco => "coco",
            Format::Voc => "voc",
            Format::Labelme => "labelme",
            Format::Cvat => "cvat",
        }
    }

    /// Whether the class names can be given when reading (`ConvertOptions::names`): the
    /// formats that name a box's class by name without a class list of their own (VOC,
    /// labelme), and CVAT, whose `<meta>` list they replace.
    pub fn takes_names(self) -> bool {
        matches!(self, Format::Voc | Format::Labelme | Format::Cvat)
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Format {
    type Err = String;

    /// `yolo`, `coco`, `voc`, `labelme` or `cvat`, any case.
    fn from_str(s: &str) -> Result<Self, String> {
        Format::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| {
                format!("unknown format {s:?} (expected yolo, coco, voc, labelme or cvat)")
            })
    }
}

/// What to read besides the input path.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConvertOptions {
    /// The split to read from a YOLO dataset (default: all), or the name of the split
    /// written for the other formats' input (default `train`).
    pub split: Option<String>,
    /// Image folder for COCO (default: beside the JSON), VOC (default: `INPUT/JPEGImages`)
    /// or CVAT (default: `images/` beside the XML, else the XML's folder). labelme files
    /// name their images themselves.
    pub images: Option<PathBuf>,
    /// Class names in class-id order, for VOC, labelme and CVAT. Without them the classes
    /// are the names found, sorted by name (CVAT: its `<meta>` labels); with them, any
    /// other name skips its sample.
    pub names: Option<Vec<String>>,
}

/// What a conversion did.
#[derive(Debug, Clone, PartialEq)]
pub struct Converted {
    /// Printable: the read checks' issues and summaries, the classes, what was written.
    pub summary: String,
    /// The check report of each split read.
    pub reports: Vec<CheckReport>,
    /// Samples left out because they failed the read check (the output holds the others).
    pub skipped: usize,
    /// Samples written.
    pub written: usize,
}

/// Reads `input` as `from`: splits with their datasets and check reports.
/// yolo: `input` is a data.yaml (all splits, or `opts.split`); coco: the JSON file, images in
/// `opts.images` or beside it; voc: a folder with `Annotations/`, images in `opts.images` or
/// `INPUT/JPEGImages`; labelme: the folder of the JSON files; cvat: the XML file (or a
/// folder holding `annotations.xml`), images in `opts.images` or [`default_images_dir`].
pub fn read_any(
    from: Format,
    input: &Path,
    opts: &ConvertOptions,
) -> Result<Vec<(String, Dataset, CheckReport)>, DatasetError> {
    let name = opts.split.clone().unwrap_or_else(|| "train".to_string());
    let check = LabelCheck::default();
    Ok(match from {
        Format::Yolo => {
            let cfg = DataConfig::from_yaml(input)?;
            let splits: Vec<String> = match &opts.split {
                Some(s) => vec![s.clone()],
                None => cfg.split_names().iter().map(|s| s.to_string()).collect(),
            };
            let mut out = Vec::new();
            for s in splits {
                let (ds, r) = cfg.split_with(&s, &Default::default())?;
                out.push((s, ds, r));
            }
            out
        }
        Format::Coco => {
            let dir = opts.images.clone().unwrap_or_else(|| parent_of(input));
            let (ds, r) = read_coco(input, &dir, &check)?;
            vec![(name, ds, r)]
        }
        Format::Voc => {
            let (ann, dir) = voc_dirs(input, opts);
            let (ds, r) = read_voc(&ann, &dir, opts.names.as_deref(), &check)?;
            vec![(name, ds, r)]
        }
        Format::Labelme => {
            let (ds, r) = read_labelme(input, opts.names.as_deref(), &check)?;
            vec![(name, ds, r)]
        }
        Format::Cvat => {
            let (xml, dir) = cvat_paths(input, opts);
            let (ds, r) = read_cvat(&xml, &dir, opts.names.as_deref(), &check)?;
            vec![(name, ds, r)]
        }
    })
}

/// CVAT's XML file and image folder.
fn cvat_paths(input: &Path, opts: &ConvertOptions) -> (PathBuf, PathBuf) {
    let xml = if input.is_dir() {
        input.join("annotations.xml")
    } else {
        input.to_path_buf()
    };
    let dir = opts
        .images
        .clone()
        .unwrap_or_else(|| default_images_dir(&xml));
    (xml, dir)
}

fn parent_of(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// VOC's annotation and image folders.
fn voc_dirs(input: &Path, opts: &ConvertOptions) -> (PathBuf, PathBuf) {
    let ann = if input.join("Annotations").is_dir() {
        input.join("Annotations")
    } else {
        input.to_path_buf()
    };
    let dir = opts
        .images
        .clone()
        .unwrap_or_else(|| input.join("JPEGImages"));
    (ann, dir)
}

/// The folders a conversion reads from: its output must lie outside all of them.
fn input_dirs(from: Format, input: &Path, opts: &ConvertOptions) -> Vec<PathBuf> {
    let mut dirs = vec![if input.is_dir() {
        input.to_path_buf()
    } else {
        parent_of(input)
    }];
    match from {
        Format::Yolo => {
            if let Ok(cfg) = DataConfig::from_yaml(input) {
                // The split sources may lie outside the root (absolute paths).
                for src in cfg.splits.values().flatten() {
                    dirs.push(if src.is_dir() {
                        src.clone()
                    } else {
                        parent_of(src)
                    });
                }
                dirs.push(cfg.root);
            }
        }
        Format::Coco => dirs.extend(opts.images.clone()),
        Format::Voc => dirs.push(voc_dirs(input, opts).1),
        Format::Labelme => {}
        Format::Cvat => dirs.push(cvat_paths(input, opts).1),
    }
    dirs
}

/// `p` made absolute with symlinks resolved as far as it exists, and `.`/`..` folded in the
/// part that does not exist yet, so two spellings of one folder compare equal.
pub(crate) fn resolved(p: &Path) -> PathBuf {
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let comps: Vec<Component> = abs.components().collect();
    for k in (1..=comps.len()).rev() {
        let prefix: PathBuf = comps[..k].iter().collect();
        if let Ok(mut out) = std::fs::canonicalize(&prefix) {
            for c in &comps[k..] {
                match c {
                    Component::ParentDir => {
                        out.pop();
                    }
                    Component::Normal(n) => out.push(n),
                    _ => {}
                }
            }
            return out;
        }
    }
    abs
}

/// Hard-links (or copies) every sample's image into `dir`; returns the file names used,
/// made unique when two source folders hold the same name.
fn place_images(
    ds: &Dataset,
    dir: &Path,
    used: &mut HashSet<String>,
) -> Result<Vec<String>, DatasetError> {
    std::fs::create_dir_all(dir).map_err(|e| DatasetError::write(dir, e))?;
    let mut names = Vec::with_capacity(ds.len());
    for s in &ds.samples {
        let base = s
            .image
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "image.jpg".into());
        let mut name = base.clone();
        let mut k = 1;
        while !used.insert(name.clone()) {
            name = format!("{k}_{base}");
            k += 1;
        }
        let dst = dir.join(&name);
        let same = std::fs::canonicalize(&s.image)
            .ok()
            .zip(std::fs::canonicalize(&dst).ok())
            .is_some_and(|(a, b)| a == b);
        if !same {
            let _ = std::fs::remove_file(&dst);
            if std::fs::hard_link(&s.image, &dst).is_err() {
                std::fs::copy(&s.image, &dst).map_err(|e| {
                    DatasetError::write(&dst, format!("cannot copy {}: {e}", s.image.display()))
                })?;
            }
        }
        names.push(name);
    }
    Ok(names)
}

/// Converts `input` (read as `from`) into the folder `output` (written as `to`). Every sample
/// goes through the format's checks; samples that fail are left out and counted in
/// [`Converted::skipped`] (the caller decides whether that fails the run, as `dataset check`
/// does). Refuses an output folder equal to or inside a folder it reads.
pub fn convert(
    from: Format,
    to: Format,
    input: &Path,
    output: &Path,
    opts: &ConvertOptions,
) -> Result<Converted, DatasetError> {
    refuse_output_inside_input(from, input, output, opts)?;
    let splits = read_splits(from, input, opts)?;
    let names = splits[0].1.class_names.clone();
    mkdir(output)?;
    let mut summary = read_summary(from, opts, &splits, &names);
    let mut used = HashSet::new();
    let out = Output {
        from,
        input,
        output,
        names: &names,
    };
    match to {
        Format::Yolo => out.write_yolo(&splits, &mut used, &mut summary)?,
        Format::Coco => out.write_coco(&splits, &mut used, &mut summary)?,
        Format::Voc => out.write_voc(&splits, &mut used, &mut summary)?,
        Format::Labelme => out.write_labelme(&splits, &mut used, &mut summary)?,
        Format::Cvat => out.write_cvat(&splits, &mut used, &mut summary)?,
    }
    let skipped = splits.iter().map(|(_, _, r)| r.skipped).sum();
    let written = splits.iter().map(|(_, ds, _)| ds.len()).sum();
    Ok(Converted {
        summary: summary.trim_end().to_string(),
        reports: splits.into_iter().map(|(_, _, r)| r).collect(),
        skipped,
        written,
    })
}

/// Splits read by [`read_any`]: name, dataset, check report.
type Splits = Vec<(String, Dataset, CheckReport)>;

/// Refuses an `output` equal to or inside any folder the conversion reads.
fn refuse_output_inside_input(
    from: Format,
    input: &Path,
    output: &Path,
    opts: &ConvertOptions,
) -> Result<(), DatasetError> {
    let out_abs = resolved(output);
    for dir in input_dirs(from, input, opts) {
        if out_abs.starts_with(resolved(&dir)) {
            return Err(DatasetError::OutputInsideInput {
                output: output.to_path_buf(),
                input: dir,
            });
        }
    }
    Ok(())
}

/// Reads the input; an error when no sample passed the check or the splits name other
/// classes.
fn read_splits(from: Format, input: &Path, opts: &ConvertOptions) -> Result<Splits, DatasetError> {
    let splits = read_any(from, input, opts)?;
    if splits.iter().all(|(_, ds, _)| ds.is_empty()) {
        return Err(DatasetError::invalid(
            input,
            "nothing to convert (no sample passed the check)",
        ));
    }
    let names = &splits[0].1.class_names;
    if let Some((s, _, _)) = splits.iter().find(|(_, ds, _)| &ds.class_names != names) {
        return Err(DatasetError::invalid(
            input,
            format!("split {s} has other classes than {}", splits[0].0),
        ));
    }
    Ok(splits)
}

/// The start of the summary: each split's issues, notes and counts, then the classes.
fn read_summary(from: Format, opts: &ConvertOptions, splits: &Splits, names: &[String]) -> String {
    let mut summary = String::new();
    for (_, _, r) in splits {
        for i in &r.issues {
            summary.push_str(&format!("{i}\n"));
        }
        for n in &r.notes {
            summary.push_str(&format!("note: {n}\n"));
        }
        summary.push_str(&format!("read {}\n", r.summary()));
    }
    let order = match from {
        Format::Voc if opts.names.is_none() => " (the object names found, sorted by name)",
        Format::Labelme if opts.names.is_none() => " (the labels found, sorted by name)",
        _ => "",
    };
    let listed: Vec<String> = names
        .iter()
        .enumerate()
        .map(|(i, n)| format!("{i} {n}"))
        .collect();
    summary.push_str(&format!("classes{order}: {}\n", listed.join(", ")));
    summary
}

fn mkdir(d: &Path) -> Result<(), DatasetError> {
    std::fs::create_dir_all(d).map_err(|e| DatasetError::write(d, e))
}

fn write(p: &Path, text: &str) -> Result<(), DatasetError> {
    std::fs::write(p, text).map_err(|e| DatasetError::write(p, e))
}

/// Where and what a conversion writes.
struct Output<'a> {
    from: Format,
    input: &'a Path,
    output: &'a Path,
    names: &'a [String],
}

impl Output<'_> {
    /// YOLO: `images/`, `labels/`, one list file per split and `data.yaml`.
    fn write_yolo(
        &self,
        splits: &Splits,
        used: &mut HashSet<String>,
        summary: &mut String,
    ) -> Result<(), DatasetError> {
        let output = self.output;
        let mut lists = Vec::new();
        for (s, ds, _) in splits {
            let files = place_images(ds, &output.join("images"), used)?;
            mkdir(&output.join("labels"))?;
            let mut list = String::new();
            for (smp, f) in ds.samples.iter().zip(&files) {
                let stem = Path::new(f).with_extension("txt");
                let lp = output.join("labels").join(stem);
                write(&lp, &format_labels(&smp.labels))?;
                list.push_str(&format!("images/{f}\n"));
            }
            let lf = format!("{s}.txt");
            write(&output.join(&lf), &list)?;
            lists.push((s.clone(), lf));
        }
        let pairs: Vec<(&str, &str)> = lists
            .iter()
            .map(|(a, b)| (a.as_str(), b.as_str()))
            .collect();
        write_data_yaml(
            &output.join("data.yaml"),
            &pairs,
            self.names,
            &format!("Converted from {} {}", self.from, self.input.display()),
        )?;
        summary.push_str(&format!("wrote {}", output.join("data.yaml").display()));
        Ok(())
    }

    /// COCO: `images/` and one JSON per split.
    fn write_coco(
        &self,
        splits: &Splits,
        used: &mut HashSet<String>,
        summary: &mut String,
    ) -> Result<(), DatasetError> {
        for (s, ds, _) in splits {
            let files = place_images(ds, &self.output.join("images"), used)?;
            let json = self.output.join(format!("{s}.json"));
            write_coco(
                ds,
                &files
                    .iter()
                    .map(|f| format!("images/{f}"))
                    .collect::<Vec<_>>(),
                &json,
            )?;
            summary.push_str(&format!(
                "wrote {} ({} images, {} boxes)\n",
                json.display(),
                ds.len(),
                ds.num_boxes()
            ));
        }
        Ok(())
    }

    /// VOC: `JPEGImages/`, one XML per image in `Annotations/`, and the split lists in
    /// `ImageSets/Main/`.
    fn write_voc(
        &self,
        splits: &Splits,
        used: &mut HashSet<String>,
        summary: &mut String,
    ) -> Result<(), DatasetError> {
        let output = self.output;
        let ann = output.join("Annotations");
        mkdir(&ann)?;
        mkdir(&output.join("ImageSets/Main"))?;
        for (s, ds, _) in splits {
            let files = place_images(ds, &output.join("JPEGImages"), used)?;
            let mut list = String::new();
            for (smp, f) in ds.samples.iter().zip(&files) {
                let stem = Path::new(f)
                    .file_stem()
                    .map(|x| x.to_string_lossy().into_owned())
                    .unwrap_or_default();
                write_voc_xml(smp, self.names, f, &ann.join(format!("{stem}.xml")))?;
                list.push_str(&format!("{stem}\n"));
            }
            write(&output.join(format!("ImageSets/Main/{s}.txt")), &list)?;
            summary.push_str(&format!(
                "wrote {} ({} {s} images)\n",
                ann.display(),
                ds.len()
            ));
        }
        Ok(())
    }

    /// labelme: `images/` and one `STEM.json` per image (`imagePath` `images/NAME`), every
    /// split in the one folder.
    fn write_labelme(
        &self,
        splits: &Splits,
        used: &mut HashSet<String>,
        summary: &mut String,
    ) -> Result<(), DatasetError> {
        check_names(self.names, self.output)?;
        let mut stems = HashSet::new();
        let dir = self.output.join("images");
        for (s, ds, _) in splits {
            let files = place_images(ds, &dir, used)?;
            for (smp, f) in ds.samples.iter().zip(&files) {
                let mut c = Checked::from_sample(smp);
                c.image = dir.join(f);
                let stem = c.stem()?.to_string();
                if !stems.insert(stem.clone()) {
                    return Err(DatasetError::invalid(
                        &c.image,
                        format!(
                            "a second image of stem {stem:?}: its labelme file would be the other's"
                        ),
                    ));
                }
                let json = self.output.join(format!("{stem}.json"));
                put(&json, &labelme_text(self.output, &c, self.names)?, &[])?;
            }
            summary.push_str(&format!(
                "wrote {} labelme files ({s} images) in {}\n",
                ds.len(),
                self.output.display()
            ));
        }
        Ok(())
    }

    /// CVAT: `images/` and one CVAT for images 1.1 XML per split.
    fn write_cvat(
        &self,
        splits: &Splits,
        used: &mut HashSet<String>,
        summary: &mut String,
    ) -> Result<(), DatasetError> {
        check_names(self.names, self.output)?;
        let dir = self.output.join("images");
        for (s, ds, _) in splits {
            let files = place_images(ds, &dir, used)?;
            let set: Vec<Checked> = ds
                .samples
                .iter()
                .zip(&files)
                .map(|(smp, f)| Checked {
                    image: dir.join(f),
                    ..Checked::from_sample(smp)
                })
                .collect();
            let xml = self.output.join(format!("{s}.xml"));
            put(&xml, &cvat_text(&set, self.names)?, &[])?;
            summary.push_str(&format!(
                "wrote {} ({} images, {} boxes)\n",
                xml.display(),
                ds.len(),
                ds.num_boxes()
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthOptions, write_dataset};

    /// YOLO -> COCO -> VOC -> YOLO keeps every box (within VOC's integer pixels).
    #[test]
    fn round_trip_through_all_formats() {
        let d = crate::testutil::tmpdir("convert");
        let s = write_dataset(
            &d.join("yolo"),
            &SynthOptions {
                images: 6,
                seed: 3,
                val_fraction: 0.0,
                test_fraction: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        let (orig, _) = DataConfig::from_yaml(&s.yaml)
            .unwrap()
            .split("train")
            .unwrap();
        let train = ConvertOptions {
            split: Some("train".into()),
            ..Default::default()
        };
        let none = ConvertOptions::default();
        convert(Format::Yolo, Format::Coco, &s.yaml, &d.join("coco"), &train).unwrap();
        convert(
            Format::Coco,
            Format::Voc,
            &d.join("coco/train.json"),
            &d.join("voc"),
            &none,
        )
        .unwrap();
        let c = convert(
            Format::Voc,
            Format::Yolo,
            &d.join("voc"),
            &d.join("back"),
            &none,
        )
        .unwrap();
        println!("{}", c.summary);
        assert_eq!((c.skipped, c.written), (0, orig.len()));
        let (back, r) = DataConfig::from_yaml(d.join("back/data.yaml"))
            .unwrap()
            .split("train")
            .unwrap();
        assert!(r.issues.is_empty(), "{r}");
        assert_eq!(back.class_names, vec!["citrus"]);
        assert_eq!(back.len(), orig.len());
        for (a, b) in orig.samples.iter().zip(&back.samples) {
            assert_eq!(a.image.file_name(), b.image.file_name());
            assert_eq!(a.labels.len(), b.labels.len());
            for (x, y) in a.labels.iter().zip(&b.labels) {
                for (p, q) in x.xyxy().iter().zip(y.xyxy()) {
                    assert!((p - q).abs() * 640.0 < 1.01, "{x:?} vs {y:?}");
                }
            }
        }
        // Writing into (or inside) the input is refused before anything is read or written.
        for out in [d.join("yolo"), d.join("yolo/sub"), d.join("yolo/./x/../y")] {
            let e = convert(Format::Yolo, Format::Coco, &s.yaml, &out, &none).unwrap_err();
            assert!(matches!(e, DatasetError::OutputInsideInput { .. }), "{e}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn formats_parse_by_name() {
        assert_eq!("VOC".parse::<Format>(), Ok(Format::Voc));
        assert_eq!(Format::Coco.to_string(), "coco");
        assert_eq!("LabelMe".parse::<Format>(), Ok(Format::Labelme));
        assert_eq!(Format::Cvat.to_string(), "cvat");
        assert!(
            "xml"
                .parse::<Format>()
                .unwrap_err()
                .contains("yolo, coco, voc, labelme or cvat")
        );
    }
}
