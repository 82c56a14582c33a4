//! `opg-replay bench`: the service under load from separate processes, as in a real run —
//! two writer processes publishing 224 × 224 transitions and one sampler process drawing
//! batches of 16, all against an `opg-replay` child process, on the same cores.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use opg_common::config::Config;
use opg_ipc::wire::{self, fixtures};

use crate::client::{ReplayAdder, ReplaySampler, SampleResult};

/// CPU seconds (user + system) this process has used, from /proc/self/stat.
pub fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th.
    let Some(rest) = stat.rsplit(')').next() else {
        return 0.0;
    };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// Reads a file of length-prefixed wire messages (as `opg-actor export-wire` writes), decoding
/// and so validating each.
pub fn load_messages(path: &Path) -> Result<Vec<opg_common::transition::Transition>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (mut at, mut out) = (0usize, Vec::new());
    while at < bytes.len() {
        let len_bytes = bytes
            .get(at..at + 4)
            .with_context(|| format!("{}: truncated length at byte {at}", path.display()))?;
        let n = u32::from_le_bytes(len_bytes.try_into().expect("4 bytes")) as usize;
        let msg = bytes.get(at + 4..at + 4 + n).with_context(|| {
            format!("{}: message at byte {at} runs past the end", path.display())
        })?;
        out.push(
            wire::decode_transition(msg)
                .with_context(|| format!("{}: message at byte {at}", path.display()))?,
        );
        at += 4 + n;
    }
    if out.is_empty() {
        bail!("{}: no messages", path.display());
    }
    Ok(out)
}

