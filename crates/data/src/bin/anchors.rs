//! Anchors for a dataset: k-means++ with the 1 - IoU distance (several restarts), then
//! YOLOv5-style genetic refinement (kept only if the mean best IoU improves).
//!
//! `cargo run --release -p citrus-data --bin anchors -- --data DATA_YAML --split train --n 9 --imgsz 640 [--json]`

use anyhow::{Result, bail};
use citrus_data::DataConfig;
use citrus_data::anchors::{KMeansOptions, dataset_whs, kmeans_anchors, kmeans_pp};
use clap::Parser;
use std::path::PathBuf;

#[derive(Parser)]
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

fn main() -> Result<()> {
    let a = Args::parse();
    if a.n == 0 {
        bail!("--n must be at least 1");
    }
    let cfg = DataConfig::from_yaml(&a.data)?;
    let (ds, report) = cfg.split(&a.split)?;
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
    let opts = KMeansOptions {
        restarts: a.restarts,
        generations: a.generations,
        thr: a.thr,
        seed: a.seed,
        ..Default::default()
    };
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
        let per = if a.n % 3 == 0 { a.n / 3 } else { a.n };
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
