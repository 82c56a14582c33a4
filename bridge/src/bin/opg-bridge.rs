//! `opg-bridge`: one host's end of the cross-host link (see the `opg_bridge` crate).
//! `opg-launch --listen` and `opg-launch --role actors --connect` start it; it prints a ready
//! JSON line (the actor host's with its `host_index`) and a summary line at exit.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use clap::Subcommand;
use opg_bridge::actor_host::{ActorHostError, ActorHostOptions};
use opg_bridge::bench::tls_baseline::{MessageStream, Transport};
use opg_bridge::learner_host::LearnerHostOptions;
use opg_bridge::link::{check_endpoint, TlsFiles, DEFAULT_LISTEN};
use opg_common::cli::{init_tracing, EXIT_BAD_INPUT};
use opg_ipc::shutdown::shutdown_on_signals;

type Cli = opg_common::cli::Tool<Command>;

const ABOUT: &str = "OPG cross-host bridge: an actor host's transitions to the learner host over Zenoh, weights and control back";

#[derive(Debug, Subcommand)]
enum Command {
    /// The learner host's end: listen for actor hosts, hand their data to replay and the learner.
    Learner {
        /// Endpoint to listen on (TLS only).
        #[arg(long, default_value = DEFAULT_LISTEN)]
        listen: String,
        /// Folder with ca.pem, host.pem and host.key (ops/tls/make-certs.sh).
        #[arg(long)]
        tls_dir: PathBuf,
        /// Run directory of the bridge (its host register).
        #[arg(long)]
        run_dir: PathBuf,
    },
    /// An actor host's end: join the learner host, send the local actors' data.
    Actors {
        /// The learner host's endpoint.
        #[arg(long)]
        connect: String,
        /// Folder with ca.pem, host.pem and host.key.
        #[arg(long)]
        tls_dir: PathBuf,
        /// This host's run directory.
        #[arg(long)]
        run_dir: PathBuf,
        /// This host's name in the run (`opg-launch --role actors` passes its `--host`, whose
        /// default is the machine's host name).
        #[arg(long)]
        host: String,
        /// Actors this host runs.
        #[arg(long)]
        actors: u32,
    },
    /// Measure the bridge between network namespaces (root; else on loopback): transitions/s
    /// against a plain TLS stream, weights publish → use on three hosts, peak memory.
    Bench(BenchArgs),
    /// The bench's baselines, receiving end (the bench starts it).
    #[command(hide = true)]
    BenchTlsSink {
        #[arg(long, value_enum)]
        transport: Transport,
        #[arg(long)]
        listen: String,
        #[arg(long)]
        tls_dir: PathBuf,
    },
    /// The bench's baselines, sending end (the bench starts it).
    #[command(hide = true)]
    BenchTlsSource {
        #[arg(long, value_enum)]
        transport: Transport,
        #[arg(long)]
        connect: String,
        #[arg(long)]
        server_name: String,
        #[arg(long)]
        tls_dir: PathBuf,
        #[arg(long)]
        messages: PathBuf,
        #[arg(long)]
        bytes: u64,
        #[arg(long)]
        chunk_bytes: usize,
    },
}

