//! The one memory budget: a large allocation (a batch of images, a tensor read from a file,
//! the activations a training config implies) is checked against it before it is made, so a
//! size the machine cannot hold is a clear error naming the value, not an abort.
//!
//! The budget is `CITRUS_MAX_TENSOR_BYTES` when set (bytes, an integer), else half of the
//! smallest of: the physical memory (`/proc/meminfo`'s `MemTotal`), the process's
//! address-space limit (`ulimit -v`, from `/proc/self/limits`) and its cgroup's memory limit
//! (v2 `memory.max` or v1 `memory.limit_in_bytes`), so a container or a `ulimit` below the
//! machine's memory is respected; 8 GiB where none can be read.

/// The environment variable that sets the budget, in bytes.
pub const ENV: &str = "CITRUS_MAX_TENSOR_BYTES";

/// The budget where physical memory cannot be read.
const FALLBACK_BYTES: u64 = 8 << 30;

/// A size over the budget, or a budget that cannot be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MemoryError {
    /// `what` needs more than the budget.
    #[error(
        "{what} needs {bytes} bytes, over the memory budget of {budget} bytes ({source_of_budget})"
    )]
    OverBudget {
        /// What was sized, with its value (`"forward input [65536, 3, 64, 64]"`).
        what: String,
        /// The bytes it needs.
        bytes: u128,
        /// The budget.
        budget: u64,
        /// Where the budget came from: the env var or physical memory.
        source_of_budget: String,
    },
    /// `CITRUS_MAX_TENSOR_BYTES` is not a positive integer.
    #[error("{ENV}={value:?} is not a positive number of bytes")]
    BadEnv {
        /// The value found.
        value: String,
    },
}

/// The budget in bytes and a phrase saying where it came from.
pub fn budget() -> Result<(u64, String), MemoryError> {
    if let Ok(v) = std::env::var(ENV) {
        return match v.trim().parse::<u64>() {
            Ok(b) if b > 0 => Ok((b, format!("set by {ENV}"))),
            _ => Err(MemoryError::BadEnv { value: v }),
        };
    }
    let limits = [
        (physical_memory_bytes(), "this machine's"),
        (
            address_space_limit(),
            "the address-space limit (ulimit -v) of",
        ),
        (cgroup_memory_limit(), "the cgroup memory limit of"),
    ];
    let smallest = limits
        .iter()
        .filter_map(|&(v, what)| Some((v?, what)))
        .min_by_key(|&(v, _)| v);
    Ok(match smallest {
        Some((total, what)) => (
            total / 2,
            format!("half of {what} {total} bytes; set {ENV} to change it"),
        ),
        None => (
            FALLBACK_BYTES,
            format!("physical memory unknown; set {ENV} to change it"),
        ),
    })
}

/// The budget in bytes (see [`budget`]).
pub fn budget_bytes() -> Result<u64, MemoryError> {
    budget().map(|(b, _)| b)
}

/// Refuses `bytes` over the budget, naming `what`.
pub fn check_bytes(what: &str, bytes: u128) -> Result<(), MemoryError> {
    let (budget, source_of_budget) = budget()?;
    if bytes > u128::from(budget) {
        return Err(MemoryError::OverBudget {
            what: what.to_string(),
            bytes,
            budget,
            source_of_budget,
        });
    }
    Ok(())
}

/// Refuses a tensor of `shape` with elements of `elem_bytes` over the budget; the product is
/// taken in u128, so no shape overflows it.
pub fn check_tensor(what: &str, shape: &[usize], elem_bytes: usize) -> Result<(), MemoryError> {
    let bytes = shape
        .iter()
        .fold(elem_bytes as u128, |acc, &d| acc.saturating_mul(d as u128));
    check_bytes(&format!("{what} {shape:?}"), bytes)
}

/// `MemTotal` of `/proc/meminfo`, bytes.
fn physical_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// The soft `Max address space` of `/proc/self/limits`, bytes; None when unlimited.
fn address_space_limit() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    parse_address_space(&text)
}

