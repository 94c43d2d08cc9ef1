//! Conversion between YOLO (data.yaml + labels), COCO JSON and Pascal VOC XML. Every read
//! goes through the format's checks (reported like `dataset check`); images are hard-linked
//! into the output when possible, else copied, so the output stands alone.

use crate::coco::{read_coco, write_coco};
use crate::config::{DataConfig, write_data_yaml};
use crate::dataset::{Dataset, LoadOptions};
use crate::label::{LabelCheck, format_labels};
use crate::report::CheckReport;
use crate::voc::{read_voc, write_voc_xml};
use anyhow::{Context, Result, bail};
use std::collections::HashSet;
use std::path::Path;

/// A dataset format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Yolo,
    Coco,
    Voc,
}

/// Reads `input` as `from`: splits with their datasets and check reports.
/// yolo: `input` is a data.yaml (all splits, or `split`); coco: the JSON file, images in
/// `images` or beside it; voc: a folder with `Annotations/`, images in `images` or
/// `INPUT/JPEGImages`.
pub fn read_any(
    from: Format,
    input: &Path,
    split: Option<&str>,
    images: Option<&Path>,
) -> Result<Vec<(String, Dataset, CheckReport)>> {
    let name = split.unwrap_or("train").to_string();
    let check = LabelCheck::default();
    Ok(match from {
        Format::Yolo => {
            let cfg = DataConfig::from_yaml(input)?;
            let splits: Vec<String> = match split {
                Some(s) => vec![s.to_string()],
                None => cfg.split_names().iter().map(|s| s.to_string()).collect(),
            };
            let mut out = Vec::new();
            for s in splits {
                let (ds, r) = cfg.split_with(&s, &LoadOptions::default())?;
                out.push((s, ds, r));
            }
            out
        }
        Format::Coco => {
            let dir = images
                .map(Path::to_path_buf)
                .unwrap_or_else(|| input.parent().unwrap_or(Path::new(".")).to_path_buf());
            let (ds, r) = read_coco(input, &dir, &check)?;
            vec![(name, ds, r)]
        }
        Format::Voc => {
            let ann = if input.join("Annotations").is_dir() {
                input.join("Annotations")
            } else {
                input.to_path_buf()
            };
            let dir = images
                .map(Path::to_path_buf)
                .unwrap_or_else(|| input.join("JPEGImages"));
            let (ds, r) = read_voc(&ann, &dir, None, &check)?;
            vec![(name, ds, r)]
        }
    })
}

/// Hard-links (or copies) every sample's image into `dir`; returns the file names used,
/// made unique when two source folders hold the same name.
fn place_images(ds: &Dataset, dir: &Path, used: &mut HashSet<String>) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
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
                std::fs::copy(&s.image, &dst).with_context(|| {
                    format!("cannot copy {} to {}", s.image.display(), dst.display())
                })?;
            }
        }
        names.push(name);
    }
    Ok(names)
}

/// Converts and returns a printable summary (the read checks' summaries and what was written).
pub fn convert(
    from: Format,
    to: Format,
    input: &Path,
    output: &Path,
    split: Option<&str>,
    images: Option<&Path>,
) -> Result<String> {
    let splits = read_any(from, input, split, images)?;
    if splits.iter().all(|(_, ds, _)| ds.is_empty()) {
        bail!(
            "{}: nothing to convert (no sample passed the check)",
            input.display()
        );
    }
    let names = splits[0].1.class_names.clone();
    if let Some((s, _, _)) = splits.iter().find(|(_, ds, _)| ds.class_names != names) {
        bail!("split {s} has other classes than {}", splits[0].0);
    }
    std::fs::create_dir_all(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    let mut used = HashSet::new();
    let mut summary = String::new();
    for (_, _, r) in &splits {
        for i in &r.issues {
            summary.push_str(&format!("{i}\n"));
        }
        summary.push_str(&format!("read {}\n", r.summary()));
    }
    match to {
        Format::Yolo => {
            let mut lists = Vec::new();
            for (s, ds, _) in &splits {
                let files = place_images(ds, &output.join("images"), &mut used)?;
                std::fs::create_dir_all(output.join("labels"))?;
                let mut list = String::new();
                for (smp, f) in ds.samples.iter().zip(&files) {
                    let stem = Path::new(f).with_extension("txt");
                    let lp = output.join("labels").join(stem);
                    std::fs::write(&lp, format_labels(&smp.labels))
                        .with_context(|| format!("cannot write {}", lp.display()))?;
                    list.push_str(&format!("images/{f}\n"));
                }
                let lf = format!("{s}.txt");
                std::fs::write(output.join(&lf), list)?;
                lists.push((s.clone(), lf));
            }
            let pairs: Vec<(&str, &str)> = lists
                .iter()
                .map(|(a, b)| (a.as_str(), b.as_str()))
                .collect();
            write_data_yaml(
                &output.join("data.yaml"),
                &pairs,
                &names,
                &format!("Converted from {:?} {}", from, input.display()),
            )?;
            summary.push_str(&format!("wrote {}", output.join("data.yaml").display()));
        }
        Format::Coco => {
            for (s, ds, _) in &splits {
                let files = place_images(ds, &output.join("images"), &mut used)?;
                let json = output.join(format!("{s}.json"));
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
        }
        Format::Voc => {
            let ann = output.join("Annotations");
            std::fs::create_dir_all(&ann)?;
            std::fs::create_dir_all(output.join("ImageSets/Main"))?;
            for (s, ds, _) in &splits {
                let files = place_images(ds, &output.join("JPEGImages"), &mut used)?;
                let mut list = String::new();
                for (smp, f) in ds.samples.iter().zip(&files) {
                    let stem = Path::new(f)
                        .file_stem()
                        .map(|x| x.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    write_voc_xml(smp, &names, f, &ann.join(format!("{stem}.xml")))?;
                    list.push_str(&format!("{stem}\n"));
                }
                std::fs::write(output.join(format!("ImageSets/Main/{s}.txt")), list)?;
                summary.push_str(&format!(
                    "wrote {} ({} {s} images)\n",
                    ann.display(),
                    ds.len()
                ));
            }
        }
    }
    Ok(summary.trim_end().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthOptions, write_dataset};

    /// YOLO -> COCO -> VOC -> YOLO keeps every box (within VOC's integer pixels).
    #[test]
    fn round_trip_through_all_formats() {
        let d = crate::dataset::tests::tmpdir("convert");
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
        convert(
            Format::Yolo,
            Format::Coco,
            &s.yaml,
            &d.join("coco"),
            Some("train"),
            None,
        )
        .unwrap();
        convert(
            Format::Coco,
            Format::Voc,
            &d.join("coco/train.json"),
            &d.join("voc"),
            None,
            None,
        )
        .unwrap();
        let msg = convert(
            Format::Voc,
            Format::Yolo,
            &d.join("voc"),
            &d.join("back"),
            None,
            None,
        )
        .unwrap();
        println!("{msg}");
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
        let _ = std::fs::remove_dir_all(&d);
    }
}
