//! Per-epoch checkpoints in `--out DIR`:
//!
//! - `epoch_NNN.safetensors` + `.card.toml`: weights (BatchNorm running
//!   statistics included) after epoch NNN (1-based), and their model card;
//! - `last.safetensors`, `last.card.toml`, `last.optim.safetensors` (Adam
//!   moments) and `last.state.json` (step, epoch, RNG states, history): what
//!   `--resume` continues from;
//! - `best.safetensors` + `.card.toml`: the best validation accuracy so far
//!   (lowest training loss when there is no validation set);
//! - with `--ema`: `epoch_NNN.ema.safetensors` and `last.ema.safetensors`,
//!   the moving average of the weights (`ema.rs`), each with its card.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::report::EpochRecord;
use crate::error::{Error, Result};
use crate::model::{card::card_path, weights::save_varmap, ModelCard, ModelSpec};

/// What a resumed run needs besides weights and moments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Epochs completed (the next epoch to run, 0-based).
    pub epochs_done: usize,
    pub step: u64,
    pub rng: u64,
    pub dropout_rng: u64,
    pub best: Option<(usize, f64)>,
    pub history: Vec<EpochRecord>,
    /// The run's identity; resuming under a different one is refused.
    pub fingerprint: String,
}

/// Provenance written into the model card's `[training]` table.
#[derive(Clone, Debug, Serialize)]
pub struct Provenance {
    pub data: Vec<String>,
    pub split: String,
    pub epochs: usize,
    pub steps: u64,
    pub batch_size: usize,
    pub base_lr: f64,
    /// How the schedule differs from the paper's (absent when it does not).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schedule: Option<String>,
    pub seed: u64,
    /// The augmentation recipe (none, reference, full).
    pub augment: String,
    /// Distillation teachers: network, weights file, sha256, licence, weight.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub teachers: Vec<String>,
    /// The datasets the teachers taught on, when not all of them.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub distill_on: Vec<String>,
    pub input_geometry: String,
    /// The weights the run started from (`--weights`) and their card's
    /// `source`, when it did not start from a fresh initialisation.
    pub init: Option<String>,
    /// Set on the `--ema` files: how these weights were averaged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub averaged: Option<String>,
    /// The top-1 term beside the map loss (`--peak-loss`), when there was one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_loss: Option<String>,
    /// The grasp pixels' weight in the angle and width terms
    /// (`--grasp-pixel-weight`), when above 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_pixel_weight: Option<f32>,
    /// Set when the angle and width terms covered the grasp pixels only
    /// (`--grasp-pixels-only`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_terms: Option<String>,
    /// The factor on the width term (`--width-weight`), when not 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width_weight: Option<f32>,
    /// How the grasp regions were drawn (`--min-target-length`,
    /// `--narrowest-last`), when not as the reference.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub targets: Option<String>,
    /// Set when BatchNorm was frozen (`--freeze-batchnorm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batchnorm: Option<String>,
    pub val_accuracy: Option<f64>,
    pub train_loss: Option<f64>,
}

pub fn epoch_path(out: &Path, epoch: usize) -> PathBuf {
    out.join(format!("epoch_{epoch:03}.safetensors"))
}

/// Where the `--ema` average of a checkpoint goes: `X.safetensors` ->
/// `X.ema.safetensors` (its card beside it as usual).
pub fn average_path(weights: &Path) -> PathBuf {
    weights.with_extension("ema.safetensors")
}

/// Weights and card side by side (`<weights>.card.toml`).
pub fn save_weights(
    varmap: &VarMap,
    spec: &ModelSpec,
    prov: &Provenance,
    path: &Path,
) -> Result<()> {
    save_varmap(varmap, path)?;
    let mut card = ModelCard::from_spec(spec);
    card.training_data = prov.data.join("; ");
    card.source = format!(
        "graspd train: {} epochs ({} steps), batch {}, lr {}{}, seed {}, split {}{}",
        prov.epochs,
        prov.steps,
        prov.batch_size,
        prov.base_lr,
        prov.schedule
            .as_deref()
            .map(|d| format!(" ({d})"))
            .unwrap_or_default(),
        prov.seed,
        prov.split,
        prov.val_accuracy
            .map(|a| format!(", val accuracy {a:.4}"))
            .unwrap_or_default()
    );
    card.training = Some(
        toml::Table::try_from(prov)
            .map_err(|e| Error::Config(format!("model card provenance: {e}")))?,
    );
    card.save(&card_path(path))
}

pub fn save_last(
    out: &Path,
    varmap: &VarMap,
    spec: &ModelSpec,
    prov: &Provenance,
    moments: &HashMap<String, Tensor>,
    state: &RunState,
) -> Result<()> {
    save_weights(varmap, spec, prov, &out.join("last.safetensors"))?;
    let optim = out.join("last.optim.safetensors");
    candle_core::safetensors::save(moments, &optim)?;
    let json = serde_json::to_string_pretty(state)
        .map_err(|e| Error::Config(format!("training state: {e}")))?;
    // Written last and renamed into place: a state file always names complete files.
    use std::io::Write as _;
    let dst = out.join("last.state.json");
    let mut tmp = tempfile::Builder::new()
        .prefix(".last.state.json.tmp.")
        .tempfile_in(out)
        .map_err(|e| Error::io(out, e))?;
    tmp.write_all(json.as_bytes())
        .map_err(|e| Error::io(tmp.path(), e))?;
    tmp.persist(&dst).map_err(|e| Error::io(&dst, e.error))?;
    Ok(())
}

pub struct Restored {
    pub state: RunState,
    pub moments: HashMap<String, Tensor>,
}

/// Load `out/last.*` into `varmap` (weights) and return state and moments.
pub fn load_last(out: &Path, varmap: &mut VarMap, device: &Device) -> Result<Restored> {
    let sp = out.join("last.state.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
    let state: RunState =
        serde_json::from_str(&text).map_err(|e| Error::Config(format!("{}: {e}", sp.display())))?;
    let wp = out.join("last.safetensors");
    if !wp.is_file() {
        return Err(Error::invalid(format!("{} is missing", wp.display())));
    }
    varmap.load(&wp)?;
    let op = out.join("last.optim.safetensors");
    let moments = candle_core::safetensors::load(&op, device)
        .map_err(|e| Error::decode(op.display().to_string(), e))?;
    Ok(Restored { state, moments })
}
