//! The model-selection flags shared by every subcommand, and how they resolve
//! to a spec and card: preset -> card next to the weights -> explicit flags.

use std::path::PathBuf;

use candle_core::Device;
use clap::Args;

use crate::device::DeviceSpec;
use crate::error::{Error, Result};
use crate::model::weights::WeightsSource;
use crate::model::{embedded, Arch, McfgVariant, Modality, ModelCard, ModelSpec};

#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Architecture: mcfg-net (default), grconvnet3, ggcnn, ggcnn2.
    #[arg(long)]
    pub model: Option<String>,
    /// MCFG-Net variant: full, i (no modules), ii (MSFEM only), iii (CFAM only).
    #[arg(long)]
    pub variant: Option<String>,
    /// Input modality: rgbd, depth, rgb (default: the preset's or the card's).
    #[arg(long)]
    pub modality: Option<String>,
    /// GR-ConvNet3 channel_size (default: the card's, else 16).
    #[arg(long)]
    pub channel_size: Option<usize>,
    /// Network input side in pixels (default: the card's, else the preset's).
    #[arg(long)]
    pub input_size: Option<usize>,
    /// Width scale of the width head (default: 150).
    #[arg(long)]
    pub width_scale: Option<f32>,
    /// Weights file (safetensors with PyTorch state_dict key names).
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

impl ModelArgs {
    /// The `--weights` file of a command that writes new weights from it
    /// (`bn-stats`, `refit-heads`): the embedded default is refused, by path.
    pub fn weights_file(&self, command: &str) -> Result<PathBuf> {
        match self.weights_source()? {
            WeightsSource::File(w) => Ok(w),
            _ => Err(Error::invalid(format!(
                "{command} writes new weights from a file: pass --weights FILE \
                 (the embedded default is models/default/mcfg-net-full-rgbd.safetensors)"
            ))),
        }
    }

    /// `--model`, MCFG-Net when absent. (`graspd serve` reads `model` itself:
    /// there an absent flag leaves the configured architecture alone.)
    pub fn arch(&self) -> Result<Arch> {
        self.model.as_deref().map_or(Ok(Arch::McfgNet), str::parse)
    }

    /// The card (and spec) these flags describe.
    pub fn resolve(&self) -> Result<ModelCard> {
        let arch = self.arch()?;
        let mut card = match &self.weights {
            Some(w) => {
                if !w.is_file() {
                    return Err(Error::io(
                        w,
                        std::io::Error::new(std::io::ErrorKind::NotFound, "weights file not found"),
                    ));
                }
                ModelCard::for_weights(arch, w)?
            }
            None if self.selects_embedded()? => embedded::card()?,
            None => ModelCard::from_spec(&ModelSpec::preset(arch)),
        };
        if let Some(v) = &self.variant {
            if arch != Arch::McfgNet {
                return Err(Error::invalid(format!(
                    "--variant applies to mcfg-net only, not {arch}"
                )));
            }
            card.variant = v.parse::<McfgVariant>()?;
        }
        if let Some(m) = &self.modality {
            card.modality = m.parse::<Modality>()?;
            card.channels = card.modality.channels();
        }
        if let Some(c) = self.channel_size {
            card.channel_size = c;
        }
        if let Some(s) = self.input_size {
            card.input_size = s;
        }
        if let Some(w) = self.width_scale {
            card.width_scale = w;
        }
        card.spec().validate()?;
        Ok(card)
    }

    /// `--weights`, else the embedded default model when the flags select it.
    pub fn weights_source(&self) -> Result<WeightsSource> {
        match &self.weights {
            Some(w) => Ok(WeightsSource::File(w.clone())),
            None if self.selects_embedded()? => Ok(WeightsSource::Embedded),
            None => Err(embedded::needs_weights(&self.describe())),
        }
    }

    fn selects_embedded(&self) -> Result<bool> {
        let variant = self.variant.as_deref().map(str::parse).transpose()?;
        let modality = self.modality.as_deref().map(str::parse).transpose()?;
        Ok(embedded::serves(self.arch()?, variant, modality))
    }

    fn describe(&self) -> String {
        let mut s = self.model.clone().unwrap_or_else(|| "mcfg-net".into());
        if let Some(v) = &self.variant {
            s.push_str(&format!(" variant {v}"));
        }
        if let Some(m) = &self.modality {
            s.push_str(&format!(" modality {m}"));
        }
        s
    }
}

/// `--device`: where the network runs. On the subcommands that load one for
/// inference (serve, detect, eval, forward, model-info, bench forward).
#[derive(Args, Debug, Clone, Default)]
pub struct DeviceArgs {
    /// cpu (default), cuda or cuda:N: a GPU needs a CUDA build of graspd
    /// (tools/cuda_build.sh, docs/gpu.md).
    #[arg(long, value_name = "DEVICE")]
    pub device: Option<String>,
}

impl DeviceArgs {
    /// The flag, parsed; `None` when absent.
    pub fn spec(&self) -> Result<Option<DeviceSpec>> {
        self.device.as_deref().map(str::parse).transpose()
    }

    /// The device named (CPU without the flag), opened: a CUDA device that
    /// cannot be used is an error here, before any weights load.
    pub fn open(&self) -> Result<Device> {
        self.spec()?.unwrap_or_default().open()
    }
}

/// Which frames of each `--dataset` a command that writes new weights from
/// them reads (`bn-stats`, `refit-heads`), chosen as `graspd train` does.
#[derive(Args, Debug)]
pub struct FrameSelection {
    /// Use the training part of this split of each dataset (as `graspd train
    /// --split`), so that a validation fold stays unseen.
    #[arg(long, default_value = "all")]
    pub split: String,
    /// Only the first N frames of each dataset (as `graspd train --limit`).
    #[arg(long)]
    pub limit: Option<usize>,
}

impl FrameSelection {
    /// `DATASETS; split S[, first N]`, for the card of the weights written.
    pub fn describe(&self, datasets: &[String], split: &crate::data::SplitKind) -> String {
        format!(
            "{}; split {split}{}",
            datasets.join(", "),
            self.limit
                .map(|l| format!(", first {l}"))
                .unwrap_or_default()
        )
    }
}
