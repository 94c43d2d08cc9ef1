//! The trial loop end to end on the test scene: every failure mode reported, the perfect
//! world picking everything, realistic errors lowering the rates.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::test_scene::test_scene;
use super::*;
use citrus_robot::config::{Robot, RobotConfig};
use citrus_robot::localization::DepthImage;
use citrus_robot::perception::GroundTruthDetector;

fn robot(cfg: RobotConfig) -> Robot {
    cfg.build().unwrap()
}

/// No calibration, joint, box or grip errors; occluded fruit missed with this chance.
fn error_free(miss_rate_occluded: f64) -> RobotConfig {
    let mut cfg = RobotConfig::default();
    let s = &mut cfg.simulation;
    (
        s.joint_noise_rad,
        s.joint_offset_rad,
        s.hand_eye_rot_error_deg,
        s.hand_eye_trans_error_mm,
    ) = (0.0, 0.0, 0.0, 0.0);
    (s.miss_rate, s.miss_rate_occluded, s.box_jitter_px) = (0.0, miss_rate_occluded, 0.0);
    (s.slip_probability, s.stem_cut_failure, s.off_centre_slip) = (0.0, 0.0, 0.0);
    cfg
}

/// Fruit in front of the default camera (0.62 m up, looking along base +X) at
/// camera-frame (X right, Y down, Z forward), mm.
fn reachable_scene(seed: u64) -> Vec<([f64; 3], f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..4)
        .map(|i| {
            let x = -150.0 + 100.0 * i as f64 + rng.random_range(-20.0..20.0);
            (
                [
                    x,
                    rng.random_range(-150.0..100.0),
                    rng.random_range(620.0..760.0),
                ],
                rng.random_range(28.0..38.0),
            )
        })
        .collect()
}

#[test]
fn perfect_world_picks_every_reachable_fruit() {
    let r = robot(error_free(0.0));
    let k = r.intrinsics;
    let mut det = GroundTruthDetector::new(&r.cfg.simulation, 1);
    let opts = TrialOptions {
        seed: 1,
        n_fruits: 12,
        max_scenes: 10,
    };
    let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
        Ok(test_scene(&k, &reachable_scene(i as u64 + 10), &[], s))
    })
    .unwrap();
    assert_eq!(rep.n_fruits, 12);
    assert_eq!(
        rep.outcomes["picked"],
        12,
        "{}\n{}",
        rep.summary(),
        serde_json::to_string(&rep.fruits).unwrap()
    );
    assert_eq!(rep.picking_success_rate, 1.0);
    assert_eq!(rep.positioning_success_rate, 1.0);
    // Localization from the noisy depth map is within a few percent.
    let l = &rep.localization;
    assert!(
        l.mape_pct.z < 4.0 && l.mape_pct.x < 4.0 && l.mape_pct.y < 6.0,
        "{l:?}"
    );
    assert!(rep.fps > 0.0 && rep.robot_time_s > 0.0);
}

#[test]
fn each_failure_mode_is_reported() {
    let r = robot(error_free(1.0));
    let k = r.intrinsics;
    let spheres = vec![
        ([-150.0, -50.0, 600.0], 33.0), // picked
        ([0.0, -60.0, 1400.0], 35.0),   // out of reach
        ([150.0, -50.0, 600.0], 22.0),  // 44 mm: out of the claw's range
        ([20.0, 120.0, 560.0], 34.0),   // mostly behind a leaf: not detected
    ];
    // Leaf covering most of the fourth fruit.
    let uv = k.project([20.0, 120.0, 560.0]).unwrap();
    let leaf = [uv[0] - 45.0, uv[1] - 45.0, uv[0] + 8.0, uv[1] + 45.0];
    let mut det = GroundTruthDetector::new(&r.cfg.simulation, 1);
    let opts = TrialOptions {
        seed: 3,
        n_fruits: 4,
        max_scenes: 1,
    };
    let rep = run_trial(&r, &opts, &mut det, &mut |_, s| {
        Ok(test_scene(&k, &spheres, &[leaf], s))
    })
    .unwrap();
    let o: Vec<FruitOutcome> = rep.fruits.iter().map(|f| f.outcome).collect();
    assert_eq!(
        o,
        vec![
            FruitOutcome::Picked,
            FruitOutcome::Unreachable,
            FruitOutcome::GraspFailed,
            FruitOutcome::NotDetected
        ],
        "{}",
        serde_json::to_string_pretty(&rep.fruits).unwrap()
    );
    assert!(
        rep.fruits[2].positioned,
        "the small fruit was enveloped, then rejected by diameter"
    );
    assert!(
        rep.fruits[2]
            .reason
            .as_deref()
            .unwrap()
            .contains("outside the claw")
    );
}

