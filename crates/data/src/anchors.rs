//! Anchor boxes from a dataset's box sizes: k-means++ seeding, k-means with the 1 - IoU
//! distance on (w, h) (boxes compared as if sharing a centre), several restarts, then an
//! optional genetic refinement as YOLOv5's autoanchor (mutate, keep only if the mean best IoU
//! improves). Sizes are pixels at the training size (longer image side = `imgsz`).

use crate::dataset::Dataset;
use crate::rng::rng_for;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Anchors (pixels, sorted by area) and how well they fit the boxes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnchorResult {
    /// `[w, h]` in pixels at the training size, smallest area first.
    pub anchors: Vec<[f32; 2]>,
    /// Mean over boxes of the best IoU with any anchor (centres aligned).
    pub avg_iou: f32,
    /// Best possible recall: fraction of boxes with an anchor within a w/h ratio of `thr`.
    pub bpr: f32,
}

/// Settings of [`kmeans_anchors`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KMeansOptions {
    /// Independent k-means++ runs; the best mean IoU is kept.
    pub restarts: usize,
    /// Lloyd iterations per run at most (stops earlier when assignments settle).
    pub max_iter: usize,
    /// Genetic refinement generations (0: plain k-means++).
    pub generations: usize,
    /// Anchor-to-box ratio threshold of the BPR (YOLOv5's anchor_t).
    pub thr: f32,
    /// Seed of the k-means++ draws and of the evolution's mutations.
    pub seed: u64,
}

impl Default for KMeansOptions {
    fn default() -> Self {
        Self {
            restarts: 10,
            max_iter: 300,
            generations: 1000,
            thr: 4.0,
            seed: 0,
        }
    }
}

