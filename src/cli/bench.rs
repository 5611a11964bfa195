//! `graspd bench forward`: forward timings per batch size, the sgemm peak of
//! this machine, per-layer timings and the non-network costs of one frame.
//! `graspd bench train`: ms per training step and peak RSS.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use clap::{Args, Subcommand};

use super::{DeviceArgs, Format, ModelArgs};
use crate::bench::{self, layers::format_table, BenchReport, RunPlan};
use crate::error::{Error, Result};
use crate::model::{weights, Arch, ModelSpec};

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Eval forwards of one network: ms per frame (median/min/max) and GFLOP/s per
    /// batch size, with the sgemm peak and the non-network costs of a 640x480 frame.
    Forward(BenchForwardArgs),
    /// Training steps of one network (train-mode forward, smooth-L1, backward,
    /// Adam: the step `graspd train` takes): ms per step (median/min/max) per
    /// batch size and the peak resident memory. Random weights and batches.
    Train(BenchTrainArgs),
}

#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Comma-separated batch sizes.
    #[arg(long, default_value = "4,16")]
    pub batch: String,
    /// Timed steps per batch size.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Untimed steps before them (at least 1 is always run: its time is
    /// reported apart as the first step's).
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Network input side (same as --input-size).
    #[arg(long)]
    pub size: Option<usize>,
    /// Dropout before the heads (default: the architecture's preset, as `graspd train`).
    #[arg(long)]
    pub dropout: Option<f32>,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
}

#[derive(Args, Debug)]
pub struct BenchForwardArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Comma-separated batch sizes.
    #[arg(long, default_value = "1")]
    pub batch: String,
    /// Timed forwards per batch size.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Untimed forwards before them.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Network input side (same as --input-size).
    #[arg(long)]
    pub size: Option<usize>,
    /// Time the full-frame input of a WIDTHxHEIGHT frame instead (e.g.
    /// 640x480: `--geometry full`, padded to the network's multiple).
    #[arg(long, value_name = "WxH", conflicts_with = "size")]
    pub frame: Option<String>,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
    /// Also time each layer of one forward at the first batch size, as
    /// inference runs it (fused kernels: a folded BatchNorm shows about 0 ms).
    #[arg(long)]
    pub layers: bool,
    /// With --layers: time every layer as its own op instead (no fusion).
    #[arg(long, requires = "layers")]
    pub unfused: bool,
    /// Side of the square f32 matmul that measures the sgemm peak.
    #[arg(long, default_value_t = 2048)]
    pub sgemm_size: usize,
    /// Write random weights (BatchNorm statistics randomised too, so parity
    /// checks exercise them) to FILE as safetensors and exit.
    #[arg(long, value_name = "FILE")]
    pub save_weights: Option<PathBuf>,
}

pub fn run(c: BenchCommand) -> Result<()> {
    match c {
        BenchCommand::Forward(a) => forward(a),
        BenchCommand::Train(a) => train(a),
    }
}

fn spec_of(model: &ModelArgs, size: Option<usize>) -> Result<ModelSpec> {
    let mut spec = model.resolve()?.spec();
    if let Some(s) = size {
        if model.input_size.is_some_and(|i| i != s) {
            return Err(Error::invalid("--size and --input-size disagree"));
        }
        spec.input_size = s;
        spec.validate()?;
    }
    Ok(spec)
}

/// (height, width) of the padded network input for a `WxH` frame.
fn full_frame_input(frame: &str, multiple: usize) -> Result<(usize, usize)> {
    let (w, h) = super::synth::parse_size("--frame", frame)?;
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        return Err(Error::invalid(format!(
            "--frame {frame:?}: sides must be 1..=8192"
        )));
    }
    Ok(crate::preprocess::full_frame_sides(
        w as usize, h as usize, multiple,
    ))
}

fn forward(a: BenchForwardArgs) -> Result<()> {
    let spec = spec_of(&a.model, a.size)?;
    // Saving random weights needs no GPU: they are written from the CPU.
    let dev = if a.save_weights.is_some() {
        a.device.spec()?;
        Device::Cpu
    } else {
        a.device.open()?
    };
    if let Some(path) = &a.save_weights {
        let (varmap, _) = weights::build_random(&spec, &dev)?;
        randomize_batch_norm(&varmap)?;
        weights::save_varmap(&varmap, path)?;
        eprintln!("wrote random {} weights to {}", spec.id(), path.display());
        return Ok(());
    }
    let batches = bench::parse_batches(&a.batch)?;
    let plan = RunPlan {
        warmup: a.warmup,
        runs: a.runs,
    };
    plan.validate()?;
    if a.sgemm_size == 0 {
        return Err(Error::invalid("--sgemm-size must be at least 1"));
    }
    let net = match &a.model.weights {
        Some(w) => weights::load_network(&spec, w, &dev)?,
        None => weights::random_inference_network(&spec, &dev)?,
    };
    let threads = super::threads();
    let hw = match &a.frame {
        None => (spec.input_size, spec.input_size),
        Some(f) => full_frame_input(f, spec.input_multiple())?,
    };
    eprintln!(
        "bench {} at {}x{} (width x height), batches {batches:?}, {threads} threads, {} warm-up + {} runs",
        spec.id(),
        hw.1,
        hw.0,
        a.warmup,
        a.runs
    );
    let sgemm = bench::sgemm_peak_gflops(a.sgemm_size, 3, &dev)?;
    let results = bench::bench_forward(net.as_ref(), &spec, hw, &batches, threads, plan, &dev)?;
    let nn_plan = RunPlan {
        warmup: 1,
        runs: a.runs.max(5),
    };
    let mut non_network = bench::non_network_costs(&spec, nn_plan, &dev)?;
    if spec.arch == Arch::McfgNet {
        let r = results.iter().find(|r| r.batch == 1).unwrap_or(&results[0]);
        non_network.relate_to(r.ms_per_frame_median);
    }
    let layers = if a.layers {
        Some(bench::layer_timings(
            net.as_ref(),
            &spec,
            batches[0],
            a.runs,
            !a.unfused,
            &dev,
        )?)
    } else {
        None
    };
    let report = BenchReport {
        results,
        sgemm_peak_gflops: sgemm,
        non_network,
        layers,
    };
    match a.format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        ),
        Format::Text => print_text(&report, a.sgemm_size),
    }
    Ok(())
}

