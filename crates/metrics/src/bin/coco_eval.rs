//! `coco_eval`: a COCO results file against COCO ground truth, exactly as pycocotools'
//! `COCOeval` (bbox) does; prints its summary table and writes the 12 numbers as JSON.
//! The same job as `eval --coco-gt --coco-dt` (both call
//! [`citrus_metrics::evaluate_coco_files`]), without building Burn:
//!
//!     coco_eval --coco-gt instances_val.json --coco-dt results.json --json metrics.json

// The flags' doc comments are clap's help text, where JSON shapes such as `[x,y,w,h]` read
// as written; rustdoc would take them for links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

use citrus_core::cli;

#[derive(Parser, Debug)]
#[command(
    name = "coco_eval",
    about = "Evaluate a COCO results file against COCO ground truth (pycocotools-compatible bbox mAP)"
)]
struct Args {
    /// COCO ground truth (images, annotations, categories).
    #[arg(long, value_name = "GT.json")]
    coco_gt: PathBuf,
    /// COCO results: a list of {image_id, category_id, bbox [x,y,w,h], score}.
    #[arg(long, value_name = "DT.json")]
    coco_dt: PathBuf,
    /// Write the 12 summary numbers (AP AP50 AP75 APs APm APl AR1 AR10 AR100 ARs ARm ARl) here.
    #[arg(long, value_name = "OUT.json")]
    json: Option<PathBuf>,
}

fn main() -> ExitCode {
    cli::run(|| {
        let args = Args::parse();
        citrus_metrics::evaluate_coco_files(
            &args.coco_gt,
            &args.coco_dt,
            args.json.as_deref(),
            &mut std::io::stdout().lock(),
            &mut std::io::stderr().lock(),
        )?;
        Ok(())
    })
}
