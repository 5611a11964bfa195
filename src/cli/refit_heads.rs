//! `graspd refit-heads`: solve a network's angle heads (`cos_output`,
//! `sin_output`), and with `--heads cos,sin,width` its width head too, by
//! least squares over the deployment views of labelled frames, every other
//! weight kept ([`crate::train::refit`] says why).
//!
//! ```text
//! graspd refit-heads --weights models/default/mcfg-net-full-rgbd.safetensors \
//!     --dataset cornell:../shared/data/cornell --dataset jacquard:../shared/data/jacquard \
//!     --dataset cornell:synth-train --dataset cornell:synth-b --limit 100 \
//!     --out refit.safetensors
//! ```

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use clap::Args;

use super::{FrameSelection, ModelArgs};
use crate::data::SplitKind;
use crate::error::{Error, Result};
use crate::model::build;
use crate::model::card::card_path;
use crate::train::refit::{add_source, Head, NormalEquations, RefitConfig, HEADS, HEAD_COUNT};

#[derive(Args, Debug)]
pub struct RefitHeadsArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Labelled frames to fit on, as cornell:DIR or jacquard:DIR (repeatable;
    /// synthetic scenes are cornell:DIR). Each is seen as the service sees it:
    /// Cornell centre crop, Jacquard whole frame.
    #[arg(long = "dataset", value_name = "KIND:DIR", required = true)]
    pub datasets: Vec<String>,
    #[command(flatten)]
    pub frames: FrameSelection,
    /// Weight of a background pixel against a grasp pixel's 1 (0: grasp
    /// pixels only). A little keeps the angle small off the objects.
    #[arg(long, default_value_t = RefitConfig::default().background_weight)]
    pub background_weight: f64,
    /// One background pixel in this many is taken (at this many times the
    /// weight).
    #[arg(long, default_value_t = RefitConfig::default().background_stride)]
    pub background_stride: usize,
    /// Which heads to solve, comma-separated from cos, sin and width; the
    /// others keep their weights.
    #[arg(long, default_value = "cos,sin")]
    pub heads: String,
    /// The weights to write (their card beside them).
    #[arg(long)]
    pub out: PathBuf,
}

/// The name `--heads` takes for head `i` of [`HEADS`]: `cos_output` is `cos`.
fn short_name(i: usize) -> &'static str {
    HEADS[i].trim_end_matches("_output")
}

/// Which of [`HEADS`] `--heads` selects; an unknown, repeated or missing name
/// is refused.
fn selected_heads(text: &str) -> Result<[bool; HEAD_COUNT]> {
    let mut chosen = [false; HEAD_COUNT];
    for name in text.split(',').map(str::trim) {
        let i = (0..HEAD_COUNT)
            .find(|&i| short_name(i) == name)
            .ok_or_else(|| {
                Error::invalid(format!(
                    "--heads: unknown head {name:?} (choose from cos, sin, width)"
                ))
            })?;
        if std::mem::replace(&mut chosen[i], true) {
            return Err(Error::invalid(format!("--heads: {name} named twice")));
        }
    }
    Ok(chosen)
}

pub fn run(a: RefitHeadsArgs) -> Result<()> {
    let cfg = RefitConfig {
        background_weight: a.background_weight,
        background_stride: a.background_stride,
        ..RefitConfig::default()
    };
    if !(cfg.background_weight.is_finite() && cfg.background_weight >= 0.0) {
        return Err(Error::invalid(
            "--background-weight must be a finite number of at least 0",
        ));
    }
    if cfg.background_stride == 0 {
        return Err(Error::invalid("--background-stride must be at least 1"));
    }
    let chosen = selected_heads(&a.heads)?;
    let picked: Vec<usize> = (0..HEAD_COUNT).filter(|&i| chosen[i]).collect();
    let split: SplitKind = a.frames.split.parse()?;
    let mut card = a.model.resolve()?;
    let weights = a.model.weights_file("refit-heads")?;
    let mut spec = card.spec();
    spec.dropout = 0.0;
    let device = Device::Cpu;
    let mut tensors: HashMap<String, Tensor> = candle_core::safetensors::load(&weights, &device)?;
    let head = |h: &str| -> Result<Head> {
        let get = |k: &str| {
            tensors
                .get(&format!("{h}.{k}"))
                .ok_or_else(|| Error::invalid(format!("{}: no {h}.{k}", weights.display())))?
                .to_dtype(DType::F32)
                .map_err(Error::from)
        };
        Head::from_tensors(&get("weight")?, &get("bias")?)
    };
    let old: [Head; HEAD_COUNT] = [head(HEADS[0])?, head(HEADS[1])?, head(HEADS[2])?];
    let net = build(
        &spec,
        VarBuilder::from_tensors(tensors.clone(), DType::F32, &device),
    )?;

    let mut sources = Vec::new();
    for text in &a.datasets {
        let src = crate::train::sources::open(text)?;
        let n = a.frames.limit.unwrap_or(usize::MAX).min(src.len());
        let (train, _) = src.split(&split, n)?;
        sources.push((src, train));
    }
    let total: usize = sources.iter().map(|(_, f)| f.len()).sum();
    let mut eq = NormalEquations::new(old[0].weight.len());
    let mut done = 0usize;
    for (src, frames) in &sources {
        add_source(&mut eq, &*net, &spec, &**src, frames, &cfg, || {
            done += 1;
            eprint!("\r{done} / {total} frames");
        })?;
    }
    eprintln!();
    let solved = eq.solve(cfg.ridge)?;
    let new: [Head; HEAD_COUNT] =
        std::array::from_fn(|i| if chosen[i] { &solved[i] } else { &old[i] }.clone());
    let (before, after) = (eq.mean_squared_error(&old), eq.mean_squared_error(&new));
    for &i in &picked {
        let (w, b) = new[i].tensors()?;
        for (k, t) in [("weight", w), ("bias", b)] {
            let key = format!("{}.{k}", HEADS[i]);
            let dtype = tensors[&key].dtype();
            tensors.insert(key, t.to_dtype(dtype)?);
        }
    }
    candle_core::safetensors::save(&tensors, &a.out)?;

    let names: Vec<&str> = picked.iter().map(|&i| HEADS[i]).collect();
    let what = format!(
        "{} refitted by least squares (graspd refit-heads, \
         background weight {}, one background pixel in {}) on the deployment views of \
         {} frames ({}), from {}; every other weight unchanged",
        match names.split_last() {
            Some((last, [])) => last.to_string(),
            Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
            None => String::new(),
        },
        cfg.background_weight,
        cfg.background_stride,
        eq.frames,
        a.frames.describe(&a.datasets, &split),
        weights.display()
    );
    // The angle-only refit keeps the key earlier cards have.
    let key = if chosen[2] {
        "refit_heads"
    } else {
        "angle_heads"
    };
    card.record_change(key, what);
    card.save(&card_path(&a.out))?;
    let per_head = |f: &dyn Fn(usize) -> String| -> String {
        picked
            .iter()
            .map(|&i| format!("{} {}", short_name(i), f(i)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "{} frames: {} grasp pixels, {} background pixels; mean squared error {}; \
         weight norm {}; wrote {}",
        eq.frames,
        eq.grasp_pixels,
        eq.background_pixels,
        per_head(&|i| format!("{:.4} -> {:.4}", before[i], after[i])),
        per_head(&|i| format!("{:.3} -> {:.3}", old[i].norm(), new[i].norm())),
        a.out.display()
    );
    Ok(())
}
