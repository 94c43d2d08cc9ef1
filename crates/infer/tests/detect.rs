//! Detection end to end: the panorama mode on a large synthetic image with a pixel-reading
//! fake detector (boxes cut by tile borders come back as one exact box each) and the real
//! predictor in tiles.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use citrus_infer::merge::{MatchMetric, MergeConfig, Postprocess};
use citrus_infer::tiling::{TileConfig, detect_tiled, tiles};
use citrus_infer::{PredictConfig, Predictor};
use citrus_model::{Detection, Detector, ModelConfig};
use image::{Rgb, RgbImage};

/// A fake detector that reads the pixels: every non-black colour is one fruit, its box the
/// bounding box of that colour's pixels in the image it is given (so a fruit cut by the tile
/// border gives the visible part), scored higher the more of it is visible.
fn colour_boxes(img: &RgbImage) -> Result<Vec<Detection>> {
    let mut boxes: BTreeMap<[u8; 3], [u32; 4]> = BTreeMap::new();
    for (x, y, p) in img.enumerate_pixels() {
        if p.0 == [0, 0, 0] {
            continue;
        }
        let b = boxes.entry(p.0).or_insert([x, y, x, y]);
        *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
    }
    Ok(boxes
        .values()
        .map(|b| {
            let bbox = [
                b[0] as f32,
                b[1] as f32,
                (b[2] + 1) as f32,
                (b[3] + 1) as f32,
            ];
            let area = (bbox[2] - bbox[0]) * (bbox[3] - bbox[1]);
            Detection {
                bbox,
                score: area / (area + 1000.0),
                class: 0,
            }
        })
        .collect())
}

/// 2000x1500 black image with coloured fruit rectangles; tiles of 640, overlap 0.2 start at
/// x 0, 512, 1024, 1360 and y 0, 512, 860.
fn scene() -> (RgbImage, Vec<[f32; 4]>) {
    let fruits: Vec<[u32; 4]> = vec![
        [100, 100, 160, 170],     // inside tile (0, 0) only
        [610, 200, 680, 260],     // across x = 640 (end of the first column of tiles)
        [500, 480, 560, 540],     // across both x = 512 and y = 512: seen by four tiles
        [450, 900, 700, 1000],    // wider than the overlap: no tile holds it whole
        [1100, 1130, 1180, 1200], // across y = 1152 and in the last row
        [1950, 1440, 2000, 1500], // in the corner, flush with both borders
        [1300, 600, 1420, 640],   // across x = 1360 (start of the last column)
    ];
    let mut img = RgbImage::new(2000, 1500);
    for (k, f) in fruits.iter().enumerate() {
        let c = Rgb([40 + 30 * k as u8, 200 - 20 * k as u8, 90 + k as u8]);
        for y in f[1]..f[3] {
            for x in f[0]..f[2] {
                img.put_pixel(x, y, c);
            }
        }
    }
    let truth = fruits.iter().map(|f| f.map(|v| v as f32)).collect();
    (img, truth)
}

fn assert_one_exact_box_each(found: &[Detection], truth: &[[f32; 4]], what: &str) {
    assert_eq!(found.len(), truth.len(), "{what}: {found:?}");
    for t in truth {
        let n = found.iter().filter(|d| d.bbox == *t).count();
        assert_eq!(
            n, 1,
            "{what}: fruit {t:?} found {n} times exactly in {found:?}"
        );
    }
}

#[test]
fn fruit_cut_by_tile_borders_come_back_as_one_exact_box() {
    let (img, truth) = scene();
    let grid = tiles(2000, 1500, 640, 0.2);
    assert_eq!(grid.len(), 4 * 3);
    for cut_aware in [false, true] {
        for postprocess in [Postprocess::GreedyNmm, Postprocess::Nmm] {
            let cfg = TileConfig {
                merge: MergeConfig {
                    postprocess,
                    metric: MatchMetric::Ios,
                    cut_aware,
                    ..MergeConfig::default()
                },
                ..TileConfig::new(640, 0.2)
            };
            let what = format!("{postprocess:?}, cut-aware {cut_aware}");
            let mut det = colour_boxes;
            let r = detect_tiled(&mut det, &img, &cfg).unwrap();
            assert_eq!(r.tiles, 12);
            // Before merging, the cut fruit are seen several times.
            assert!(r.raw.len() > truth.len() + 5, "{}", r.raw.len());
            assert!(r.cut.iter().any(|&c| c) && r.cut.iter().any(|&c| !c));
            assert_one_exact_box_each(&r.detections, &truth, &what);
            // The full pass sees every fruit whole too; still one box each.
            let full = TileConfig {
                full_pass: true,
                batch: 5,
                ..cfg
            };
            let r = detect_tiled(&mut det, &img, &full).unwrap();
            assert_one_exact_box_each(&r.detections, &truth, &format!("{what}, full pass"));
            // A second scale (tiles of 320) sees each fruit again; still one box each.
            let two = TileConfig { scales: 2, ..full };
            let r = detect_tiled(&mut det, &img, &two).unwrap();
            assert_eq!(r.tiles, 12 + tiles(2000, 1500, 320, 0.2).len());
            assert_one_exact_box_each(&r.detections, &truth, &format!("{what}, two scales"));
        }
    }
    // Without merging the overlaps give duplicates; NMS keeps one box per fruit, but a
    // part where no tile holds the fruit whole.
    let nms = TileConfig {
        merge: MergeConfig {
            postprocess: Postprocess::Nms,
            ..MergeConfig::default()
        },
        ..TileConfig::new(640, 0.2)
    };
    let r = detect_tiled(&mut colour_boxes, &img, &nms).unwrap();
    assert_eq!(r.detections.len(), truth.len(), "{:?}", r.detections);
    assert!(!r.detections.iter().any(|d| d.bbox == truth[3]));
}

fn tiny_model() -> Detector {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
    )
    .unwrap();
    Detector::new(&ModelConfig::from_toml(&text).unwrap(), &Default::default())
}

/// The real predictor in tiles: boxes within the image, each tile one forward pass.
#[test]
fn predictor_in_tiles_keeps_boxes_inside_the_image() {
    let pc = PredictConfig {
        imgsz: 64,
        conf: 0.0,
        iou: 0.45,
        max_det: 20,
        augment: false,
    };
    let mut p = Predictor::new(tiny_model(), pc, Default::default()).unwrap();
    let img = RgbImage::from_fn(200, 150, |x, y| Rgb([(x % 256) as u8, (y % 256) as u8, 60]));
    let cfg = TileConfig {
        batch: 4,
        full_pass: true,
        ..TileConfig::new(64, 0.25)
    };
    let r = detect_tiled(&mut p, &img, &cfg).unwrap();
    // x starts 0, 48, 96, 136; y 0, 48, 86: 12 tiles, plus the full pass.
    assert_eq!(r.tiles, 12);
    assert_eq!(p.timings().images, 13);
    assert!(!r.detections.is_empty());
    for d in &r.raw {
        let b = d.bbox;
        assert!(
            b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= 200.0 && b[3] <= 150.0,
            "{b:?}"
        );
    }
}
