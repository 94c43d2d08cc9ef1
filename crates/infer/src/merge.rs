//! Merging the boxes of one fruit found in several tiles (the AC-YOLO paper's panorama mode).
//!
//! A fruit cut by a tile border is seen as a partial box in one tile and, in the overlap, as
//! a whole or another partial box in the next. The paper matches such boxes by a threshold
//! on IoU or on IoS (intersection over the smaller box: a partial box lies inside the whole
//! one, so its IoU can be small while its IoS is near 1), merges matched boxes into their
//! union and keeps the best score. SAHI offers three ways of grouping the matches, all here:
//!
//! - [`Postprocess::Nms`]: keep the best box of each group, drop the others (no union).
//! - [`Postprocess::GreedyNmm`]: each box, best first, absorbs the unassigned boxes that
//!   match it. Closest to the paper's description, and SAHI's default (with IoS at 0.5), so
//!   the default here.
//! - [`Postprocess::Nmm`]: like greedy NMM but transitive: a box matching a box already in a
//!   group joins that group, so chains of partial boxes along a long cut end up as one box,
//!   and two parts of a fruit that do not touch are joined through its whole box even when
//!   one part scores best (greedy NMM then keeps the other part apart).
//!
//! For NMM and greedy NMM, as in SAHI, a group's members are folded into the keeper in the
//! order they joined (best first for greedy NMM), and a member is merged only if it still
//! matches the growing union box (otherwise it is dropped).
//!
//! Boxes are [`Detection`]s in whole-image pixels. Matching is per class unless
//! `class_agnostic`; the merged box takes the class of its best member. With
//! `cross_tile_only` (the default) two boxes from the same tile never match: NMS inside the
//! tile has already decided they are two fruit (a small fruit in front of a large one has
//! an IoS near 1 with it), so only boxes seen from different tiles are merged. With
//! `cut_aware` (the default), only boxes cut by an inner tile border grow into a union: a
//! box that lies whole inside its tile is kept as found (the best-scoring of such
//! duplicates wins) and replaces the cut parts it matches, so low-score neighbours cannot
//! inflate a fruit's box. On the synthetic orchard's test split (ac-yolo-n at 256, tiles
//! of 256, overlap 0.2, conf 0.001) this took the merged mAP50-95 from 0.30 (SAHI's union
//! of every match) to 0.53, and with the full pass from 0.11 to 0.68 (whole images: 0.68).

use citrus_core::Detection;
use citrus_core::geometry::{ios, iou, union_box};
use serde::{Deserialize, Serialize};

use crate::error::InferError;

/// How boxes are compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MatchMetric {
    /// Intersection over union.
    Iou,
    /// Intersection over the smaller box's area.
    Ios,
}

impl std::str::FromStr for MatchMetric {
    type Err = InferError;
    fn from_str(s: &str) -> Result<Self, InferError> {
        match s.to_ascii_lowercase().as_str() {
            "iou" => Ok(Self::Iou),
            "ios" => Ok(Self::Ios),
            other => Err(InferError::UnknownMetric(other.to_string())),
        }
    }
}

/// How matched boxes are combined (SAHI's postprocess types).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Postprocess {
    /// Keep the best box of each group.
    Nms,
    /// Transitive groups, merged into their union.
    Nmm,
    /// Each box, best first, absorbs the unassigned boxes that match it.
    GreedyNmm,
}

impl std::str::FromStr for Postprocess {
    type Err = InferError;
    fn from_str(s: &str) -> Result<Self, InferError> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "nms" => Ok(Self::Nms),
            "nmm" => Ok(Self::Nmm),
            "greedy-nmm" | "greedynmm" => Ok(Self::GreedyNmm),
            other => Err(InferError::UnknownMerge(other.to_string())),
        }
    }
}