#[test]
fn holes_make_fruit_unlocalizable() {
    let r = robot(RobotConfig::default());
    let k = r.intrinsics;
    let mut det = GroundTruthDetector::new(
        &RobotConfig {
            simulation: Default::default(),
            ..r.cfg.clone()
        }
        .simulation,
        1,
    );
    det.miss_rate = 0.0;
    let opts = TrialOptions {
        seed: 4,
        n_fruits: 1,
        max_scenes: 1,
    };
    let rep = run_trial(&r, &opts, &mut det, &mut |_, s| {
        let mut f = test_scene(&k, &[([0.0, 0.0, 600.0], 33.0)], &[], s);
        f.depth =
            DepthImage::new(k.width, k.height, vec![0; (k.width * k.height) as usize]).unwrap();
        Ok(f)
    })
    .unwrap();
    assert_eq!(rep.fruits[0].outcome, FruitOutcome::Unlocalizable);
    assert!(rep.fruits[0].estimated_centre_mm.is_none());
}

#[test]
fn realistic_errors_lower_the_rates_and_the_report_serializes() {
    let r = robot(RobotConfig::default());
    let k = r.intrinsics;
    for seed in [1, 2] {
        // A leaf strip hides part of some fruit, so occlusion misses happen too.
        let mut det = GroundTruthDetector::new(&r.cfg.simulation, seed);
        let opts = TrialOptions {
            seed,
            n_fruits: 60,
            max_scenes: 30,
        };
        let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
            let sc = reachable_scene(100 * seed + i as u64);
            Ok(test_scene(&k, &sc, &[[300.0, 0.0, 340.0, 480.0]], s))
        })
        .unwrap();
        eprintln!("{}", rep.summary());
        assert_eq!(rep.n_fruits, 60);
        let p = rep.picking_success_rate;
        assert!(p < 1.0 && p > 0.5, "{}", rep.summary());
    }
    let mut det = GroundTruthDetector::new(&r.cfg.simulation, 2);
    let opts = TrialOptions {
        seed: 5,
        n_fruits: 40,
        max_scenes: 20,
    };
    let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
        Ok(test_scene(&k, &reachable_scene(i as u64), &[], s))
    })
    .unwrap();
    assert_eq!(rep.n_fruits, 40);
    assert!(rep.picking_success_rate <= rep.positioning_success_rate);
    assert!(rep.picking_success_rate > 0.5, "{}", rep.summary());
    let total: usize = rep.outcomes.values().sum();
    assert_eq!(total, 40);
    let json = serde_json::to_value(&rep).unwrap();
    for key in [
        "positioning_success_rate",
        "picking_success_rate",
        "localization",
        "fruits",
        "fps",
    ] {
        assert!(json.get(key).is_some(), "{key}");
    }
    assert_eq!(
        json["localization"]["mape_pct"]["z"].as_f64(),
        Some(rep.localization.mape_pct.z)
    );
    assert_eq!(json["fruits"].as_array().unwrap().len(), 40);
    assert_eq!(json["outcomes"]["picked"], rep.outcomes["picked"]);
    let picking = format!("{:>11.2}%", 100.0 * rep.picking_success_rate);
    assert!(rep.summary().contains(&picking), "{}", rep.summary());
}

/// A detector that boxes every fruit twice (the second box a pixel off): each fruit is
/// picked once, its second box skipped by the pick memory as a fruit already picked, and no
/// attempt goes to a picked fruit.
#[test]
fn a_second_box_on_a_picked_fruit_is_not_attempted() {
    struct Twice(GroundTruthDetector);
    impl FruitDetector for Twice {
        fn name(&self) -> String {
            "twice".into()
        }
        fn detect(
            &mut self,
            frame: &Frame,
        ) -> Result<Vec<FruitBox>, citrus_robot::perception::DetectError> {
            let once = self.0.detect(frame)?;
            let again = once.iter().map(|b| FruitBox {
                bbox: b.bbox.map(|v| v + 1.0),
                score: b.score * 0.9,
            });
            Ok(once.iter().copied().chain(again).collect())
        }
    }
    let r = robot(error_free(0.0));
    let k = r.intrinsics;
    let mut det = Twice(GroundTruthDetector::new(&r.cfg.simulation, 1));
    let opts = TrialOptions {
        seed: 1,
        n_fruits: 12,
        max_scenes: 10,
    };
    let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
        Ok(test_scene(&k, &reachable_scene(i as u64 + 10), &[], s))
    })
    .unwrap();
    assert_eq!(rep.outcomes["picked"], 12, "{}", rep.summary());
    assert_eq!(
        (rep.attempts, rep.skipped_as_picked, rep.double_attempts),
        (12, 12, 0)
    );
    assert_eq!(rep.false_positives, 12);
}
