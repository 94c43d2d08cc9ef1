//! `eval`: evaluate detections.
//!
//! COCO mode compares a COCO results file with COCO ground truth exactly as
//! pycocotools' `COCOeval` (bbox) does, prints its summary table and writes the
//! 12 numbers as JSON:
//!
//!     eval --coco-gt instances_val.json --coco-dt results.json --json metrics.json

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;

use citrus_train::metrics::CocoParams;
use citrus_train::metrics::coco_json::load_dataset;

#[derive(Parser, Debug)]
#[command(
    name = "eval",
    about = "Evaluate detections (COCO mode: pycocotools-compatible bbox mAP)"
)]
struct Args {
    /// COCO ground truth (images, annotations, categories).
    #[arg(long, value_name = "GT.json", requires = "coco_dt")]
    coco_gt: Option<PathBuf>,
    /// COCO results: a list of {image_id, category_id, bbox [x,y,w,h], score}.
    #[arg(long, value_name = "DT.json", requires = "coco_gt")]
    coco_dt: Option<PathBuf>,
    /// Write the 12 summary numbers (AP AP50 AP75 APs APm APl AR1 AR10 AR100 ARs ARm ARl) here.
    #[arg(long, value_name = "OUT.json")]
    json: Option<PathBuf>,
}

fn run(args: Args) -> Result<()> {
    let (Some(gt), Some(dt)) = (&args.coco_gt, &args.coco_dt) else {
        bail!("nothing to evaluate: give --coco-gt GT.json --coco-dt DT.json");
    };
    let ds = load_dataset(gt, dt)?;
    for w in &ds.warnings {
        eprintln!("warning: {w}");
    }
    let n_gt: usize = ds.images.iter().map(|i| i.gts.len()).sum();
    let n_dt: usize = ds.images.iter().map(|i| i.dts.len()).sum();
    eprintln!(
        "{} images, {} categories, {n_gt} annotations, {n_dt} detections",
        ds.images.len(),
        ds.category_ids.len()
    );
    let params = CocoParams::default();
    let ev = ds.evaluate(&params);
    print!("{}", ev.stats.table(&params));
    if let Some(out) = &args.json {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let text = serde_json::to_string_pretty(&ev.stats)? + "\n";
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
