//! Batch files of the parity check: `x` `[B, n, C, S, S]` and `pos`, `cos`,
//! `sin`, `width` `[B, n, S, S]` (f32; step `s` uses batch `s % B`), written
//! here from a dataset's first frames or from seeded noise, and read by both
//! implementations, so that both train on the same bytes.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::MAPS;
use crate::data::GraspRect;
use crate::error::{Error, Result};
use crate::model::ModelSpec;
use crate::rng::Rng;
use crate::train::augment::{prepare, Aug};
use crate::train::step::Batch;
use crate::train::targets::{draw_targets, TargetStyle};
use crate::train::{sources, Prepared};

/// Write a batches file (see the module docs).
pub fn save_batches(batches: &[Batch], channels: usize, size: usize, path: &Path) -> Result<()> {
    let n = batches.first().map_or(0, |b| b.n);
    if n == 0 || batches.iter().any(|b| b.n != n) {
        return Err(Error::invalid("batches must be non-empty and of one size"));
    }
    let cpu = Device::Cpu;
    let count = batches.len();
    let x: Vec<f32> = batches
        .iter()
        .flat_map(|b| b.input.iter().copied())
        .collect();
    let mut tensors = HashMap::new();
    tensors.insert(
        "x".to_string(),
        Tensor::from_vec(x, (count, n, channels, size, size), &cpu)?,
    );
    for (k, name) in MAPS.iter().enumerate() {
        let v: Vec<f32> = batches
            .iter()
            .flat_map(|b| b.maps[k].iter().copied())
            .collect();
        tensors.insert(
            name.to_string(),
            Tensor::from_vec(v, (count, n, size, size), &cpu)?,
        );
    }
    candle_core::safetensors::save(&tensors, path)?;
    Ok(())
}

/// Read a batches file, checking it fits a `channels`-channel `size` network.
pub fn load_batches(path: &Path, channels: usize, size: usize) -> Result<Vec<Batch>> {
    let t = candle_core::safetensors::load(path, &Device::Cpu)?;
    let get = |name: &str| {
        t.get(name)
            .ok_or_else(|| Error::invalid(format!("{}: no tensor '{name}'", path.display())))
    };
    let x = get("x")?;
    let (count, n, c, h, w) = x.dims5()?;
    if (c, h, w) != (channels, size, size) {
        return Err(Error::invalid(format!(
            "{}: x is [{count}, {n}, {c}, {h}, {w}], the network takes {channels} x {size} x {size}",
            path.display()
        )));
    }
    let mut maps = Vec::with_capacity(4);
    for name in MAPS {
        let m = get(name)?;
        if m.dims() != [count, n, size, size] {
            return Err(Error::invalid(format!(
                "{}: '{name}' is {:?}, expected [{count}, {n}, {size}, {size}]",
                path.display(),
                m.dims()
            )));
        }
        maps.push(m.to_dtype(DType::F32)?);
    }
    let x = x.to_dtype(DType::F32)?;
    (0..count)
        .map(|i| {
            let flat = |t: &Tensor| -> Result<Vec<f32>> { Ok(t.get(i)?.flatten_all()?.to_vec1()?) };
            Ok(Batch {
                input: flat(&x)?,
                maps: [
                    flat(&maps[0])?,
                    flat(&maps[1])?,
                    flat(&maps[2])?,
                    flat(&maps[3])?,
                ],
                ..Batch::labelled(n)
            })
        })
        .collect()
}

/// A batch from prepared samples (no augmentation), as the trainer packs one.
fn pack(samples: Vec<Prepared>) -> Batch {
    let mut b = Batch {
        rects: Vec::new(),
        ..Batch::labelled(samples.len())
    };
    for s in samples {
        b.input.extend_from_slice(&s.input);
        let t = s.targets;
        for (dst, src) in b.maps.iter_mut().zip([t.pos, t.cos, t.sin, t.width]) {
            dst.extend(src);
        }
        b.rects.push(s.rects);
    }
    b
}

/// `count` batches of `n` frames of a dataset (`cornell:DIR`, `jacquard:DIR`),
/// its first `count * n` frames in order, prepared as `graspd train` does with
/// augmentation off.
pub fn dataset_batches(
    dataset: &str,
    spec: &ModelSpec,
    n: usize,
    count: usize,
) -> Result<Vec<Batch>> {
    let src = sources::open(dataset)?;
    if src.len() < n * count {
        return Err(Error::invalid(format!(
            "{} has {} frames, {count} batches of {n} need {}",
            src.describe(),
            src.len(),
            n * count
        )));
    }
    (0..count)
        .map(|b| {
            let samples = (b * n..(b + 1) * n)
                .map(|i| {
                    let s = src.load(i)?;
                    prepare(
                        &s.frame,
                        &s.rects,
                        src.pipeline(),
                        spec,
                        Aug::NONE,
                        TargetStyle::REFERENCE,
                    )
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(pack(samples))
        })
        .collect()
}

/// `count` batches of `n` seeded frames: inputs uniform in [-1, 1] and targets
/// drawn, as the trainer draws them, from one to three random rectangles.
pub fn synthetic_batches(spec: &ModelSpec, n: usize, count: usize, seed: u64) -> Vec<Batch> {
    let size = spec.input_size;
    let s = size as f64;
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|_| {
            let mut b = Batch {
                rects: Vec::new(),
                ..Batch::labelled(n)
            };
            for _ in 0..n {
                let plane = spec.in_channels() * size * size;
                b.input
                    .extend((0..plane).map(|_| rng.uniform_in(-1.0, 1.0) as f32));
                let rects: Vec<GraspRect> = (0..1 + rng.below(3))
                    .map(|_| {
                        GraspRect::from_center(
                            rng.uniform_in(0.25 * s, 0.75 * s) as f32,
                            rng.uniform_in(0.25 * s, 0.75 * s) as f32,
                            rng.uniform_in(-1.5, 1.5) as f32,
                            rng.uniform_in(0.3 * s, 0.8 * s) as f32,
                            rng.uniform_in(0.1 * s, 0.25 * s) as f32,
                        )
                    })
                    .collect();
                let t = draw_targets(&rects, size, spec.width_scale, TargetStyle::REFERENCE);
                for (dst, src) in b.maps.iter_mut().zip([t.pos, t.cos, t.sin, t.width]) {
                    dst.extend(src);
                }
                b.rects.push(rects);
            }
            b
        })
        .collect()
}
