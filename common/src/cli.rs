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
