//! Command-line pieces every OPG binary shares: `--config FILE` and `--print-config`.

use std::path::PathBuf;

use crate::config::Config;
use crate::error::ConfigError;

/// Exit code for bad input (config, flags, case files): the conventions' "2".
pub const EXIT_BAD_INPUT: i32 = 2;

/// The configuration flags, flattened into each binary's clap parser.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// TOML configuration file; fields it leaves out take the embedded defaults.
    #[arg(long, value_name = "FILE", global = true)]
    pub config: Option<PathBuf>,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long, global = true)]
    pub print_config: bool,
}

impl ConfigArgs {
    /// Loads `--config FILE` or the embedded default.
    pub fn load(&self) -> Result<Config, ConfigError> {
        match &self.config {
            Some(path) => Config::from_file(path),
            None => Ok(Config::embedded_default()),
        }
    }

    /// Loads the config, handling `--print-config` and bad configs the same way in every
    /// binary: returns `Some(config)` to go on, or exits (0 after printing, 2 on a bad config).
    pub fn load_or_exit(&self, binary: &str) -> Config {
        match self.load() {
            Ok(config) => {
                if self.print_config {
                    print!("{}", config.to_toml_string());
                    std::process::exit(0);
                }
                config
            }
            Err(e) => {
                eprintln!("{binary}: {e}");
                std::process::exit(EXIT_BAD_INPUT);
            }
        }
    }
}

/// Sets up `tracing` output on stderr, filtered by `RUST_LOG` (default `info`).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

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
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("tokio runtime");
            runtime.block_on(async move {
                let mut term =
                    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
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
            });
        })
        .expect("signal thread");
    flag
}
