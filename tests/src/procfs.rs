//! What Linux's `/proc` tells about a process, for load tests and benchmarks: resident
//! memory, and CPU time per thread.

/// Seconds per clock tick of `/proc` times: Linux reports them in USER_HZ, which is 100 on
/// every common architecture (`getconf CLK_TCK`).
const TICK_SECONDS: f64 = 0.01;

/// The resident set of process `pid` (`"self"` for this one) in KiB, from `VmRSS`.
pub fn rss_kib(pid: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// CPU seconds (user + system) of each live thread of process `pid` (`"self"` for this
/// one), with the thread's name. Threads that end while being read are left out.
pub fn thread_cpu_seconds(pid: &str) -> Vec<(String, f64)> {
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    let mut threads = Vec::new();
    for entry in dir.flatten() {
        let (Ok(comm), Ok(stat)) = (
            std::fs::read_to_string(entry.path().join("comm")),
            std::fs::read_to_string(entry.path().join("stat")),
        ) else {
            continue;
        };
        // After the parenthesised name, utime and stime are the 12th and 13th fields.
        let Some((_, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = |i: usize| f.get(i).and_then(|s| s.parse::<f64>().ok()).unwrap_or(0.0);
        threads.push((
            comm.trim().to_owned(),
            (ticks(11) + ticks(12)) * TICK_SECONDS,
        ));
    }
    threads
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_memory_and_named_threads() {
        assert!(rss_kib("self").is_some_and(|kib| kib > 0));
        let threads = thread_cpu_seconds("self");
        assert!(!threads.is_empty());
        assert!(
            threads
                .iter()
                .all(|(name, s)| !name.is_empty() && *s >= 0.0)
        );
    }
}
