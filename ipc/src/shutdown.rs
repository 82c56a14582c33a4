//! How a process stops: SIGINT, SIGTERM, or (under a supervisor) its parent going away, turned
//! into one flag that sync loops poll between steps.

/// Environment variable a supervisor sets on its children: when the parent process goes away
/// (even by SIGKILL, which gives it no chance to stop them), the child stops as if signalled,
/// instead of running on as an orphan.
pub const EXIT_WITH_PARENT_ENV: &str = "OPG_EXIT_WITH_PARENT";

/// A flag set on SIGINT or SIGTERM — or, under a supervisor that set
/// [`EXIT_WITH_PARENT_ENV`], when the parent exits — watched from a small tokio runtime on its
/// own thread, so sync loops can poll it and stop cleanly.
pub fn shutdown_on_signals() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let flag = std::sync::Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    let watch_parent = std::env::var_os(EXIT_WITH_PARENT_ENV).is_some();
    let parent = std::os::unix::process::parent_id();
    crate::spawn_on_own_runtime("signals", move || async move {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        let orphaned = async {
            if !watch_parent {
                return std::future::pending().await;
            }
            let mut tick = tokio::time::interval(std::time::Duration::from_millis(500));
            loop {
                tick.tick().await;
                if std::os::unix::process::parent_id() != parent {
                    tracing::warn!("the supervising process is gone; stopping");
                    return;
                }
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
            _ = orphaned => {}
        }
        set.store(true, Ordering::Relaxed);
    })
    .expect("signal thread");
    flag
}
