//! Hostile input to the robot's CLI (`deploy`): tiny configs written here, each case
//! asserting the exit code (0 ok, 1 runtime, 2 usage) and the words of the message. Before
//! the robot config had one validation pass these panicked (exit 101), ran out of memory
//! (134) or ran on garbage (0).

use std::path::PathBuf;
use std::process::Command;

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn deploy(args: &[&str]) -> Run {
    let out = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(args)
        // The CLI prints one line whatever RUST_BACKTRACE says.
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    Run {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// These arguments are a usage error (exit 2) with exactly this one-line message.
fn usage(args: &[&str], msg: &str) {
    let r = deploy(args);
    assert_eq!(r.code, Some(2), "{args:?}: {}", r.stderr);
    assert_eq!(r.stderr, format!("error: {msg}\n"), "{args:?}");
}

/// Writes `text` as a robot config in this test's own folder.
fn config(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("citrus-hostile-robot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

/// `simulate` with this config must refuse it: exit 2, one `error:` line naming the file
/// and saying `words`, no backtrace.
fn refused(name: &str, text: &str, words: &str) {
    let p = config(name, text);
    let r = deploy(&[
        "--robot-config",
        p.to_str().unwrap(),
        "simulate",
        "--fruits",
        "5",
    ]);
    assert_eq!(r.code, Some(2), "{name}: {}", r.stderr);
    let line = format!("error: robot config {}: {words}\n", p.display());
    assert_eq!(r.stderr, line, "{name}");
    assert!(r.stdout.is_empty(), "{name}: {}", r.stdout);
}

#[test]
fn infinite_scene_distance_is_refused_not_a_panic() {
    refused(
        "dist_inf",
        "[simulation]\nscene_distance_mm = [550.0, inf]\n",
        "simulation.scene_distance_mm[1] = inf is not a finite number",
    );
    refused(
        "dist_order",
        "[simulation]\nscene_distance_mm = [900.0, 600.0]\n",
        "simulation.scene_distance_mm: [900, 600] must be an increasing range",
    );
}

#[test]
fn size_like_values_have_upper_bounds() {
    refused(
        "window",
        "[localization]\nwindow_half = 100000000\n",
        "localization.window_half = 100000000 is outside 0..=64",
    );
    refused(
        "fruit_count",
        "[simulation]\nscene_fruit_count = [100000, 100000]\n",
        "simulation.scene_fruit_count[0] = 100000 is outside 1..=200",
    );
    refused(
        "min_valid",
        "[localization]\nwindow_half = 1\nmin_valid_pixels = 10\n",
        "localization.min_valid_pixels = 10 is outside 1..=9",
    );
}

#[test]
fn nan_hand_eye_is_refused() {
    refused(
        "he_translation",
        "[hand_eye]\ntranslation_m = [nan, 0.0, 0.62]\n",
        "hand_eye.translation_m[0] = NaN is not a finite number",
    );
    refused(
        "he_rpy",
        "[hand_eye]\nrpy_deg = [-90.0, nan, -90.0]\n",
        "hand_eye.rpy_deg[1] = NaN is not a finite number",
    );
    refused(
        "he_error",
        "[simulation]\nhand_eye_rot_error_deg = nan\n",
        "simulation.hand_eye_rot_error_deg = NaN is not a finite number",
    );
}

#[test]
fn depth_range_and_principal_point_must_make_sense() {
    refused(
        "depth_order",
        "[localization]\nmin_depth_mm = 3000.0\nmax_depth_mm = 150.0\n",
        "localization.min_depth_mm: must be below localization.max_depth_mm (3000 >= 150)",
    );
    refused(
        "cx_far",
        "[camera.intrinsics]\nwidth = 640\nheight = 480\nfx = 613.2\nfy = 612.9\ncx = 50000.0\ncy = 242.8\n",
        "camera.intrinsics.cx = 50000 is outside 0..=640",
    );
    refused(
        "fx_negative",
        "[camera.intrinsics]\nwidth = 640\nheight = 480\nfx = -613.2\nfy = 612.9\ncx = 320.0\ncy = 240.0\n",
        "camera.intrinsics.fx = -613.2 is outside 1..=1000000",
    );
}

#[test]
fn arm_and_claw_values_are_bounded() {
    refused(
        "velocity",
        "[arm]\nvelocity_scale = 1.5\n",
        "arm.velocity_scale = 1.5 is outside 0..=1",
    );
    refused(
        "home",
        "[arm]\nhome_joints = [0.0, 0.0, 4.0, 0.0, 1.57, 0.0]\n",
        "arm.home_joints[2] = 4 is outside -3.04..=3.04",
    );
    refused(
        "claw_increment",
        "[claw]\nclose_increment_mm = 0.0\n",
        "claw.close_increment_mm: must be above 0, got 0",
    );
    refused(
        "basket",
        "[basket]\nposition_m = [1.9, 0.0, 0.5]\n",
        "basket pose (basket.position_m, basket.rpy_deg): pose unreachable: no IK solution for flange at (1.900, 0.000, 0.500) m",
    );
}

#[test]
fn a_partial_localization_section_takes_the_defaults() {
    // Every key of the robot config is optional (configs/robot.toml says so); a lone
    // [localization] key used to fail with "missing field `window_half`".
    let p = config("partial", "[localization]\nmin_depth_mm = 200.0\n");
    let r = deploy(&[
        "--robot-config",
        p.to_str().unwrap(),
        "simulate",
        "--fruits",
        "2",
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("2 target fruit"), "{}", r.stdout);
}

#[test]
fn broken_or_missing_config_files() {
    let p = config("syntax", "[simulation\nmiss_rate = 0.1\n");
    let r = deploy(&["--robot-config", p.to_str().unwrap(), "simulate"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.starts_with(&format!(
            "error: cannot parse robot config {}: ",
            p.display()
        )),
        "{}",
        r.stderr
    );
    let r = deploy(&["--robot-config", "/nonexistent/robot.toml", "simulate"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(
        r.stderr,
        "error: --robot-config /nonexistent/robot.toml: no such file\n"
    );
    let p = config(
        "intrinsics_file",
        "[camera]\nintrinsics_file = \"missing-k.toml\"\n",
    );
    let r = deploy(&["--robot-config", p.to_str().unwrap(), "simulate"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.starts_with("error: camera.intrinsics_file ")
            && r.stderr.contains("missing-k.toml"),
        "{}",
        r.stderr
    );
}

#[test]
fn handeye_pose_count_is_bounded() {
    usage(
        &["handeye", "--poses", "100000000"],
        "--poses = 100000000 is outside 3..=500",
    );
    usage(
        &["handeye", "--poses", "2"],
        "--poses = 2 is outside 3..=500",
    );
    usage(
        &["handeye", "--rot-noise-deg", "NaN"],
        "--rot-noise-deg = NaN is not a finite number",
    );
    // clap refuses what is not a count at all.
    let r = deploy(&["handeye", "--poses", "1e8"]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("invalid value '1e8' for '--poses"),
        "{}",
        r.stderr
    );
}

#[test]
fn simulate_counts_are_bounded_and_short_runs_are_loud() {
    // Refused before anything runs (it used to print a report of 0.00 % over nothing).
    usage(
        &["simulate", "--max-scenes", "0"],
        "--max-scenes = 0 is outside 1..=100000",
    );
    // It used to stop at 1000 scenes without a word.
    usage(
        &["simulate", "--fruits", "1000000000"],
        "--fruits = 1000000000 is outside 1..=100000",
    );
    usage(
        &["simulate", "--fruits", "0"],
        "--fruits = 0 is outside 1..=100000",
    );
    // Fewer fruit than asked for within the scene limit: the report, and a warning saying so.
    let r = deploy(&["simulate", "--fruits", "1000", "--max-scenes", "2"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains(", 2 scenes, "), "{}", r.stdout);
    assert!(
        r.stderr.contains("warning: only ")
            && r.stderr.contains("of the 1000 target fruit asked for (--fruits) were seen in 2 scenes (--max-scenes 2)"),
        "{}",
        r.stderr
    );
}

#[test]
fn a_trial_without_target_fruit_says_no_data_and_fails() {
    // Tiny far fruit that are never fully visible: no target in any scene.
    let p = config(
        "no_targets",
        "[simulation]\nmin_visible_fraction = 1.0\nscene_distance_mm = [9000.0, 10000.0]\nscene_fruit_count = [1, 1]\n",
    );
    let r = deploy(&[
        "--robot-config",
        p.to_str().unwrap(),
        "simulate",
        "--fruits",
        "5",
        "--max-scenes",
        "2",
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stdout.contains("2 scenes, 0 target fruit"),
        "{}",
        r.stdout
    );
    assert!(!r.stdout.contains("0.00%"), "{}", r.stdout);
    assert_eq!(r.stdout.matches("no data").count(), 5, "{}", r.stdout);
    assert!(
        r.stderr
            .ends_with("error: no target fruit in 2 scenes: the trial has nothing to report\n"),
        "{}",
        r.stderr
    );
}

#[test]
fn kinematics_flags_must_be_finite() {
    usage(
        &["fk", "--joints", "nan", "0", "0", "0", "0", "0"],
        "--joints values must be finite numbers, got NaN",
    );
    usage(
        &["ik", "--pose", "0.4", "0", "inf", "0", "1.57", "0"],
        "--pose values must be finite numbers, got inf",
    );
    // Out of reach is the answer, not a usage error: exit 1.
    let r = deploy(&["ik", "--pose", "1.5", "0", "0.5", "0", "1.57", "0"]);
    assert_eq!(r.code, Some(1));
    assert!(r.stderr.contains("not reachable"), "{}", r.stderr);
}

/// Paths that are not regular files are refused before they are opened (a FIFO would block
/// an open), and `--json` never lands on an input: each case exits at once, naming the path.
#[test]
fn fifos_folders_and_outputs_over_inputs_are_refused() {
    let dir = std::env::temp_dir().join(format!("citrus-hostile-paths-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("rec.db3");
    let _ = std::fs::remove_file(&fifo);
    if !Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        citrus_core::skip_test("fifo paths", "mkfifo is not available");
        return;
    }
    let fifo_s = fifo.to_str().unwrap();
    let fifo_words = format!("{fifo_s} is a device, FIFO or socket, not a regular file");
    let rec = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/realsense/orchard.db3");
    let cfg = config("plain", "");
    let cfg_s = cfg.to_str().unwrap();
    let cases: Vec<(Vec<&str>, i32, String)> = vec![
        (vec!["camera", "--camera", fifo_s], 1, fifo_words.clone()),
        (
            vec!["run", "--camera", fifo_s, "--dry-run"],
            1,
            fifo_words.clone(),
        ),
        (
            vec![
                "run",
                "--camera",
                rec,
                "--camera-truth",
                fifo_s,
                "--dry-run",
            ],
            1,
            fifo_words.clone(),
        ),
        (
            vec!["--robot-config", fifo_s, "simulate", "--fruits", "5"],
            1,
            fifo_words.clone(),
        ),
        (
            vec!["camera", "--camera", rec, "--json", rec],
            2,
            "refusing to overwrite it".to_string(),
        ),
        (
            vec![
                "--robot-config",
                cfg_s,
                "simulate",
                "--fruits",
                "5",
                "--json",
                cfg_s,
            ],
            2,
            "refusing to overwrite it".to_string(),
        ),
        (
            vec!["camera", "--camera", rec, "--json", "/dev/null"],
            2,
            "refusing to replace it with a file".to_string(),
        ),
    ];
    for (args, code, words) in &cases {
        let r = deploy(args);
        assert_eq!(r.code, Some(*code), "{args:?}: {}", r.stderr);
        assert!(r.stderr.contains(words.as_str()), "{args:?}: {}", r.stderr);
        assert!(!r.stderr.contains("panicked"), "{args:?}: {}", r.stderr);
    }
}

/// Hostile input II: `aubo-sim --log-frames` equal to `--robot-config` appended every frame
/// (the login token too) to the config, a FIFO blocked before the server listened, and
/// `/dev/full` dropped every frame without a word. Each is now a usage error at once.
#[test]
fn the_frame_log_is_guarded_before_the_simulator_listens() {
    let cfg = config("log_frames", "");
    let cfg_s = cfg.to_str().unwrap();
    let sim = |log: &str| {
        let args = [
            "--robot-config",
            cfg_s,
            "aubo-sim",
            "--listen",
            "127.0.0.1:0",
        ];
        let mut a = args.to_vec();
        a.extend(["--log-frames", log]);
        deploy(&a)
    };
    let r = sim(cfg_s);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(
        r.stderr,
        format!(
            "error: --log-frames: cannot log frames to {cfg_s}: it is the input {cfg_s}: \
             refusing to append frames to it\n"
        )
    );
    assert_eq!(std::fs::read_to_string(&cfg).unwrap(), "");
    let dir = cfg.with_file_name("logdir");
    std::fs::create_dir_all(&dir).unwrap();
    let r = sim(dir.to_str().unwrap());
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr
            .ends_with("logdir: it is a folder, not a regular file\n"),
        "{}",
        r.stderr
    );
    #[cfg(target_os = "linux")]
    {
        let r = sim("/dev/full");
        assert_eq!(r.code, Some(2), "{}", r.stderr);
        assert!(
            r.stderr
                .contains("/dev/full: it is a device, FIFO or socket, not a regular file"),
            "{}",
            r.stderr
        );
        let fifo = cfg.with_file_name("frames.fifo");
        let _ = std::fs::remove_file(&fifo);
        if Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success())
        {
            let r = sim(fifo.to_str().unwrap());
            assert_eq!(r.code, Some(2), "{}", r.stderr);
            assert!(
                r.stderr.contains("frames.fifo: it is a device, FIFO"),
                "{}",
                r.stderr
            );
        }
    }
}