fn train(a: BenchTrainArgs) -> Result<()> {
    let mut spec = spec_of(&a.model, a.size)?;
    if let Some(p) = a.dropout {
        spec.dropout = p;
        spec.validate()?;
    }
    let batches = bench::parse_batches(&a.batch)?;
    let plan = RunPlan {
        warmup: a.warmup,
        runs: a.runs,
    };
    let threads = super::threads();
    eprintln!(
        "bench train {} at {}x{}, batches {batches:?}, {threads} threads, {} warm-up + {} runs",
        spec.id(),
        spec.input_size,
        spec.input_size,
        a.warmup.max(1),
        a.runs
    );
    let results = bench::train::bench_train(&spec, &batches, threads, plan, &Device::Cpu)?;
    match a.format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&results).expect("serialisable")
        ),
        Format::Text => {
            println!(
                "{:<28} {:>5} {:>7} {:>11} {:>10} {:>10} {:>11} {:>13}",
                "model",
                "batch",
                "threads",
                "ms/step med",
                "min",
                "max",
                "first step",
                "peak RSS MiB"
            );
            for x in &results {
                let rss = x
                    .peak_rss_mib
                    .map(|m| format!("{m:.0}"))
                    .unwrap_or("-".into());
                println!(
                    "{:<28} {:>5} {:>7} {:>11.1} {:>10.1} {:>10.1} {:>11.1} {:>13}",
                    x.model,
                    x.batch,
                    x.threads,
                    x.ms_per_step_median,
                    x.ms_per_step_min,
                    x.ms_per_step_max,
                    x.ms_first_step,
                    rss
                );
            }
        }
    }
    Ok(())
}

fn print_text(r: &BenchReport, sgemm_size: usize) {
    println!(
        "{:<28} {:>5} {:>7} {:>12} {:>10} {:>10} {:>9} {:>7}",
        "model", "batch", "threads", "ms/frame med", "min", "max", "GFLOP/s", "% peak"
    );
    for x in &r.results {
        println!(
            "{:<28} {:>5} {:>7} {:>12.2} {:>10.2} {:>10.2} {:>9.1} {:>7.1}",
            x.model,
            x.batch,
            x.threads,
            x.ms_per_frame_median,
            x.ms_per_frame_min,
            x.ms_per_frame_max,
            x.gflops,
            100.0 * x.gflops / r.sgemm_peak_gflops
        );
    }
    println!(
        "sgemm peak {:.1} GFLOP/s ({sgemm_size}^3 f32 matmul, best of 3)",
        r.sgemm_peak_gflops
    );
    let n = &r.non_network;
    let share = n
        .percent_of_mcfg_forward
        .map(|p| format!(", {p:.2} % of the MCFG-Net forward"))
        .unwrap_or_default();
    println!(
        "non-network per {} frame -> {}: decode PNG {:.2} ms, decode TIFF {:.2} ms, \
         preprocess {:.2} ms, postprocess {:.2} ms, total {:.2} ms{share}",
        n.frame,
        n.network_input,
        n.decode_rgb_png_ms,
        n.decode_depth_tiff_ms,
        n.preprocess_ms,
        n.postprocess_ms,
        n.total_ms
    );
    if let Some(rows) = &r.layers {
        print!("{}", format_table(rows));
    }
}

/// Give every BatchNorm non-trivial statistics and affine parameters: fresh
/// ones (mean 0, var 1, weight 1, bias 0) would make a parity check blind to
/// how a port reads them.
fn randomize_batch_norm(varmap: &VarMap) -> Result<()> {
    let data = varmap.data().lock().expect("varmap lock poisoned");
    let prefixes: Vec<String> = data
        .keys()
        .filter_map(|k| k.strip_suffix(".running_mean").map(str::to_string))
        .collect();
    for (i, p) in prefixes.iter().enumerate() {
        let seed = 1000 + 4 * i as u64;
        let set = |name: String, f: &dyn Fn(f32) -> f32, seed: u64| -> Result<()> {
            if let Some(var) = data.get(&name) {
                let n = var.elem_count();
                let vals: Vec<f32> = bench::pseudo_random(n, seed).into_iter().map(f).collect();
                var.set(&Tensor::from_vec(vals, var.shape(), var.device())?.to_dtype(DType::F32)?)?;
            }
            Ok(())
        };
        set(format!("{p}.running_mean"), &|v| 0.1 * v, seed)?;
        set(format!("{p}.running_var"), &|v| 1.0 + 0.5 * v, seed + 1)?;
        set(format!("{p}.weight"), &|v| 1.0 + 0.2 * v, seed + 2)?;
        set(format!("{p}.bias"), &|v| 0.1 * v, seed + 3)?;
    }
    Ok(())
}
