//! Command-line pieces every OPG binary shares: `--config FILE` and `--print-config`.

use std::path::PathBuf;

use crate::config::Config;
use crate::error::ConfigError;

/// Exit code for bad input (config, flags, case files): the conventions' "2".
pub const EXIT_BAD_INPUT: i32 = 2;

/// A binary's exit code for the outcome of its run: 0, or — after printing `binary: error`
/// with its causes — [`EXIT_BAD_INPUT`] where `is_bad_input` says the user's input is at fault,
/// 1 otherwise.
pub fn exit_code(
    binary: &str,
    result: anyhow::Result<()>,
    is_bad_input: impl Fn(&anyhow::Error) -> bool,
) -> i32 {
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{binary}: {e:#}");
            if is_bad_input(&e) {
                EXIT_BAD_INPUT
            } else {
                1
            }
        }
    }
}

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

/// A binary's command line: the configuration flags and a subcommand `C`. [`Tool::parse_for`]
/// names the binary and what it does in `--help`.
#[derive(Debug, clap::Parser)]
pub struct Tool<C: clap::Subcommand> {
    /// `--config FILE`, `--print-config`.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// What to do.
    #[command(subcommand)]
    pub command: Option<C>,
}

impl<C: clap::Subcommand> Tool<C> {
    /// Parses this process's arguments as binary `name`, described by `about`; bad flags exit
    /// 2 with clap's message, `--help` and `--version` exit 0.
    pub fn parse_for(name: &'static str, about: &'static str) -> Self {
        use clap::{CommandFactory, FromArgMatches};
        let matches = Self::command()
            .name(name)
            .bin_name(name)
            .about(about)
            .version(env!("CARGO_PKG_VERSION"))
            .get_matches();
        Self::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
    }
}

/// A duration as `--max-duration` takes it: whole numbers with units `h`, `m`, `s`, largest
/// first, e.g. `2h`, `45m`, `1h30m`, `90s`.
pub fn parse_duration(text: &str) -> Result<std::time::Duration, String> {
    let bad = || format!("`{text}` is not a duration such as 2h, 45m, 1h30m or 90s");
    let mut seconds = 0u64;
    let mut digits = String::new();
    let mut last_unit = u64::MAX;
    for ch in text.trim().chars() {
        if ch.is_ascii_digit() {
            digits.push(ch);
            continue;
        }
        let unit = match ch {
            'h' => 3600,
            'm' => 60,
            's' => 1,
            _ => return Err(bad()),
        };
        if digits.is_empty() || unit >= last_unit {
            return Err(bad());
        }
        let n: u64 = digits.parse().map_err(|_| bad())?;
        seconds = n
            .checked_mul(unit)
            .and_then(|s| s.checked_add(seconds))
            .ok_or_else(bad)?;
        digits.clear();
        last_unit = unit;
    }
    if !digits.is_empty() || last_unit == u64::MAX || seconds == 0 {
        return Err(bad());
    }
    Ok(std::time::Duration::from_secs(seconds))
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
