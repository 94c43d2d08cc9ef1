//! Timing and peak-memory measurement of one benchmark row, in the child process that runs it.

use std::time::Instant;

/// How many timed repetitions, after how many warm-ups.
#[derive(Debug, Clone, Copy)]
pub struct Plan {
    pub warmup: usize,
    /// At most this many timed runs.
    pub reps: usize,
    /// At least this many timed runs, whatever the time budget says.
    pub min_reps: usize,
    /// Time budget of the timed runs, in seconds: a slow row gets fewer repetitions.
    pub budget_s: f64,
}

/// Seconds of each timed run, in order, and the CPU time they took on all threads together.
#[derive(Debug, Clone)]
pub struct RowTimes {
    pub seconds: Vec<f64>,
    /// Process CPU seconds (user + system, all threads) over `cpu_runs` runs, when the
    /// kernel reports it.
    pub cpu_seconds: Option<f64>,
    /// Runs the CPU time was summed over: the timed runs, plus extra ones for fast rows so the
    /// sum spans at least [`CPU_SPAN_S`] (15 runs of a 0.2 ms row are 3 ms of CPU: too short
    /// a span to mean anything beside the process's background threads).
    pub cpu_runs: usize,
}

impl RowTimes {
    pub fn median(&self) -> f64 {
        let mut v = self.seconds.clone();
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    }

    pub fn min(&self) -> f64 {
        self.seconds.iter().copied().fold(f64::INFINITY, f64::min)
    }

    /// CPU seconds per run.
    pub fn cpu_per_run(&self) -> Option<f64> {
        self.cpu_seconds.map(|c| c / self.cpu_runs.max(1) as f64)
    }
}

/// Wall time the CPU-time sum spans at least (extra untimed runs of a fast row fill it).
pub const CPU_SPAN_S: f64 = 1.0;
/// Most runs of the CPU-time sum, whatever [`CPU_SPAN_S`] asks.
pub const MAX_CPU_RUNS: usize = 100_000;

/// Runs `f` `plan.warmup` times untimed (the first run also sizes the repetition count), resets
/// the peak-RSS counter, then times the repetitions; the CPU time is summed over them and, for
/// a row whose timed runs took under [`CPU_SPAN_S`], over more runs until they do.
pub fn run(plan: Plan, mut f: impl FnMut()) -> RowTimes {
    let mut last = f64::INFINITY;
    for _ in 0..plan.warmup.max(1) {
        let t = Instant::now();
        f();
        last = t.elapsed().as_secs_f64();
    }
    let reps =
        ((plan.budget_s / last.max(1e-9)) as usize).clamp(plan.min_reps.max(1), plan.reps.max(1));
    reset_peak_rss();
    let cpu0 = cpu_seconds();
    let span = Instant::now();
    let seconds: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    let mut cpu_runs = reps;
    while span.elapsed().as_secs_f64() < CPU_SPAN_S && cpu_runs < MAX_CPU_RUNS {
        f();
        cpu_runs += 1;
    }
    let cpu_seconds = cpu0.zip(cpu_seconds()).map(|(a, b)| b - a);
    RowTimes {
        seconds,
        cpu_seconds,
        cpu_runs,
    }
}

/// User + system CPU seconds of this process, all threads, at nanosecond resolution
/// (`clock_gettime(CLOCK_PROCESS_CPUTIME_ID)`; `/proc/self/stat` counts 10 ms ticks, coarser
/// than a whole run of the sub-millisecond rows).
#[cfg(target_os = "linux")]
pub fn cpu_seconds() -> Option<f64> {
    /// `struct timespec` of 64-bit Linux.
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    /// Linux's `CLOCK_PROCESS_CPUTIME_ID`.
    const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the call writes only into it.
    let rc = unsafe { clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// Elsewhere no CPU time is reported (the tables print `-`).
#[cfg(not(target_os = "linux"))]
pub fn cpu_seconds() -> Option<f64> {
    None
}

pub use citrus_core::memory::{peak_rss_mib, reset_peak_rss};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        let t = RowTimes {
            seconds: vec![3.0, 1.0, 2.0],
            cpu_seconds: Some(0.5),
            cpu_runs: 10,
        };
        assert_eq!(t.median(), 2.0);
        assert_eq!(t.cpu_per_run(), Some(0.05));
        let t = RowTimes {
            seconds: vec![4.0, 1.0, 2.0, 3.0],
            cpu_seconds: None,
            cpu_runs: 4,
        };
        assert_eq!(t.median(), 2.5);
        assert_eq!(t.min(), 1.0);
    }

    /// The process CPU clock counts every thread: the tests that read it run one at a time.
    static CPU_CLOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

    /// Spins this thread until `s` seconds of wall time have passed.
    fn spin(s: f64) {
        let t = Instant::now();
        let mut x = 0u64;
        while t.elapsed().as_secs_f64() < s {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(1));
        }
    }

    /// The CPU clock resolves a 2 ms spin (a 10 ms tick clock reads 0 or 10 ms for it), never
    /// counts more than the wall time times the cores, and does not count sleep.
    #[test]
    fn cpu_time_resolves_milliseconds_and_skips_sleep() {
        let _one = CPU_CLOCK.lock().unwrap_or_else(|e| e.into_inner());
        let a = cpu_seconds().unwrap();
        let wall = Instant::now();
        spin(0.002);
        let (used, wall) = (cpu_seconds().unwrap() - a, wall.elapsed().as_secs_f64());
        assert!(used > 0.0, "no CPU time counted for a 2 ms spin");
        // The process clock counts every thread, and the harness runs this file's other
        // tests beside this one: at most one core's worth per core, plus 0.5 ms slack. A
        // 10 ms tick clock (10 ms for a 2 ms spin) still fails this on any machine with
        // fewer than 5 cores, and the 2 ms resolution is what the `used > 0` check above is for.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
        assert!(
            used <= wall * cores + 5e-4,
            "{used} s of CPU in {wall} s of wall on {cores} cores"
        );
        let b = cpu_seconds().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(30));
        let slept = cpu_seconds().unwrap() - b;
        assert!(slept < 5e-3, "sleeping 30 ms counted {slept} s of CPU");
    }

    /// A fast row's CPU time is summed over enough runs to span [`CPU_SPAN_S`].
    #[test]
    fn fast_rows_get_extra_cpu_runs() {
        let _one = CPU_CLOCK.lock().unwrap_or_else(|e| e.into_inner());
        let plan = Plan {
            warmup: 1,
            reps: 5,
            min_reps: 3,
            budget_s: 0.01,
        };
        let mut calls = 0usize;
        let t = run(plan, || {
            calls += 1;
            spin(0.001);
        });
        assert!(t.seconds.len() >= 3 && t.seconds.len() <= 5);
        assert!(t.cpu_runs > 100, "{} runs", t.cpu_runs);
        assert_eq!(calls, 1 + t.cpu_runs);
        let per = t.cpu_per_run().unwrap();
        assert!(per > 0.0 && per < 0.01, "{per}");
    }
}
