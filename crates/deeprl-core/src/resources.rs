//! What this machine can give a run: its cores and its free memory, checked before a thread
//! pool is started or a large buffer is allocated, so an impossible request is a clear error
//! naming the limit instead of a hung machine or an abort.

use crate::error::{CoreError, Result};

/// The cores this process may use (`std::thread::available_parallelism`; 1 if unknown).
pub fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// Checks a thread count given as `what` (e.g. `--threads`): at least 1 and at most [`cores`].
pub fn check_threads(what: &str, n: usize) -> Result<()> {
    let limit = cores();
    if n == 0 || n > limit {
        return Err(CoreError::InvalidArgument(format!(
            "{what} {n}: must be between 1 and {limit} (the cores this machine gives the process); \
             more threads than cores only make them fight"
        )));
    }
    Ok(())
}

/// Memory the kernel says is available now (`MemAvailable` of `/proc/meminfo`), if known.
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// Checks that an allocation of `bytes` for `what` fits in the available memory (where it is
/// known), before allocating it.
pub fn check_fits(what: &str, bytes: u64) -> Result<()> {
    if let Some(available) = available_memory_bytes()
        && bytes > available
    {
        return Err(CoreError::InvalidArgument(format!(
            "{what} needs {} but only {} of memory is available; make it smaller",
            human_bytes(bytes),
            human_bytes(available)
        )));
    }
    Ok(())
}

/// `1.5 GiB`, `12.0 MiB`, `512 B`.
pub fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["KiB", "MiB", "GiB", "TiB", "PiB"];
    if bytes < 1024 {
        return format!("{bytes} B");
    }
    let mut value = bytes as f64 / 1024.0;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.1} {}", UNITS[unit])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_counts_past_the_cores_are_refused_naming_the_limit() {
        assert!(check_threads("--threads", 1).is_ok());
        assert!(check_threads("--threads", cores()).is_ok());
        let err = check_threads("--threads", 100_000).unwrap_err().to_string();
        assert!(err.contains("--threads 100000") && err.contains(&cores().to_string()), "{err}");
        assert!(check_threads("--threads", 0).is_err());
    }

    #[test]
    fn allocations_beyond_the_free_memory_are_refused() {
        assert!(check_fits("a small buffer", 1024).is_ok());
        if available_memory_bytes().is_some() {
            let err = check_fits("replay buffer", u64::MAX / 2).unwrap_err().to_string();
            assert!(err.contains("replay buffer needs") && err.contains("available"), "{err}");
        }
        assert_eq!(human_bytes(512), "512 B");
        assert_eq!(human_bytes(3 * 1024 * 1024 / 2), "1.5 MiB");
    }
}
