//! Augmentation: [`AugmentConfig`] (settings), [`transforms`] (single transforms carrying an
//! image and its boxes), [`Augmenter`] (the training pipeline, mosaic and mixup included).

pub mod config;
pub mod fruit_colour;
pub mod pipeline;
pub mod transforms;

pub use config::{AugmentConfig, AugmentError};
pub use pipeline::{Augmenter, mixup};
pub use transforms::{AugSample, BoxFilter, PixBox, Transform};

#[cfg(test)]
mod tests {
    use super::transforms::*;
    use super::*;
    use crate::testutil::{assert_tight, is_red, red_bbox};
    use image::{Rgb, RgbImage};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const RED: Rgb<u8> = Rgb([250, 10, 10]);

    /// Grey noise-free image with a red square; its box.
    fn square_sample(w: u32, h: u32, sq: [u32; 4]) -> AugSample {
        let mut img = RgbImage::from_pixel(w, h, Rgb([90, 120, 90]));
        for y in sq[1]..sq[3] {
            for x in sq[0]..sq[2] {
                img.put_pixel(x, y, RED);
            }
        }
        AugSample {
            image: img,
            boxes: vec![PixBox {
                class: 0,
                b: [sq[0] as f32, sq[1] as f32, sq[2] as f32, sq[3] as f32],
            }],
        }
    }

    fn boxes_inside(s: &AugSample) {
        let (w, h) = (s.image.width() as f32, s.image.height() as f32);
        for b in &s.boxes {
            assert!(
                b.b[0] >= 0.0
                    && b.b[1] >= 0.0
                    && b.b[2] <= w
                    && b.b[3] <= h
                    && b.b[0] < b.b[2]
                    && b.b[1] < b.b[3],
                "{b:?} in {w}x{h}"
            );
        }
    }

    /// Every red pixel lies inside some box (within `tol`).
    fn red_covered(s: &AugSample, tol: f32) {
        for (x, y, p) in s.image.enumerate_pixels() {
            if is_red(&p.0) {
                let (x, y) = (x as f32 + 0.5, y as f32 + 0.5);
                assert!(
                    s.boxes.iter().any(|b| x >= b.b[0] - tol
                        && x <= b.b[2] + tol
                        && y >= b.b[1] - tol
                        && y <= b.b[3] + tol),
                    "red pixel ({x}, {y}) outside every box {:?}",
                    s.boxes
                );
            }
        }
    }

    fn permissive() -> BoxFilter {
        BoxFilter {
            min_visible: 0.0,
            min_px: 0.0,
            max_aspect: f32::INFINITY,
        }
    }