#[derive(Debug, clap::Args)]
struct BenchArgs {
    /// Transitions per throughput measure.
    #[arg(long, default_value_t = 4000)]
    transitions: u64,
    /// Real transitions to send (`opg-actor export-wire`); simulated afresh if not given.
    #[arg(long)]
    messages: Option<PathBuf>,
    /// A weights file to broadcast as it is (e.g. a checkpoint's policy.safetensors); repeatable.
    #[arg(long)]
    weights_file: Vec<PathBuf>,
    /// Random weight payloads of these sizes, bytes (the paper profile's weights are 33 MB).
    #[arg(long, value_delimiter = ',', default_value = "33000000")]
    weights_bytes: Vec<usize>,
    /// Versions broadcast per payload.
    #[arg(long, default_value_t = 5)]
    versions: u32,
    /// `tc netem` arguments for the second pass ("" for none).
    #[arg(long, default_value = "delay 5ms rate 1gbit")]
    netem: String,
    /// The certificate script.
    #[arg(long, default_value = "ops/tls/make-certs.sh")]
    make_certs: PathBuf,
    /// Keep the processes' logs in this folder.
    #[arg(long)]
    logs: Option<PathBuf>,
    /// Also write the JSON report here.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() {
    let cli = Cli::parse_for("opg-bridge", ABOUT);
    init_tracing();
    let config = cli.config.load_or_exit("opg-bridge");
    let Some(command) = cli.command else {
        eprintln!("opg-bridge: say `learner` or `actors` (see --help)");
        std::process::exit(EXIT_BAD_INPUT);
    };
    let bad_input = |message: String| -> ! {
        eprintln!("opg-bridge: {message}");
        std::process::exit(EXIT_BAD_INPUT)
    };
    let shutdown = shutdown_on_signals();
    let say = |line: serde_json::Value| {
        // Whoever started us may have gone; the bridge runs on regardless.
        let _ = writeln!(std::io::stdout(), "{line}");
        let _ = std::io::stdout().flush();
    };
    let result = match command {
        Command::Bench(args) => bench(config, args, say),
        Command::BenchTlsSink {
            transport,
            listen,
            tls_dir,
        } => TlsFiles::in_dir(&tls_dir)
            .and_then(|tls| opg_bridge::bench::tls_baseline::sink(transport, &listen, &tls))
            .map(say),
        Command::BenchTlsSource {
            transport,
            connect,
            server_name,
            tls_dir,
            messages,
            bytes,
            chunk_bytes,
        } => baseline_source(
            transport,
            &connect,
            &server_name,
            &tls_dir,
            &messages,
            bytes,
            chunk_bytes,
        )
        .map(say),
        Command::Learner {
            listen,
            tls_dir,
            run_dir,
        } => {
            if let Err(e) = check_endpoint(&listen) {
                bad_input(format!("--listen: {e:#}"));
            }
            let tls = TlsFiles::in_dir(&tls_dir).unwrap_or_else(|e| bad_input(format!("{e:#}")));
            let options = LearnerHostOptions {
                listen,
                tls,
                run_dir,
            };
            opg_bridge::learner_host::run(&config, &options, shutdown, |addr| {
                say(serde_json::json!({"ready": true, "metrics_addr": addr.to_string()}))
            })
            .map(|s| say(serde_json::json!({"bridge": "learner", "summary": s})))
        }
        Command::Actors {
            connect,
            tls_dir,
            run_dir,
            host,
            actors,
        } => {
            if let Err(e) = check_endpoint(&connect) {
                bad_input(format!("--connect: {e:#}"));
            }
            let tls = TlsFiles::in_dir(&tls_dir).unwrap_or_else(|e| bad_input(format!("{e:#}")));
            if !opg_ipc::bridge_protocol::valid_host_name(&host) {
                bad_input(format!(
                    "--host `{host}`: a host name is 1 to 63 letters, digits, `.`, `_` or `-`"
                ));
            }
            let options = ActorHostOptions {
                host,
                connect,
                tls,
                run_dir,
                actors,
                drain_timeout: Duration::from_secs(20),
            };
            match opg_bridge::actor_host::run(&config, &options, shutdown, |index, addr| {
                say(
                    serde_json::json!({"ready": true, "metrics_addr": addr.to_string(),
                                       "host_index": index}),
                )
            }) {
                Ok(s) => {
                    say(serde_json::json!({"bridge": "actors", "summary": s}));
                    Ok(())
                }
                Err(ActorHostError::Refused(reason)) => {
                    bad_input(format!("the learner host refused this host: {reason}"))
                }
                Err(ActorHostError::Failed(e)) => Err(e),
            }
        }
    };
    if let Err(e) = result {
        eprintln!("opg-bridge: {e:#}");
        std::process::exit(1);
    }
}

fn bench(
    config: opg_common::config::Config,
    args: BenchArgs,
    say: impl Fn(serde_json::Value),
) -> anyhow::Result<()> {
    let plan = opg_bridge::bench::BenchPlan {
        transitions: args.transitions,
        messages: args.messages,
        weights_files: args.weights_file,
        weights_sizes: args.weights_bytes,
        versions: args.versions.max(1),
        netem: args.netem,
        make_certs: args.make_certs,
        logs: args.logs,
        config,
    };
    let report = opg_bridge::bench::run(&plan)?;
    if let Some(out) = &args.out {
        std::fs::write(out, serde_json::to_string_pretty(&report)?)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", out.display()))?;
    }
    say(report);
    Ok(())
}

fn baseline_source(
    transport: Transport,
    connect: &str,
    server_name: &str,
    tls_dir: &std::path::Path,
    messages: &std::path::Path,
    bytes: u64,
    chunk_bytes: usize,
) -> anyhow::Result<serde_json::Value> {
    let tls = TlsFiles::in_dir(tls_dir)?;
    let pool: Vec<Vec<u8>> = opg_replay::bench::load_messages(messages)?
        .iter()
        .map(|t| opg_ipc::wire::encode_transition(t).map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<_>>()?;
    let stream = MessageStream {
        messages: &pool,
        bytes,
        chunk_bytes,
    };
    opg_bridge::bench::tls_baseline::source(transport, connect, server_name, &tls, &stream)
}
