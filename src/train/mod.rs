//! `graspd train`: the paper's training recipe for every network of the crate.
//!
//! Adam (lr 1e-3, betas 0.9/0.999, eps 1e-8, no weight decay), a per-epoch
//! LambdaLR (`min((e+1)/5, 0.95^(e-5))`; both parts can be changed to
//! fine-tune, see [`Schedule::with`]), smooth-L1 (beta 1,
//! mean) summed over the pos/cos/sin/width maps, batch 16. Frames are augmented
//! by [`Recipe::Full`] (any-angle rotation, scale, flip, a crop placed anywhere
//! that keeps the grasps, depth and colour jitter; [`augment_full`]) unless
//! `--augment reference` asks for the reference code's (90° rotations, zoom
//! 0.5..1 of Cornell crops centred on the grasps; Jacquard resized). Optional
//! [`teacher`]s add soft targets on the same views, which also lets frames
//! without labels ([`frames`]) train.
//! Everything random comes from one seeded [`crate::rng::Rng`] whose state, with the
//! optimizer moments, is checkpointed each epoch: `--resume` continues the very
//! same run.

pub mod adam;
pub mod augment;
pub mod augment_full;
pub mod bn_stats;
pub mod checkpoint;
pub mod ema;
pub mod frames;
pub mod init;
pub mod parity;
pub mod plot;
pub mod preview;
pub mod refit;
pub mod report;
pub mod schedule;
pub mod sources;
pub mod step;
pub mod targets;
pub mod teacher;
mod trainer;

use std::path::PathBuf;

pub use augment::{Aug, Draw, Pipeline, Prepared, Recipe};
pub use augment_full::FullAug;
pub use schedule::Schedule;
pub use trainer::{train, TrainSummary};

use crate::data::{split::split, Dataset, DatasetFormat, GraspRect, SampleRef, SplitKind};
use crate::error::Result;
use crate::image_io::Frame;
use crate::model::ModelSpec;

/// One annotated frame as a dataset stores it (original pixels).
#[derive(Clone, Debug)]
pub struct RawSample {
    pub id: String,
    pub frame: Frame,
    pub rects: Vec<GraspRect>,
}

/// A dataset the trainer can draw from (loaded lazily, from any thread).
pub trait SampleSource: Send + Sync {
    /// What to record in the model card, e.g. `cornell:/data/cornell (100 frames)`.
    fn describe(&self) -> String;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn pipeline(&self) -> Pipeline;
    /// Whether the frames come with grasp labels (`frames:DIR` do not: only
    /// teachers teach on them).
    fn labelled(&self) -> bool {
        true
    }
    fn load(&self, index: usize) -> Result<RawSample>;
    /// (train, validation) indices among the first `n` samples; [`SplitKind::All`]
    /// trains on everything and validates on nothing. The default treats every
    /// sample as its own object.
    fn split(&self, kind: &SplitKind, n: usize) -> Result<(Vec<usize>, Vec<usize>)> {
        let refs = (0..n)
            .map(|i| SampleRef {
                id: i.to_string(),
                object: i.to_string(),
                rgb: Default::default(),
                depth: Default::default(),
                grasps: Default::default(),
                neg_grasps: None,
                mask: None,
            })
            .collect();
        split_dataset(
            &Dataset {
                format: DatasetFormat::Cornell,
                samples: refs,
            },
            kind,
        )
    }
}

/// [`crate::data::split`], except that `all` holds nothing out.
pub fn split_dataset(ds: &Dataset, kind: &SplitKind) -> Result<(Vec<usize>, Vec<usize>)> {
    match kind {
        SplitKind::All => Ok(((0..ds.len()).collect(), Vec::new())),
        k => split(ds, k),
    }
}

/// Samples held in memory (tests, generated scenes).
pub struct MemorySource {
    pub name: String,
    pub pipeline: Pipeline,
    pub samples: Vec<RawSample>,
}

