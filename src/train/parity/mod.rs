//! Trainer parity with PyTorch: the very step `graspd train` takes
//! ([`train_step`], [`Adam`], the [`Schedule`]'s LambdaLR) run for a fixed number
//! of steps on fixed batches from given weights, so that `tools/train_torch.py`
//! can take the same steps in PyTorch and the two runs can be compared step by
//! step (docs/training.md, "Trainer parity with PyTorch").
//!
//! Nothing here is random: the batches come from a file that both sides read
//! (augmentation off), dropout must be 0 (PyTorch cannot draw our masks), and
//! the learning rate of step `s` is `schedule.lr(s / steps_per_epoch)`: a
//! LambdaLR stepped every `steps_per_epoch` optimizer steps. With 1, as in the
//! committed runs, 20 steps sweep the warm-up and the start of the decay.
//!
//! Files: a batches file ([`batches`]), and a run directory that holds
//! `losses.json` ([`RunLog`]) and `weights.safetensors` (every variable,
//! BatchNorm running statistics included, under the state_dict names).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::schedule::Schedule;
use super::step::{train_step, Batch};
use crate::error::{Error, Result};
use crate::model::mcfg::{McfgConfig, McfgNet};
use crate::model::weights::{build_random, file_inventory, first_mismatch};
use crate::model::{GraspNet, ModelSpec};

mod batches;
pub use batches::{dataset_batches, load_batches, save_batches, synthetic_batches};

/// The four output maps, in the order of [`train_step`]'s loss terms.
pub const MAPS: [&str; 4] = ["pos", "cos", "sin", "width"];

/// How many steps, the learning rate of each, and what stays put.
#[derive(Clone, Debug)]
pub struct ParityConfig {
    pub schedule: Schedule,
    pub steps: usize,
    /// Optimizer steps per LambdaLR "epoch" (1: the schedule advances every step).
    pub steps_per_epoch: usize,
    /// Variables the optimizer leaves alone: those whose exact gradient is zero
    /// (a conv bias that feeds a train-mode BatchNorm, which subtracts it again),
    /// as `tools/train_torch.py` finds them. Exact arithmetic never moves them
    /// (Adam's step for a zero gradient is 0); in f32 their gradient is rounding
    /// noise that Adam, blind to the gradient's scale, turns into steps of up to
    /// about lr that no two implementations share, PyTorch at 1 and 2 threads
    /// included, and that the BatchNorm running means then absorb.
    pub frozen: Vec<String>,
}

/// One step's learning rate and smooth-L1 terms (the loss is their sum).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub step: usize,
    pub lr: f64,
    pub pos: f64,
    pub cos: f64,
    pub sin: f64,
    pub width: f64,
    pub loss: f64,
}

impl StepRecord {
    /// The four terms and the loss, in [`MAPS`] order then the sum.
    pub fn values(&self) -> [f64; 5] {
        [self.pos, self.cos, self.sin, self.width, self.loss]
    }
}

/// `losses.json` of a run directory (both implementations write this shape).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunLog {
    pub implementation: String,
    pub model: String,
    pub steps_per_epoch: usize,
    pub steps: Vec<StepRecord>,
    /// Variables left out of the optimizer (see [`ParityConfig::frozen`]).
    #[serde(default)]
    pub frozen: Vec<String>,
}

/// MCFG-Net at an eighth of its widths, for the committed parity test: every
/// module of the full network (CFAM, MSFEM's four pooled groups, GELU, the
/// bilinear resizes) at a size whose weights fit in a small fixture.
/// `tools/train_torch.py --tiny-mcfg` builds the same network.
pub fn tiny_mcfg_config(spec: &ModelSpec) -> McfgConfig {
    McfgConfig {
        enc_channels: [8, 16, 32],
        dec_channels: [16, 8, 4],
        msfem_groups: 4,
        cfam_reduced: 4,
        cfam_fc_ratio: 4,
        ..McfgConfig::from_spec(spec)
    }
}

