//! The resident memory of a process (Linux `VmRSS`, and its peak `VmHWM`), as the benchmarks
//! report it.

/// Peak resident set of process `pid` (`"self"` for this one), MB; `None` where `/proc` does
/// not say.
pub fn peak_rss_mb_of(pid: &str) -> Option<f64> {
    status_mb(pid, "VmHWM:")
}

/// Resident set of process `pid` now, MB.
pub fn rss_mb_of(pid: &str) -> Option<f64> {
    status_mb(pid, "VmRSS:")
}

/// A `kB` field of `/proc/<pid>/status`, in MB.
fn status_mb(pid: &str, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = status
        .lines()
        .find(|l| l.starts_with(field))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

/// Peak resident set of this process, MB.
pub fn peak_rss_mb() -> Option<f64> {
    peak_rss_mb_of("self")
}

#[cfg(test)]
mod tests {
    #[test]
    fn this_process_has_a_peak() {
        let mb = super::peak_rss_mb().expect("Linux /proc");
        assert!(mb > 0.5 && mb < 1e6, "{mb} MB");
        let now = super::rss_mb_of("self").expect("Linux /proc");
        assert!(now > 0.5 && now <= mb + 1.0, "{now} MB now, {mb} MB peak");
    }
}
