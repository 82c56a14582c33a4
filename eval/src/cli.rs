//! The `opg-eval` command line.
//!
//! ```text
//! opg-eval --policy opg|opg-no-coordinator|opg-visible|gti|gti-amodal|heuristic|planner
//!          [--checkpoint CKPT]
//!          --suite SUITE[,SUITE…]|all [--trials N] [--seed S] --out DIR [--workers W]
//!          [--amodal oracle|learned|visible] [--amodal-checkpoint FILE]
//! opg-eval --policy P --suite SUITES --retry-failed DIR [--retry-max 20] --out DIR2
//! opg-eval compare DIR... [--charts DIR]
//! opg-eval merge DIR DIR... --out DIR
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use opg_common::cli::{exit_code, ConfigArgs};
use opg_common::config::AmodalMode;
use opg_common::Config;
use opg_policy::PolicyError;
use opg_sim::SimError;

use crate::method::{Method, MethodError, Trained, Worker};
use crate::report::{self, Results, SuiteResult, RESULTS_FORMAT};
use crate::suite::{self, SuiteKind};
use opg_play::planner::{CostLog, DecisionCost};

/// `opg-eval`: every method on the same scenes, under the paper's protocols.
#[derive(Debug, Parser)]
#[command(
    name = "opg-eval",
    version,
    about = "OPG evaluation: the paper's protocols for a method, results.json and report.md",
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// One table across result directories (and, with --charts, one chart per metric).
    Compare {
        /// Directories holding a results.json (or its `zstd` compression, results.json.zst).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Also draw compare-success.png and compare-attempts.png here: every method's bar
        /// per suite and group, with standard-error whiskers.
        #[arg(long)]
        charts: Option<PathBuf>,
    },
    /// One method's results on disjoint suites (the same checkpoint, mask and seed, played in
    /// several sittings) as one results directory: one Table I row for `compare`.
    Merge {
        /// Result directories, suites kept in this order.
        #[arg(required = true, num_args = 2..)]
        dirs: Vec<PathBuf>,
        /// Where the merged results.json and report.md go (refused if it holds results).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// The method.
    #[arg(long, value_enum)]
    policy: Option<Method>,
    /// A learner checkpoint (a ckpt-* folder, or a run directory: its latest) for the learned
    /// methods. Without --config, the run's config.toml beside it is used when present.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Suites, comma-separated: random-15, random-30, random-30-hard, occlusion,
    /// challenging, cases:DIR, or all.
    #[arg(long, value_parser = SuiteKind::parse_list)]
    suite: Option<std::vec::Vec<SuiteKind>>,
    /// Trials per group (default: 100 for the random and occlusion suites, 30 per case).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    trials: Option<u32>,
    /// Seed of trial 0; the same seed gives the same results.json.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (created; refused if it already holds results, plain or compressed).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads (default: the machine's cores). The results do not depend on it.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1024))]
    workers: Option<u32>,
    /// Override `method.amodal`: the mask the policy perceives.
    #[arg(long, value_enum)]
    amodal: Option<AmodalArg>,
    /// Override `method.amodal_checkpoint` (for --amodal learned).
    #[arg(long)]
    amodal_checkpoint: Option<PathBuf>,
    /// Replay only the failed trials of the results in this directory (its seed and trials
    /// per group), at most --retry-max per suite, and class each: retrieved now
    /// (budget-limited) or failed again. Give the bigger budget with --config
    /// (`planner.budget_scale`, `planner.depth`).
    #[arg(long)]
    retry_failed: Option<PathBuf>,
    /// Failed trials retried per suite at most.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    retry_max: u32,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum AmodalArg {
    Oracle,
    Learned,
    Visible,
}

/// Bad input the run refuses before any trial (exit 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInput(String);

/// Runs the command; the process exit code (2 for bad input).
pub fn main_with_args(cli: Cli) -> i32 {
    let result = match cli.command {
        Some(Command::Compare { dirs, charts }) => compare(&dirs, charts.as_deref()),
        Some(Command::Merge { dirs, out }) => merge(&dirs, &out),
        None => run(&cli.config, cli.run),
    };
    exit_code("opg-eval", result, is_bad_input)
}