/// The network of `spec` (or [`tiny_mcfg_config`]'s) on a fresh variable map.
pub fn build_net(
    spec: &ModelSpec,
    tiny_mcfg: bool,
    device: &Device,
) -> Result<(VarMap, Box<dyn GraspNet>)> {
    if !tiny_mcfg {
        return build_random(spec, device);
    }
    spec.validate()?;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let net = McfgNet::new(vb, &tiny_mcfg_config(spec))?;
    Ok((varmap, Box::new(net)))
}

/// Names and shapes of a variable map's variables.
fn inventory(varmap: &VarMap) -> Result<BTreeMap<String, Vec<usize>>> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::invalid("variable map lock poisoned"))?;
    Ok(data
        .iter()
        .map(|(k, v)| (k.clone(), v.dims().to_vec()))
        .collect())
}

/// Overwrite every variable of `varmap` from a safetensors file that holds
/// exactly those names and shapes (a stray or missing tensor is an error: a
/// parity run from half the weights would prove nothing).
pub fn load_weights(varmap: &mut VarMap, path: &Path) -> Result<()> {
    let expected = inventory(varmap)?;
    if let Some(m) = first_mismatch(&expected, &file_inventory(path)?) {
        return Err(Error::WeightsMismatch(format!("{}: {m}", path.display())));
    }
    varmap.load(path)?;
    Ok(())
}

/// Run `cfg.steps` optimizer steps of the trainer from `varmap`'s current values.
pub fn run(
    net: &dyn GraspNet,
    varmap: &VarMap,
    spec: &ModelSpec,
    batches: &[Batch],
    cfg: &ParityConfig,
    device: &Device,
) -> Result<Vec<StepRecord>> {
    if spec.dropout != 0.0 {
        return Err(Error::invalid(format!(
            "a parity run needs dropout 0 (PyTorch cannot draw graspd's masks), got {}",
            spec.dropout
        )));
    }
    if batches.is_empty() || cfg.steps_per_epoch == 0 {
        return Err(Error::invalid(
            "a parity run needs at least one batch and steps_per_epoch >= 1",
        ));
    }
    let mut adam = Adam::new(
        &without(varmap, &cfg.frozen)?,
        AdamConfig {
            lr: cfg.schedule.base_lr,
            ..AdamConfig::default()
        },
    )?;
    let mut out = Vec::with_capacity(cfg.steps);
    for step in 0..cfg.steps {
        let lr = cfg.schedule.lr(step / cfg.steps_per_epoch);
        adam.set_lr(lr);
        let b = &batches[step % batches.len()];
        // The whole batch at once: BatchNorm normalises over it, as in PyTorch.
        let t = train_step(net, &mut adam, b, spec, b.n, device)?;
        out.push(StepRecord {
            step,
            lr,
            pos: t.terms[0],
            cos: t.terms[1],
            sin: t.terms[2],
            width: t.terms[3],
            loss: t.terms.iter().sum(),
        });
    }
    Ok(out)
}

/// The variables of `varmap` except `frozen` (the same variables, not copies:
/// an optimizer over the result updates `varmap`).
fn without(varmap: &VarMap, frozen: &[String]) -> Result<VarMap> {
    let src = varmap
        .data()
        .lock()
        .map_err(|_| Error::invalid("variable map lock poisoned"))?;
    if let Some(name) = frozen.iter().find(|n| !src.contains_key(*n)) {
        return Err(Error::invalid(format!(
            "cannot freeze '{name}': the network has no such variable"
        )));
    }
    let out = VarMap::new();
    out.data()
        .lock()
        .map_err(|_| Error::invalid("variable map lock poisoned"))?
        .extend(
            src.iter()
                .filter(|(k, _)| !frozen.contains(k))
                .map(|(k, v)| (k.clone(), v.clone())),
        );
    Ok(out)
}

/// Write a run directory: `losses.json` and `weights.safetensors`.
pub fn save_run(dir: &Path, log: &RunLog, varmap: &VarMap) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let json = serde_json::to_string_pretty(log).map_err(|e| Error::invalid(e.to_string()))?;
    let p = dir.join("losses.json");
    std::fs::write(&p, json + "\n").map_err(|e| Error::io(&p, e))?;
    varmap.save(dir.join("weights.safetensors"))?;
    Ok(())
}

