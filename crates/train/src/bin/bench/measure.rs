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
pub struct Timings {
    pub seconds: Vec<f64>,
    /// Process CPU seconds (user + system) over all timed runs, when the kernel reports it.
    pub cpu_seconds: Option<f64>,
}

impl Timings {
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
}

/// Runs `f` `plan.warmup` times untimed (the first run also sizes the repetition count), resets
/// the peak-RSS counter, then times the repetitions.
pub fn run(plan: Plan, mut f: impl FnMut()) -> Timings {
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
    let seconds = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    let cpu_seconds = cpu0.zip(cpu_seconds()).map(|(a, b)| b - a);
    Timings {
        seconds,
        cpu_seconds,
    }
}

/// Clock ticks per second of `/proc/self/stat`: `USER_HZ`, fixed at 100 by Linux's ABI.
const USER_HZ: f64 = 100.0;

/// User + system CPU seconds of this process, all threads, from `/proc/self/stat`.
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) start at `state`, field 3;
    // utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / USER_HZ)
}

/// Resets the kernel's resident-set high-water mark (`VmHWM`) to the current RSS, so the peak
/// read afterwards belongs to the timed runs, not to model construction (Linux >= 4.0).
pub fn reset_peak_rss() {
    // Best effort: without the file the peak simply includes the set-up.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// `VmHWM` of this process in MiB, when the kernel reports it.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        let t = Timings {
            seconds: vec![3.0, 1.0, 2.0],
            cpu_seconds: None,
        };
        assert_eq!(t.median(), 2.0);
        let t = Timings {
            seconds: vec![4.0, 1.0, 2.0, 3.0],
            cpu_seconds: None,
        };
        assert_eq!(t.median(), 2.5);
        assert_eq!(t.min(), 1.0);
    }

    #[test]
    fn cpu_time_is_read_and_grows() {
        let a = cpu_seconds().unwrap();
        let mut x = 0u64;
        for i in 0..50_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        assert!(cpu_seconds().unwrap() >= a);
    }
}
