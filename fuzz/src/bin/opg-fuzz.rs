//! `opg-fuzz`: runs the fuzz targets with the deterministic mutation runner.
//!
//! ```text
//! opg-fuzz list                                   the targets and their decoders
//! opg-fuzz run [--seconds S] [--execs N] [--target NAME]... [--seed S] [--crash-dir DIR]
//! opg-fuzz replay [--target NAME]... [--crash-dir DIR]   every kept crash input, once
//! opg-fuzz seeds --target NAME --out DIR          a target's seeds as files (for AFL++)
//! ```
//!
//! `run` prints a table of target, executions, executions/s, accepted inputs and crashes, and
//! exits 1 when any target crashed (the inputs are in `DIR/<target>/`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use opg_fuzz::runner::{self, Budget, Supervised, Verdict};
use opg_fuzz::targets::{self, Target};

#[derive(Parser, Debug)]
#[command(about = "Fuzz OPG's decoders of outside bytes")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// The targets, their decoders and bounds.
    List,
    /// Fuzz each target (all, or those named) for a time or a number of executions.
    Run {
        /// Seconds per target.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Executions per target, at most (whichever of this and --seconds comes first).
        #[arg(long)]
        execs: Option<u64>,
        /// Only targets whose name contains this (repeatable).
        #[arg(long)]
        target: Vec<String>,
        /// The run seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where crash inputs are kept (default: this crate's `crashes/`).
        #[arg(long)]
        crash_dir: Option<PathBuf>,
    },
    /// Runs every kept crash input through its target once; exits 1 if any still panics.
    Replay {
        /// Only targets whose name contains this (repeatable).
        #[arg(long)]
        target: Vec<String>,
        /// Where crash inputs are kept (default: this crate's `crashes/`).
        #[arg(long)]
        crash_dir: Option<PathBuf>,
    },
    /// Writes a target's seeds (and kept crash inputs) as files, for AFL++'s `-i`.
    Seeds {
        /// The target.
        #[arg(long)]
        target: String,
        /// The folder to write `seed-NNN.bin` into.
        #[arg(long)]
        out: PathBuf,
        /// Where crash inputs are kept (default: this crate's `crashes/`).
        #[arg(long)]
        crash_dir: Option<PathBuf>,
    },
    /// One target in this process (what `run` spawns).
    #[command(hide = true)]
    Worker {
        #[arg(long)]
        target: String,
        #[arg(long)]
        seed: u64,
        #[arg(long)]
        start: u64,
        #[arg(long)]
        execs: Option<u64>,
        #[arg(long)]
        seconds: f64,
        #[arg(long)]
        crash_dir: PathBuf,
        #[arg(long)]
        trace: bool,
    },
}

fn default_crash_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("crashes")
}

fn selected(filters: &[String]) -> Vec<&'static Target> {
    targets::all()
        .into_iter()
        .filter(|t| filters.is_empty() || filters.iter().any(|f| t.name.contains(f.as_str())))
        .collect()
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Cmd::List => {
            for t in targets::all() {
                println!("{:<18} {}", t.name, t.decoder);
            }
            ExitCode::SUCCESS
        }
        Cmd::Run {
            seconds,
            execs,
            target,
            seed,
            crash_dir,
        } => run(
            &selected(&target),
            &Supervised {
                seed,
                execs,
                seconds,
                crash_dir: crash_dir.unwrap_or_else(default_crash_dir),
            },
        ),
        Cmd::Replay { target, crash_dir } => replay(
            &selected(&target),
            &crash_dir.unwrap_or_else(default_crash_dir),
        ),
        Cmd::Seeds {
            target,
            out,
            crash_dir,
        } => {
            let Some(t) = targets::find(&target) else {
                eprintln!("opg-fuzz: no target {target:?}");
                return ExitCode::from(2);
            };
            let pool = runner::Pool::new(t, 0, &crash_dir.unwrap_or_else(default_crash_dir));
            let written = std::fs::create_dir_all(&out).and_then(|()| {
                for (k, seed) in pool.seeds().iter().enumerate() {
                    std::fs::write(out.join(format!("seed-{k:03}.bin")), &seed.bytes)?;
                }
                Ok(())
            });
            match written {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("opg-fuzz: writing seeds into {}: {e}", out.display());
                    ExitCode::from(2)
                }
            }
        }
        Cmd::Worker {
            target,
            seed,
            start,
            execs,
            seconds,
            crash_dir,
            trace,
        } => {
            let Some(t) = targets::find(&target) else {
                eprintln!("opg-fuzz: no target {target:?}");
                return ExitCode::from(2);
            };
            let budget = Budget {
                seed,
                start,
                execs,
                seconds,
            };
            match runner::work(t, &budget, &crash_dir, trace, &mut std::io::stdout().lock()) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("opg-fuzz worker {target}: {e}");
                    ExitCode::from(2)
                }
            }
        }
    }
}

fn run(targets: &[&Target], s: &Supervised) -> ExitCode {
    if targets.is_empty() {
        eprintln!("opg-fuzz: no target matches");
        return ExitCode::from(2);
    }
    let exe = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            eprintln!("opg-fuzz: cannot find this executable: {e}");
            return ExitCode::from(2);
        }
    };
    println!(
        "{:<18} {:>12} {:>10} {:>10} {:>8} {:>8}",
        "target", "execs", "exec/s", "accepted", "crashes", "seconds"
    );
    let mut crashed = false;
    let mut lines = Vec::new();
    for t in targets {
        match runner::supervise(&exe, t, s) {
            Ok(totals) => {
                let rate = totals.execs as f64 / totals.seconds.max(1e-9);
                let crashes = totals.panics + totals.aborts;
                println!(
                    "{:<18} {:>12} {:>10.0} {:>10} {:>8} {:>8.1}",
                    t.name, totals.execs, rate, totals.accepted, crashes, totals.seconds
                );
                crashed |= crashes > 0 || !totals.crashes.is_empty();
                lines.extend(totals.crashes.iter().map(|c| format!("{}: {c}", t.name)));
            }
            Err(e) => {
                println!("{:<18} failed to run: {e}", t.name);
                crashed = true;
            }
        }
    }
    for line in &lines {
        println!("crash {line}");
    }
    if crashed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn replay(targets: &[&Target], crash_dir: &std::path::Path) -> ExitCode {
    runner::quiet_panics();
    let mut failed = false;
    let mut count = 0;
    for t in targets {
        let kept = runner::regressions(crash_dir, t.name);
        if !kept.is_empty() {
            // Warm-up outside the limit, as the runner does (lazy statics).
            for seed in (t.seeds)() {
                let _ = std::panic::catch_unwind(|| (t.run)(&seed.bytes));
            }
        }
        for (path, input) in kept {
            count += 1;
            match runner::execute(t, &input) {
                Verdict::Panicked(message) => {
                    println!("{}: still panics: {message}", path.display());
                    failed = true;
                }
                v => println!("{}: {v:?}", path.display()),
            }
        }
    }
    println!("{count} kept crash inputs replayed");
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
