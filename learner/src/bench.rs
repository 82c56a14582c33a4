//! `opg-learner bench`: the configured trunk's speed and size on this machine, as one JSON
//! object — inference over every rotation and both heads (what an actor pays per action), one
//! training update at the configured batch size (decode included in `updates_per_s`), the
//! parameter count, the broadcast size, the device and the memory peaks.

use std::time::Instant;

use opg_common::config::Config;
use opg_ipc::replay_protocol::{Batch, BatchItem, BatchStatus};
use opg_ipc::wire::{encode_transition, fixtures};
use opg_policy::input::states_tensor;
use serde::Serialize;

use crate::trainer::{decode_batch, Trainer};

/// The figures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Trunk.
    pub trunk: String,
    /// Device the networks ran on.
    pub device: String,
    /// libtorch CPU threads.
    pub cpu_threads: i32,
    /// Heightmap side.
    pub side: i64,
    /// Rotations per inference.
    pub rotations: usize,
    /// Median ms of one inference: every rotation, both heads, one state.
    pub infer_ms: f64,
    /// Batch size of the training update.
    pub batch_size: usize,
    /// Median ms of one update (forward, backward, optimiser, coordinator).
    pub train_step_ms: f64,
    /// Updates per second including batch decoding (replay messages → tensors).
    pub updates_per_s: f64,
    /// Trainable parameters.
    pub params: i64,
    /// Size of one weights broadcast (safetensors), bytes.
    pub weights_bytes: usize,
    /// Peak resident memory of the process, MB.
    pub peak_rss_mb: f64,
    /// GPU memory the driver reports for this process at the end, MB (GPU runs only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gpu_peak_mb: Option<f64>,
    /// Repetitions behind each median.
    pub iterations: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// This process's GPU memory as `nvidia-smi` reports it, MB.
fn gpu_mb() -> Option<f64> {
    let out = std::process::Command::new("nvidia-smi")
        .args([
            "--query-compute-apps=pid,used_memory",
            "--format=csv,noheader,nounits",
        ])
        .output()
        .ok()?;
    let me = std::process::id().to_string();
    String::from_utf8_lossy(&out.stdout).lines().find_map(|l| {
        let mut parts = l.split(',').map(str::trim);
        (parts.next()? == me).then(|| parts.next()?.parse().ok())?
    })
}

/// Runs the benchmark: `iterations` timed repetitions after `warmup` untimed ones.
pub fn run(config: &Config, iterations: usize, warmup: usize) -> anyhow::Result<BenchReport> {
    let l = &config.learner;
    let device = opg_policy::device::set_up("learner.device", &l.device, l.threads)
        .map_err(anyhow::Error::msg)?;
    let side = config.sim.heightmap_side() as i64;
    tch::manual_seed(config.run.seed as i64);
    let mut trainer = Trainer::new(config, device);
    let weights_bytes = trainer.policy().to_safetensors()?.len();

    // Replay-like batch: encoded synthetic transitions with simulator-like statistics.
    let b = config.learner.batch_size;
    let items: Vec<BatchItem> = (0..b as u64)
        .map(|seed| {
            let t = fixtures::transition(side as u16, seed, seed % 5 == 4);
            BatchItem {
                key: seed,
                probability: 1.0 / b as f64,
                weight: 1.0,
                message: encode_transition(&t).expect("fixture encodes"),
            }
        })
        .collect();
    let batch = Batch {
        sampler_id: 0,
        request_id: 0,
        status: BatchStatus::Ok,
        counts: Default::default(),
        items,
    };

    let sync = || {
        if let tch::Device::Cuda(i) = device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    let one = fixtures::transition(side as u16, 99, false);
    let state = states_tensor(&[&one.state], config.network.depth_scale_m, device);
    let mut infer = Vec::new();
    for i in 0..warmup + iterations {
        let t = Instant::now();
        let q = trainer.policy().dqn().infer(&state);
        let _ = q.max().double_value(&[]); // forces the result, as an actor's argmax does
        sync();
        if i >= warmup {
            infer.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let mut step = Vec::new();
    let mut whole = Vec::new();
    for i in 0..warmup + iterations {
        let t = Instant::now();
        let (decoded, rejected) = decode_batch(&batch, side, config.sim.rotations as i64);
        anyhow::ensure!(rejected.is_empty(), "fixture items rejected: {rejected:?}");
        let s = Instant::now();
        let report = trainer.step(&decoded, 0.5);
        sync();
        if i >= warmup {
            step.push(s.elapsed().as_secs_f64() * 1e3);
            whole.push(t.elapsed().as_secs_f64());
        }
        anyhow::ensure!(report.loss.is_finite(), "non-finite loss in the benchmark");
    }
    Ok(BenchReport {
        trunk: format!("{:?}", config.network.trunk).to_lowercase(),
        device: format!("{device:?}"),
        cpu_threads: tch::get_num_threads(),
        side,
        rotations: config.sim.rotations,
        infer_ms: median(infer),
        batch_size: b,
        train_step_ms: median(step),
        updates_per_s: 1.0 / median(whole),
        params: trainer.policy().parameter_count(),
        weights_bytes,
        peak_rss_mb: opg_common::memory::peak_rss_mb().unwrap_or(0.0),
        gpu_peak_mb: matches!(device, tch::Device::Cuda(_))
            .then(gpu_mb)
            .flatten(),
        iterations,
    })
}