/// Settings of [`merge`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MergeConfig {
    /// How matched boxes are combined.
    pub postprocess: Postprocess,
    /// How boxes are compared.
    pub metric: MatchMetric,
    /// Boxes match when the metric is strictly above this (SAHI's default 0.5).
    pub threshold: f32,
    /// Match boxes of different classes too.
    pub class_agnostic: bool,
    /// Never match two boxes of the same tile (see the module docs).
    pub cross_tile_only: bool,
    /// Union only boxes cut by a tile border; whole boxes win (see the module docs).
    #[serde(default)]
    pub cut_aware: bool,
}

impl Default for MergeConfig {
    /// Greedy NMM on IoS at 0.5 (SAHI's default), per class, across tiles, cut-aware.
    fn default() -> Self {
        Self {
            postprocess: Postprocess::GreedyNmm,
            metric: MatchMetric::Ios,
            threshold: 0.5,
            class_agnostic: false,
            cross_tile_only: true,
            cut_aware: true,
        }
    }
}

impl MergeConfig {
    /// Checks the threshold is in 0..=1.
    pub fn validate(&self) -> Result<(), InferError> {
        if !(0.0..=1.0).contains(&self.threshold) {
            return Err(InferError::MatchThreshold(self.threshold));
        }
        Ok(())
    }
}

/// The metric's value for a pair of boxes.
pub fn match_value(metric: MatchMetric, a: &[f32; 4], b: &[f32; 4]) -> f32 {
    match metric {
        MatchMetric::Iou => iou(a, b),
        MatchMetric::Ios => ios(a, b),
    }
}

/// Boxes to merge with the tile each came from.
struct Boxes<'a> {
    dets: &'a [Detection],
    sources: &'a [usize],
    cfg: &'a MergeConfig,
}

impl Boxes<'_> {
    /// Does box `b` (index) match box `a`, given as a possibly merged box from tile `src_a`?
    fn matches(&self, a: &Detection, src_a: usize, b: usize) -> bool {
        let (cfg, d) = (self.cfg, &self.dets[b]);
        (cfg.class_agnostic || a.class == d.class)
            && !(cfg.cross_tile_only && src_a == self.sources[b])
            && match_value(cfg.metric, &a.bbox, &d.bbox) > cfg.threshold
    }
}

/// SAHI's `merge_object_prediction_pair`: union box, best score, class of the better box.
fn merge_pair(a: &Detection, b: &Detection) -> Detection {
    let best = if b.score > a.score { b } else { a };
    Detection {
        bbox: union_box(&a.bbox, &b.bbox),
        score: a.score.max(b.score),
        class: best.class,
    }
}

/// Indices by descending score; ties keep input order so results are deterministic.
fn order_by_score(dets: &[Detection]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    order
}

/// Merges `dets` as if each box came from its own tile (every pair may match) and were cut
/// (every match may grow the union).
pub fn merge(dets: &[Detection], cfg: &MergeConfig) -> Vec<Detection> {
    let sources: Vec<usize> = (0..dets.len()).collect();
    merge_tiles(dets, &sources, &vec![true; dets.len()], cfg)
}

