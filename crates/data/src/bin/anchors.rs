//! Anchors for a dataset: k-means++ with the 1 - IoU distance (several restarts), then
//! YOLOv5-style genetic refinement (kept only if the mean best IoU improves).
//!
//! `cargo run --release -p citrus-data --bin anchors -- --data DATA_YAML --split train --n 9 --imgsz 640 [--json]`
//!
//! Exit codes: 0 ok, 1 a runtime error (unreadable dataset, too few boxes), 2 a usage error
//! (a flag out of range: `--thr NaN` would otherwise report a BPR of 0).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use citrus_core::bounds::{MAX_IMGSZ, finite, in_range, rule};
use citrus_core::cli;
use citrus_data::DataConfig;
use citrus_data::anchors::{KMeansOptions, dataset_whs, kmeans_anchors, kmeans_pp};
use citrus_data::report::Action;
use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    about = "Compute anchor boxes for a dataset by k-means++ (1 - IoU) and genetic refinement"
)]
struct Args {
    /// data.yaml of the dataset.
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = "train")]
    split: String,
    /// Number of anchors (3 per detection level).
    #[arg(long, default_value_t = 9)]
    n: usize,
    /// Training size: images are scaled so their longer side is this.
    #[arg(long, default_value_t = 640)]
    imgsz: u32,
    #[arg(long, default_value_t = 10)]
    restarts: usize,
    /// Genetic refinement generations (0: plain k-means++).
    #[arg(long, default_value_t = 1000)]
    generations: usize,
    /// Anchor/box ratio threshold of the best possible recall.
    #[arg(long, default_value_t = 4.0)]
    thr: f32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object (`anchors`, `avg_iou`, `bpr`, plus the plain k-means++ figures).
    #[arg(long)]
    json: bool,
}

/// Most anchors, restarts and generations accepted: far past any use (YOLO heads take 9-12
/// anchors, YOLOv5 evolves 1000 generations), low enough that a typo cannot run for hours.
const MAX_ANCHORS: usize = 1000;
const MAX_RESTARTS: usize = 1000;
const MAX_GENERATIONS: usize = 1_000_000;

/// Issues of skipped samples printed; the rest are counted.
const MAX_ISSUES_SHOWN: usize = 20;

/// The k-means settings of the flags, or a usage error naming the flag that is out of range.
fn options(a: &Args) -> Result<KMeansOptions> {
    let check = || -> Result<(), citrus_core::BoundsError> {
        in_range("--n", a.n, 1, MAX_ANCHORS)?;
        in_range("--imgsz", u64::from(a.imgsz), 1, MAX_IMGSZ)?;
        in_range("--restarts", a.restarts, 1, MAX_RESTARTS)?;
        in_range("--generations", a.generations, 0, MAX_GENERATIONS)?;
        finite("--thr", f64::from(a.thr))?;
        // Every ratio max(w/aw, aw/w, ...) is at least 1, so a threshold of 1 or less
        // makes the BPR 0 whatever the anchors.
        rule(
            "--thr",
            a.thr > 1.0,
            format!("must be above 1 (a ratio of sides), got {}", a.thr),
        )
    };
    check().map_err(cli::usage)?;
    Ok(KMeansOptions {
        restarts: a.restarts,
        generations: a.generations,
        thr: a.thr,
        seed: a.seed,
        ..Default::default()
    })
}

