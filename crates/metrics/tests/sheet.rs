//! The contact sheet: the selection on hand-built images whose answer is known by
//! construction, its agreement with `Explain`'s unmatched count, and the PNG it draws.

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::PathBuf;

use citrus_metrics::coco::{CocoDt, CocoGt, CocoImage, CocoParams};
use citrus_metrics::sheet::{
    self, CELL, MISSED_COLOR, NEAREST_COLOR, NOTHING_SIZE, UNMATCHED_COLOR, Worst, WorstEntry,
    WorstKind,
};
use citrus_metrics::{Detection, Evaluator, Explain, GroundTruth, MetricsError};
use image::{Rgb, RgbImage};

fn gt(category: usize, bbox: [f64; 4]) -> CocoGt {
    CocoGt {
        category,
        bbox,
        area: bbox[2] * bbox[3],
        iscrowd: false,
    }
}
fn dt(category: usize, bbox: [f64; 4], score: f64) -> CocoDt {
    CocoDt {
        category,
        bbox,
        area: bbox[2] * bbox[3],
        score,
    }
}
fn image(gts: Vec<CocoGt>, dts: Vec<CocoDt>) -> CocoImage {
    CocoImage { gts, dts }
}
fn worst(images: &[CocoImage], nc: usize, n: usize) -> Worst {
    sheet::worst(images, nc, &CocoParams::default(), n)
}
fn score(e: &WorstEntry) -> f64 {
    match e.kind {
        WorstKind::Unmatched { score } => score,
        WorstKind::Missed { .. } => panic!("not an unmatched entry: {e:?}"),
    }
}
fn best(e: &WorstEntry) -> (f64, Option<[f64; 4]>) {
    match e.kind {
        WorstKind::Missed { best_iou, best_box } => (best_iou, best_box),
        WorstKind::Unmatched { .. } => panic!("not a missed entry: {e:?}"),
    }
}

/// A matched pair is on neither list; a confident far prediction is unmatched; a label
/// without prediction is missed with best IoU 0; a low-score far prediction is not listed.
#[test]
fn selection_by_construction() {
    let images = [image(
        vec![
            gt(0, [10.0, 10.0, 50.0, 50.0]),
            gt(0, [300.0, 10.0, 30.0, 30.0]),
        ],
        vec![
            dt(0, [10.0, 10.0, 50.0, 50.0], 0.9),
            dt(0, [200.0, 200.0, 40.0, 40.0], 0.8),
            dt(0, [400.0, 400.0, 40.0, 40.0], 0.1),
        ],
    )];
    let w = worst(&images, 1, 10);
    assert_eq!((w.unmatched_total, w.missed_total), (1, 1));
    let u = &w.unmatched[0];
    assert_eq!((u.image, u.index, u.category), (0, 1, 0));
    assert_eq!(u.bbox, [200.0, 200.0, 40.0, 40.0]);
    assert_eq!(score(u), 0.8);
    let m = &w.missed[0];
    assert_eq!((m.image, m.index), (0, 1));
    assert_eq!(m.bbox, [300.0, 10.0, 30.0, 30.0]);
    assert_eq!(best(m), (0.0, None));
}

/// The best IoU of a missed label by hand: a same-class prediction shifted by 60 of 100 px
/// overlaps 40 x 100 = 4000 over a union of 16000, IoU 0.25 < 0.3, so both stay unmatched.
/// A prediction of another class on the very box does not count.
#[test]
fn best_iou_of_a_missed_label_is_its_class_only() {
    let images = [image(
        vec![gt(0, [0.0, 0.0, 100.0, 100.0])],
        vec![
            dt(0, [60.0, 0.0, 100.0, 100.0], 0.7),
            dt(1, [0.0, 0.0, 100.0, 100.0], 0.6),
            // Low score, same class, smaller overlap: the best is still the 0.25 one.
            dt(0, [80.0, 0.0, 100.0, 100.0], 0.05),
        ],
    )];
    let w = worst(&images, 2, 10);
    let (iou, b) = best(&w.missed[0]);
    assert!((iou - 0.25).abs() < 1e-12, "{iou}");
    assert_eq!(b, Some([60.0, 0.0, 100.0, 100.0]));
    // Both confident predictions match nothing: the 0.25 one is under the IoU, the other
    // has the wrong class. Highest score first.
    let listed: Vec<(usize, f64)> = w.unmatched.iter().map(|e| (e.index, score(e))).collect();
    assert_eq!(listed, vec![(0, 0.7), (1, 0.6)]);
}