/// Merges `dets` (whole-image boxes; `sources[i]` is the tile box i was found in, `cut[i]`
/// whether it touches an inner tile border) by `cfg`. Returns boxes by descending score.
/// Boxes with a non-finite score or coordinate are dropped (a diverging model must not
/// poison a merge group).
///
/// # Panics
/// If `sources` or `cut` is not as long as `dets`.
pub fn merge_tiles(
    dets: &[Detection],
    sources: &[usize],
    cut: &[bool],
    cfg: &MergeConfig,
) -> Vec<Detection> {
    assert_eq!(dets.len(), sources.len(), "one source per box");
    assert_eq!(dets.len(), cut.len(), "one cut flag per box");
    let keep: Vec<usize> = (0..dets.len())
        .filter(|&i| dets[i].score.is_finite() && dets[i].bbox.iter().all(|v| v.is_finite()))
        .collect();
    let cut: Vec<bool> = keep.iter().map(|&i| cut[i]).collect();
    let sources: Vec<usize> = keep.iter().map(|&i| sources[i]).collect();
    let dets: Vec<Detection> = keep.iter().map(|&i| dets[i]).collect();
    let b = Boxes {
        dets: &dets,
        sources: &sources,
        cfg,
    };
    let groups = match cfg.postprocess {
        Postprocess::Nms => {
            return greedy_groups(&b)
                .into_iter()
                .map(|(keep, _)| dets[keep])
                .collect();
        }
        Postprocess::GreedyNmm => greedy_groups(&b),
        Postprocess::Nmm => transitive_groups(&b),
    };
    let mut out: Vec<Detection> = groups
        .into_iter()
        .map(|(keep, members)| {
            let (mut m, mut m_cut) = (dets[keep], cut[keep]);
            for j in members {
                if !b.matches(&m, sources[keep], j) {
                    continue;
                }
                let d = &dets[j];
                if !cfg.cut_aware || (m_cut && cut[j]) {
                    m = merge_pair(&m, d);
                } else if m_cut {
                    // A whole view of the fruit replaces the cut part(s) found so far.
                    let class = if d.score > m.score { d.class } else { m.class };
                    m = Detection {
                        bbox: d.bbox,
                        score: m.score.max(d.score),
                        class,
                    };
                    m_cut = false;
                } else {
                    // Whole already: a cut part or a duplicate only lends its score.
                    m.score = m.score.max(d.score);
                }
            }
            m
        })
        .collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}

/// Greedy grouping (NMS and greedy NMM): the best unassigned box keeps, and takes every
/// unassigned box that matches it. Returns (keeper, members best first), keepers best first.
fn greedy_groups(b: &Boxes) -> Vec<(usize, Vec<usize>)> {
    let dets = b.dets;
    let order = order_by_score(dets);
    let mut taken = vec![false; dets.len()];
    let mut groups = Vec::new();
    for (k, &i) in order.iter().enumerate() {
        if taken[i] {
            continue;
        }
        taken[i] = true;
        let mut members = Vec::new();
        for &j in &order[k + 1..] {
            if !taken[j] && b.matches(&dets[i], b.sources[i], j) {
                taken[j] = true;
                members.push(j);
            }
        }
        groups.push((i, members));
    }
    groups
}

