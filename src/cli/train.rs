//! `graspd train`: train any network of the crate with the paper's recipe.
//!
//! ```text
//! graspd train --model mcfg-net --dataset cornell:DIR --dataset jacquard:DIR \
//!     --split image:5/0 --out runs/mcfg
//! graspd train --resume runs/mcfg        # continue the same run
//! ```

use std::path::PathBuf;

use clap::Args;

use super::{DeviceArgs, ModelArgs};
use crate::data::SplitKind;
use crate::error::{Error, Result};
use crate::train::{self, Schedule, TrainConfig};

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Where the student trains (teachers run on the CPU's fast kernels).
    #[command(flatten)]
    pub device: DeviceArgs,
    /// A dataset as KIND:DIR, KIND one of cornell, jacquard, frames (repeat for
    /// several; synthetic scenes in Cornell format are cornell:DIR; frames:DIR
    /// is RGB-D frames without labels, which only teachers teach on).
    #[arg(long = "dataset", value_name = "KIND:DIR")]
    pub datasets: Vec<String>,
    /// Validation split: image:F/K[@SEED] (shuffled; fold F of K held out),
    /// object:F/K (contiguous; Jacquard objects kept whole), image:FRAC, object:FRAC
    /// (train fraction), or all (train on everything, no validation).
    #[arg(long, default_value = "image:0/5")]
    pub split: String,
    /// Epochs (default: 100, or 50 when every dataset is Jacquard).
    #[arg(long)]
    pub epochs: Option<usize>,
    #[arg(long, default_value_t = 16)]
    pub batch_size: usize,
    /// Base learning rate of Adam (warm-up from 0.2x over 5 epochs, then 0.95^(epoch-5)).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Epochs of the linear warm-up from 0.2x the base rate (0: start at the base
    /// rate, e.g. when fine-tuning from --weights).
    #[arg(long, default_value_t = 5)]
    pub warmup_epochs: usize,
    /// Factor per epoch after the warm-up (1: constant rate).
    #[arg(long, default_value_t = 0.95)]
    pub lr_decay: f64,
    /// Seed of initialisation, shuffling, augmentation, dropout and the image split.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (checkpoints, log.csv, loss.svg, val_accuracy.svg).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Run each batch in slices of N frames with summed gradients (less memory;
    /// BatchNorm sees N frames at a time). Default: the whole batch.
    #[arg(long, value_name = "N")]
    pub micro_batch: Option<usize>,
    /// At most this many optimizer steps per epoch (quick runs).
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// Use only the first N frames of each dataset (quick runs).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Augmentation: full (any-angle rotation, scale, flip, crop anywhere that
    /// keeps the grasps, depth and colour jitter, every dataset), reference (the
    /// reference code's quarter turns and zoom of Cornell crops on the grasps),
    /// none.
    #[arg(long, default_value = "full")]
    pub augment: String,
    /// Same as --augment none.
    #[arg(long)]
    pub no_augment: bool,
    /// With --augment full: this share of the draws (0 to 1) is the view that
    /// `graspd detect` makes of the frame (Cornell's centre crop, Jacquard's
    /// whole frame resized), unrotated and unscaled, with flip and jitter.
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    pub deploy_views: f64,
    /// A distillation teacher as ARCH:WEIGHTS[:WEIGHT][@I,J] (repeatable): its
    /// maps on each augmented training view are soft targets, with WEIGHT
    /// (default 1) against the ground-truth term, on the datasets I,J (0-based
    /// in --dataset order; default: all that --distill-on allows).
    #[arg(long = "teacher", value_name = "ARCH:WEIGHTS[:WEIGHT][@I,J]")]
    pub teachers: Vec<String>,
    /// Teach only on these datasets: 0-based indices in --dataset order,
    /// comma-separated (default: every dataset); applies to every teacher.
    #[arg(long, value_name = "I,J,...", value_delimiter = ',')]
    pub distill_on: Option<Vec<usize>>,
    /// Write a few augmented training samples (input and target maps as PNG)
    /// to DIR, and stop without training.
    #[arg(long, value_name = "DIR")]
    pub preview_augment: Option<PathBuf>,
    /// Dropout before the heads (default: the architecture's preset).
    #[arg(long)]
    pub dropout: Option<f32>,
    /// Also keep an exponential moving average of the weights, with this
    /// decay per optimizer step (e.g. 0.996: about 250 steps), saved as
    /// epoch_NNN.ema.safetensors beside each checkpoint.
    #[arg(long, value_name = "DECAY")]
    pub ema: Option<f64>,
    /// Train every BatchNorm layer as it is served: normalise by the running
    /// statistics of --weights and leave them unchanged (gamma and beta still
    /// train). For fine-tunes, where batches of a few frames would otherwise
    /// reset the statistics the network was trained with.
    #[arg(long)]
    pub freeze_batchnorm: bool,
    /// Add a top-1 term to the loss: the cross-entropy between the softmax
    /// of the predicted pos map over all pixels and the labelled pos map
    /// normalised to sum 1, times WEIGHT (`WEIGHT[:TEMPERATURE]`, default
    /// temperature 0.1). Labelled frames only.
    #[arg(long, value_name = "WEIGHT[:TEMPERATURE]")]
    pub peak_loss: Option<String>,
    /// Weigh each pixel of the angle (cos, sin) and width terms by
    /// 1 + W x its labelled pos value, so that the grasp pixels, a few per
    /// cent of the map, count W + 1 times the background (0: the paper's loss).
    #[arg(long, value_name = "W", default_value_t = 0.0)]
    pub grasp_pixel_weight: f32,
    /// Take the angle (cos, sin) and width terms over each labelled frame's
    /// grasp pixels only, leaving the background's angle and width free:
    /// serving reads them only at the pos map's peak.
    #[arg(long, conflicts_with = "grasp_pixel_weight")]
    pub grasp_pixels_only: bool,
    /// Multiply the ground-truth width term by W (1: the paper's loss). The
    /// width target is the opening over --width-scale, so its errors are
    /// small beside the angle terms'; W > 1 makes the opening learn faster.
    #[arg(long, value_name = "W", default_value_t = 1.0)]
    pub width_weight: f32,
    /// Draw each grasp region at least PX network pixels long along the
    /// opening (at most the whole opening); 0: a third of the opening, as
    /// the reference. Thin grasps then count in the targets.
    #[arg(long, value_name = "PX", default_value_t = 0.0)]
    pub min_target_length: f32,
    /// Draw the target rectangles widest first, so the narrowest opening is
    /// the target where grasp regions overlap (reference: label order).
    #[arg(long)]
    pub narrowest_last: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(a: TrainArgs) -> Result<()> {
    let card = a.model.resolve()?;
    let mut spec = card.spec();
    if let Some(p) = a.dropout {
        spec.dropout = p;
    }
    spec.validate()?;
    let out = match (&a.out, &a.resume) {
        (Some(o), Some(r)) if o != r => {
            return Err(Error::invalid(
                "--resume DIR continues in DIR; leave out --out or give the same directory",
            ))
        }
        (Some(o), _) => o.clone(),
        (None, Some(r)) => r.clone(),
        (None, None) => match &a.preview_augment {
            Some(dir) => dir.clone(),
            None => return Err(Error::invalid("--out DIR is required")),
        },
    };
    if a.datasets.is_empty() {
        return Err(Error::invalid("give at least one --dataset KIND:DIR"));
    }
    let mut sources = Vec::new();
    let mut all_jacquard = true;
    for d in &a.datasets {
        let src = train::sources::open(d)?;
        all_jacquard &= src.pipeline() == train::Pipeline::Jacquard;
        sources.push(src);
    }
    let split: SplitKind = a.split.parse()?;
    let mut cfg = TrainConfig::paper(spec, out);
    cfg.epochs = a.epochs.unwrap_or(if all_jacquard { 50 } else { 100 });
    cfg.batch_size = a.batch_size;
    cfg.schedule = Schedule::with(a.lr, a.warmup_epochs, a.lr_decay)?;
    cfg.seed = a.seed;
    cfg.split = split;
    cfg.augment = if a.no_augment {
        train::Recipe::None
    } else {
        a.augment.parse()?
    };
    if !(0.0..=1.0).contains(&a.deploy_views) {
        return Err(Error::invalid("--deploy-views takes a share from 0 to 1"));
    }
    if a.deploy_views > 0.0 && cfg.augment != train::Recipe::Full {
        return Err(Error::invalid("--deploy-views needs --augment full"));
    }
    cfg.deploy_views = a.deploy_views;
    if a.freeze_batchnorm && a.model.weights.is_none() && a.resume.is_none() {
        return Err(Error::invalid(
            "--freeze-batchnorm keeps the running statistics of --weights; \
             a fresh initialisation has none worth keeping",
        ));
    }
    cfg.freeze_batchnorm = a.freeze_batchnorm;
    if !(a.grasp_pixel_weight.is_finite() && a.grasp_pixel_weight >= 0.0) {
        return Err(Error::invalid(
            "--grasp-pixel-weight must be a finite number of at least 0",
        ));
    }
    if !(a.width_weight.is_finite() && a.width_weight > 0.0) {
        return Err(Error::invalid("--width-weight must be a positive number"));
    }
    cfg.width_weight = a.width_weight;
    if !(a.min_target_length.is_finite() && a.min_target_length >= 0.0) {
        return Err(Error::invalid(
            "--min-target-length must be a finite number of at least 0",
        ));
    }
    cfg.target_style = train::targets::TargetStyle {
        min_length_px: a.min_target_length,
        narrowest_last: a.narrowest_last,
    };
    cfg.grasp_terms = if a.grasp_pixels_only {
        train::step::GraspTerms::GraspPixelsOnly
    } else if a.grasp_pixel_weight > 0.0 {
        train::step::GraspTerms::Weighted(a.grasp_pixel_weight)
    } else {
        train::step::GraspTerms::AllPixels
    };
    cfg.peak_loss = a
        .peak_loss
        .as_deref()
        .map(str::parse)
        .transpose()
        .map_err(Error::invalid)?;
    cfg.teachers = a
        .teachers
        .iter()
        .map(|t| t.parse())
        .collect::<Result<Vec<_>>>()?;
    cfg.distill_on = a.distill_on.clone();
    if let Some(dir) = &a.preview_augment {
        let n = train::preview::write_preview(&cfg, &sources, dir)?;
        eprintln!("wrote {n} augmented samples to {}", dir.display());
        return Ok(());
    }
    cfg.micro_batch = a.micro_batch;
    cfg.max_steps = a.max_steps;
    cfg.limit = a.limit;
    cfg.resume = a.resume.is_some();
    cfg.init_weights = a.model.weights.clone();
    cfg.progress = !a.quiet;
    cfg.ema = a.ema;
    let s = train::train(&cfg, &sources, &a.device.open()?)?;
    let best = s
        .best
        .map(|(e, v)| format!(", best epoch {e} ({v:.4})"))
        .unwrap_or_default();
    eprintln!(
        "trained {} epochs ({} steps, {:.2} s/step){best}; checkpoints in {}",
        s.epochs_done,
        s.steps,
        s.seconds_per_step,
        s.out.display()
    );
    Ok(())
}