impl SampleSource for MemorySource {
    fn describe(&self) -> String {
        format!("{} ({} frames)", self.name, self.samples.len())
    }
    fn len(&self) -> usize {
        self.samples.len()
    }
    fn pipeline(&self) -> Pipeline {
        self.pipeline
    }
    fn load(&self, index: usize) -> Result<RawSample> {
        self.samples
            .get(index)
            .cloned()
            .ok_or_else(|| crate::Error::invalid(format!("{}: no sample {index}", self.name)))
    }
}

/// Everything a run is defined by.
#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub spec: ModelSpec,
    pub epochs: usize,
    pub batch_size: usize,
    pub schedule: Schedule,
    pub seed: u64,
    pub split: SplitKind,
    /// The augmentation of training frames.
    pub augment: Recipe,
    /// Share of the full recipe's draws that are the deployment view (the
    /// frame-centred crop or whole resized frame users' requests get), in [0, 1].
    pub deploy_views: f64,
    /// Distillation teachers (soft targets on every training view).
    pub teachers: Vec<teacher::TeacherArg>,
    /// Indices (in dataset order) of the datasets the teachers teach on;
    /// `None` = all. A teacher that is poor on some data should not teach there.
    pub distill_on: Option<Vec<usize>>,
    /// Run each batch in slices of this many frames, summing their gradients
    /// (less memory; `None` = the whole batch at once, the paper's recipe).
    pub micro_batch: Option<usize>,
    /// Stop each epoch after this many optimizer steps (quick runs).
    pub max_steps: Option<usize>,
    /// Use only the first N frames of each dataset (quick runs).
    pub limit: Option<usize>,
    /// Checkpoints, log and plots go here.
    pub out: PathBuf,
    /// Continue from `out/last.*` instead of starting afresh.
    pub resume: bool,
    /// Start from these weights instead of the seeded initialisation.
    pub init_weights: Option<PathBuf>,
    /// Progress bar on stderr.
    pub progress: bool,
    /// Keep a moving average of the weights with this decay per step and
    /// checkpoint it beside them (`ema.rs`); `None` = no average.
    pub ema: Option<f64>,
    /// Train with every BatchNorm layer normalising by its running
    /// statistics and leaving them as loaded (`with_frozen_statistics`).
    pub freeze_batchnorm: bool,
    /// A top-1 term beside the map loss (`step::PeakLoss`); `None` = the
    /// paper's loss.
    pub peak_loss: Option<step::PeakLoss>,
    /// How the angle and width terms weigh the pixels (`step::GraspTerms`);
    /// every pixel alike is the paper's loss.
    pub grasp_terms: step::GraspTerms,
    /// The factor on the ground-truth width term (`step::LossSettings`); 1
    /// is the paper's loss.
    pub width_weight: f32,
    /// How the grasp regions of the target maps are drawn
    /// (`targets::TargetStyle`); `REFERENCE` is the paper's code.
    pub target_style: targets::TargetStyle,
}

impl TrainConfig {
    /// The paper's recipe for `spec`, writing to `out`.
    pub fn paper(spec: ModelSpec, out: PathBuf) -> TrainConfig {
        TrainConfig {
            spec,
            epochs: 100,
            batch_size: 16,
            schedule: Schedule::paper(1e-3),
            seed: 0,
            split: SplitKind::ImageFold {
                fold: 0,
                folds: 5,
                seed: crate::data::split::DEFAULT_SEED,
            },
            augment: Recipe::Full,
            deploy_views: 0.0,
            teachers: Vec::new(),
            distill_on: None,
            micro_batch: None,
            max_steps: None,
            limit: None,
            out,
            resume: false,
            init_weights: None,
            progress: false,
            ema: None,
            freeze_batchnorm: false,
            peak_loss: None,
            grasp_terms: step::GraspTerms::AllPixels,
            width_weight: 1.0,
            target_style: targets::TargetStyle::REFERENCE,
        }
    }
}