/// Unmatched by score (ties: image, then index), missed by area (ties: image, then index),
/// across images; `n` cuts the lists but not the totals.
#[test]
fn ordering_and_cut() {
    let far = |x: f64| [x, 500.0, 20.0, 20.0];
    let images = [
        image(
            vec![
                gt(0, [0.0, 0.0, 10.0, 10.0]),
                gt(0, [100.0, 0.0, 50.0, 50.0]),
            ],
            vec![dt(0, far(0.0), 0.5), dt(0, far(100.0), 0.7)],
        ),
        image(
            vec![
                gt(0, [0.0, 0.0, 20.0, 20.0]),
                gt(0, [100.0, 0.0, 10.0, 10.0]),
            ],
            vec![dt(0, far(0.0), 0.95), dt(0, far(100.0), 0.7)],
        ),
    ];
    let w = worst(&images, 1, 100);
    let un: Vec<(usize, usize)> = w.unmatched.iter().map(|e| (e.image, e.index)).collect();
    assert_eq!(un, vec![(1, 0), (0, 1), (1, 1), (0, 0)]);
    let mi: Vec<(usize, usize)> = w.missed.iter().map(|e| (e.image, e.index)).collect();
    assert_eq!(mi, vec![(0, 1), (1, 0), (0, 0), (1, 1)]);
    let w2 = worst(&images, 1, 2);
    assert_eq!(w2.unmatched, w.unmatched[..2]);
    assert_eq!(w2.missed, w.missed[..2]);
    assert_eq!((w2.unmatched_total, w2.missed_total), (4, 4));
    assert!(worst(&images, 1, 0).is_empty());
}

/// A second confident prediction on a taken label is unmatched (a duplicate, as `Explain`
/// counts it); a crowd label is ignored by COCO and never missed.
#[test]
fn duplicates_are_unmatched_and_crowd_is_never_missed() {
    let b = [10.0, 10.0, 50.0, 50.0];
    let mut crowd = gt(0, [200.0, 200.0, 80.0, 80.0]);
    crowd.iscrowd = true;
    let images = [image(
        vec![gt(0, b), crowd],
        vec![dt(0, b, 0.9), dt(0, [12.0, 10.0, 50.0, 50.0], 0.85)],
    )];
    let w = worst(&images, 1, 10);
    assert_eq!(w.unmatched.len(), 1);
    assert_eq!((w.unmatched[0].index, score(&w.unmatched[0])), (1, 0.85));
    assert!(w.missed.is_empty());
}

/// Small deterministic generator (no dependency on rand's stream stability).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Random-ish images: labels, jittered and resized predictions, duplicates, strays, all
/// scores, two classes.
fn random_images(seed: u64, count: usize) -> Vec<CocoImage> {
    let mut r = Lcg(seed);
    (0..count)
        .map(|_| {
            let mut img = CocoImage::default();
            for _ in 0..(r.next() * 8.0) as usize {
                let c = usize::from(r.next() < 0.4);
                let s = 5.0 + r.next() * 120.0;
                let b = [
                    r.next() * 500.0,
                    r.next() * 400.0,
                    s,
                    s * (0.7 + 0.6 * r.next()),
                ];
                img.gts.push(gt(c, b));
                for _ in 0..(r.next() * 3.0) as usize {
                    let k = 0.5 + r.next();
                    let j = s * 0.4 * (r.next() - 0.5);
                    let db = [b[0] + j, b[1] - j, b[2] * k, b[3] * k];
                    let dc = if r.next() < 0.9 { c } else { 1 - c };
                    img.dts.push(dt(dc, db, r.next()));
                }
            }
            for _ in 0..(r.next() * 4.0) as usize {
                let b = [r.next() * 600.0, r.next() * 450.0, 30.0, 30.0];
                img.dts.push(dt(usize::from(r.next() < 0.5), b, r.next()));
            }
            img
        })
        .collect()
}