fn parse_address_space(limits: &str) -> Option<u64> {
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max address space"))?;
    line["Max address space".len()..]
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// This process's cgroup memory limit, bytes: v2's `memory.max` (`max`: none) or v1's
/// `memory.limit_in_bytes` (a value near `i64::MAX`: none).
fn cgroup_memory_limit() -> Option<u64> {
    let cgroups = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let read = |p: String| std::fs::read_to_string(p).ok();
    cgroups.lines().find_map(|line| {
        let mut f = line.splitn(3, ':');
        let (_, controllers, path) = (f.next()?, f.next()?, f.next()?);
        let value = if controllers.is_empty() {
            read(format!("/sys/fs/cgroup{path}/memory.max"))?
        } else if controllers.split(',').any(|c| c == "memory") {
            read(format!("/sys/fs/cgroup/memory{path}/memory.limit_in_bytes"))?
        } else {
            return None;
        };
        parse_cgroup_limit(&value)
    })
}

/// A cgroup limit file's value; None for "max" or v1's "unlimited" (at least 2^62).
fn parse_cgroup_limit(value: &str) -> Option<u64> {
    value.trim().parse::<u64>().ok().filter(|&v| v < 1 << 62)
}

/// Resets the kernel's resident-set high-water mark (`VmHWM`) to the current RSS, so a peak
/// read afterwards belongs to the work that follows, not to the set-up (Linux >= 4.0).
pub fn reset_peak_rss() {
    // Best effort: without the file the peak simply includes the set-up.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// `VmHWM` of this process in MiB (the resident peak), when the kernel reports it.
pub fn peak_rss_mib() -> Option<f64> {
    status_mib("VmHWM:")
}

/// `VmRSS` of this process in MiB (resident now), when the kernel reports it.
pub fn rss_mib() -> Option<f64> {
    status_mib("VmRSS:")
}

/// A `kB` line of `/proc/self/status`, in MiB.
fn status_mib(key: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The env var is process-wide: only this test sets it, and every other test here reads
    // sizes far from any plausible budget.
    #[test]
    fn env_sets_the_budget_and_errors_name_the_tensor() {
        // `set_var` is unsafe in edition 2024 (other threads may read the environment) and
        // this crate forbids unsafe, so the env path runs in a child test process.
        let exe = std::env::current_exe().unwrap();
        let out = std::process::Command::new(exe)
            .args(["--exact", "memory::tests::child_reads_env", "--nocapture"])
            .env(ENV, "1000")
            .env("CITRUS_MEMORY_CHILD", "1")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    #[test]
    fn child_reads_env() {
        if std::env::var("CITRUS_MEMORY_CHILD").is_err() {
            return;
        }
        assert_eq!(budget_bytes().unwrap(), 1000);
        check_tensor("input", &[10, 25], 4).unwrap();
        let e = check_tensor("input", &[10, 26], 4).unwrap_err();
        assert_eq!(
            e.to_string(),
            "input [10, 26] needs 1040 bytes, over the memory budget of 1000 bytes (set by CITRUS_MAX_TENSOR_BYTES)"
        );
    }

    #[test]
    fn address_space_and_cgroup_limits_are_read() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units     \n\
                      Max resident set          unlimited            unlimited            bytes     \n\
                      Max address space         6442450944           unlimited            bytes     \n";
        assert_eq!(parse_address_space(limits), Some(6 << 30));
        let unlimited = limits.replace("6442450944", "unlimited");
        assert_eq!(parse_address_space(&unlimited), None);
        assert_eq!(parse_cgroup_limit("max\n"), None);
        assert_eq!(parse_cgroup_limit("9223372036854771712\n"), None);
        assert_eq!(parse_cgroup_limit("2147483648\n"), Some(2 << 30));
        // Without the env var the budget is never above half the physical memory.
        let (b, _) = budget().unwrap();
        if let (Err(_), Some(total)) = (std::env::var(ENV), physical_memory_bytes()) {
            assert!(b <= total / 2);
        }
    }

    #[test]
    fn huge_shapes_saturate_instead_of_wrapping() {
        let e = check_tensor("x", &[usize::MAX, usize::MAX, usize::MAX], 4).unwrap_err();
        assert!(matches!(e, MemoryError::OverBudget { .. }), "{e}");
        check_tensor("small", &[1, 3, 8, 8], 4).unwrap();
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn resident_set_is_read() {
        // Only that both are read, in MiB: the kernel's RSS counters are batched per thread
        // (and the other tests' threads allocate meanwhile), so the high-water mark may trail
        // the current figure by some pages; a unit mix-up (kB read as MiB) is 1024x off.
        let (now, peak) = (rss_mib().unwrap(), peak_rss_mib().unwrap());
        assert!(now > 0.0 && peak > 0.0, "rss {now} MiB, peak {peak} MiB");
        assert!(peak >= now - 8.0, "rss {now} MiB, peak {peak} MiB");
    }
}
