//! Command-line interface. Each subcommand lives in its own file; this one
//! parses, sets up logging and turns domain errors into one clear line and a
//! non-zero exit code (never a panic trace for bad input).

mod detect;
mod eval;
mod forward;
mod load;
mod model_args;
mod model_info;
mod serve;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub use model_args::ModelArgs;

#[derive(Parser, Debug)]
#[command(
    name = "graspd",
    version,
    about = "Grasp detection for robot cells: MCFG-Net, GR-ConvNet3, GG-CNN, GG-CNN2"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Detect grasps in one RGB-D frame and print them (JSON or text).
    Detect(detect::DetectArgs),
    /// Evaluate a model on a Cornell or Jacquard dataset (rectangle metric).
    Eval(eval::EvalArgs),
    /// Run the network on tensor `x` of a safetensors file; write pos/cos/sin/width.
    Forward(forward::ForwardArgs),
    /// Parameter count, FLOPs per frame, layer table and shapes of a network.
    ModelInfo(model_info::ModelInfoArgs),
    /// Bounded ghz-style load against a graspd server (loopback unless --allow-remote).
    Load(load::LoadArgs),
    /// Serve detection over gRPC and HTTP until SIGINT/SIGTERM.
    Serve(serve::ServeArgs),
    /// Train a network with the paper's recipe (checkpoints, log, plots).
    Train(train::TrainArgs),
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
    init_logging();
    let result = match cli.command {
        Command::Detect(a) => detect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Forward(a) => forward::run(a),
        Command::ModelInfo(a) => model_info::run(a),
        Command::Load(a) => load::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Train(a) => train::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(exit_code(&e))
        }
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

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("GRASPD_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