fn is_bad_input(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.is::<BadInput>()
            || c.is::<MethodError>()
            || c.is::<opg_common::error::ConfigError>()
            || c.downcast_ref::<SimError>()
                .is_some_and(SimError::is_bad_input)
            || c.downcast_ref::<PolicyError>()
                .is_some_and(PolicyError::is_bad_input)
    })
}

/// The configuration: `--config`, else the checkpoint's run config, else the embedded one;
/// then the method's and the flags' overrides, validated again.
fn resolve_config(
    config_args: &ConfigArgs,
    args: &RunArgs,
    method: Method,
    run_config: Option<&Config>,
) -> anyhow::Result<Config> {
    let mut config = match (&config_args.config, run_config) {
        (Some(_), _) => config_args.load()?,
        (None, Some(c)) => c.clone(),
        (None, None) => Config::embedded_default(),
    };
    if let Some(mode) = args.amodal {
        config.method.amodal = match mode {
            AmodalArg::Oracle => AmodalMode::Oracle,
            AmodalArg::Learned => AmodalMode::Learned,
            AmodalArg::Visible => AmodalMode::Visible,
        };
    }
    if let Some(file) = &args.amodal_checkpoint {
        config.method.amodal_checkpoint = file.display().to_string();
    }
    let config = method.configure(config);
    config.validate()?;
    method.check(&config)?;
    if config_args.print_config {
        print!("{}", config.to_toml_string());
        std::process::exit(0);
    }
    Ok(config)
}

fn run(config_args: &ConfigArgs, args: RunArgs) -> anyhow::Result<()> {
    if config_args.print_config && args.policy.is_none() {
        print!("{}", config_args.load()?.to_toml_string());
        return Ok(());
    }
    let required = |flag: &str, what: &str| BadInput(format!("{flag} is required ({what})"));
    let method = args.policy.ok_or_else(|| {
        required(
            "--policy",
            "opg, opg-no-coordinator, opg-visible, gti, gti-amodal, ge-grasp, heuristic or planner",
        )
    })?;
    let suites = args
        .suite
        .clone()
        .ok_or_else(|| required("--suite", "for example random-15 or all"))?;
    let out = args
        .out
        .clone()
        .ok_or_else(|| required("--out", "the directory results.json goes to"))?;
    let checkpoint = checkpoint_for(method, &args)?;
    let config = resolve_config(
        config_args,
        &args,
        method,
        checkpoint.as_ref().and_then(Trained::run_config),
    )?;
    if report::holds_results(&out) {
        return Err(BadInput(format!(
            "{} already holds results; choose another --out",
            out.display()
        ))
        .into());
    }
    // Every trial spec first: a malformed case directory is refused before any work.
    let earlier = retried_run(&args)?;
    let seed = earlier.as_ref().map_or(args.seed, |r| r.seed);
    let plan = plan_trials(&suites, &args, earlier.as_ref(), seed, &config)?;
    let workers = args.workers.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |w| w as usize,
    );
    // One libtorch thread per operation whatever the worker count (see runner).
    tch::set_num_threads(1);
    // A worker up front: a broken checkpoint or amodal file fails here, before the bar.
    Worker::new(method, &config, checkpoint.as_ref())?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;

    let total: usize = plan.iter().map(|p| p.2.len()).sum();
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} trials · ETA {eta} · {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let started = Instant::now();
    let costs = CostLog::default();
    let make_worker = || match method {
        Method::Planner => Ok(Worker::planner(costs.clone())),
        _ => Worker::new(method, &config, checkpoint.as_ref()),
    };
    let mut results = Results {
        format: RESULTS_FORMAT.into(),
        method: method.name().into(),
        checkpoint: checkpoint
            .as_ref()
            .map(|c| serde_json::to_value(c).expect("checkpoint info serialises")),
        amodal: format!("{:?}", config.method.amodal).to_lowercase(),
        seed,
        suite_version: report::SUITE_VERSION,
        suites: Vec::new(),
    };
    for (kind, trials, specs) in &plan {
        let name = kind.name();
        let (mut done, mut won) = (0usize, 0usize);
        let played = crate::runner::run_trials(&config, specs, workers, &make_worker, |p| {
            done += 1;
            won += p.record.success as usize;
            bar.inc(1);
            bar.set_message(format!("{name}: {won}/{done} retrieved"));
        })
        .with_context(|| format!("suite {name}"))?;
        let suite = SuiteResult::new(&name, kind.limits(), *trials, &played);
        if earlier.is_some() {
            bar.suspend(|| println!("{}", retry_classes(&name, &played)));
        }
        bar.suspend(|| {
            println!(
                "{name}: {:.1} % success, {:.2} attempts per trial ({} trials)",
                100.0 * suite.figures.success_rate,
                suite.figures.mean_attempts,
                suite.figures.trials
            )
        });
        results.suites.push(suite);
    }
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    report::write_results(&out, &results)?;
    let md = report::report_markdown(&results, &format!("{seconds:.0} s on {workers} worker(s)"));
    std::fs::write(out.join("report.md"), md)
        .with_context(|| format!("writing {}", out.join("report.md").display()))?;
    if method == Method::Planner {
        write_planner_costs(&out, &costs)?;
    }
    if let Err(e) = report::draw_plots(&out, &results) {
        eprintln!("opg-eval: plots not drawn: {e}");
    }
    println!(
        "wrote {}, report.md and the plots · {seconds:.0} s on {workers} worker(s)",
        out.join("results.json").display()
    );
    Ok(())
}

