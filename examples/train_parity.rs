//! The graspd side of the trainer parity check against PyTorch
//! (`tools/train_torch.py`; commands and results in docs/training.md):
//!
//!   cargo run --release --example train_parity -- init    MODEL --seed 0 --out init.safetensors
//!   cargo run --release --example train_parity -- batches MODEL --batch 2 --count 4 \
//!       (--dataset cornell:DIR | --synthetic SEED) --out batches.safetensors
//!   cargo run --release --example train_parity -- run     MODEL --init init.safetensors \
//!       --batches batches.safetensors --steps 20 --freeze TORCH_RUN/losses.json --out DIR
//!
//! MODEL is `--model mcfg-net|grconvnet3 [--variant V] [--channel-size C]
//! [--size S] [--modality M] [--tiny-mcfg]`, the same flags the Python side
//! takes. `run` writes DIR/losses.json and DIR/weights.safetensors.

// As in the graspd binary (src/main.rs).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::path::PathBuf;

use candle_core::Device;
use clap::{Args, Parser, Subcommand};
use graspd::model::weights::save_varmap;
use graspd::model::{Arch, McfgVariant, Modality, ModelSpec};
use graspd::rng::Rng;
use graspd::train::init::init_varmap;
use graspd::train::parity::{self, ParityConfig, RunLog};
use graspd::train::Schedule;

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Args, Clone)]
struct ModelArgs {
    #[arg(long)]
    model: Arch,
    #[arg(long, default_value = "full")]
    variant: McfgVariant,
    #[arg(long, default_value = "rgbd")]
    modality: Modality,
    #[arg(long, default_value_t = 16)]
    channel_size: usize,
    #[arg(long, default_value_t = 224)]
    size: usize,
    /// MCFG-Net at an eighth of its widths (the committed test's network).
    #[arg(long)]
    tiny_mcfg: bool,
}

impl ModelArgs {
    /// The spec, with dropout 0: PyTorch cannot draw graspd's masks.
    fn spec(&self) -> ModelSpec {
        let mut spec = ModelSpec::preset(self.model);
        spec.variant = self.variant;
        spec.modality = self.modality;
        spec.channel_size = self.channel_size;
        spec.input_size = self.size;
        spec.dropout = 0.0;
        spec
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Seeded PyTorch-default initial weights, as `graspd train` draws them.
    Init {
        #[command(flatten)]
        model: ModelArgs,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Fixed batches: a dataset's first frames (augmentation off), or seeded noise.
    Batches {
        #[command(flatten)]
        model: ModelArgs,
        #[arg(long, default_value_t = 2)]
        batch: usize,
        #[arg(long, default_value_t = 4)]
        count: usize,
        /// `cornell:DIR` or `jacquard:DIR`.
        #[arg(long, conflicts_with = "synthetic")]
        dataset: Option<String>,
        /// Seed of uniform inputs with targets from random rectangles.
        #[arg(long)]
        synthetic: Option<u64>,
        #[arg(long)]
        out: PathBuf,
    },
    /// The loss gradients of the first batch at the initial weights (diagnosis:
    /// `tools/train_torch.py --grads` writes PyTorch's, `--compare-grads` compares).
    Grads {
        #[command(flatten)]
        start: Start,
        #[arg(long)]
        out: PathBuf,
    },
    /// N trainer steps from the initial weights on the fixed batches.
    Run {
        #[command(flatten)]
        start: Start,
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// Steps per LambdaLR epoch (1: the schedule advances every step).
        #[arg(long, default_value_t = 1)]
        steps_per_epoch: usize,
        #[arg(long, default_value_t = 1e-3)]
        lr: f64,
        /// Leave the variables this log's `frozen` names out of the optimizer:
        /// the PyTorch run's losses.json (its zero-gradient biases).
        #[arg(long)]
        freeze: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
}

/// Where a parity run starts: the network, its initial weights, the batches.
#[derive(Args)]
struct Start {
    #[command(flatten)]
    model: ModelArgs,
    #[arg(long)]
    init: PathBuf,
    #[arg(long)]
    batches: PathBuf,
}

/// What [`Start::load`] builds.
struct Loaded {
    spec: ModelSpec,
    varmap: candle_nn::VarMap,
    net: Box<dyn graspd::model::GraspNet>,
    batches: Vec<graspd::train::step::Batch>,
}

impl Start {
    fn load(&self, dev: &Device) -> graspd::Result<Loaded> {
        let spec = self.model.spec();
        let (mut varmap, net) = parity::build_net(&spec, self.model.tiny_mcfg, dev)?;
        parity::load_weights(&mut varmap, &self.init)?;
        let batches = parity::load_batches(&self.batches, spec.in_channels(), spec.input_size)?;
        Ok(Loaded {
            spec,
            varmap,
            net,
            batches,
        })
    }
}

fn main() -> graspd::Result<()> {
    let dev = Device::Cpu;
    match Cli::parse().cmd {
        Cmd::Init { model, seed, out } => {
            let (varmap, _net) = parity::build_net(&model.spec(), model.tiny_mcfg, &dev)?;
            init_varmap(&varmap, &mut Rng::new(seed))?;
            save_varmap(&varmap, &out)?;
        }
        Cmd::Batches {
            model,
            batch,
            count,
            dataset,
            synthetic,
            out,
        } => {
            let spec = model.spec();
            let batches = match (dataset, synthetic) {
                (Some(d), _) => parity::dataset_batches(&d, &spec, batch, count)?,
                (None, Some(seed)) => parity::synthetic_batches(&spec, batch, count, seed),
                (None, None) => {
                    return Err(graspd::Error::invalid("give --dataset or --synthetic"))
                }
            };
            parity::save_batches(&batches, spec.in_channels(), spec.input_size, &out)?;
        }
        Cmd::Grads { start, out } => {
            let l = start.load(&dev)?;
            let grads = parity::gradients(l.net.as_ref(), &l.varmap, &l.spec, &l.batches[0], &dev)?;
            candle_core::safetensors::save(&grads, &out)?;
        }
        Cmd::Run {
            start,
            steps,
            steps_per_epoch,
            lr,
            freeze,
            out,
        } => {
            let frozen = match freeze {
                Some(p) => parity::read_log(&p)?.frozen,
                None => Vec::new(),
            };
            let Loaded {
                spec,
                varmap,
                net,
                batches,
            } = start.load(&dev)?;
            let cfg = ParityConfig {
                schedule: Schedule::paper(lr),
                steps,
                steps_per_epoch,
                frozen: frozen.clone(),
            };
            let records = parity::run(net.as_ref(), &varmap, &spec, &batches, &cfg, &dev)?;
            for r in &records {
                println!(
                    "step {:>3} lr {:.6e} loss {:.8e} (pos {:.6e} cos {:.6e} sin {:.6e} width {:.6e})",
                    r.step, r.lr, r.loss, r.pos, r.cos, r.sin, r.width
                );
            }
            let log = RunLog {
                implementation: "graspd".into(),
                model: format!(
                    "{}{}",
                    spec.id(),
                    if start.model.tiny_mcfg { " (tiny)" } else { "" }
                ),
                steps_per_epoch,
                steps: records,
                frozen,
            };
            parity::save_run(&out, &log, &varmap)?;
        }
    }
    Ok(())
}
