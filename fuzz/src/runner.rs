//! The deterministic mutation runner.
//!
//! Input `i` of a run is the `i`-th seed for `i` below the seed count, and after that a
//! mutation of a seed drawn by a generator seeded from (run seed, `i`) alone: a run can start at
//! any index and a stretch can be replayed exactly. Seeds are the target's own plus the inputs
//! kept in `<crash dir>/<target>/` (regressions of crashes found and fixed).
//!
//! A **worker** runs one target in this process: each execution under the target's allocation
//! bound ([`crate::alloc::limited`]) and `catch_unwind`, a panic saved with its input and
//! message. An over-allocation, a stack overflow or a crash in C code ends the worker; the
//! **supervisor** (one child process per target) then replays the stretch since the worker's
//! last progress report, writing each input to `.pending` before running it, so the input
//! that kills the process is kept; then it goes on after it. A worker silent for
//! [`HANG_SECONDS`] is treated the same way (a hang).

use std::io::{BufRead, BufReader, Write};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mutate::{mutate, Seed};
use crate::targets::Target;

/// Seconds without a progress report after which a worker is taken to hang.
pub const HANG_SECONDS: u64 = 30;
/// Panics kept per distinct panic message location and target.
const KEEP_PER_LOCATION: usize = 3;
/// Abnormal ends the supervisor chases per target before it gives up on the target.
const MAX_ABORTS: usize = 5;

/// What one execution did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// The decoder accepted the input.
    Accepted,
    /// The decoder returned an error.
    Rejected,
    /// The target panicked: the panic's message and location.
    Panicked(String),
}

static LAST_PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Records panics instead of printing them (the worker reports each with its input).
pub fn quiet_panics() {
    std::panic::set_hook(Box::new(|info| {
        if let Ok(mut last) = LAST_PANIC.lock() {
            *last = Some(info.to_string());
        }
    }));
}

/// Runs `target` on `input` under its allocation bound.
pub fn execute(target: &Target, input: &[u8]) -> Verdict {
    let bound = (target.bound)(input);
    let result = crate::alloc::limited(bound, || {
        catch_unwind(AssertUnwindSafe(|| (target.run)(input)))
    });
    match result {
        Ok(true) => Verdict::Accepted,
        Ok(false) => Verdict::Rejected,
        Err(_) => {
            let message = LAST_PANIC
                .lock()
                .ok()
                .and_then(|mut m| m.take())
                .unwrap_or_else(|| "panicked (no message recorded)".into());
            Verdict::Panicked(message)
        }
    }
}

/// A target's seeds, its regression inputs included, and how input `i` is made.
#[derive(Debug)]
pub struct Pool {
    seeds: Vec<Seed>,
    run_seed: u64,
}

/// The regression inputs kept for `target` under `crash_dir` (`*.bin`, sorted by name).
pub fn regressions(crash_dir: &Path, target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let Ok(entries) = std::fs::read_dir(crash_dir.join(target)) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .collect();
    files.sort();
    files
        .into_iter()
        .filter_map(|p| std::fs::read(&p).ok().map(|b| (p, b)))
        .collect()
}

impl Pool {
    /// The pool of `target` for a run seeded with `run_seed`.
    pub fn new(target: &Target, run_seed: u64, crash_dir: &Path) -> Self {
        let mut seeds = (target.seeds)();
        seeds.extend(
            regressions(crash_dir, target.name)
                .into_iter()
                .map(|(_, b)| Seed::raw(b)),
        );
        Pool { seeds, run_seed }
    }

    /// The seeds.
    pub fn seeds(&self) -> &[Seed] {
        &self.seeds
    }

    /// Input `i`.
    pub fn input(&self, target: &Target, i: u64) -> Vec<u8> {
        if let Some(seed) = self.seeds.get(i as usize) {
            return seed.bytes.clone();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.run_seed, i));
        let seed = &self.seeds[rng.random_range(0..self.seeds.len())];
        let mut out = mutate(&mut rng, seed, &self.seeds, &target.grammar);
        out.truncate(target.max_len);
        out
    }
}