/// Read `losses.json` of a run directory.
pub fn read_log(path: &Path) -> Result<RunLog> {
    let s = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&s).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
}

/// Largest relative difference of the step terms and losses:
/// `max |a - b| / |b|` over steps and the five values, `b` the reference.
pub fn max_loss_rel_diff(got: &[StepRecord], reference: &[StepRecord]) -> Result<f64> {
    if got.len() != reference.len() {
        return Err(Error::invalid(format!(
            "{} steps against {} reference steps",
            got.len(),
            reference.len()
        )));
    }
    let mut worst = 0f64;
    for (g, r) in got.iter().zip(reference) {
        for (a, b) in g.values().iter().zip(r.values()) {
            let d = (a - b).abs() / b.abs().max(f64::MIN_POSITIVE);
            // f64::max would drop a NaN: a diverged run must not pass.
            if d.is_nan() {
                return Ok(f64::NAN);
            }
            worst = worst.max(d);
        }
    }
    Ok(worst)
}

/// The weights' relative difference as `tools/train_torch.py --compare`
/// defines it: over tensors, the largest `max |a - b| / max |b|` (a tensor's
/// largest difference against its own scale, `b` the reference); with the
/// name of the tensor where it is largest.
pub fn max_weight_rel_diff(
    got: &HashMap<String, Tensor>,
    reference: &HashMap<String, Tensor>,
) -> Result<(f64, String)> {
    let mut names: Vec<&String> = reference.keys().collect();
    names.sort();
    let mut worst = (0f64, String::new());
    for name in names {
        let r = reference[name].to_dtype(DType::F64)?;
        let g = got
            .get(name)
            .ok_or_else(|| Error::invalid(format!("no tensor '{name}' to compare")))?
            .to_dtype(DType::F64)?;
        if g.dims() != r.dims() {
            return Err(Error::invalid(format!(
                "'{name}': shape {:?} against the reference's {:?}",
                g.dims(),
                r.dims()
            )));
        }
        let max_abs =
            |t: &Tensor| -> Result<f64> { Ok(t.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?) };
        let d = max_abs(&(&g - &r)?)? / max_abs(&r)?.max(f64::MIN_POSITIVE);
        if d.is_nan() {
            return Ok((f64::NAN, name.clone()));
        }
        if d > worst.0 || worst.1.is_empty() {
            worst = (d, name.clone());
        }
    }
    Ok(worst)
}

/// The gradient of the summed smooth-L1 loss of one batch with respect to every
/// trainable variable, at `varmap`'s current values, train mode (BatchNorm on
/// the batch's statistics, which updates the running ones): what the first
/// Adam step sees, to locate a mismatch that the losses only show a step later.
pub fn gradients(
    net: &dyn GraspNet,
    varmap: &VarMap,
    spec: &ModelSpec,
    b: &Batch,
    device: &Device,
) -> Result<HashMap<String, Tensor>> {
    let size = spec.input_size;
    let x = Tensor::from_slice(&b.input, (b.n, spec.in_channels(), size, size), device)?;
    let out = net.forward_t(&x, true)?;
    let mut loss: Option<Tensor> = None;
    for (p, t) in [&out.pos, &out.cos, &out.sin, &out.width]
        .iter()
        .zip(&b.maps)
    {
        let t = Tensor::from_slice(t, (b.n, 1, size, size), device)?;
        let term = crate::train::step::smooth_l1(p, &t)?;
        loss = Some(match loss {
            None => term,
            Some(l) => (l + term)?,
        });
    }
    let grads = loss.expect("four terms").backward()?;
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::invalid("variable map lock poisoned"))?;
    let mut out = HashMap::new();
    for (name, var) in data.iter() {
        if let Some(g) = grads.get(var.as_tensor()) {
            out.insert(name.clone(), g.clone());
        }
    }
    Ok(out)
}
