//! Dataset tool: check a dataset, convert between YOLO, COCO and VOC, generate the synthetic
//! orchard.
//!
//! - `dataset check DATA_YAML [--split S] [--full-decode]`: exit 1 when samples were skipped.
//! - `dataset convert --from yolo|coco|voc --to yolo|coco|voc --input PATH --output DIR ...`:
//!   exit 1 when samples were skipped (the output holds the others), 2 when the output folder
//!   is inside the input.
//! - `dataset synth --out DIR --images N --seed S [--val-fraction 0.2]`
//!
//! Exit codes (citrus_core::cli): 0 ok, 1 runtime error or failed check, 2 usage error.

use anyhow::{Context, Result, bail};
use citrus_core::bounds::float_in;
use citrus_core::cli;
use citrus_data::convert::{ConvertOptions, Format, convert};
use citrus_data::dataset::{CacheMode, LoadOptions};
use citrus_data::synth::{SynthOptions, write_dataset};
use citrus_data::{DataConfig, DatasetError};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Check, convert and synthesise detection datasets")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// The formats as flag values (the library parses them with `FromStr` too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FormatArg {
    Yolo,
    Coco,
    Voc,
}

impl From<FormatArg> for Format {
    fn from(f: FormatArg) -> Self {
        match f {
            FormatArg::Yolo => Format::Yolo,
            FormatArg::Coco => Format::Coco,
            FormatArg::Voc => Format::Voc,
        }
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Check every sample of a dataset (all splits unless --split); exit 1 if any was skipped.
    Check {
        data: PathBuf,
        #[arg(long)]
        split: Option<String>,
        /// Decode every image, not only headers and end markers.
        #[arg(long)]
        full_decode: bool,
        /// Do not read or write the label cache.
        #[arg(long)]
        no_cache: bool,
        /// Print at most this many issues per split (the summary always counts all).
        #[arg(long, default_value_t = 200)]
        max_issues: usize,
    },
    /// Convert a dataset between formats; exit 1 if any sample was skipped.
    Convert {
        #[arg(long, value_enum)]
        from: FormatArg,
        #[arg(long, value_enum)]
        to: FormatArg,
        /// yolo: data.yaml; coco: the JSON file; voc: folder with Annotations/ (and JPEGImages/).
        #[arg(long)]
        input: PathBuf,
        /// Output folder (not the input's folder nor inside it).
        #[arg(long)]
        output: PathBuf,
        /// Split to read from a YOLO dataset (default: all), or name of the split written.
        #[arg(long)]
        split: Option<String>,
        /// Image folder for COCO (default: beside the JSON) or VOC (default: INPUT/JPEGImages).
        #[arg(long)]
        images: Option<PathBuf>,
        /// VOC only: class names in class-id order, comma-separated (default: the object
        /// names found, sorted). Objects with any other name skip their image.
        #[arg(long, value_delimiter = ',')]
        names: Option<Vec<String>>,
    },
    /// Generate the synthetic orchard dataset.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 500)]
        images: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 0.2)]
        val_fraction: f64,
        #[arg(long, default_value_t = 0.1)]
        test_fraction: f64,
    },
}

/// Largest `synth --images` (a 640x480 scene is about 60 kB of JPEG and depth: 6 GB).
const MAX_SYNTH_IMAGES: u64 = 100_000;

fn main() -> ExitCode {
    cli::run(run)
}

fn run() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Check {
            data,
            split,
            full_decode,
            no_cache,
            max_issues,
        } => check(data, split, full_decode, no_cache, max_issues),
        Cmd::Convert {
            from,
            to,
            input,
            output,
            split,
            images,
            names,
        } => {
            let (from, to) = (Format::from(from), Format::from(to));
            if names.is_some() && from != Format::Voc {
                return Err(cli::usage(format!(
                    "--names applies to --from voc only (a {from} dataset names its classes)"
                )));
            }
            if let Some(n) = &names
                && let Some(bad) = n.iter().find(|s| s.trim().is_empty())
            {
                return Err(cli::usage(format!("--names has an empty name: {bad:?}")));
            }
            let opts = ConvertOptions {
                split,
                images,
                names,
            };
            let done = match convert(from, to, &input, &output, &opts) {
                Ok(d) => d,
                Err(e @ DatasetError::OutputInsideInput { .. }) => return Err(cli::usage(e)),
                Err(e) => return Err(e.into()),
            };
            println!("{}", done.summary);
            if done.skipped > 0 {
                return Err(anyhow::Error::new(cli::Failed(format!(
                    "{} samples skipped (listed above); {} written to {}",
                    done.skipped,
                    done.written,
                    output.display()
                ))));
            }
            Ok(())
        }
        Cmd::Synth {
            out,
            images,
            seed,
            val_fraction,
            test_fraction,
        } => {
            citrus_core::bounds::in_range("--images", images as u64, 1, MAX_SYNTH_IMAGES)
                .map_err(cli::usage)?;
            float_in("--val-fraction", val_fraction, 0.0, 1.0).map_err(cli::usage)?;
            float_in("--test-fraction", test_fraction, 0.0, 1.0).map_err(cli::usage)?;
            let t = Instant::now();
            let opts = SynthOptions {
                images,
                seed,
                val_fraction,
                test_fraction,
                ..Default::default()
            };
            let s = write_dataset(&out, &opts)
                .with_context(|| format!("synth into {}", out.display()))?;
            let secs = t.elapsed().as_secs_f64();
            println!(
                "wrote {} ({} train, {} val, {} test): {} fruit, {} labelled, in {secs:.2} s ({:.0} images/s)",
                s.yaml.display(),
                s.train,
                s.val,
                s.test,
                s.fruits,
                s.labelled,
                images as f64 / secs
            );
            if s.labelled == 0 {
                bail!("no fruit labelled: check the scene settings");
            }
            Ok(())
        }
    }
}

fn check(
    data: PathBuf,
    split: Option<String>,
    full_decode: bool,
    no_cache: bool,
    max_issues: usize,
) -> Result<()> {
    let mut cfg = DataConfig::from_yaml(&data)?;
    cfg.options = LoadOptions {
        full_decode,
        cache: if no_cache {
            CacheMode::Off
        } else {
            CacheMode::Auto
        },
        ..Default::default()
    };
    let splits: Vec<String> = match split {
        Some(s) if !cfg.splits.contains_key(&s) => {
            return Err(cli::usage(format!(
                "--split {s}: {} has no such split (has {})",
                data.display(),
                cfg.split_names().join(", ")
            )));
        }
        Some(s) => vec![s],
        None => cfg.split_names().iter().map(|s| s.to_string()).collect(),
    };
    let mut skipped = 0;
    let mut lines = Vec::new();
    for s in &splits {
        let t = Instant::now();
        let (_, r) = cfg.split(s)?;
        for i in r.issues.iter().take(max_issues) {
            println!("{i}");
        }
        if r.issues.len() > max_issues {
            println!("... {} more issues in {s}", r.issues.len() - max_issues);
        }
        for n in &r.notes {
            println!("note: {n}");
        }
        lines.push(format!(
            "{} in {:.2} s",
            r.summary(),
            t.elapsed().as_secs_f64()
        ));
        skipped += r.skipped;
    }
    println!("{} ({})", data.display(), cfg.class_names.join(", "));
    for l in lines {
        println!("  {l}");
    }
    if skipped > 0 {
        return Err(anyhow::Error::new(cli::Failed(format!(
            "{skipped} samples skipped in {} (listed above)",
            data.display()
        ))));
    }
    Ok(())
}