/// With `n` large the unmatched list is exactly `Explain`'s `unmatched_confident`, and the
/// missed list is the labels minus the matches, on random-ish inputs and a small max-dets
/// (predictions past the cut count as unmatched in both).
#[test]
fn unmatched_count_agrees_with_explain() {
    for (seed, max_dets) in [
        (1, [1, 10, 100]),
        (2, [1, 10, 100]),
        (3, [1, 2, 3]),
        (4, [1, 1, 1]),
    ] {
        let images = random_images(seed, 30);
        let params = CocoParams {
            max_dets,
            ..CocoParams::default()
        };
        let ex = Explain::compute(&images, 2, &params);
        let w = sheet::worst(&images, 2, &params, usize::MAX);
        assert!(ex.unmatched_confident > 5, "seed {seed}: weak test case");
        assert_eq!(w.unmatched.len(), ex.unmatched_confident, "seed {seed}");
        assert_eq!(w.unmatched_total, ex.unmatched_confident, "seed {seed}");
        let labels: usize = images.iter().map(|i| i.gts.len()).sum();
        assert_eq!(w.missed.len(), labels - ex.matched30, "seed {seed}");
        assert!(w.unmatched.windows(2).all(|p| score(&p[0]) >= score(&p[1])));
        let area = |e: &WorstEntry| e.bbox[2] * e.bbox[3];
        assert!(w.missed.windows(2).all(|p| area(&p[0]) >= area(&p[1])));
    }
}

/// `Evaluator::worst` is the selection over its images in `add_image` order, and agrees
/// with its summary.
#[test]
fn evaluator_worst_uses_add_image_order() {
    let mut ev = Evaluator::new(vec!["orange".into()]);
    let d = |b: [f32; 4], score| Detection {
        bbox: b,
        score,
        class: 0,
    };
    let g = |b: [f32; 4]| GroundTruth { bbox: b, class: 0 };
    ev.add_image(
        &[d([0.0, 0.0, 10.0, 10.0], 0.9)],
        &[g([0.0, 0.0, 10.0, 10.0])],
    );
    ev.add_image(
        &[d([50.0, 50.0, 80.0, 90.0], 0.6)],
        &[g([0.0, 0.0, 40.0, 40.0])],
    );
    let w = ev.worst(10);
    assert_eq!(w.unmatched.len(), 1);
    assert_eq!(w.unmatched[0].image, 1);
    assert_eq!(w.unmatched[0].bbox, [50.0, 50.0, 30.0, 40.0]);
    assert_eq!(w.missed.len(), 1);
    assert_eq!(
        (w.missed[0].image, w.missed[0].bbox),
        (1, [0.0, 0.0, 40.0, 40.0])
    );
    assert_eq!(w.unmatched_total, ev.summary().explain.unmatched_confident);
}

// ---- rendering ----

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-sheet-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A 640x480 gradient: no pixel is one of the outline colours (red channel < 200, blue 100).
fn photo() -> RgbImage {
    RgbImage::from_fn(640, 480, |x, y| {
        Rgb([(x % 200) as u8, (y % 200) as u8, 100])
    })
}

