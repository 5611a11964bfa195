//! Command-line interface. Each subcommand lives in its own file; this one
//! parses, sets up logging and turns domain errors into one clear line and a
//! non-zero exit code (never a panic trace for bad input).

mod agree;
mod bench;
mod bn_stats;
mod camera;
mod detect;
mod eval;
mod forward;
mod load;
mod model_args;
mod model_info;
mod refit_heads;
mod serve;
mod synth;
mod token;
mod train;

use std::process::ExitCode;
use std::sync::OnceLock;

use clap::{Parser, Subcommand};

pub use model_args::{DeviceArgs, FrameSelection, ModelArgs};

#[derive(Parser, Debug)]
#[command(
    name = "graspd",
    version,
    about = "Grasp detection for robot cells: MCFG-Net, GR-ConvNet3, GG-CNN, GG-CNN2"
)]
struct Cli {
    /// Worker threads for the network (rayon pool and candle). Default: serve's
    /// `server.threads`, else RAYON_NUM_THREADS, else every core.
    #[arg(long, global = true, env = "GRASPD_THREADS")]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Detect grasps in one RGB-D frame and print them (JSON or text).
    Detect(detect::DetectArgs),
    /// Evaluate a model on a Cornell or Jacquard dataset (rectangle metric).
    Eval(eval::EvalArgs),
    /// How often one model's top grasps match another's, from two eval reports.
    Agree(agree::AgreeArgs),
    /// Run the network on tensor `x` of a safetensors file; write pos/cos/sin/width.
    Forward(forward::ForwardArgs),
    /// Parameter count, FLOPs per frame, layer table and shapes of a network.
    ModelInfo(model_info::ModelInfoArgs),
    /// Bounded ghz-style load against a graspd server (loopback unless --allow-remote).
    Load(load::LoadArgs),
    /// Serve detection over gRPC and HTTP until SIGINT/SIGTERM.
    Serve(serve::ServeArgs),
    /// Train a network with the paper's recipe (checkpoints, log, plots).
    Train(Box<train::TrainArgs>),
    /// Recompute a network's BatchNorm running statistics over frames as the
    /// service sees them (precise BN); writes new weights.
    BnStats(bn_stats::BnStatsArgs),
    /// Solve a network's angle heads (cos 2θ, sin 2θ) by least squares over
    /// labelled frames as the service sees them; writes new weights.
    RefitHeads(refit_heads::RefitHeadsArgs),
    /// Write synthetic Cornell-format RGB-D tabletop scenes with ground-truth grasps.
    Synth(synth::SynthArgs),
    /// A new bearer token for security.tokens_file (printed once; only its hash is stored).
    Token(token::TokenArgs),
    /// Time network forwards, per-layer costs and the work around them.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Import camera profiles from ROS / OpenCV / RealSense / hand-eye calibration files, or export them.
    #[command(subcommand)]
    Camera(camera::CameraCommand),
}

