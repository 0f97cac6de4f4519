//! CPU-time clocks for the benchmarks: on a shared machine, CPU seconds per unit of work
//! is what one unshared core would take; wall time overstates it.
#![allow(dead_code)]

fn schedstat_s(path: &std::path::Path) -> Option<f64> {
    std::fs::read_to_string(path)
        .ok()?
        .split_whitespace()
        .next()?
        .parse::<f64>()
        .ok()
        .map(|ns| ns * 1e-9)
}

/// CPU time of the calling thread, seconds (Linux schedstat; NaN elsewhere).
pub fn thread_cpu_s() -> f64 {
    schedstat_s(std::path::Path::new("/proc/thread-self/schedstat")).unwrap_or(f64::NAN)
}

/// CPU time of every thread of this process, seconds (Linux schedstat; NaN elsewhere).
pub fn process_cpu_s() -> f64 {
    std::fs::read_dir("/proc/self/task")
        .map(|tasks| {
            tasks
                .filter_map(Result::ok)
                .filter_map(|t| schedstat_s(&t.path().join("schedstat")))
                .sum()
        })
        .unwrap_or(f64::NAN)
}