fn count(img: &RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

fn entry(image: usize, bbox: [f64; 4], kind: WorstKind) -> WorstEntry {
    WorstEntry {
        image,
        index: 0,
        category: 0,
        bbox,
        kind,
    }
}

fn names() -> Vec<String> {
    vec!["orange".into()]
}

/// One unmatched and two missed entries: the 8-column grid with one row per section, both
/// outline colours and the nearest prediction's, and one image load per image.
#[test]
fn sheet_has_the_grid_size_and_outline_colours() {
    let w = Worst {
        unmatched: vec![entry(
            0,
            [100.0, 100.0, 60.0, 50.0],
            WorstKind::Unmatched { score: 0.9 },
        )],
        missed: vec![
            entry(
                1,
                [300.0, 200.0, 80.0, 80.0],
                WorstKind::Missed {
                    best_iou: 0.2,
                    best_box: Some([320.0, 210.0, 30.0, 30.0]),
                },
            ),
            entry(
                0,
                [10.0, 10.0, 40.0, 40.0],
                WorstKind::Missed {
                    best_iou: 0.0,
                    best_box: None,
                },
            ),
        ],
        unmatched_total: 1,
        missed_total: 2,
    };
    let dir = temp_dir("grid");
    let path = dir.join("contact_sheet.png");
    let calls = RefCell::new(HashMap::<usize, usize>::new());
    let mut load = |i: usize| {
        *calls.borrow_mut().entry(i).or_default() += 1;
        Some(photo())
    };
    let drawn = sheet::write_contact_sheet(&path, &w, &mut load, &names()).unwrap();
    assert_eq!(drawn, 3);
    assert_eq!(*calls.borrow(), HashMap::from([(0, 1), (1, 1)]));
    let png = image::open(&path).unwrap().to_rgb8();
    // 8 + 8 * (160 + 8) wide; title 40, per section a 44 header and a 160 + 34 + 8 row, 8 below.
    assert_eq!(png.dimensions(), (1352, 40 + 44 + 202 + 44 + 202 + 8));
    assert_eq!(png.dimensions(), sheet::sheet_size(&w));
    assert!(
        count(&png, UNMATCHED_COLOR) > 200,
        "{}",
        count(&png, UNMATCHED_COLOR)
    );
    assert!(
        count(&png, MISSED_COLOR) > 400,
        "{}",
        count(&png, MISSED_COLOR)
    );
    assert!(
        count(&png, NEAREST_COLOR) > 50,
        "{}",
        count(&png, NEAREST_COLOR)
    );
    // Text was drawn: dark pixels in the title band (the photo has none: blue is 100).
    let dark = (0..1352)
        .flat_map(|x| (0..40).map(move |y| (x, y)))
        .filter(|&(x, y)| png.get_pixel(x, y).0.iter().all(|&c| c < 80))
        .count();
    assert!(dark > 100, "{dark}");
    // Written atomically: no temp file is left beside it.
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert_eq!(files.len(), 1);
}

/// A callback with no image leaves grey cells and does not fail; the grid is unchanged.
#[test]
fn unavailable_images_are_skipped() {
    let w = worst(&random_images(5, 10), 2, 6);
    assert!(!w.unmatched.is_empty() && !w.missed.is_empty());
    let path = temp_dir("none").join("contact_sheet.png");
    let drawn = sheet::write_contact_sheet(&path, &w, &mut |_| None, &names()).unwrap();
    assert_eq!(drawn, 0);
    let png = image::open(&path).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), sheet::sheet_size(&w));
    assert_eq!(count(&png, UNMATCHED_COLOR), 0);
    // Only odd images load: the cells of the others are grey, the rest drawn.
    let odd = |i: usize| i % 2 == 1;
    let want = w
        .unmatched
        .iter()
        .chain(&w.missed)
        .filter(|e| odd(e.image))
        .count();
    let mut load = |i: usize| odd(i).then(photo);
    let drawn = sheet::write_contact_sheet(&path, &w, &mut load, &names()).unwrap();
    assert_eq!(drawn, want);
}