/// Output format of the reporting commands.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Format {
    #[default]
    Text,
    Json,
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Serve(_)) {
        quiet_on_closed_pipe();
    }
    // `serve` sets logging up from its configuration once that is loaded.
    if !matches!(cli.command, Command::Serve(_)) {
        let level = std::env::var("GRASPD_LOG").unwrap_or_else(|_| "warn".into());
        init_logging(&level, crate::config::LogFormat::Text, None);
    }
    if let Err(e) = requested_threads(&cli).and_then(init_threads) {
        eprintln!("error: {e}");
        return ExitCode::from(exit_code(&e));
    }
    let result = match cli.command {
        Command::Detect(a) => detect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Agree(a) => agree::run(a),
        Command::Forward(a) => forward::run(a),
        Command::ModelInfo(a) => model_info::run(a),
        Command::Load(a) => load::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Train(a) => train::run(*a),
        Command::BnStats(a) => bn_stats::run(a),
        Command::RefitHeads(a) => refit_heads::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Token(a) => token::run(a),
        Command::Bench(c) => bench::run(c),
        Command::Camera(c) => camera::run(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// `graspd model-info --format json | head` must end quietly when `head`
/// closes the pipe. Rust ignores SIGPIPE, so the write fails and `println!`
/// panics; restoring the default action ends the process the way other Unix
/// tools end there. Not for `serve`, whose sockets' EPIPE must stay an error.
fn quiet_on_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to SIG_DFL installs no handler
    // and runs before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Bad input (the caller can fix it) exits 2; everything else 1.
fn exit_code(e: &crate::Error) -> u8 {
    use crate::Error::*;
    match e {
        InvalidInput(_)
        | Decode { .. }
        | WeightsMismatch(_)
        | UnknownModel(_)
        | Config(_)
        | Io { .. } => 2,
        Tensor(_) => 1,
    }
}

static THREADS: OnceLock<usize> = OnceLock::new();

/// The flag (or GRASPD_THREADS); for `serve` without one, the config's
/// `server.threads` (0 there means the default).
fn requested_threads(cli: &Cli) -> crate::Result<Option<usize>> {
    if cli.threads.is_some() {
        return Ok(cli.threads);
    }
    if let Command::Serve(a) = &cli.command {
        let cfg = crate::config::Config::load(a.config.as_deref(), &a.overrides()?)?;
        return Ok(Some(cfg.server.threads).filter(|&n| n > 0));
    }
    Ok(None)
}

/// Size the rayon global pool and candle's thread count before any tensor op
/// runs. `None` keeps RAYON_NUM_THREADS if set, else uses every core.
/// Returns the count in use; later calls (tests) keep the first pool.
pub fn init_threads(requested: Option<usize>) -> crate::Result<usize> {
    let from_env = || {
        std::env::var("RAYON_NUM_THREADS")
            .ok()
            .and_then(|s| s.trim().parse::<usize>().ok())
            .filter(|&n| n > 0)
    };
    let n = match requested {
        Some(0) => return Err(crate::Error::invalid("--threads must be at least 1")),
        Some(n) if n > 1024 => {
            return Err(crate::Error::invalid(format!(
                "--threads {n} is more than 1024"
            )))
        }
        Some(n) => n,
        None => from_env().unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        }),
    };
    if let Some(&set) = THREADS.get() {
        return Ok(set);
    }
    // candle reads RAYON_NUM_THREADS on every op (gemm's thread count, its
    // parallel loops); set here, on the main thread, before any other starts.
    std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    // Err means a pool already exists (an embedding program built one): keep it.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global();
    Ok(*THREADS.get_or_init(|| n))
}

/// Threads in use (after [`init_threads`]; before it, what rayon would use).
pub fn threads() -> usize {
    THREADS
        .get()
        .copied()
        .unwrap_or_else(rayon::current_num_threads)
}

/// Logs to stderr: `filter` is a tracing `EnvFilter` directive (an invalid one
/// falls back to `warn`; `graspd serve` validated its own before this), lines are
/// text or one JSON object each. A second call is a no-op.
///
/// With `traces`, graspd's info-level spans also go to OpenTelemetry, whatever
/// the log filter says (a quiet log must not empty the traces).
pub(crate) fn init_logging(
    filter: &str,
    format: crate::config::LogFormat,
    traces: Option<opentelemetry_sdk::trace::SdkTracer>,
) {
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    use tracing_subscriber::Layer as _;
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let fmt = tracing_subscriber::fmt::layer().with_writer(std::io::stderr);
    let fmt = match format {
        crate::config::LogFormat::Text => fmt.boxed(),
        crate::config::LogFormat::Json => fmt.json().with_current_span(true).boxed(),
    };
    let otel = traces.map(|t| {
        let graspd =
            tracing_subscriber::filter::Targets::new().with_target("graspd", tracing::Level::INFO);
        tracing_opentelemetry::layer()
            .with_tracer(t)
            .with_filter(graspd)
    });
    let _ = tracing_subscriber::registry()
        .with(fmt.with_filter(filter))
        .with(otel)
        .try_init();
}