    /// Runs `t` on a square for many seeds; the red square stays in its (single) box, and
    /// when `tight` (the square stays inside the image) the box fits it.
    fn check_transform(t: &dyn Transform, w: u32, h: u32, sq: [u32; 4], tol: f32, tight: bool) {
        let mut moved = 0;
        for seed in 0..24 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let s0 = square_sample(w, h, sq);
            let s = t.apply(s0.clone(), &mut rng);
            boxes_inside(&s);
            red_covered(&s, tol);
            if let Some(red) = red_bbox(&s.image) {
                assert_eq!(s.boxes.len(), 1, "seed {seed}");
                if tight {
                    assert_tight(red, s.boxes[0].b, tol);
                }
            }
            if s.boxes != s0.boxes {
                moved += 1;
            }
        }
        assert!(moved > 0, "the transform never did anything");
    }

    #[test]
    fn flips_keep_square_in_box() {
        check_transform(&FlipLR { p: 0.5 }, 120, 80, [10, 20, 40, 50], 0.01, true);
        check_transform(&FlipUD { p: 0.5 }, 120, 80, [10, 20, 40, 50], 0.01, true);
    }

    #[test]
    fn rotation_keeps_square_in_box() {
        let t = Rotation {
            p: 1.0,
            degrees: 40.0,
            pad: 114,
            filter: BoxFilter::default(),
        };
        check_transform(&t, 200, 160, [80, 60, 120, 100], 2.5, true);
        // Near a corner: the box is clipped to the image or dropped, never outside.
        let t = Rotation {
            p: 1.0,
            degrees: 40.0,
            pad: 114,
            filter: permissive(),
        };
        check_transform(&t, 200, 160, [0, 0, 30, 30], 2.5, false);
    }

    #[test]
    fn crop_keeps_square_in_box() {
        let t = Crop {
            p: 1.0,
            min_scale: 0.5,
            pad: 114,
            filter: permissive(),
        };
        check_transform(&t, 200, 160, [70, 50, 110, 90], 2.5, true);
        check_transform(&t, 200, 160, [0, 120, 40, 160], 2.5, true);
    }

    #[test]
    fn affine_keeps_square_in_box() {
        let t = RandomAffine {
            degrees: 20.0,
            translate: 0.1,
            scale: 0.5,
            shear: 5.0,
            out_w: 160,
            out_h: 160,
            pad: 114,
            filter: permissive(),
        };
        check_transform(&t, 160, 160, [60, 60, 100, 100], 2.0, true);
        // From a 2x canvas (the mosaic case) to the training size.
        let t = RandomAffine {
            degrees: 0.0,
            translate: 0.1,
            scale: 0.3,
            shear: 0.0,
            out_w: 160,
            out_h: 160,
            pad: 114,
            filter: permissive(),
        };
        check_transform(&t, 320, 320, [140, 150, 180, 200], 2.0, true);
    }

    #[test]
    fn letterbox_transform_keeps_square_in_box() {
        check_transform(
            &Compose(vec![
                Box::new(LetterboxTransform { size: 96, pad: 114 }),
                Box::new(FlipLR { p: 0.5 }),
            ]),
            200,
            100,
            [20, 30, 60, 70],
            1.5,
            true,
        );
    }

    #[test]
    fn photometric_transforms_leave_boxes_and_change_pixels() {
        let s0 = square_sample(64, 64, [10, 10, 30, 30]);
        for t in [
            Box::new(HsvJitter {
                h: 0.015,
                s: 0.7,
                v: 0.4,
            }) as Box<dyn Transform>,
            Box::new(Brightness { p: 1.0, delta: 0.3 }),
            Box::new(Contrast { p: 1.0, delta: 0.5 }),
        ] {
            let mut changed = false;
            for seed in 0..8 {
                let s = t.apply(s0.clone(), &mut ChaCha8Rng::seed_from_u64(seed));
                assert_eq!(s.boxes, s0.boxes);
                changed |= s.image != s0.image;
            }
            assert!(changed);
        }
    }

    /// Four different images with a red square each, loadable at long side `imgsz`.
    fn square_source(imgsz: u32) -> impl Fn(usize) -> AugSample {
        move |i| {
            let (w, h) = [
                (imgsz, imgsz),
                (imgsz, imgsz * 3 / 4),
                (imgsz * 2 / 3, imgsz),
                (imgsz, imgsz / 2),
            ][i % 4];
            let x = [5, 40, 20, 60][i % 4];
            let y = 5 + x / 8;
            square_sample(
                w,
                h,
                [
                    x,
                    y,
                    x + 30 + (i as u32 % 3) * 7,
                    y + 25 + (i as u32 % 2) * 9,
                ],
            )
        }
    }

    #[test]
    fn mosaic_and_full_pipeline_keep_squares_in_boxes() {
        let imgsz = 160;
        let load = square_source(imgsz);
        // Photometric steps off so that red stays red; every geometric step on.
        let cfg = AugmentConfig {
            hsv_h: 0.0,
            hsv_s: 0.0,
            hsv_v: 0.0,
            brightness_p: 0.0,
            contrast_p: 0.0,
            degrees: 10.0,
            rotation_p: 0.5,
            crop_p: 0.5,
            flipud: 0.5,
            copy_paste: 0.5,
            ..AugmentConfig::default()
        };
        let aug = Augmenter::new(cfg, imgsz).with_filter(permissive());
        let mut total = 0;
        for seed in 0..30 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let m = aug.mosaic4([0, 1, 2, 3], &load, &mut rng);
            assert_eq!(m.image.dimensions(), (2 * imgsz, 2 * imgsz));
            boxes_inside(&m);
            red_covered(&m, 0.01);
            let s = aug.train(seed as usize % 4, 4, &load, &mut rng);
            assert_eq!(s.image.dimensions(), (imgsz, imgsz));
            boxes_inside(&s);
            red_covered(&s, 2.5);
            total += s.boxes.len();
        }
        assert!(total > 30, "boxes survive: {total}");
    }

    #[test]
    fn fused_photometric_equals_the_chained_transforms() {
        let img = RgbImage::from_fn(64, 48, |x, y| {
            Rgb([(x * 4) as u8, (y * 5) as u8, ((x + y) * 2) as u8])
        });
        let cfg = AugmentConfig {
            brightness_p: 0.5,
            contrast_p: 0.5,
            ..AugmentConfig::default()
        };
        let aug = Augmenter::new(cfg.clone(), 64);
        let chain = Compose(vec![
            Box::new(HsvJitter {
                h: cfg.hsv_h,
                s: cfg.hsv_s,
                v: cfg.hsv_v,
            }),
            Box::new(Brightness {
                p: cfg.brightness_p,
                delta: cfg.brightness,
            }),
            Box::new(Contrast {
                p: cfg.contrast_p,
                delta: cfg.contrast,
            }),
        ]);
        for seed in 0..16 {
            let mut fused = img.clone();
            aug.photometric_for_test(&mut fused, &mut ChaCha8Rng::seed_from_u64(seed));
            let chained = chain.apply(
                AugSample {
                    image: img.clone(),
                    boxes: vec![],
                },
                &mut ChaCha8Rng::seed_from_u64(seed),
            );
            assert_eq!(fused, chained.image, "seed {seed}");
        }
    }

    #[test]
    fn mixup_keeps_both_box_sets() {
        let a = square_sample(50, 50, [0, 0, 10, 10]);
        let b = square_sample(50, 50, [20, 20, 30, 30]);
        let m = mixup(a.clone(), b, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(m.boxes.len(), 2);
        let p = m.image.get_pixel(5, 5).0[0] as f32;
        assert!(p > 140.0 && p < 200.0, "blended: {p}");
    }

    #[test]
    fn same_seed_same_sample() {
        let load = square_source(128);
        let cfg = AugmentConfig {
            mixup: 0.5,
            ..AugmentConfig::default()
        };
        let aug = Augmenter::new(cfg, 128);
        let run = |seed| aug.train(1, 4, &load, &mut ChaCha8Rng::seed_from_u64(seed));
        assert_eq!(run(7), run(7));
        assert_ne!(run(7).image, run(8).image);
    }
}
