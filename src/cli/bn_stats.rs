//! `graspd bn-stats`: recompute a network's BatchNorm running statistics over
//! frames as the service sees them ("precise BN", [`crate::train::bn_stats`]).
//!
//! ```text
//! graspd bn-stats --weights runs/r10/epoch_003.safetensors \
//!     --dataset cornell:../shared/data/cornell --dataset jacquard:../shared/data/jacquard \
//!     --dataset cornell:synth-train --limit 100 --out runs/r10/epoch_003.bn.safetensors
//! ```

use std::path::PathBuf;

use candle_core::DType;
use candle_nn::{VarBuilder, VarMap};
use clap::Args;

use super::{DeviceArgs, FrameSelection, ModelArgs};
use crate::data::{Dataset, DatasetSpec, SplitKind};
use crate::error::{Error, Result};
use crate::eval::{network_input, EvalConfig, Protocol};
use crate::model::build;
use crate::model::card::card_path;
use crate::model::weights::save_varmap;
use crate::preprocess::{to_batch_tensor, Preprocessed};
use crate::rng::Rng;
use crate::train::bn_stats::{Estimate, PopulationStats};
use crate::train::split_dataset;

#[derive(Args, Debug)]
pub struct BnStatsArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Frames to take the statistics from, as cornell:DIR or jacquard:DIR
    /// (repeatable; synthetic scenes are cornell:DIR). Labels are not used,
    /// except that the reference protocol centres Cornell views on them.
    #[arg(long = "dataset", value_name = "KIND:DIR", required = true)]
    pub datasets: Vec<String>,
    #[command(flatten)]
    pub frames: FrameSelection,
    /// Where the network looks: deploy (the views `graspd detect` and `serve`
    /// make: Cornell centre crop, Jacquard whole frame) or reference.
    #[arg(long, default_value = "deploy")]
    pub protocol: String,
    /// Frames per forward (the datasets are shuffled together first).
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Which statistics: population (over every frame's activations) or
    /// batch-average (the mean of each batch's own mean and unbiased
    /// variance, as train mode normalises; give --batch the training batch).
    #[arg(long, default_value = "population")]
    pub statistics: String,
    /// Seed of the order in which frames are mixed into batches.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The weights to write (their card beside them).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(a: BnStatsArgs) -> Result<()> {
    // Flags first: a misspelt flag is reported before any file is read.
    let estimate: Estimate = a.statistics.parse()?;
    let mut card = a.model.resolve()?;
    let weights = a.model.weights_file("bn-stats")?;
    let protocol: Protocol = a.protocol.parse()?;
    if protocol == Protocol::Full {
        return Err(Error::invalid(
            "--protocol full gives frames of different sizes; use deploy or reference",
        ));
    }
    let split: SplitKind = a.frames.split.parse()?;
    if a.batch < 2 {
        return Err(Error::invalid("--batch must be at least 2"));
    }
    let mut spec = card.spec();
    // Statistics of the network as it infers: no dropout.
    spec.dropout = 0.0;
    let device = a.device.open()?;
    let mut varmap = VarMap::new();
    let net = build(&spec, VarBuilder::from_varmap(&varmap, DType::F32, &device))?;
    varmap.load(&weights)?;
    let before = running_statistics(&varmap);

    let mut datasets = Vec::new();
    let mut items = Vec::new();
    for text in &a.datasets {
        let mut ds = Dataset::open(&text.parse::<DatasetSpec>()?)?;
        if let Some(l) = a.frames.limit {
            ds.samples.truncate(l);
        }
        let (train, _) = split_dataset(&ds, &split)?;
        items.extend(train.into_iter().map(|i| (datasets.len(), i)));
        datasets.push(ds);
    }
    Rng::new(a.seed).shuffle(&mut items);
    let cfg = EvalConfig {
        protocol,
        ..EvalConfig::default()
    };
    let mut stats = PopulationStats::default();
    let mut skipped = 0usize;
    let total = items.len();
    let mut batches: Vec<&[(usize, usize)]> = items.chunks(a.batch).collect();
    // A last batch of one frame would normalise by a single view's
    // statistics; it joins the batch before it instead.
    if batches.len() > 1 && batches[batches.len() - 1].len() == 1 {
        let n = batches.len();
        let start = (n - 2) * a.batch;
        batches.truncate(n - 2);
        batches.push(&items[start..]);
    }
    let mut done = 0usize;
    for batch in batches {
        let mut views: Vec<Preprocessed> = Vec::with_capacity(batch.len());
        for &(d, i) in batch {
            match network_input(&spec, &datasets[d], i, &cfg)? {
                Some(p) => views.push(p),
                None => skipped += 1,
            }
        }
        done += batch.len();
        if !views.is_empty() {
            let refs: Vec<&Preprocessed> = views.iter().collect();
            stats.observe(&*net, &to_batch_tensor(&refs, &device)?)?;
        }
        eprint!("\r{done} / {total} frames");
    }
    eprintln!();
    if stats.frames() == 0 {
        return Err(Error::invalid("no frame to take statistics from"));
    }
    let layers = stats.apply(&varmap, estimate)?;
    let shift = mean_shift(&before, &running_statistics(&varmap));

    save_varmap(&varmap, &a.out)?;
    let what = format!(
        "BatchNorm running statistics ({estimate}, batches of {}) recomputed by graspd \
         bn-stats over {} frames ({} protocol views; {}), from {}",
        a.batch,
        stats.frames(),
        protocol,
        a.frames.describe(&a.datasets, &split),
        weights.display()
    );
    card.record_change("batchnorm_statistics", what);
    card.save(&card_path(&a.out))?;
    println!(
        "{layers} BatchNorm layers, {} frames ({skipped} without a usable rectangle skipped); \
         running means moved by {shift:.3} of the old standard deviation on average; wrote {}",
        stats.frames(),
        a.out.display()
    );
    Ok(())
}

type Statistics = Vec<(String, Vec<f32>, Vec<f32>)>;

fn running_statistics(varmap: &VarMap) -> Statistics {
    let data = varmap.data().lock().unwrap();
    let read = |k: &str| -> Vec<f32> {
        data.get(k)
            .and_then(|v| v.as_tensor().to_dtype(DType::F32).ok())
            .and_then(|t| t.flatten_all().ok()?.to_vec1().ok())
            .unwrap_or_default()
    };
    let mut out: Statistics = data
        .keys()
        .filter_map(|k| k.strip_suffix(".running_mean"))
        .map(|l| {
            (
                l.to_string(),
                read(&format!("{l}.running_mean")),
                read(&format!("{l}.running_var")),
            )
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// Mean over channels and layers of |new mean - old mean| / old std.
fn mean_shift(before: &Statistics, after: &Statistics) -> f64 {
    let (mut sum, mut n) = (0f64, 0usize);
    for ((_, m0, v0), (_, m1, _)) in before.iter().zip(after) {
        for ((a, b), v) in m0.iter().zip(m1).zip(v0) {
            sum += ((b - a).abs() / (v.max(1e-12)).sqrt()) as f64;
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}
