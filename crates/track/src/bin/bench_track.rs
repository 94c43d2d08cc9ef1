//! `bench_track`: the tracker's time per frame at about 100 fruit per frame.
//!
//! A synthetic row: fruit at fixed places along a strip, a camera panning past them at 4
//! px/frame, so fruit enter on one side and leave on the other; each frame's detections are
//! the visible fruit's boxes with 1.5 px of jitter, 5 % missed, 10 % at a low score (behind a
//! leaf) and 2 false positives. Only `Tracker::update` is timed, once with 2D boxes and once
//! with each fruit's 3D position (metres) as well.
//!
//! ```sh
//! cargo run --release -p citrus-track --bin bench_track -- [--frames 1000] [--fruit 100] [--seed 0]
//! ```

use std::process::ExitCode;
use std::time::Instant;

use citrus_track::{Det, Tracker, TrackerConfig};

struct Rng(u64);
impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
}

const VIEW_W: f64 = 1280.0;
const VIEW_H: f64 = 720.0;
const SPEED: f64 = 4.0;
/// Pixels per metre at the fruit's distance, for the 3D positions.
const PX_PER_M: f64 = 1000.0;

struct Fruit {
    x: f64,
    y: f64,
    size: f64,
    depth: f64,
}

fn frames_of(frames: usize, fruit_per_view: usize, seed: u64) -> (Vec<Vec<Det>>, usize) {
    let mut rng = Rng(seed);
    let world_w = VIEW_W + SPEED * frames as f64;
    let n = (fruit_per_view as f64 * world_w / VIEW_W).round() as usize;
    let fruit: Vec<Fruit> = (0..n)
        .map(|_| Fruit {
            x: rng.range(0.0, world_w),
            y: rng.range(0.0, VIEW_H - 60.0),
            size: rng.range(20.0, 60.0),
            depth: rng.range(0.8, 1.2),
        })
        .collect();
    let mut out = Vec::with_capacity(frames);
    for f in 0..frames {
        let cam = SPEED * f as f64;
        let mut dets = Vec::new();
        for fr in &fruit {
            let x = fr.x - cam;
            if x < 0.0 || x + fr.size > VIEW_W {
                continue;
            }
            let r = rng.f64();
            if r < 0.05 {
                continue;
            }
            let score = if r < 0.15 {
                rng.range(0.12, 0.24)
            } else {
                rng.range(0.4, 0.95)
            };
            let j = |rng: &mut Rng| rng.range(-1.5, 1.5);
            let b = [
                x + j(&mut rng),
                fr.y + j(&mut rng),
                x + fr.size + j(&mut rng),
                fr.y + fr.size + j(&mut rng),
            ];
            dets.push(Det {
                bbox: b.map(|v| v as f32),
                score: score as f32,
                class: 0,
                pos: Some([
                    fr.x / PX_PER_M + rng.range(-0.005, 0.005),
                    fr.y / PX_PER_M + rng.range(-0.005, 0.005),
                    fr.depth + rng.range(-0.01, 0.01),
                ]),
            });
        }
        for _ in 0..2 {
            let (x, y, s) = (
                rng.range(0.0, VIEW_W - 40.0),
                rng.range(0.0, VIEW_H - 40.0),
                rng.range(20.0, 40.0),
            );
            dets.push(Det {
                bbox: [x as f32, y as f32, (x + s) as f32, (y + s) as f32],
                score: rng.range(0.3, 0.6) as f32,
                class: 0,
                pos: Some([
                    rng.range(0.0, 5.0),
                    rng.range(0.0, 1.0),
                    rng.range(0.5, 2.0),
                ]),
            });
        }
        out.push(dets);
    }
    // Wholly in view in some frame: the camera's left edge runs over 0..=last.
    let last = SPEED * (frames - 1) as f64;
    let seen = fruit
        .iter()
        .filter(|fr| fr.x <= last + VIEW_W - fr.size)
        .count();
    (out, seen)
}

/// Mean and 99th percentile ms per frame, tracks of 5+ frames, tracks output per frame.
fn run(frames: &[Vec<Det>], three_d: bool) -> (f64, f64, usize, usize) {
    let mut tracker = Tracker::new(TrackerConfig::default()).expect("default config is valid");
    let mut times = Vec::with_capacity(frames.len());
    let mut outputs = 0usize;
    let mut stripped = Vec::new();
    for dets in frames {
        let input: &[Det] = if three_d {
            dets
        } else {
            stripped.clear();
            stripped.extend(dets.iter().map(|d| Det { pos: None, ..*d }));
            &stripped
        };
        let t0 = Instant::now();
        let out = tracker.update(input);
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        outputs += out.len();
        times.push(dt);
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    times.sort_by(f64::total_cmp);
    let p99 = times[(times.len() * 99 / 100).min(times.len() - 1)];
    (mean, p99, tracker.count(5), outputs / frames.len())
}

fn arg(args: &[String], name: &str, default: u64) -> Result<u64, String> {
    match args.iter().position(|a| a == name) {
        None => Ok(default),
        Some(i) => args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| format!("{name} takes a whole number")),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let parsed = (|| {
        for a in args.iter().step_by(2) {
            if !["--frames", "--fruit", "--seed"].contains(&a.as_str()) {
                return Err(format!("unknown argument {a}"));
            }
        }
        Ok((
            arg(&args, "--frames", 1000)?,
            arg(&args, "--fruit", 100)?,
            arg(&args, "--seed", 0)?,
        ))
    })();
    let (frames, fruit, seed) = match parsed {
        Ok(v) if v.0 > 0 && v.0 <= 1_000_000 && v.1 <= 100_000 => v,
        Ok(_) => {
            eprintln!("bench_track: --frames must be 1..=1000000 and --fruit at most 100000");
            return ExitCode::from(2);
        }
        Err(e) => {
            eprintln!("bench_track: {e}\nusage: bench_track [--frames N] [--fruit N] [--seed S]");
            return ExitCode::from(2);
        }
    };
    let (data, seen) = frames_of(frames as usize, fruit as usize, seed);
    let dets: usize = data.iter().map(Vec::len).sum();
    println!(
        "{frames} frames, {:.1} detections per frame, {seen} fruit pass the view",
        dets as f64 / frames as f64
    );
    for three_d in [false, true] {
        let (mean, p99, counted, per_frame) = run(&data, three_d);
        println!(
            "{}: {mean:.3} ms/frame mean, {p99:.3} ms at the 99th percentile; {per_frame} tracks output per frame, {counted} tracks of 5+ frames",
            if three_d { "3D" } else { "2D" }
        );
    }
    ExitCode::SUCCESS
}