/// SAHI's non-greedy NMM grouping: visiting boxes best first, a box not yet in a group
/// starts one with all its unassigned matches; a box already in a group adds its unassigned
/// matches to that group. Members are listed in the order they joined.
fn transitive_groups(b: &Boxes) -> Vec<(usize, Vec<usize>)> {
    let dets = b.dets;
    let order = order_by_score(dets);
    // group_of[i]: index into `groups` of the group box i belongs to (as keeper or member).
    let mut group_of: Vec<Option<usize>> = vec![None; dets.len()];
    let mut groups: Vec<(usize, Vec<usize>)> = Vec::new();
    for &i in &order {
        let g = match group_of[i] {
            Some(g) => g,
            None => {
                groups.push((i, Vec::new()));
                group_of[i] = Some(groups.len() - 1);
                groups.len() - 1
            }
        };
        for &j in &order {
            if j != i && group_of[j].is_none() && b.matches(&dets[i], b.sources[i], j) {
                group_of[j] = Some(g);
                groups[g].1.push(j);
            }
        }
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(b: [f32; 4], score: f32, class: usize) -> Detection {
        Detection {
            bbox: b,
            score,
            class,
        }
    }

    fn cfg(postprocess: Postprocess, metric: MatchMetric, threshold: f32) -> MergeConfig {
        MergeConfig {
            postprocess,
            metric,
            threshold,
            class_agnostic: false,
            cross_tile_only: true,
            cut_aware: false,
        }
    }

    #[test]
    fn ios_closed_form() {
        // 10x10 inside 20x20: IoS 1, IoU 0.25.
        let (a, b) = ([0.0, 0.0, 20.0, 20.0], [5.0, 5.0, 15.0, 15.0]);
        assert_eq!(ios(&a, &b), 1.0);
        assert_eq!(match_value(MatchMetric::Iou, &a, &b), 0.25);
        // Half of the small box overlaps.
        assert_eq!(ios(&a, &[15.0, 0.0, 25.0, 10.0]), 0.5);
        assert_eq!(ios(&a, &[5.0, 5.0, 5.0, 9.0]), 0.0);
    }

    /// A fruit cut by a vertical tile border: left part, right part, and the whole box seen
    /// from the overlap. IoS joins all three into the union; IoU misses the small parts.
    #[test]
    fn cut_fruit_parts_merge_into_the_union_box() {
        let whole = det([100.0, 100.0, 160.0, 160.0], 0.9, 0);
        let left = det([100.0, 101.0, 130.0, 159.0], 0.85, 0);
        let right = det([130.0, 100.0, 161.0, 160.0], 0.6, 0);
        let other = det([300.0, 300.0, 340.0, 340.0], 0.7, 0);
        let dets = [left, whole, right, other];
        for p in [Postprocess::GreedyNmm, Postprocess::Nmm] {
            let m = merge(&dets, &cfg(p, MatchMetric::Ios, 0.5));
            assert_eq!(m.len(), 2, "{p:?}: {m:?}");
            assert_eq!(m[0].bbox, [100.0, 100.0, 161.0, 160.0]);
            assert_eq!(m[0].score, 0.9);
            assert_eq!(m[1], other);
        }
        // NMS keeps the best box unchanged and drops the rest of its group.
        let m = merge(&dets, &cfg(Postprocess::Nms, MatchMetric::Ios, 0.5));
        assert_eq!(m, vec![whole, other]);
        // The parts' IoU with the whole box is under 0.5: nothing merges.
        let m = merge(&dets, &cfg(Postprocess::GreedyNmm, MatchMetric::Iou, 0.5));
        assert_eq!(m.len(), 4, "{m:?}");
        // When a part scores best, the two parts do not touch: greedy NMM (keeper = left
        // part) leaves the right part alone, NMM reaches it through the whole box.
        let left = det(left.bbox, 0.95, 0);
        let dets = [left, whole, right, other];
        let g = merge(&dets, &cfg(Postprocess::GreedyNmm, MatchMetric::Ios, 0.5));
        assert_eq!(g.len(), 3, "{g:?}");
        let n = merge(&dets, &cfg(Postprocess::Nmm, MatchMetric::Ios, 0.5));
        assert_eq!(n.len(), 2, "{n:?}");
        assert_eq!(
            (n[0].bbox, n[0].score),
            ([100.0, 100.0, 161.0, 160.0], 0.95)
        );
    }

    #[test]
    fn classes_stay_apart_unless_agnostic() {
        let a = det([0.0, 0.0, 10.0, 10.0], 0.9, 0);
        let b = det([1.0, 0.0, 11.0, 10.0], 0.95, 1);
        let mut c = cfg(Postprocess::GreedyNmm, MatchMetric::Iou, 0.5);
        assert_eq!(merge(&[a, b], &c).len(), 2);
        c.class_agnostic = true;
        let m = merge(&[a, b], &c);
        assert_eq!(m, vec![det([0.0, 0.0, 11.0, 10.0], 0.95, 1)]);
    }

    /// A chain a-b-c where only neighbours match: greedy NMM leaves c apart (it does not
    /// match the keeper a), NMM reaches it through b.
    #[test]
    fn nmm_is_transitive_greedy_nmm_is_not() {
        let a = det([0.0, 0.0, 10.0, 10.0], 0.9, 0);
        let b = det([6.0, 0.0, 16.0, 10.0], 0.8, 0);
        let c = det([12.0, 0.0, 22.0, 10.0], 0.7, 0);
        // IoU(a, b) = IoU(b, c) = 0.25, IoU(a + b, c) = 0.18.
        let k = cfg(Postprocess::GreedyNmm, MatchMetric::Iou, 0.15);
        let g = merge(&[a, b, c], &k);
        assert_eq!(g.len(), 2, "{g:?}");
        assert_eq!(g[0].bbox, [0.0, 0.0, 16.0, 10.0]);
        assert_eq!(g[1], c);
        let n = merge(
            &[a, b, c],
            &MergeConfig {
                postprocess: Postprocess::Nmm,
                ..k
            },
        );
        // c joins a's group through b; it is folded in because it matches the union a+b.
        assert_eq!(n.len(), 1, "{n:?}");
        assert_eq!(n[0].bbox, [0.0, 0.0, 22.0, 10.0]);
        assert_eq!(n[0].score, 0.9);
    }

    /// A small fruit in front of a large one, both found in one tile: kept apart unless
    /// same-tile merging is asked for; the same pair from two tiles merges.
    #[test]
    fn boxes_of_one_tile_do_not_merge_by_default() {
        let big = det([0.0, 0.0, 100.0, 100.0], 0.9, 0);
        let small = det([10.0, 10.0, 40.0, 40.0], 0.8, 0);
        let c = MergeConfig::default();
        assert_eq!(
            merge_tiles(&[big, small], &[3, 3], &[true, true], &c).len(),
            2
        );
        assert_eq!(
            merge_tiles(&[big, small], &[3, 4], &[true, true], &c),
            vec![big]
        );
        let all = MergeConfig {
            cross_tile_only: false,
            ..c
        };
        assert_eq!(
            merge_tiles(&[big, small], &[3, 3], &[true, true], &all),
            vec![big]
        );
    }

    /// Cut-aware: the whole view of a fruit wins over its cut parts and over a looser
    /// duplicate; only cut parts grow a union.
    #[test]
    fn cut_aware_keeps_whole_boxes_and_unites_cut_parts() {
        let c = MergeConfig {
            cut_aware: true,
            ..MergeConfig::default()
        };
        let whole = det([100.0, 100.0, 160.0, 160.0], 0.8, 0);
        let loose = det([95.0, 98.0, 170.0, 162.0], 0.3, 0); // whole too, from another tile
        let part = det([100.0, 100.0, 130.0, 160.0], 0.9, 0); // cut, scores best
        let m = merge_tiles(&[whole, loose, part], &[0, 1, 2], &[false, false, true], &c);
        assert_eq!(m, vec![det(whole.bbox, 0.9, 0)]);
        // Two cut parts and no whole view: their union.
        let left = det([450.0, 900.0, 640.0, 1000.0], 0.7, 0);
        let right = det([512.0, 900.0, 700.0, 1000.0], 0.6, 0);
        let m = merge_tiles(&[left, right], &[0, 1], &[true, true], &c);
        assert_eq!(m, vec![det([450.0, 900.0, 700.0, 1000.0], 0.7, 0)]);
        // Without cut_aware (SAHI) the loose duplicate inflates the box.
        let plain = merge_tiles(
            &[whole, loose, part],
            &[0, 1, 2],
            &[false, false, true],
            &MergeConfig {
                cut_aware: false,
                ..MergeConfig::default()
            },
        );
        assert_eq!(plain[0].bbox, [95.0, 98.0, 170.0, 162.0]);
    }

    #[test]
    fn non_finite_boxes_are_dropped_and_parsing_names_errors() {
        let a = det([0.0, 0.0, 10.0, 10.0], 0.9, 0);
        let bad = det([f32::NAN, 0.0, 10.0, 10.0], 0.99, 0);
        assert_eq!(merge(&[a, bad], &MergeConfig::default()), vec![a]);
        assert!(merge(&[], &MergeConfig::default()).is_empty());
        assert_eq!(
            "greedy-nmm".parse::<Postprocess>().unwrap(),
            Postprocess::GreedyNmm
        );
        assert_eq!("IOS".parse::<MatchMetric>().unwrap(), MatchMetric::Ios);
        let e = "soft".parse::<Postprocess>().unwrap_err().to_string();
        assert!(e.contains("soft") && e.contains("greedy-nmm"), "{e}");
        let c = MergeConfig {
            threshold: 1.5,
            ..MergeConfig::default()
        };
        assert!(c.validate().is_err());
    }
}