/// One writer process: publishes freshly encoded transitions for `seconds` (or until `items`),
/// at most `rate` per second (0: as fast as it can). The transitions come from `messages`
/// (real simulator output) or are synthetic.
pub fn writer(
    config: &Config,
    id: u32,
    seconds: f64,
    items: u64,
    rate: f64,
    messages: Option<&Path>,
) -> Result<Value> {
    let mut adder = ReplayAdder::connect(
        config,
        &format!("bench-writer-{id}"),
        Duration::from_secs(30),
    )?;
    // A pool of distinct transitions, so compression sees varied content.
    let pool: Vec<opg_common::transition::Transition> = match messages {
        Some(path) => load_messages(path)?,
        None => (0..32)
            .map(|k| fixtures::transition(224, id as u64 * 1000 + k, k % 9 == 8))
            .collect(),
    };
    let start = Instant::now();
    let cpu0 = cpu_seconds();
    let (mut sent, mut encode_s, mut bytes) = (0u64, 0.0f64, 0u64);
    while start.elapsed().as_secs_f64() < seconds && sent < items {
        if rate > 0.0 {
            // Paced: the k-th send is due at k / rate.
            let due = Duration::from_secs_f64(sent as f64 / rate);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let mut t = pool[(sent as usize + id as usize * 7) % pool.len()].clone();
        t.meta.actor_id = id;
        t.meta.global_iteration = sent;
        let e = Instant::now();
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_nanos() as u64;
        let msg = wire::encode_transition_sent_at(&t, now_ns).map_err(anyhow::Error::msg)?;
        encode_s += e.elapsed().as_secs_f64();
        bytes += msg.len() as u64;
        adder.add_encoded(&msg)?;
        sent += 1;
    }
    let wall = start.elapsed().as_secs_f64();
    Ok(
        json!({"role": "writer", "id": id, "sent": sent, "wall_s": wall, "bytes": bytes,
              "cpu_s": cpu_seconds() - cpu0, "encode_compress_s": encode_s}),
    )
}

/// The sampler process: requests batches as fast as replay answers, decodes every item; for
/// `seconds`, or until SIGTERM (the bench sends it once the writers are done).
pub fn sampler(config: &Config, seconds: f64, batch: u32) -> Result<Value> {
    let stop = opg_ipc::shutdown::shutdown_on_signals();
    let mut s = ReplaySampler::connect(config, 1)?;
    let start = Instant::now();
    let cpu0 = cpu_seconds();
    let (mut batches, mut items, mut not_ready, mut decode_s) = (0u64, 0u64, 0u64, 0.0f64);
    while start.elapsed().as_secs_f64() < seconds
        && !stop.load(std::sync::atomic::Ordering::Relaxed)
    {
        match s.sample(batch, None, Duration::from_millis(200))? {
            SampleResult::Batch(b) => {
                let d = Instant::now();
                let mut updates = Vec::with_capacity(b.items.len());
                for it in &b.items {
                    let t = wire::decode_transition(&it.message)?;
                    updates.push((it.key, (t.meta.predicted_q as f64 - 0.5).abs()));
                }
                decode_s += d.elapsed().as_secs_f64();
                s.update_priorities(&updates)?;
                batches += 1;
                items += b.items.len() as u64;
            }
            SampleResult::NotReady(_) => not_ready += 1,
        }
    }
    let wall = start.elapsed().as_secs_f64();
    Ok(
        json!({"role": "sampler", "batches": batches, "items": items, "not_ready": not_ready, "wall_s": wall,
              "cpu_s": cpu_seconds() - cpu0, "decode_s": decode_s}),
    )
}

/// Bytes per second of a plain memcpy on this machine (64 MiB buffers).
pub fn memcpy_bytes_per_s() -> f64 {
    let src = vec![7u8; 64 << 20];
    let mut dst = vec![0u8; 64 << 20];
    let start = Instant::now();
    let mut copied = 0u64;
    while start.elapsed() < Duration::from_millis(300) {
        dst.copy_from_slice(&src);
        copied += src.len() as u64;
        std::hint::black_box(&dst);
    }
    copied as f64 / start.elapsed().as_secs_f64()
}

fn spawn(exe: &Path, args: &[String]) -> Result<Child> {
    Command::new(exe)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

fn last_json_line(child: Child) -> Result<Value> {
    let out = child.wait_with_output()?;
    if !out.status.success() {
        bail!("bench child exited with {}", out.status);
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .context("child printed no JSON")?;
    Ok(serde_json::from_str(line)?)
}

/// What the benchmark runs.
#[derive(Debug, Clone)]
pub struct BenchPlan {
    /// How long writers and sampler run, s.
    pub seconds: f64,
    /// Stop after this many inserts in all.
    pub items: u64,
    /// Total insert rate of the two writers, per second (0: unpaced).
    pub insert_rate: f64,
    /// Real transitions to publish (from `opg-actor export-wire`), or synthetic ones.
    pub messages: Option<std::path::PathBuf>,
    /// Every this many seconds, the service's inserts, items, stored bytes and resident memory
    /// into the report's `trace` (and a line on stderr): the soak's evidence that memory and
    /// item counts stay bounded at capacity.
    pub trace_every: Option<f64>,
}

/// One look at the service during a bench: what it holds and how much memory that takes.
fn trace_point(metrics_addr: std::net::SocketAddr, pid: &str, since: Instant) -> Value {
    let scrape = opg_ipc::metrics::http_get(metrics_addr, "/metrics").unwrap_or_default();
    let metric = |name: &str| {
        scrape
            .lines()
            .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
            .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    json!({
        "s": since.elapsed().as_secs_f64(),
        "inserts": metric("opg_replay_inserts_total"),
        "items": metric("opg_replay_items"),
        "stored_bytes": metric("opg_replay_stored_bytes"),
        "batches": metric("opg_replay_batches_total"),
        "rss_mb": opg_common::memory::rss_mb_of(pid),
    })
}

/// What a trace says about boundedness: the most items held, and the service's memory when
/// it first held that many (the store full) against its largest afterwards, while evictions
/// and sampling went on.
fn bounded_summary(trace: &[Value]) -> Value {
    let f = |p: &Value, k: &str| p[k].as_f64().unwrap_or(0.0);
    let most = trace.iter().map(|p| f(p, "items")).fold(0.0, f64::max);
    let full_at = trace.iter().position(|p| f(p, "items") >= most);
    let after = full_at.map_or(&trace[..0], |i| &trace[i..]);
    json!({
        "items_max": most,
        "inserts": trace.last().map(|p| f(p, "inserts")),
        "rss_mb_when_full": full_at.map(|i| f(&trace[i], "rss_mb")),
        "rss_mb_max_after_full": after.iter().map(|p| f(p, "rss_mb")).fold(0.0, f64::max),
        "rss_mb_end": trace.last().map(|p| f(p, "rss_mb")),
        "stored_bytes_max": trace.iter().map(|p| f(p, "stored_bytes")).fold(0.0, f64::max),
    })
}

/// Samples [`trace_point`] every `every` seconds on a thread of its own until `stop`.
fn trace_service(
    metrics_addr: std::net::SocketAddr,
    pid: String,
    every: f64,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<Vec<Value>> {
    std::thread::spawn(move || {
        let start = Instant::now();
        let mut points = Vec::new();
        let mut next = Duration::ZERO;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if start.elapsed() >= next {
                let point = trace_point(metrics_addr, &pid, start);
                eprintln!("opg-replay bench: {point}");
                points.push(point);
                next += Duration::from_secs_f64(every);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        points.push(trace_point(metrics_addr, &pid, start));
        points
    })
}

/// Runs the whole benchmark; `config_path` is a file the children can read.
pub fn run(config_path: &Path, run_dir: &Path, plan: &BenchPlan) -> Result<Value> {
    let seconds = plan.seconds;
    let exe = std::env::current_exe()?;
    let cfg = config_path.display().to_string();
    let replay = spawn(
        &exe,
        &[
            "--config".into(),
            cfg.clone(),
            "serve".into(),
            "--run-dir".into(),
            run_dir.display().to_string(),
        ],
    )?;
    let replay_pid = replay.id().to_string();
    // Whatever goes wrong below, the service child does not outlive the bench.
    let mut replay = KillOnDrop(replay);
    let replay = &mut replay.0;
    // The service prints one "ready" JSON line once its ports are open.
    let mut lines = BufReader::new(replay.stdout.take().context("replay stdout")?).lines();
    let ready: Value = loop {
        let line = lines
            .next()
            .context("replay exited before it was ready")??;
        if line.starts_with('{') {
            break serde_json::from_str(&line)?;
        }
    };
    let metrics_addr: std::net::SocketAddr = ready["metrics_addr"]
        .as_str()
        .context("metrics address")?
        .parse()?;
    let secs = seconds.to_string();
    let tracing_stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let tracer = plan.trace_every.map(|every| {
        trace_service(
            metrics_addr,
            replay_pid.clone(),
            every,
            tracing_stop.clone(),
        )
    });
    let writers = spawn_writers(&exe, &cfg, plan, &secs)?;
    let sampler = spawn(
        &exe,
        &[
            "--config".into(),
            cfg.clone(),
            "bench-sampler".into(),
            "--seconds".into(),
            secs.clone(),
        ],
    )?;
    let writer_reports: Vec<Value> = writers
        .into_iter()
        .map(last_json_line)
        .collect::<Result<_>>()?;
    // The writers are done (their time or their items): so is the sampler.
    let _ = Command::new("kill")
        .args(["-TERM", &sampler.id().to_string()])
        .status();
    let sampler_report = last_json_line(sampler)?;
    tracing_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let trace = tracer.map(|t| t.join().unwrap_or_default());
    let scrape = opg_ipc::metrics::http_get(metrics_addr, "/metrics")?;
    let replay_rss = opg_common::memory::peak_rss_mb_of(&replay_pid);
    let replay_cpu = proc_cpu_seconds(&replay_pid);
    // Stop the service; it prints its summary (with exact latency quantiles) and snapshots.
    std::process::Command::new("kill")
        .args(["-TERM", &replay_pid])
        .status()?;
    let mut summary = Value::Null;
    for line in lines {
        let line = line?;
        if line.starts_with('{') {
            summary = serde_json::from_str(&line)?;
        }
    }
    replay.wait()?;
    Ok(report(
        plan,
        &scrape,
        &writer_reports,
        &sampler_report,
        summary,
        (replay_rss, replay_cpu),
        trace,
    ))
}

/// The bench's JSON report from what its processes said and the service's last scrape.
fn report(
    plan: &BenchPlan,
    scrape: &str,
    writer_reports: &[Value],
    sampler_report: &Value,
    summary: Value,
    (replay_rss, replay_cpu): (Option<f64>, Option<f64>),
    trace: Option<Vec<Value>>,
) -> Value {
    let metric = |name: &str| -> f64 {
        scrape
            .lines()
            .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0)
    };
    let inserted: f64 = writer_reports
        .iter()
        .map(|w| w["sent"].as_f64().unwrap_or(0.0))
        .sum();
    let wall = writer_reports
        .iter()
        .map(|w| w["wall_s"].as_f64().unwrap_or(0.0))
        .fold(0.0, f64::max);
    let written_bytes: f64 = writer_reports
        .iter()
        .map(|w| w["bytes"].as_f64().unwrap_or(0.0))
        .sum();
    let stored = metric("opg_replay_stored_bytes");
    let raw = metric("opg_replay_raw_bytes");
    let stored_items = metric("opg_replay_items");
    let sampler_wall = sampler_report["wall_s"].as_f64().unwrap_or(1.0);
    json!({
        "writers": 2,
        "insert_rate_target": plan.insert_rate,
        "data": if plan.messages.is_some() { "simulator (opg-actor export-wire)" } else { "synthetic" },
        "batch_size": 16,
        "heightmap_side": 224,
        "seconds": wall,
        "inserts_per_s": inserted / wall,
        "batches_per_s": sampler_report["batches"].as_f64().unwrap_or(0.0) / sampler_wall,
        "p50_ms": summary["insert_latency_p50_ms"],
        "p99_ms": summary["insert_latency_p99_ms"],
        "compression_ratio": if stored > 0.0 { raw / stored } else { 0.0 },
        "stored_bytes_per_transition": if stored_items > 0.0 { stored / stored_items } else { 0.0 },
        "bytes_per_s": written_bytes / wall,
        "memcpy_bytes_per_s": memcpy_bytes_per_s(),
        "replay_items": stored_items,
        "replay_peak_rss_mb": replay_rss,
        "cpu_s": {
            "writers_total": writer_reports.iter().map(|w| w["cpu_s"].as_f64().unwrap_or(0.0)).sum::<f64>(),
            "writers_in_encode_compress_s": writer_reports.iter().map(|w| w["encode_compress_s"].as_f64().unwrap_or(0.0)).sum::<f64>(),
            "service": replay_cpu,
            "sampler_total": sampler_report["cpu_s"],
            "sampler_in_decode_s": sampler_report["decode_s"],
        },
        "sampler": sampler_report,
        "service_summary": summary,
        "bounded": trace.as_deref().map(bounded_summary),
        "trace": trace,
    })
}

/// The two writer processes, each with half the items and half the insert rate.
fn spawn_writers(exe: &Path, cfg: &str, plan: &BenchPlan, secs: &str) -> Result<Vec<Child>> {
    let per_writer = plan.items.div_ceil(2).to_string();
    (0..2)
        .map(|i| {
            let mut args: Vec<String> = vec![
                "--config".into(),
                cfg.to_string(),
                "bench-writer".into(),
                "--id".into(),
                i.to_string(),
                "--seconds".into(),
                secs.to_string(),
                "--items".into(),
                per_writer.clone(),
                "--rate".into(),
                (plan.insert_rate / 2.0).to_string(),
            ];
            if let Some(m) = &plan.messages {
                args.extend(["--messages".into(), m.display().to_string()]);
            }
            spawn(exe, &args)
        })
        .collect()
}

/// Kills (SIGKILL) and reaps a child when dropped, unless it already exited.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// CPU seconds (user + system) process `pid` has used, from /proc.
pub fn proc_cpu_seconds(pid: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit(')').next()?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
}