/// Nothing to show: a small PNG that says so, and the callback is never called.
#[test]
fn empty_worst_writes_the_nothing_sheet() {
    let path = temp_dir("empty").join("contact_sheet.png");
    let mut load = |_: usize| -> Option<RgbImage> { panic!("no image is needed") };
    let drawn = sheet::write_contact_sheet(&path, &Worst::default(), &mut load, &[]).unwrap();
    assert_eq!(drawn, 0);
    let png = image::open(&path).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), NOTHING_SIZE);
    assert!(
        png.pixels().any(|p| p.0.iter().all(|&c| c < 80)),
        "no text drawn"
    );
}

/// Boxes partly or wholly outside the image, zero-size, inverted, NaN, huge, on a tiny
/// image, and a class with no name: no panic; the ones with a part inside are drawn.
#[test]
fn odd_boxes_do_not_panic() {
    let u = |image, b| entry(image, b, WorstKind::Unmatched { score: 0.5 });
    let mut far = u(0, [10.0, 10.0, 5.0, 5.0]);
    far.category = 7;
    let w = Worst {
        unmatched: vec![
            u(0, [-30.0, -30.0, 60.0, 60.0]),
            u(0, [600.0, 450.0, 100.0, 100.0]),
            u(0, [700.0, 10.0, 20.0, 20.0]),
            u(0, [50.0, 50.0, 0.0, 0.0]),
            u(0, [50.0, 50.0, -10.0, -10.0]),
            u(0, [f64::NAN, 50.0, 10.0, 10.0]),
            u(0, [-1e300, -1e300, 1e301, 1e301]),
            u(1, [0.0, 0.0, 3.0, 3.0]),
            far,
        ],
        missed: vec![entry(
            1,
            [1.0, 1.0, 1.0, 1.0],
            WorstKind::Missed {
                best_iou: 0.1,
                best_box: Some([f64::INFINITY, 0.0, 1.0, 1.0]),
            },
        )],
        unmatched_total: 9,
        missed_total: 1,
    };
    let path = temp_dir("odd").join("contact_sheet.png");
    let mut load = |i: usize| {
        Some(if i == 0 {
            photo()
        } else {
            RgbImage::from_pixel(2, 2, Rgb([0, 200, 0]))
        })
    };
    let drawn = sheet::write_contact_sheet(&path, &w, &mut load, &names()).unwrap();
    // All but the one wholly outside and the NaN one.
    assert_eq!(drawn, 8);
    let png = image::open(&path).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), sheet::sheet_size(&w));
    assert!(count(&png, UNMATCHED_COLOR) > 0);
}

/// At most `MAX_PER_SECTION` cells per section, whatever the selection holds.
#[test]
fn sections_are_cut() {
    let e = entry(
        0,
        [10.0, 10.0, 20.0, 20.0],
        WorstKind::Unmatched { score: 0.5 },
    );
    let w = Worst {
        unmatched: vec![e; 200],
        unmatched_total: 200,
        ..Worst::default()
    };
    let path = temp_dir("cut").join("contact_sheet.png");
    let mut load = |_: usize| Some(RgbImage::from_pixel(64, 64, Rgb([0, 90, 0])));
    let drawn = sheet::write_contact_sheet(&path, &w, &mut load, &names()).unwrap();
    assert_eq!(drawn, sheet::MAX_PER_SECTION);
    let png = image::open(&path).unwrap();
    assert!(png.height() < 8 * (CELL + 60) + 200, "{}", png.height());
}

/// A path that cannot be written gives a typed error naming it, not a panic.
#[test]
fn unwritable_path_is_a_typed_error() {
    let dir = temp_dir("unwritable");
    let target = dir.join("contact_sheet.png");
    std::fs::create_dir_all(&target).unwrap();
    let err =
        sheet::write_contact_sheet(&target, &Worst::default(), &mut |_| None, &[]).unwrap_err();
    assert!(matches!(err, MetricsError::Fs(_)), "{err:?}");
    assert!(err.to_string().contains("contact_sheet.png"), "{err}");
}
