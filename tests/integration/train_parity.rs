//! graspd's trainer against PyTorch's (`tools/train_torch.py`) on two small
//! cases, 5 steps each from committed initial weights on a committed batch:
//! GR-ConvNet3 at channel size 4 and MCFG-Net at an eighth of its widths
//! (`parity::tiny_mcfg_config`: CFAM, MSFEM's four pooled groups, GELU and the
//! bilinear resizes of the full network), RGB-D 64x64, batch 2, Adam under the
//! paper's LambdaLR stepped every step. Every step's loss and its four terms
//! must agree within 1e-4 relative, and the final weights, BatchNorm running
//! statistics included, within 1e-3 (over tensors, the largest
//! max|a - b| / max|b|), with PyTorch in f32 and with PyTorch in f64 (the exact
//! steps, to which f32 arithmetic in either implementation is an
//! approximation). The biases whose exact gradient is zero are frozen on both
//! sides, see `parity::ParityConfig::frozen`. Measured when the fixtures were
//! made: losses within 1.2e-7, weights within 4.2e-5 (docs/training.md).
//!
//! The fixtures were made from the repository root with torch 2.16.0 by
//!
//! ```text
//! F=tests/fixtures/train_parity
//! cargo run --release --example train_parity -- batches --model grconvnet3 --size 64 \
//!     --batch 2 --count 1 --synthetic 3 --out $F/batch.safetensors
//! for C in "grconvnet3-ch4:--model grconvnet3 --channel-size 4" \
//!          "mcfg-tiny:--model mcfg-net --tiny-mcfg"; do
//!   D=$F/${C%%:*}; M=${C#*:}
//!   cargo run --release --example train_parity -- init $M --size 64 --seed 4 \
//!       --out $D/init.safetensors
//!   python3 tools/train_torch.py $M --init $D/init.safetensors \
//!       --batches $F/batch.safetensors --steps 5 --out $D/torch
//!   python3 tools/train_torch.py $M --init $D/init.safetensors \
//!       --batches $F/batch.safetensors --steps 5 --f64 --out $D/torch-f64
//! done
//! ```

use std::path::{Path, PathBuf};

use candle_core::Device;
use graspd::model::weights::constants_of;
use graspd::model::{Arch, ModelSpec};
use graspd::train::parity::{self, ParityConfig, RunLog, StepRecord};
use graspd::train::Schedule;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/train_parity")
}

fn spec(arch: Arch) -> ModelSpec {
    let mut spec = ModelSpec::preset(arch);
    spec.input_size = 64;
    spec.channel_size = 4;
    spec.dropout = 0.0;
    spec
}

/// graspd's run of `case` at `lr_scale` times the paper's base rate: its
/// steps and its final variables.
fn run(
    case: &str,
    spec: &ModelSpec,
    tiny_mcfg: bool,
    lr_scale: f64,
    reference: &RunLog,
) -> (Vec<StepRecord>, candle_nn::VarMap) {
    let dev = Device::Cpu;
    let (mut varmap, net) = parity::build_net(spec, tiny_mcfg, &dev).unwrap();
    parity::load_weights(&mut varmap, &fixtures().join(case).join("init.safetensors")).unwrap();
    let batches = parity::load_batches(&fixtures().join("batch.safetensors"), 4, 64).unwrap();
    let cfg = ParityConfig {
        schedule: Schedule::paper(1e-3 * lr_scale),
        steps: reference.steps.len(),
        steps_per_epoch: reference.steps_per_epoch,
        frozen: reference.frozen.clone(),
    };
    let steps = parity::run(net.as_ref(), &varmap, spec, &batches, &cfg, &dev).unwrap();
    (steps, varmap)
}

/// (largest loss / term rel diff, largest weights diff and its tensor) against `reference`.
fn diffs(
    case: &str,
    reference: &str,
    steps: &[StepRecord],
    varmap: &candle_nn::VarMap,
) -> (f64, (f64, String)) {
    let dir = fixtures().join(case).join(reference);
    let log = parity::read_log(&dir.join("losses.json")).unwrap();
    let weights =
        candle_core::safetensors::load(dir.join("weights.safetensors"), &Device::Cpu).unwrap();
    let loss = parity::max_loss_rel_diff(steps, &log.steps).unwrap();
    let w = parity::max_weight_rel_diff(&constants_of(varmap).unwrap(), &weights).unwrap();
    (loss, w)
}

fn check(case: &str, spec: ModelSpec, tiny_mcfg: bool) {
    let torch = parity::read_log(&fixtures().join(case).join("torch/losses.json")).unwrap();
    assert_eq!(torch.steps.len(), 5);
    // The zero-gradient biases were found (a conv bias before every BatchNorm).
    assert!(torch.frozen.len() >= 10, "{:?}", torch.frozen);
    let (steps, varmap) = run(case, &spec, tiny_mcfg, 1.0, &torch);
    for (g, t) in steps.iter().zip(&torch.steps) {
        assert!(
            (g.lr - t.lr).abs() <= 1e-12 * t.lr,
            "step {}: lr {} vs {}",
            g.step,
            g.lr,
            t.lr
        );
    }
    for reference in ["torch", "torch-f64"] {
        let (loss, (w, worst)) = diffs(case, reference, &steps, &varmap);
        println!("{case} vs {reference}: losses {loss:.2e}, weights {w:.2e} ({worst})");
        assert!(
            loss <= 1e-4,
            "{case} vs {reference}: loss rel diff {loss:.3e}"
        );
        assert!(
            w <= 1e-3,
            "{case} vs {reference}: weights rel diff {w:.3e} ({worst})"
        );
    }

    // The check can fail: a trainer whose learning rate is 1% off does.
    let (steps, varmap) = run(case, &spec, tiny_mcfg, 1.01, &torch);
    let (loss, _) = diffs(case, "torch", &steps, &varmap);
    assert!(
        loss > 1e-4,
        "{case}: a 1% learning-rate error went unnoticed ({loss:.2e})"
    );
}

#[test]
fn grconvnet3_trains_as_in_pytorch() {
    check("grconvnet3-ch4", spec(Arch::GrConvNet3), false);
}

#[test]
fn mcfg_net_trains_as_in_pytorch() {
    check("mcfg-tiny", spec(Arch::McfgNet), true);
}