/// The checkpoint a learned method plays, refused where the method takes none.
fn checkpoint_for(method: Method, args: &RunArgs) -> anyhow::Result<Option<Trained>> {
    match (&args.checkpoint, method.learned()) {
        (Some(path), true) => Ok(Some(Trained::load(method, path)?)),
        (None, true) => {
            Err(BadInput(format!("--policy {} needs --checkpoint", method.name())).into())
        }
        (Some(_), false) => {
            Err(BadInput(format!("--policy {} takes no --checkpoint", method.name())).into())
        }
        (None, false) => Ok(None),
    }
}

/// The earlier run `--retry-failed` names, whose trial counts and seed the retry takes.
fn retried_run(args: &RunArgs) -> anyhow::Result<Option<Results>> {
    let Some(dir) = &args.retry_failed else {
        return Ok(None);
    };
    if args.trials.is_some() || args.seed != 0 {
        return Err(BadInput(
            "--retry-failed takes the trials and the seed of the run it retries; \
             leave out --trials and --seed"
                .into(),
        )
        .into());
    }
    let results =
        report::read_results(dir).map_err(|e| BadInput(format!("--retry-failed: {e:#}")))?;
    Ok(Some(results))
}

/// Every suite's trial specs (only the earlier run's failed ones under `--retry-failed`),
/// with its trials per group.
fn plan_trials(
    suites: &[SuiteKind],
    args: &RunArgs,
    earlier: Option<&Results>,
    seed: u64,
    config: &Config,
) -> anyhow::Result<Vec<(SuiteKind, u32, Vec<suite::TrialSpec>)>> {
    let mut plan = Vec::new();
    for kind in suites {
        let mut trials = args.trials.unwrap_or(match kind {
            SuiteKind::Challenging | SuiteKind::Cases(_) => 30,
            _ => 100,
        });
        let mut retry: Option<Vec<(String, u32)>> = None;
        if let (Some(r), Some(dir)) = (earlier, &args.retry_failed) {
            let found = r
                .suites
                .iter()
                .find(|s| s.suite == kind.name())
                .ok_or_else(|| {
                    BadInput(format!(
                        "--retry-failed: {} holds no suite {}",
                        dir.display(),
                        kind.name()
                    ))
                })?;
            trials = found.trials_per_group;
            retry = Some(report::failed_trials(found, args.retry_max as usize));
        }
        let mut specs = suite::trials(kind, trials, seed, config)
            .with_context(|| format!("suite {}", kind.name()))?;
        if let Some(failed) = &retry {
            specs.retain(|s| failed.iter().any(|(g, i)| *g == s.group && *i == s.index));
        }
        plan.push((kind.clone(), trials, specs));
    }
    Ok(plan)
}

/// How each retried trial came out: budget-limited (retrieved now) or unsolvable here.
fn retry_classes(name: &str, played: &[crate::runner::PlayedTrial]) -> String {
    let classes: Vec<String> = played
        .iter()
        .map(|p| {
            let class = if p.record.success {
                "budget-limited".to_string()
            } else {
                format!("unsolvable here ({:?})", p.record.end)
            };
            format!(
                "  {name} {} #{} (scene seed {}): {class}",
                p.group, p.index, p.scene_seed
            )
        })
        .collect();
    format!(
        "{name}: {} failed trials retried\n{}",
        played.len(),
        classes.join("\n")
    )
}

