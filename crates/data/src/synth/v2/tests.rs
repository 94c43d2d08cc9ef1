//! Tests of the v2 orchard as a whole (small sensors and sparse crowns, so they stay fast in
//! debug builds).

use super::*;
use crate::config::DataConfig;
use crate::dataset::{CacheMode, LoadOptions};

/// Small and quick: 320x240 sensor, 96 px crops, sparse crowns.
fn small() -> SynthV2Options {
    SynthV2Options {
        panoramas: 1,
        crops: 3,
        seed: 11,
        panorama_sizes: vec![(320, 240)],
        crop_size: 96,
        crops_per_scene: 2,
        val_fraction: 0.5,
        scene: SceneV2Config {
            max_leaves_per_tree: 2500,
            distance_m: (1.0, 2.0),
            ..Default::default()
        },
        ..Default::default()
    }
}

fn bad(f: impl Fn(&mut SynthV2Options)) -> BoundsError {
    let mut o = SynthV2Options::default();
    f(&mut o);
    o.validate().unwrap_err()
}

#[test]
fn options_refuse_out_of_range_values_naming_the_field() {
    SynthV2Options::default().validate().unwrap();
    small().validate().unwrap();
    let e = bad(|o| o.crops_per_scene = 0);
    assert!(matches!(e, BoundsError::OutOfRange { .. }), "{e:?}");
    assert_eq!(e.to_string(), "crops_per_scene = 0 is outside 1..=256");
    let e = bad(|o| o.scene.fov_deg = (80.0, 30.0));
    assert_eq!(
        e.to_string(),
        "scene.fov_deg: min 80 must not exceed max 30"
    );
    let e = bad(|o| o.camera.noise = (1.0, f64::NAN));
    assert!(matches!(e, BoundsError::NotFinite { .. }), "{e:?}");
    assert!(e.to_string().starts_with("camera.noise = NaN"), "{e}");
    let e = bad(|o| o.panorama_sizes = vec![(100_000, 3024)]);
    assert!(
        e.to_string().contains("panorama_sizes.width = 100000"),
        "{e}"
    );
    let e = bad(|o| o.panorama_sizes = vec![(600, 400)]);
    assert!(
        e.to_string().contains("must fit in every sensor (600x400)"),
        "{e}"
    );
    let e = bad(|o| {
        o.panoramas = 0;
        o.crops = 0;
    });
    assert!(e.to_string().starts_with("panoramas:"), "{e}");
    let e = bad(|o| o.scene.drone_probability = 0.9);
    assert!(
        e.to_string()
            .contains("drone_probability + alley_probability"),
        "{e}"
    );
    let e = bad(|o| o.camera.jpeg_quality = (0, 50));
    assert!(e.to_string().contains("camera.jpeg_quality = 0"), "{e}");
    let e = bad(|o| o.labels.min_visible = 1.5);
    assert!(e.to_string().contains("labels.min_visible = 1.5"), "{e}");
    // A misspelt setting in an options file is refused, not ignored.
    let e = serde_json::from_str::<SynthV2Options>(r#"{"scene": {"fov": 3}}"#).unwrap_err();
    assert!(e.to_string().contains("unknown field `fov`"), "{e}");
    let o: SynthV2Options = serde_json::from_str(r#"{"labels": {"extent": "whole"}}"#).unwrap();
    assert_eq!(o.labels.extent, BoxExtent::Whole);
    let e = serde_json::from_str::<SynthV2Options>(r#"{"labels": {"extent": "all"}}"#).unwrap_err();
    assert!(e.to_string().contains("unknown variant `all`"), "{e}");
    // generate refuses them too, before writing anything.
    let d = crate::testutil::tmpdir("v2-refuse");
    let mut o = small();
    o.crop_size = 1000;
    let err = generate(&d.join("x"), &o).unwrap_err();
    let text = crate::error::chain_text(&err);
    assert!(text.contains("crop_size"), "{text}");
    assert!(!d.join("x").exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn boxes_bound_exactly_the_visible_fruit_pixels() {
    let o = small();
    let (mut labelled, mut hidden, mut grew) = (0, 0, 0);
    for seed in [1u64, 2, 3] {
        let lay = scene_layout(&o, seed);
        let v = render(&o, &lay, &lay.camera, seed);
        let (w, h) = (v.rgb.width() as usize, v.rgb.height() as usize);
        assert_eq!((w, h), (320, 240));
        let mut boxes = vec![[f32::MAX, f32::MAX, f32::MIN, f32::MIN]; v.fruits.len()];
        let mut count = vec![0usize; v.fruits.len()];
        let mut rgb = [0.0f64; 3];
        for (i, &id) in v.ids.iter().enumerate() {
            if id < 0 {
                continue;
            }
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let b = &mut boxes[id as usize];
            *b = [
                b[0].min(x),
                b[1].min(y),
                b[2].max(x + 1.0),
                b[3].max(y + 1.0),
            ];
            count[id as usize] += 1;
            let p = v.rgb.get_pixel((i % w) as u32, (i / w) as u32).0;
            for c in 0..3 {
                rgb[c] += p[c] as f64;
            }
        }
        for (k, f) in v.fruits.iter().enumerate() {
            assert!((0.0..=1.0).contains(&f.visible_fraction), "{f:?}");
            assert!((0.0..=1.0).contains(&f.in_image_fraction), "{f:?}");
            assert!(f.visible_fraction <= f.in_image_fraction + 1e-9, "{f:?}");
            match (f.bbox, f.whole_bbox) {
                (Some(b), Some(wb)) => {
                    assert_eq!(b, boxes[k], "fruit {k}");
                    assert!(b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= w as f32 && b[3] <= h as f32);
                    assert!(count[k] > 0);
                    // The whole fruit's box holds its visible pixels and stays in the image.
                    assert!(
                        wb[0] <= b[0] && wb[1] <= b[1] && wb[2] >= b[2] && wb[3] >= b[3],
                        "fruit {k}: whole {wb:?} visible {b:?}"
                    );
                    assert!(wb[0] >= 0.0 && wb[1] >= 0.0 && wb[2] <= w as f32 && wb[3] <= h as f32);
                    let area = (wb[2] - wb[0]) * (wb[3] - wb[1]);
                    if f.visible_fraction < 0.5 * f.in_image_fraction {
                        hidden += 1;
                        // Half hidden: its box grows beyond the visible part.
                        grew += usize::from(area > (b[2] - b[0]) * (b[3] - b[1]));
                    }
                }
                (None, None) => assert_eq!(count[k], 0),
                other => panic!("fruit {k}: visible and whole boxes disagree: {other:?}"),
            }
            if f.labelled {
                labelled += 1;
                let b = f.bbox.unwrap();
                assert!(b[2] - b[0] >= 10.0 && b[3] - b[1] >= 10.0, "{f:?}");
                assert!(f.in_image_fraction >= 0.4, "{f:?}");
            }
            // The truth's 3D centre is in front of the camera, citrus sized.
            assert!(
                f.center_mm[2] > 0.0 && (20.0..60.0).contains(&f.radius_mm),
                "{f:?}"
            );
        }
        // Fruit pixels are orange to green: more red than blue on average.
        assert!(rgb[0] > rgb[2] * 1.3, "{rgb:?}");
        for extent in [BoxExtent::Visible, BoxExtent::Whole] {
            assert_eq!(
                super::write::view_labels(&v, extent).len(),
                v.fruits.iter().filter(|f| f.labelled).count()
            );
        }
    }
    assert!(
        labelled >= 3,
        "only {labelled} labelled fruit in three scenes"
    );
    // Most half-hidden fruit show a box that misses some of the fruit.
    assert!(hidden >= 3 && grew * 2 > hidden, "{grew} of {hidden} grew");
}

#[test]
fn a_crop_is_a_window_of_its_panorama() {
    let o = small();
    let lay = scene_layout(&o, 5);
    let full = render(&o, &lay, &lay.camera, 5);
    // A window around the first fruit seen, so the comparison covers fruit pixels.
    let b = full
        .fruits
        .iter()
        .find_map(|f| f.bbox)
        .expect("a visible fruit");
    let cx = (((b[0] + b[2]) / 2.0) as u32).clamp(48, 320 - 48);
    let cy = (((b[1] + b[3]) / 2.0) as u32).clamp(48, 240 - 48);
    let win = [cx - 48, cy - 48, 96, 96];
    let crop = render(&o, &lay, &lay.camera.with_window(win), 5);
    let centre = |v: &View, id: i32| (id >= 0).then(|| v.fruits[id as usize].center_mm);
    let mut fruit_px = 0;
    for y in 0..96usize {
        for x in 0..96usize {
            let i_full = (y + win[1] as usize) * 320 + x + win[0] as usize;
            let a = centre(&full, full.ids[i_full]);
            let b = centre(&crop, crop.ids[y * 96 + x]);
            assert_eq!(a, b, "pixel ({x}, {y})");
            fruit_px += a.is_some() as usize;
            assert_eq!(full.depth[i_full], crop.depth[y * 96 + x]);
        }
    }
    // Boxes of the crop lie inside it, and fruit it cuts mostly away are not labelled.
    for f in &crop.fruits {
        let b = f.bbox.unwrap_or([0.0; 4]);
        assert!(b[2] <= 96.0 && b[3] <= 96.0);
        assert!(
            !f.labelled || f.in_image_fraction >= o.labels.min_in_image,
            "{f:?}"
        );
    }
    assert!(fruit_px > 0);
}

#[test]
fn same_seed_same_bytes_and_the_dataset_loads() {
    let d = crate::testutil::tmpdir("v2-synth");
    let o = small();
    let s = generate(&d.join("a"), &o).unwrap();
    assert_eq!((s.panoramas, s.crops), (1, 3));
    // Crops split by scene: two scenes of two and one crops, half of the scenes in val.
    assert_eq!((s.train, s.val, s.test), (2, 1, 0));
    assert!(s.labelled > 0 && s.labelled <= s.fruits, "{s:?}");
    generate(&d.join("b"), &o).unwrap();
    let names = [
        "images/pano_000000.jpg",
        "images/crop_000000.jpg",
        "images/crop_000002.jpg",
        "labels/crop_000001.txt",
        "labels/pano_000000.txt",
        "truth/crop_000002.json",
        "truth/pano_000000.json",
        "train.txt",
        "val.txt",
        "data.yaml",
        "panoramas.yaml",
    ];
    for f in names {
        let (a, b) = (d.join("a").join(f), d.join("b").join(f));
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{f}"
        );
    }
    let other = generate(
        &d.join("c"),
        &SynthV2Options {
            seed: 12,
            ..o.clone()
        },
    )
    .unwrap();
    assert!(other.fruits > 0);
    assert_ne!(
        std::fs::read(d.join("a/images/pano_000000.jpg")).unwrap(),
        std::fs::read(d.join("c/images/pano_000000.jpg")).unwrap()
    );
    let cfg = DataConfig::from_yaml(&s.yaml).unwrap();
    assert_eq!(cfg.class_names, vec!["orange"]);
    let lo = LoadOptions {
        cache: CacheMode::Off,
        full_decode: true,
        ..Default::default()
    };
    let mut boxes = 0;
    for split in ["train", "val"] {
        let (ds, r) = cfg.split_with(split, &lo).unwrap();
        assert!(r.is_clean() && r.issues.is_empty(), "{r}");
        for smp in &ds.samples {
            assert_eq!((smp.width, smp.height), (96, 96));
        }
        boxes += ds.num_boxes();
    }
    let pano = DataConfig::from_yaml(s.panorama_yaml.as_ref().unwrap()).unwrap();
    let (ds, r) = pano.split_with("test", &lo).unwrap();
    assert!(r.is_clean(), "{r}");
    assert_eq!((ds.samples[0].width, ds.samples[0].height), (320, 240));
    let t: TruthV2 =
        serde_json::from_str(&std::fs::read_to_string(d.join("a/truth/crop_000000.json")).unwrap())
            .unwrap();
    assert_eq!(t.sensor, [320, 240]);
    assert_eq!(t.intrinsics.width, 96);
    assert_eq!(
        t.fruits.iter().filter(|f| f.labelled).count(),
        std::fs::read_to_string(d.join("a/labels/crop_000000.txt"))
            .unwrap()
            .lines()
            .count()
    );
    assert_eq!(boxes + ds.num_boxes(), s.labelled);
    let _ = std::fs::remove_dir_all(&d);
}

/// A digest of an image's bytes (splitmix64 chained over 8-byte words).
fn digest(bytes: &[u8]) -> u64 {
    bytes.chunks(8).fold(bytes.len() as u64, |h, c| {
        let mut w = [0u8; 8];
        w[..c.len()].copy_from_slice(c);
        citrus_core::hash::splitmix64(h ^ u64::from_le_bytes(w))
    })
}

#[test]
fn v2_images_stay_what_they_were() {
    // v3's additions are off by default and draw from streams of their own, so v2's images
    // did not change with them (checked when they landed: 80 crops of datasets/synth-v2-whole
    // regenerated byte for byte); this digest keeps it so.
    let o = small();
    let lay = scene_layout(&o, 5);
    let v = render(&o, &lay, &lay.camera, 5);
    assert_eq!(digest(v.rgb.as_raw()), V2_DIGEST);
}

const V2_DIGEST: u64 = 4164430125326861244;

#[test]
fn v3_windfalls_are_drawn_but_never_labelled() {
    let mut o = small();
    o.scene.fallen_fruit = (25, 25);
    let mut plain = o.clone();
    plain.scene.fallen_fruit = (0, 0);
    let mut seen = 0;
    for seed in 0..3 {
        let lay = scene_layout(&o, seed);
        let with = render(&o, &lay, &lay.camera, seed);
        let without = render(&plain, &lay, &lay.camera, seed);
        let hanging: Vec<_> = with.fruits.iter().filter(|f| !f.on_ground).collect();
        // The hanging fruit are the same fruit, in the same order, with or without them.
        assert_eq!(hanging.len(), without.fruits.len(), "seed {seed}");
        for (a, b) in hanging.iter().zip(&without.fruits) {
            assert_eq!((a.center_mm, a.radius_mm), (b.center_mm, b.radius_mm));
        }
        for f in with.fruits.iter().filter(|f| f.on_ground) {
            assert!(!f.labelled, "seed {seed}: a windfall labelled: {f:?}");
            seen += f.bbox.is_some() as usize;
        }
    }
    assert!(seen > 0, "no windfall visible in three scenes");
}

#[test]
fn backlight_moves_only_the_sun_and_puts_it_ahead() {
    let mut o = SynthV2Options::default();
    o.scene.backlight_probability = 1.0;
    let mut ahead = 0;
    for seed in 0..30 {
        let plain = scene_layout(&SynthV2Options::default(), seed);
        let mut lit = scene_layout(&o, seed);
        if lit.view != ViewKind::Drone && !lit.sun.overcast {
            // The sun within the frame's width (plus a margin) of the view direction.
            let c = lit.camera.dir_to_cam(lit.sun.dir);
            assert!(c[2] > 0.4, "seed {seed}: sun at {c:?} in the camera frame");
            ahead += 1;
        } else {
            assert_eq!(lit.sun, plain.sun, "seed {seed}");
        }
        lit.sun = plain.sun;
        assert_eq!(lit, plain, "seed {seed}: more than the sun moved");
    }
    assert!(ahead > 10, "{ahead}");
}

#[test]
fn glare_is_brightest_towards_the_sun_and_absent_behind() {
    let mut o = small();
    o.scene.backlight_probability = 1.0;
    let lay = (0..50)
        .map(|s| scene_layout(&o, s))
        .find(|l| l.view != ViewKind::Drone && !l.sun.overcast)
        .expect("a backlit scene");
    let cam = lay.camera;
    let (w, h) = cam.size();
    let mut fr = render::Frame::new(w, h);
    camera::glare(&mut fr, &cam, &lay, 1.0);
    let luma = |i: usize| fr.rgb[i].iter().sum::<f32>();
    // The pixel whose ray is nearest the sun against the one farthest from it.
    let angle = |i: usize| {
        let d = scene::norm(cam.ray((i % w) as f32 + 0.5, (i / w) as f32 + 0.5));
        scene::dot(d, lay.sun.dir)
    };
    let near = (0..w * h)
        .max_by(|&a, &b| angle(a).total_cmp(&angle(b)))
        .unwrap();
    let far = (0..w * h)
        .min_by(|&a, &b| angle(a).total_cmp(&angle(b)))
        .unwrap();
    assert!(luma(far) > 0.0, "no veil");
    assert!(
        luma(near) > 2.0 * luma(far),
        "{} vs {}",
        luma(near),
        luma(far)
    );
    // The sun behind the camera: no glare at all.
    let mut back = lay.clone();
    back.sun.dir = [-lay.sun.dir[0], lay.sun.dir[1], -lay.sun.dir[2]];
    if cam.dir_to_cam(back.sun.dir)[2] <= 0.0 {
        let mut fr = render::Frame::new(w, h);
        camera::glare(&mut fr, &cam, &back, 1.0);
        assert!(fr.rgb.iter().all(|p| *p == [0.0; 3]));
    }
}

#[test]
fn v3_options_are_v2_with_the_additions_on() {
    let v3 = SynthV2Options::v3();
    v3.validate().unwrap();
    assert_eq!(v3.generation(), "v3");
    assert_eq!(SynthV2Options::default().generation(), "v2");
    assert_eq!(v3.labels.extent, BoxExtent::Whole);
    let mut back = v3.clone();
    back.scene.fallen_fruit = (0, 0);
    back.scene.backlight_probability = 0.0;
    back.camera.glare = (0.0, 0.0);
    back.labels.extent = BoxExtent::Visible;
    assert_eq!(back, SynthV2Options::default());
    let e = bad(|o| o.scene.fallen_fruit = (5, 2));
    assert!(e.to_string().starts_with("scene.fallen_fruit"), "{e}");
    let e = bad(|o| o.camera.glare = (0.0, 9.0));
    assert!(e.to_string().contains("camera.glare"), "{e}");
}

#[test]
fn pale_leaves_change_leaf_colours_only() {
    use crate::augment::fruit_colour::rgb_to_hsv;
    let mut o = small();
    o.scene.pale_leaf_fraction = 1.0;
    o.validate().unwrap();
    let plain = small();
    let yellow_green = |v: &View| {
        v.rgb
            .pixels()
            .zip(&v.ids)
            .filter(|(p, id)| {
                let (h, s, val) = rgb_to_hsv(p[0], p[1], p[2]);
                **id < 0 && (45.0..75.0).contains(&h) && s > 0.35 && val > 0.45
            })
            .count()
    };
    for seed in [5, 6] {
        let lay = scene_layout(&o, seed);
        let pale = render(&o, &lay, &lay.camera, seed);
        let base = render(&plain, &lay, &lay.camera, seed);
        // The same scene: every fruit, its box and what hides it are unchanged.
        assert_eq!(pale.fruits, base.fruits, "seed {seed}");
        assert_eq!(pale.ids, base.ids, "seed {seed}");
        // Only the leaves' colour moved, toward the light yellow-green of unripe fruit.
        let (a, b) = (yellow_green(&pale), yellow_green(&base));
        assert!(
            a > 2 * b + 50,
            "seed {seed}: {a} yellow-green leaf pixels vs {b}"
        );
    }
    let e = bad(|o| o.scene.pale_leaf_fraction = 1.5);
    assert!(e.to_string().starts_with("scene.pale_leaf_fraction"), "{e}");
}