/// SplitMix64 of a combination: an independent stream per (run seed, input index).
fn mix(seed: u64, i: u64) -> u64 {
    let mut z = seed ^ i.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// How long a worker runs, and from where.
#[derive(Debug, Clone)]
pub struct Budget {
    /// The run seed.
    pub seed: u64,
    /// First input index.
    pub start: u64,
    /// Most executions (None: no limit).
    pub execs: Option<u64>,
    /// Most seconds.
    pub seconds: f64,
}

/// Saves a crashing input as `<dir>/<target>/<kind>-<crc>.bin` with its message beside it in
/// a `.txt`; returns the path.
pub fn save_crash(
    crash_dir: &Path,
    target: &str,
    kind: &str,
    input: &[u8],
    message: &str,
) -> std::io::Result<PathBuf> {
    let dir = crash_dir.join(target);
    std::fs::create_dir_all(&dir)?;
    let path = dir.join(format!("{kind}-{:08x}.bin", crc32fast::hash(input)));
    std::fs::write(&path, input)?;
    std::fs::write(path.with_extension("txt"), message)?;
    Ok(path)
}

/// The location part of a panic message (`panicked at file:line:col:`), to tell bugs apart.
fn location(message: &str) -> &str {
    message.split(['\n']).next().unwrap_or(message)
}

/// Runs `target` in this process and reports on `out`, one line each:
/// `progress <next index> <execs>` now and then, `crash <index> <path> <message>` for each
/// panic kept, `done <next index> <execs> <accepted> <panics> <seconds>` at the end. With
/// `trace`, each input is written to `<crash dir>/<target>/.pending` (and its index to `out`)
/// before it runs.
pub fn work(
    target: &Target,
    budget: &Budget,
    crash_dir: &Path,
    trace: bool,
    out: &mut impl Write,
) -> std::io::Result<()> {
    quiet_panics();
    let pool = Pool::new(target, budget.seed, crash_dir);
    // Warm-up outside any limit: lazy statics (mesh library, the tiny policy) are built once.
    for seed in pool.seeds() {
        let _ = catch_unwind(AssertUnwindSafe(|| (target.run)(&seed.bytes)));
    }
    let pending = crash_dir.join(target.name).join(".pending");
    if trace {
        std::fs::create_dir_all(crash_dir.join(target.name))?;
    }
    let started = Instant::now();
    let mut last_report = started;
    let (mut execs, mut accepted, mut panics) = (0u64, 0u64, 0u64);
    let mut kept: Vec<(String, usize)> = Vec::new();
    let mut i = budget.start;
    loop {
        if budget.execs.is_some_and(|n| execs >= n) {
            break;
        }
        if execs % 64 == 0 {
            let now = Instant::now();
            if now.duration_since(started).as_secs_f64() >= budget.seconds {
                break;
            }
            if now.duration_since(last_report) >= Duration::from_millis(200) {
                writeln!(out, "progress {i} {execs}")?;
                out.flush()?;
                last_report = now;
            }
        }
        let input = pool.input(target, i);
        if trace {
            std::fs::write(&pending, &input)?;
            writeln!(out, "trace {i}")?;
            out.flush()?;
        }
        match execute(target, &input) {
            Verdict::Accepted => accepted += 1,
            Verdict::Rejected => {}
            Verdict::Panicked(message) => {
                panics += 1;
                let at = location(&message).to_string();
                let seen = match kept.iter_mut().find(|(l, _)| *l == at) {
                    Some((_, n)) => {
                        *n += 1;
                        *n
                    }
                    None => {
                        kept.push((at, 1));
                        1
                    }
                };
                if seen <= KEEP_PER_LOCATION {
                    let path = save_crash(crash_dir, target.name, "panic", &input, &message)?;
                    writeln!(
                        out,
                        "crash {i} {} {}",
                        path.display(),
                        message.replace('\n', " | ")
                    )?;
                }
            }
        }
        execs += 1;
        i += 1;
    }
    if trace {
        let _ = std::fs::remove_file(&pending);
    }
    writeln!(
        out,
        "done {i} {execs} {accepted} {panics} {:.3}",
        started.elapsed().as_secs_f64()
    )?;
    out.flush()
}

/// One target's totals over a supervised run.
#[derive(Debug, Clone, Default)]
pub struct Totals {
    /// Executions.
    pub execs: u64,
    /// Inputs the decoder accepted.
    pub accepted: u64,
    /// Seconds spent executing.
    pub seconds: f64,
    /// Panics caught.
    pub panics: u64,
    /// Ends of the process (over-allocation, stack overflow, abort) and hangs.
    pub aborts: u64,
    /// Saved crash inputs, with what happened.
    pub crashes: Vec<String>,
}

/// What one worker process reported before it ended.
#[derive(Debug, Default)]
struct WorkerEnd {
    /// Next index it had reached by its last progress or trace line.
    reached: u64,
    /// Its `done` line's figures: (next index, execs, accepted, panics, seconds).
    done: Option<(u64, u64, u64, u64, f64)>,
    /// Index of the last input traced.
    traced: Option<u64>,
    /// Crash lines.
    crashes: Vec<String>,
    /// The end of its standard error.
    stderr_tail: String,
    /// Whether it was killed for silence.
    hung: bool,
}

/// Spawns a worker and follows it to its end.
fn follow_worker(exe: &Path, args: &[String], start: u64) -> std::io::Result<WorkerEnd> {
    let mut child = Command::new(exe)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let stdout = child.stdout.take().expect("piped");
    let stderr = child.stderr.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let err_reader = std::thread::spawn(move || {
        let mut tail = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            tail.push_str(&line);
            tail.push('\n');
            if tail.len() > 8192 {
                tail.drain(..tail.len() - 4096);
            }
        }
        tail
    });
    let mut end = WorkerEnd {
        reached: start,
        ..WorkerEnd::default()
    };
    loop {
        match rx.recv_timeout(Duration::from_secs(HANG_SECONDS)) {
            Ok(line) => {
                let words: Vec<&str> = line.splitn(4, ' ').collect();
                let num = |k: usize| words.get(k).and_then(|w| w.parse::<u64>().ok());
                match words[0] {
                    "progress" => end.reached = num(1).unwrap_or(end.reached),
                    "trace" => end.traced = num(1),
                    "crash" => end.crashes.push(words[1..].join(" ")),
                    "done" => {
                        let f: Vec<&str> = line.split(' ').collect();
                        let n =
                            |k: usize| f.get(k).and_then(|w| w.parse::<u64>().ok()).unwrap_or(0);
                        let secs = f.get(5).and_then(|w| w.parse::<f64>().ok()).unwrap_or(0.0);
                        end.done = Some((n(1), n(2), n(3), n(4), secs));
                    }
                    _ => {}
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                end.hung = true;
                let _ = child.kill();
                break;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    let status = child.wait()?;
    let _ = reader.join();
    end.stderr_tail = err_reader.join().unwrap_or_default();
    if !status.success() && !end.hung {
        end.done = None;
    }
    if !status.success() {
        end.stderr_tail = format!("{status}\n{}", end.stderr_tail);
    }
    Ok(end)
}

/// What the supervisor runs for one target.
#[derive(Debug, Clone)]
pub struct Supervised {
    /// The run seed.
    pub seed: u64,
    /// Most executions (None: no limit).
    pub execs: Option<u64>,
    /// Seconds for the target.
    pub seconds: f64,
    /// Where crash inputs go.
    pub crash_dir: PathBuf,
}

fn worker_args(
    target: &str,
    s: &Supervised,
    start: u64,
    execs: Option<u64>,
    seconds: f64,
    trace: bool,
) -> Vec<String> {
    let mut a = vec![
        "worker".to_string(),
        "--target".into(),
        target.into(),
        "--seed".into(),
        s.seed.to_string(),
        "--start".into(),
        start.to_string(),
        "--seconds".into(),
        format!("{seconds:.3}"),
        "--crash-dir".into(),
        s.crash_dir.display().to_string(),
    ];
    if let Some(n) = execs {
        a.extend(["--execs".into(), n.to_string()]);
    }
    if trace {
        a.push("--trace".into());
    }
    a
}

/// Runs one target in worker processes of `exe` (this binary) until its budget is spent,
/// chasing every abnormal end down to the input that caused it.
pub fn supervise(exe: &Path, target: &Target, s: &Supervised) -> std::io::Result<Totals> {
    let mut totals = Totals::default();
    let mut start = 0u64;
    let began = Instant::now();
    while totals.aborts < MAX_ABORTS as u64 {
        let left = s.seconds - began.elapsed().as_secs_f64();
        let execs_left = s.execs.map(|n| n.saturating_sub(totals.execs));
        if left <= 0.0 || execs_left == Some(0) {
            break;
        }
        let args = worker_args(target.name, s, start, execs_left, left, false);
        let spawned = Instant::now();
        let end = follow_worker(exe, &args, start)?;
        totals.crashes.extend(end.crashes.iter().cloned());
        if let Some((_, execs, accepted, panics, secs)) = end.done.filter(|_| !end.hung) {
            totals.execs += execs;
            totals.accepted += accepted;
            totals.panics += panics;
            totals.seconds += secs;
            break;
        }
        // The worker died or hung somewhere after `reached`: count what it did by its last
        // report, then replay from there, tracing.
        totals.aborts += 1;
        totals.execs += end.reached - start;
        totals.seconds += spawned.elapsed().as_secs_f64();
        let window = 1 << 20;
        let traced = follow_worker(
            exe,
            &worker_args(
                target.name,
                s,
                end.reached,
                Some(window),
                4.0 * HANG_SECONDS as f64,
                true,
            ),
            end.reached,
        )?;
        let pending = s.crash_dir.join(target.name).join(".pending");
        match (
            traced.done.is_none() || traced.hung,
            traced.traced,
            std::fs::read(&pending),
        ) {
            (true, Some(index), Ok(input)) => {
                let kind = if traced.hung { "hang" } else { "abort" };
                let path =
                    save_crash(&s.crash_dir, target.name, kind, &input, &traced.stderr_tail)?;
                let _ = std::fs::remove_file(&pending);
                let first = traced
                    .stderr_tail
                    .lines()
                    .find(|l| !l.trim().is_empty())
                    .unwrap_or("");
                totals
                    .crashes
                    .push(format!("{index} {} {kind}: {first}", path.display()));
                start = index + 1;
            }
            _ => {
                totals.crashes.push(format!(
                    "{} (ended abnormally; not reproduced from input {}): {}",
                    target.name,
                    end.reached,
                    end.stderr_tail.lines().next().unwrap_or("")
                ));
                start = end.reached + window;
            }
        }
    }
    Ok(totals)
}