/// IoU of two boxes of sizes `a` and `b` sharing a centre.
pub fn wh_iou(a: [f32; 2], b: [f32; 2]) -> f32 {
    let inter = a[0].min(b[0]) * a[1].min(b[1]);
    let union = a[0] * a[1] + b[0] * b[1] - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Mean over boxes of the best IoU with an anchor.
pub fn avg_best_iou(whs: &[[f32; 2]], anchors: &[[f32; 2]]) -> f32 {
    if whs.is_empty() || anchors.is_empty() {
        return 0.0;
    }
    let sum: f64 = whs
        .par_iter()
        .map(|&w| anchors.iter().map(|&a| wh_iou(w, a)).fold(0.0f32, f32::max) as f64)
        .sum();
    (sum / whs.len() as f64) as f32
}

/// Fraction of boxes with an anchor whose width and height ratios are both within `thr`
/// (YOLOv5's metric: max(w/aw, aw/w, h/ah, ah/h) < thr).
pub fn bpr(whs: &[[f32; 2]], anchors: &[[f32; 2]], thr: f32) -> f32 {
    if whs.is_empty() {
        return 0.0;
    }
    let ok = whs
        .iter()
        .filter(|w| {
            anchors.iter().any(|a| {
                let r = (w[0] / a[0])
                    .max(a[0] / w[0])
                    .max(w[1] / a[1])
                    .max(a[1] / w[1]);
                r < thr
            })
        })
        .count();
    ok as f32 / whs.len() as f32
}

/// Box sizes of a dataset in pixels at training size `imgsz` (each image scaled so its longer
/// side is `imgsz`); boxes under 2 px are left out as YOLOv5 does (they carry no shape).
pub fn dataset_whs(ds: &Dataset, imgsz: u32) -> Vec<[f32; 2]> {
    let mut out = Vec::with_capacity(ds.num_boxes());
    for s in &ds.samples {
        let scale = imgsz as f32 / s.width.max(s.height).max(1) as f32;
        for l in &s.labels {
            let wh = [l.w * s.width as f32 * scale, l.h * s.height as f32 * scale];
            if wh[0] >= 2.0 && wh[1] >= 2.0 {
                out.push(wh);
            }
        }
    }
    out
}

fn sort_by_area(mut a: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    a.sort_by(|x, y| (x[0] * x[1]).total_cmp(&(y[0] * y[1])));
    a
}

/// Assigns each box to the anchor of highest IoU.
fn assign(whs: &[[f32; 2]], centres: &[[f32; 2]]) -> Vec<usize> {
    whs.iter()
        .map(|&w| {
            let mut best = (0, -1.0f32);
            for (k, &c) in centres.iter().enumerate() {
                let iou = wh_iou(w, c);
                if iou > best.1 {
                    best = (k, iou);
                }
            }
            best.0
        })
        .collect()
}

/// One k-means run: k-means++ seeding, then Lloyd iterations with the 1 - IoU distance
/// (centres are the mean size of their boxes).
fn kmeans_once(whs: &[[f32; 2]], n: usize, max_iter: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; 2]> {
    let mut centres = vec![whs[rng.random_range(0..whs.len())]];
    let mut dist: Vec<f32> = whs.iter().map(|&w| 1.0 - wh_iou(w, centres[0])).collect();
    while centres.len() < n {
        // Next seed with probability proportional to the squared distance to the nearest seed.
        let total: f64 = dist.iter().map(|&d| (d * d) as f64).sum();
        let next = if total <= 0.0 {
            rng.random_range(0..whs.len())
        } else {
            let mut t = rng.random::<f64>() * total;
            let mut pick = whs.len() - 1;
            for (i, &d) in dist.iter().enumerate() {
                t -= (d * d) as f64;
                if t <= 0.0 {
                    pick = i;
                    break;
                }
            }
            pick
        };
        centres.push(whs[next]);
        for (d, &w) in dist.iter_mut().zip(whs) {
            *d = d.min(1.0 - wh_iou(w, whs[next]));
        }
    }
    let mut labels = assign(whs, &centres);
    for _ in 0..max_iter {
        let mut sum = vec![[0f64; 2]; n];
        let mut count = vec![0usize; n];
        for (&w, &k) in whs.iter().zip(&labels) {
            sum[k][0] += w[0] as f64;
            sum[k][1] += w[1] as f64;
            count[k] += 1;
        }
        for k in 0..n {
            if count[k] > 0 {
                centres[k] = [
                    (sum[k][0] / count[k] as f64) as f32,
                    (sum[k][1] / count[k] as f64) as f32,
                ];
            } else {
                // An empty cluster takes the box worst served by the others.
                let worst = whs
                    .iter()
                    .enumerate()
                    .map(|(i, &w)| {
                        (
                            i,
                            centres.iter().map(|&c| wh_iou(w, c)).fold(0.0f32, f32::max),
                        )
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|p| p.0)
                    .unwrap_or(0);
                centres[k] = whs[worst];
            }
        }
        let new = assign(whs, &centres);
        if new == labels {
            break;
        }
        labels = new;
    }
    centres
}

/// Plain k-means++ with the 1 - IoU distance, `opts.restarts` runs, best mean IoU kept.
pub fn kmeans_pp(whs: &[[f32; 2]], n: usize, opts: &KMeansOptions) -> AnchorResult {
    if whs.is_empty() || n == 0 {
        return AnchorResult {
            anchors: Vec::new(),
            avg_iou: 0.0,
            bpr: 0.0,
        };
    }
    let best = (0..opts.restarts.max(1))
        .into_par_iter()
        .map(|r| {
            let c = kmeans_once(whs, n, opts.max_iter, &mut rng_for(opts.seed, &[r as u64]));
            let fit = avg_best_iou(whs, &c);
            (r, c, fit)
        })
        .collect::<Vec<_>>()
        .into_iter()
        // Ties go to the lower restart index so the result does not depend on scheduling.
        .max_by(|a, b| a.2.total_cmp(&b.2).then(b.0.cmp(&a.0)))
        .map(|(_, c, _)| c)
        .unwrap_or_default();
    let anchors = sort_by_area(best);
    AnchorResult {
        avg_iou: avg_best_iou(whs, &anchors),
        bpr: bpr(whs, &anchors, opts.thr),
        anchors,
    }
}

/// Standard normal draw (Box-Muller; `rand_distr` is not needed for one function).
fn randn(rng: &mut ChaCha8Rng) -> f32 {
    let u1 = rng.random::<f64>().max(1e-12);
    let u2 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// YOLOv5's genetic anchor evolution with the mean best IoU as fitness: each generation
/// multiplies the anchors by random factors (each mutated with probability 0.9 by
/// 1 + 0.1 * u * N(0,1), clipped to [0.3, 3]) and keeps the mutant only if it fits better,
/// so the result is never worse than `start`.
pub fn evolve(
    whs: &[[f32; 2]],
    start: &[[f32; 2]],
    generations: usize,
    seed: u64,
) -> Vec<[f32; 2]> {
    let mut rng = rng_for(seed, &[u64::MAX - 1]);
    let mut best = start.to_vec();
    let mut fit = avg_best_iou(whs, &best);
    let (mp, s) = (0.9f32, 0.1f32);
    for _ in 0..generations {
        let mut v = vec![[1f32; 2]; best.len()];
        while v.iter().all(|x| x[0] == 1.0 && x[1] == 1.0) {
            for x in v.iter_mut().flat_map(|p| p.iter_mut()) {
                let go = rng.random::<f32>() < mp;
                let u = rng.random::<f32>();
                let n = randn(&mut rng);
                *x = if go {
                    (u * n * s + 1.0).clamp(0.3, 3.0)
                } else {
                    1.0
                };
            }
        }
        let cand: Vec<[f32; 2]> = best
            .iter()
            .zip(&v)
            .map(|(a, m)| [(a[0] * m[0]).max(2.0), (a[1] * m[1]).max(2.0)])
            .collect();
        let f = avg_best_iou(whs, &cand);
        if f > fit {
            fit = f;
            best = cand;
        }
    }
    sort_by_area(best)
}

/// k-means++ anchors, refined genetically when `opts.generations > 0` (kept only if better).
pub fn kmeans_anchors(whs: &[[f32; 2]], n: usize, opts: &KMeansOptions) -> AnchorResult {
    let base = kmeans_pp(whs, n, opts);
    if opts.generations == 0 || base.anchors.is_empty() {
        return base;
    }
    let anchors = evolve(whs, &base.anchors, opts.generations, opts.seed);
    let avg_iou = avg_best_iou(whs, &anchors);
    if avg_iou <= base.avg_iou {
        return base;
    }
    AnchorResult {
        avg_iou,
        bpr: bpr(whs, &anchors, opts.thr),
        anchors,
    }
}

/// What training calls at start: the fit of `current` anchors on `ds` at `imgsz`, and new
/// anchors (same count) when their BPR is under 0.98, as YOLOv5's check_anchors. Returns
/// `(current fit, Some(new))` when new anchors fit better, else `(current fit, None)`.
pub fn auto_anchors(
    ds: &Dataset,
    imgsz: u32,
    current: &[[f32; 2]],
    opts: &KMeansOptions,
) -> (AnchorResult, Option<AnchorResult>) {
    let whs = dataset_whs(ds, imgsz);
    let now = AnchorResult {
        anchors: current.to_vec(),
        avg_iou: avg_best_iou(&whs, current),
        bpr: bpr(&whs, current, opts.thr),
    };
    if now.bpr >= 0.98 || whs.is_empty() {
        return (now, None);
    }
    let new = kmeans_anchors(&whs, current.len(), opts);
    let better = new.bpr > now.bpr || (new.bpr == now.bpr && new.avg_iou > now.avg_iou);
    (now, better.then_some(new))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DataConfig;
    use crate::dataset::{CacheMode, LoadOptions};

    /// Boxes around three known sizes with multiplicative jitter.
    fn clustered() -> Vec<[f32; 2]> {
        let mut rng = rng_for(1, &[]);
        let mut v = Vec::new();
        for c in [[10.0f32, 14.0], [40.0, 30.0], [120.0, 160.0]] {
            for _ in 0..300 {
                let j = [1.0 + 0.1 * randn(&mut rng), 1.0 + 0.1 * randn(&mut rng)];
                v.push([c[0] * j[0], c[1] * j[1]]);
            }
        }
        v
    }

    #[test]
    fn finds_the_clusters() {
        let whs = clustered();
        let r = kmeans_anchors(
            &whs,
            3,
            &KMeansOptions {
                generations: 200,
                ..Default::default()
            },
        );
        assert_eq!(r.anchors.len(), 3);
        for (a, want) in r
            .anchors
            .iter()
            .zip([[10.0f32, 14.0], [40.0, 30.0], [120.0, 160.0]])
        {
            assert!(
                (a[0] / want[0] - 1.0).abs() < 0.1 && (a[1] / want[1] - 1.0).abs() < 0.1,
                "{:?}",
                r.anchors
            );
        }
        assert!(r.avg_iou > 0.75, "{}", r.avg_iou);
        assert_eq!(r.bpr, 1.0);
        // Deterministic for a seed.
        assert_eq!(
            r,
            kmeans_anchors(
                &whs,
                3,
                &KMeansOptions {
                    generations: 200,
                    ..Default::default()
                }
            )
        );
    }

    #[test]
    fn metrics_by_hand() {
        assert!((wh_iou([10.0, 10.0], [20.0, 5.0]) - 50.0 / 150.0).abs() < 1e-6);
        let whs = [[10.0, 10.0], [100.0, 100.0]];
        assert_eq!(bpr(&whs, &[[10.0, 10.0]], 4.0), 0.5);
        assert_eq!(avg_best_iou(&whs, &[[10.0, 10.0]]), (1.0 + 0.01) / 2.0);
        // Degenerate inputs give empty results, not panics.
        assert!(
            kmeans_anchors(&[], 9, &KMeansOptions::default())
                .anchors
                .is_empty()
        );
        let r = kmeans_anchors(
            &[[5.0, 5.0]; 4],
            9,
            &KMeansOptions {
                generations: 10,
                ..Default::default()
            },
        );
        assert_eq!(r.anchors.len(), 9);
        assert!(r.avg_iou > 0.99);
    }

    /// Mean best IoU computed independently of `avg_best_iou` (plain f64 loops, the IoU
    /// written out from the intersection and both areas).
    fn fitness_by_hand(whs: &[[f32; 2]], anchors: &[[f32; 2]]) -> f64 {
        let mut sum = 0.0f64;
        for w in whs {
            let (bw, bh) = (w[0] as f64, w[1] as f64);
            let mut best = 0.0f64;
            for a in anchors {
                let (aw, ah) = (a[0] as f64, a[1] as f64);
                let inter = bw.min(aw) * bh.min(ah);
                best = best.max(inter / (bw * bh + aw * ah - inter));
            }
            sum += best;
        }
        sum / whs.len() as f64
    }

    /// k-means' centres are mean sizes, not the sizes of best IoU: one anchor for boxes of
    /// side 10 and 40 in equal numbers lands near the mean side 25 (mean best IoU ~0.28) while
    /// an anchor at either size scores ~0.53. Evolution must find strictly better anchors,
    /// `kmeans_anchors` must return those, and an independent computation must confirm the
    /// fitness it reports (a refinement that silently fell back to k-means fails here).
    #[test]
    fn genetic_refinement_strictly_improves_kmeans() {
        let mut rng = rng_for(2, &[]);
        let whs: Vec<[f32; 2]> = (0..400)
            .map(|i| {
                let side = if i % 2 == 0 { 10.0 } else { 40.0 };
                let j = [1.0 + 0.03 * randn(&mut rng), 1.0 + 0.03 * randn(&mut rng)];
                [side * j[0], side * j[1]]
            })
            .collect();
        let opts = KMeansOptions {
            generations: 300,
            restarts: 3,
            ..Default::default()
        };
        let plain = kmeans_pp(&whs, 1, &opts);
        let a = plain.anchors[0];
        assert!(
            (a[0] - 25.0).abs() < 1.5 && (a[1] - 25.0).abs() < 1.5,
            "{a:?}"
        );
        let evolved = evolve(&whs, &plain.anchors, opts.generations, opts.seed);
        let (f_plain, f_evolved) = (
            fitness_by_hand(&whs, &plain.anchors),
            fitness_by_hand(&whs, &evolved),
        );
        assert!(
            (f_plain - plain.avg_iou as f64).abs() < 1e-5,
            "{f_plain} vs {}",
            plain.avg_iou
        );
        assert!(
            f_evolved > f_plain + 0.15,
            "evolution did not improve k-means enough: {f_plain} -> {f_evolved} ({evolved:?})"
        );
        let refined = kmeans_anchors(&whs, 1, &opts);
        assert_eq!(
            refined.anchors, evolved,
            "kmeans_anchors must keep the evolved anchors"
        );
        assert!((refined.avg_iou as f64 - f_evolved).abs() < 1e-5);
        assert_eq!(refined.bpr, bpr(&whs, &evolved, opts.thr));
        // No generations: plain k-means++, bit for bit.
        let none = KMeansOptions {
            generations: 0,
            ..opts.clone()
        };
        assert_eq!(kmeans_anchors(&whs, 1, &none), kmeans_pp(&whs, 1, &none));
    }

    /// Anchors that already fit every box exactly (fitness 1) cannot be improved: evolution
    /// must hand them back unchanged rather than accept a worse mutant.
    #[test]
    fn evolution_keeps_perfect_anchors() {
        let whs: Vec<[f32; 2]> = [[8.0, 12.0], [30.0, 20.0], [90.0, 100.0]]
            .iter()
            .flat_map(|&a| std::iter::repeat_n(a, 50))
            .collect();
        let start = vec![[8.0, 12.0], [30.0, 20.0], [90.0, 100.0]];
        assert_eq!(fitness_by_hand(&whs, &start), 1.0);
        assert_eq!(evolve(&whs, &start, 200, 3), start);
    }

    #[test]
    fn applebbch81_train_anchors() {
        let yaml = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/datasets/applebbch81/data.yaml");
        if !yaml.is_file() {
            // Said on stderr, where the CI log shows it (libtest hides a passing test's output).
            citrus_core::skip_test(
                "anchors::applebbch81_train_anchors",
                &format!("{} is not present", yaml.display()),
            );
            return;
        }
        let (ds, _) = DataConfig::from_yaml(&yaml)
            .unwrap()
            .split_with(
                "train",
                &LoadOptions {
                    cache: CacheMode::Off,
                    ..Default::default()
                },
            )
            .unwrap();
        let whs = dataset_whs(&ds, 640);
        let opts = KMeansOptions {
            generations: 300,
            ..Default::default()
        };
        let plain = kmeans_pp(&whs, 9, &opts);
        let refined = kmeans_anchors(&whs, 9, &opts);
        println!(
            "k-means++ avg_iou {:.4} bpr {:.4}; refined avg_iou {:.4} bpr {:.4}",
            plain.avg_iou, plain.bpr, refined.avg_iou, refined.bpr
        );
        assert!(refined.avg_iou >= plain.avg_iou);
        assert!(plain.avg_iou > 0.6 && refined.bpr > 0.98, "{refined:?}");
        let (now, new) = auto_anchors(&ds, 640, &[[1000.0, 1000.0]; 9], &opts);
        assert!(now.bpr < 0.98 && new.is_some());
    }
}