fn run(a: Args) -> Result<()> {
    let opts = options(&a)?;
    let cfg = DataConfig::from_yaml(&a.data)?;
    let (ds, report) = cfg.split(&a.split)?;
    // What was left out, and why, as `dataset check` names it (file, line, reason), on
    // stderr so that `--json` stays one object; the count is in the summary.
    let skipped: Vec<_> = report
        .issues
        .iter()
        .filter(|i| i.action == Action::Skipped)
        .collect();
    for i in skipped.iter().take(MAX_ISSUES_SHOWN) {
        eprintln!("warning: {i}");
    }
    if skipped.len() > MAX_ISSUES_SHOWN {
        eprintln!(
            "warning: ... {} more issues of skipped samples (`dataset check --data {}` lists them)",
            skipped.len() - MAX_ISSUES_SHOWN,
            a.data.display()
        );
    }
    if !a.json {
        println!("{}", report.summary());
    }
    let whs = dataset_whs(&ds, a.imgsz);
    if whs.len() < a.n {
        bail!(
            "{}: split `{}` has {} boxes of at least 2 px, fewer than {} anchors",
            a.data.display(),
            a.split,
            whs.len(),
            a.n
        );
    }
    let plain = kmeans_pp(&whs, a.n, &opts);
    let best = kmeans_anchors(&whs, a.n, &opts);
    // Printed through f64 so JSON shows 17.2, not f32's 17.200000762939453.
    let round = |v: &[[f32; 2]]| -> Vec<[f64; 2]> {
        v.iter()
            .map(|p| {
                [
                    (p[0] as f64 * 10.0).round() / 10.0,
                    (p[1] as f64 * 10.0).round() / 10.0,
                ]
            })
            .collect()
    };
    let r6 = |v: f32| (v as f64 * 1e6).round() / 1e6;
    if a.json {
        let out = serde_json::json!({
            "anchors": round(&best.anchors),
            "avg_iou": r6(best.avg_iou),
            "bpr": r6(best.bpr),
            "kmeans_anchors": round(&plain.anchors),
            "kmeans_avg_iou": r6(plain.avg_iou),
            "kmeans_bpr": r6(plain.bpr),
            "boxes": whs.len(),
            "imgsz": a.imgsz,
        });
        println!("{out}");
        return Ok(());
    }
    println!(
        "{} boxes at {} px (longer image side), {} anchors, thr {}",
        whs.len(),
        a.imgsz,
        a.n,
        a.thr
    );
    let show = |name: &str, r: &citrus_data::anchors::AnchorResult| {
        println!("{name}: mean best IoU {:.4}, BPR {:.4}", r.avg_iou, r.bpr);
        let per = if a.n.is_multiple_of(3) { a.n / 3 } else { a.n };
        for (lvl, chunk) in r.anchors.chunks(per).enumerate() {
            let s: Vec<String> = chunk
                .iter()
                .map(|p| format!("{:.1},{:.1}", p[0], p[1]))
                .collect();
            let name = if per == a.n {
                "all".to_string()
            } else {
                format!("P{}/{}", lvl + 3, 8 << lvl)
            };
            println!("  {name:>6}: {}", s.join("  "));
        }
    };
    show(
        &format!("k-means++ (1 - IoU, {} restarts)", a.restarts),
        &plain,
    );
    show(
        &format!("after genetic refinement ({} generations)", a.generations),
        &best,
    );
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> Args {
        let mut v = vec!["anchors", "--data", "d.yaml"];
        v.extend_from_slice(extra);
        Args::try_parse_from(v).unwrap()
    }

    /// The error of `options`, its exit code and its printed line.
    fn refused(extra: &[&str]) -> (u8, String) {
        let e = options(&args(extra)).unwrap_err();
        (cli::exit_code(&e), cli::format_error(&e))
    }

    #[test]
    fn bad_flags_are_usage_errors_naming_the_flag() {
        let (code, msg) = refused(&["--thr", "NaN"]);
        assert_eq!(code, 2, "{msg}");
        assert_eq!(msg, "--thr = NaN is not a finite number");
        let (code, msg) = refused(&["--thr", "1"]);
        assert_eq!(
            (code, msg.as_str()),
            (2, "--thr: must be above 1 (a ratio of sides), got 1")
        );
        assert_eq!(refused(&["--thr", "inf"]).0, 2);
        let (code, msg) = refused(&["--n", "0"]);
        assert_eq!((code, msg.as_str()), (2, "--n = 0 is outside 1..=1000"));
        let (code, msg) = refused(&["--imgsz", "4294967295"]);
        assert_eq!(code, 2);
        assert!(msg.starts_with("--imgsz = 4294967295 is outside"), "{msg}");
        assert_eq!(refused(&["--restarts", "0"]).0, 2);
        assert_eq!(refused(&["--generations", "1000000000"]).0, 2);
    }

    #[test]
    fn defaults_pass_through() {
        let o = options(&args(&[
            "--thr",
            "3.5",
            "--seed",
            "4",
            "--generations",
            "0",
        ]))
        .unwrap();
        assert_eq!((o.thr, o.seed, o.generations, o.restarts), (3.5, 4, 0, 10));
    }
}
