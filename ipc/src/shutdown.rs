//! How a process stops: SIGINT, SIGTERM, or (under a supervisor) its parent going away, turned
//! into one flag that sync loops poll between steps.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Environment variable a supervisor sets on its children, to its own pid: when that process
/// goes away (even by SIGKILL, which gives it no chance to stop them), the child stops as if
/// signalled instead of running on as an orphan.
pub const EXIT_WITH_PARENT_ENV: &str = "OPG_EXIT_WITH_PARENT";

/// A flag set on SIGINT or SIGTERM — or, under a supervisor that set [`EXIT_WITH_PARENT_ENV`],
/// when the parent exits — watched from a small tokio runtime on its own thread, so sync loops
/// can poll it and stop cleanly.
///
/// The parent's death arrives as SIGTERM from the kernel (`PR_SET_PDEATHSIG`), so it takes the
/// same orderly path as `kill`. A supervisor puts its children in process groups of their own
/// (a terminal's Ctrl-C reaches only the supervisor, which stops them in order), so this is
/// what ends them should the supervisor be killed outright.
pub fn shutdown_on_signals() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    if let Some(parent) = std::env::var(EXIT_WITH_PARENT_ENV)
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
    {
        if exit_with_parent(parent) {
            flag.store(true, Ordering::Relaxed);
        }
    }
    let set = flag.clone();
    crate::spawn_on_own_runtime("signals", move || async move {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        set.store(true, Ordering::Relaxed);
    })
    .expect("signal thread");
    flag
}

/// Asks the kernel for SIGTERM when the parent dies; returns whether `parent` is already gone
/// (it may have died before the request, and then no signal comes).
fn exit_with_parent(parent: u32) -> bool {
    if let Err(e) = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM) {
        tracing::warn!("PR_SET_PDEATHSIG: {e}; this process outlives its supervisor");
    }
    let gone = std::os::unix::process::parent_id() != parent;
    if gone {
        tracing::warn!("the supervising process (pid {parent}) is gone; stopping");
    }
    gone
}
