//! Dataset tool: check a dataset, convert between YOLO, COCO and VOC, generate the synthetic
//! orchard.
//!
//! - `dataset check DATA_YAML [--split S] [--full-decode]`: exit 1 when samples were skipped.
//! - `dataset convert --from yolo|coco|voc --to yolo|coco|voc --input PATH --output DIR ...`
//! - `dataset synth --out DIR --images N --seed S [--val-fraction 0.2]`

use anyhow::{Context, Result, bail};
use citrus_data::DataConfig;
use citrus_data::convert::{Format, convert};
use citrus_data::dataset::{CacheMode, LoadOptions};
use citrus_data::synth::{SynthOptions, write_dataset};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Check, convert and synthesise detection datasets")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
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
    /// Convert a dataset between formats.
    Convert {
        #[arg(long, value_enum)]
        from: Format,
        #[arg(long, value_enum)]
        to: Format,
        /// yolo: data.yaml; coco: the JSON file; voc: folder with Annotations/ (and JPEGImages/).
        #[arg(long)]
        input: PathBuf,
        /// Output folder.
        #[arg(long)]
        output: PathBuf,
        /// Split to read from a YOLO dataset (default: all), or name of the split written.
        #[arg(long)]
        split: Option<String>,
        /// Image folder for COCO (default: beside the JSON) or VOC (default: INPUT/JPEGImages).
        #[arg(long)]
        images: Option<PathBuf>,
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

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run() -> Result<ExitCode> {
    match Cli::parse().cmd {
        Cmd::Check {
            data,
            split,
            full_decode,
            no_cache,
            max_issues,
        } => {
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
            Ok(if skipped > 0 {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Cmd::Convert {
            from,
            to,
            input,
            output,
            split,
            images,
        } => {
            let summary = convert(
                from,
                to,
                &input,
                &output,
                split.as_deref(),
                images.as_deref(),
            )?;
            println!("{summary}");
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Synth {
            out,
            images,
            seed,
            val_fraction,
            test_fraction,
        } => {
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
            Ok(ExitCode::SUCCESS)
        }
    }
}