/// `planner-costs.json`: each decision's wall time and primitives, and their summary.
fn write_planner_costs(out: &std::path::Path, costs: &CostLog) -> anyhow::Result<()> {
    let costs = costs.lock().expect("cost log");
    let summary = planner_costs(&costs);
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "summary": summary,
        "decisions": *costs,
    }))?;
    let file = out.join("planner-costs.json");
    std::fs::write(&file, text).with_context(|| format!("writing {}", file.display()))?;
    println!(
        "planner: {} decisions · {:.2} s median, {:.2} s p90 per decision · {:.0} median, \
         {:.0} p90 primitives per decision · peak RSS {:.2} GB ({})",
        costs.len(),
        summary.median_seconds,
        summary.p90_seconds,
        summary.median_primitives,
        summary.p90_primitives,
        summary.peak_rss_gb,
        file.display()
    );
    Ok(())
}

/// The planner's cost figures over a run's decisions (wall-clock figures depend on the
/// machine and the load; the primitive counts do not).
#[derive(Debug, serde::Serialize)]
struct CostSummary {
    decisions: usize,
    median_seconds: f64,
    p90_seconds: f64,
    median_primitives: f64,
    p90_primitives: f64,
    found_share: f64,
    peak_rss_gb: f64,
}

fn quantile(mut values: Vec<f64>, q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q).round() as usize]
}

fn planner_costs(costs: &[DecisionCost]) -> CostSummary {
    let seconds: Vec<f64> = costs.iter().map(|c| c.seconds).collect();
    let primitives: Vec<f64> = costs.iter().map(|c| c.primitives as f64).collect();
    CostSummary {
        decisions: costs.len(),
        median_seconds: quantile(seconds.clone(), 0.5),
        p90_seconds: quantile(seconds, 0.9),
        median_primitives: quantile(primitives.clone(), 0.5),
        p90_primitives: quantile(primitives, 0.9),
        found_share: costs.iter().filter(|c| c.found).count() as f64 / costs.len().max(1) as f64,
        peak_rss_gb: opg_common::memory::peak_rss_mb().unwrap_or(f64::NAN) / 1024.0,
    }
}

/// Each directory's results, labelled by the directory; an unreadable one is bad input.
fn read_runs(dirs: &[PathBuf]) -> anyhow::Result<Vec<(String, Results)>> {
    dirs.iter()
        .map(|d| {
            report::read_results(d)
                .map(|r| (d.display().to_string(), r))
                .map_err(|e| BadInput(format!("{e:#}")).into())
        })
        .collect()
}

/// `opg-eval merge`: the parts read and checked (`report::merge`) before anything is written,
/// so a refused merge leaves no folder behind.
fn merge(dirs: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let parts = read_runs(dirs)?;
    let merged = report::merge(&parts).map_err(BadInput)?;
    if report::holds_results(out) {
        return Err(BadInput(format!(
            "{} already holds results; choose another --out",
            out.display()
        ))
        .into());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    report::write_results(out, &merged)?;
    let from = parts
        .iter()
        .map(|(dir, r)| {
            let suites: Vec<&str> = r.suites.iter().map(|s| s.suite.as_str()).collect();
            format!("`{dir}` ({})", suites.join(", "))
        })
        .collect::<Vec<_>>()
        .join(" and ");
    let md = report::report_markdown(&merged, &format!("merged by `opg-eval merge` from {from}"));
    std::fs::write(out.join("report.md"), md)
        .with_context(|| format!("writing {}", out.join("report.md").display()))?;
    if let Err(e) = report::draw_plots(out, &merged) {
        eprintln!("opg-eval: plots not drawn: {e}");
    }
    println!(
        "wrote {}, report.md and the plots",
        out.join("results.json").display()
    );
    Ok(())
}

fn compare(dirs: &[PathBuf], charts: Option<&Path>) -> anyhow::Result<()> {
    let runs = read_runs(dirs)?;
    print!("{}", report::compare_table(&runs));
    if let Some(out) = charts {
        std::fs::create_dir_all(out)
            .with_context(|| format!("--charts: creating {}", out.display()))?;
        for file in crate::compare_chart::draw_comparison(out, &runs).map_err(anyhow::Error::msg)? {
            eprintln!("wrote {}", file.display());
        }
    }
    Ok(())
}
