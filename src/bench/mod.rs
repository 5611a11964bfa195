//! Measuring what the CPU path costs: network forwards per batch size (ms per
//! frame, GFLOP/s against the machine's sgemm peak measured in the same run),
//! per-layer timings, and the non-network work around a 640x480 frame.
//!
//! `graspd bench forward` is the front end (`graspd bench train` times a
//! training step, [`train`]); `tools/bench_vs_peers.sh` runs it
//! side by side with PyTorch and ONNX Runtime.

pub mod frame;
pub mod layers;
pub mod train;

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::model::summary::with_recorder;
use crate::model::{GraspNet, ModelSpec};

pub use frame::{non_network_costs, synthetic_frame, NonNetwork};
pub use layers::{layer_timings, LayerTiming};

/// How many times to run each measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunPlan {
    pub warmup: usize,
    pub runs: usize,
}

impl RunPlan {
    pub fn validate(&self) -> Result<()> {
        if self.runs == 0 {
            return Err(Error::invalid("--runs must be at least 1"));
        }
        Ok(())
    }
}

/// One model at one batch size.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BenchResult {
    pub model: String,
    pub batch: usize,
    pub threads: usize,
    pub ms_per_frame_median: f64,
    pub ms_per_frame_min: f64,
    pub ms_per_frame_max: f64,
    /// Network FLOPs per frame (multiply-add = 2) over the median time.
    pub gflops: f64,
}

/// Median, min and max of a non-empty sample.
pub fn summarize(samples: &[f64]) -> (f64, f64, f64) {
    let mut s: Vec<f64> = samples.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    let median = if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    };
    (
        median,
        s.first().copied().unwrap_or(f64::NAN),
        s.last().copied().unwrap_or(f64::NAN),
    )
}

/// `warmup` untimed calls, then `runs` timed ones, in milliseconds.
pub fn time_ms(plan: RunPlan, mut f: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
    for _ in 0..plan.warmup {
        f()?;
    }
    (0..plan.runs)
        .map(|_| {
            let t = Instant::now();
            f()?;
            Ok(ms(t.elapsed()))
        })
        .collect()
}

pub fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Deterministic pseudo-random values in [-1, 1) (a 64-bit LCG), so runs and
/// the peers see the same kind of input without a seeded device RNG.
pub fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// An `[n, C, S, S]` input for `spec`.
pub fn random_input(spec: &ModelSpec, n: usize, device: &Device) -> Result<Tensor> {
    random_input_hw(spec, n, (spec.input_size, spec.input_size), device)
}

/// An `[n, C, H, W]` input for `spec`.
pub fn random_input_hw(
    spec: &ModelSpec,
    n: usize,
    (h, w): (usize, usize),
    device: &Device,
) -> Result<Tensor> {
    let c = spec.in_channels();
    Ok(Tensor::from_vec(
        pseudo_random(n * c * h * w, 7 + n as u64),
        (n, c, h, w),
        device,
    )?)
}

/// FLOPs of one `h` x `w` frame, from the layer recorder.
pub fn flops_per_frame(
    net: &dyn GraspNet,
    spec: &ModelSpec,
    hw: (usize, usize),
    device: &Device,
) -> Result<u64> {
    let x = random_input_hw(spec, 1, hw, device)?;
    let (out, recs) = with_recorder(|| net.forward_t(&x, false));
    out?;
    Ok(recs.iter().map(|r| r.flops).sum())
}

/// Time eval forwards of `net` at each batch size on `h` x `w` inputs.
pub fn bench_forward(
    net: &dyn GraspNet,
    spec: &ModelSpec,
    hw: (usize, usize),
    batches: &[usize],
    threads: usize,
    plan: RunPlan,
    device: &Device,
) -> Result<Vec<BenchResult>> {
    plan.validate()?;
    let flops = flops_per_frame(net, spec, hw, device)?;
    let mut out = Vec::with_capacity(batches.len());
    for &b in batches {
        if b == 0 {
            return Err(Error::invalid("batch sizes must be at least 1"));
        }
        let x = random_input_hw(spec, b, hw, device)?;
        let samples = time_ms(plan, || {
            net.forward_t(&x, false)?;
            // A CUDA device queues the work: wait for it (a no-op on CPU).
            device.synchronize()?;
            Ok(())
        })?;
        let per_frame: Vec<f64> = samples.iter().map(|t| t / b as f64).collect();
        let (median, min, max) = summarize(&per_frame);
        out.push(BenchResult {
            model: spec.id(),
            batch: b,
            threads,
            ms_per_frame_median: median,
            ms_per_frame_min: min,
            ms_per_frame_max: max,
            gflops: flops as f64 / 1e9 / (median / 1e3),
        });
    }
    Ok(out)
}

/// Best GFLOP/s of an `n x n x n` f32 matmul through candle (its gemm path)
/// over `tries` timed runs after one warm-up.
pub fn sgemm_peak_gflops(n: usize, tries: usize, device: &Device) -> Result<f64> {
    if n == 0 || tries == 0 {
        return Err(Error::invalid("sgemm size and tries must be at least 1"));
    }
    let a = Tensor::from_vec(pseudo_random(n * n, 1), (n, n), device)?;
    let b = Tensor::from_vec(pseudo_random(n * n, 2), (n, n), device)?;
    let plan = RunPlan {
        warmup: 1,
        runs: tries,
    };
    let samples = time_ms(plan, || {
        a.matmul(&b)?;
        device.synchronize()?;
        Ok(())
    })?;
    let (_, best, _) = summarize(&samples);
    Ok(2.0 * (n as f64).powi(3) / 1e9 / (best / 1e3))
}

/// Everything `graspd bench forward --format json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub results: Vec<BenchResult>,
    pub sgemm_peak_gflops: f64,
    pub non_network: NonNetwork,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub layers: Option<Vec<LayerTiming>>,
}

/// A batch list such as `1,8`.
pub fn parse_batches(s: &str) -> Result<Vec<usize>> {
    let out = s
        .split(',')
        .map(|p| {
            let p = p.trim();
            match p.parse::<usize>() {
                Ok(n) if n >= 1 => Ok(n),
                _ => Err(Error::invalid(format!(
                    "--batch: '{p}' is not a batch size (want positive integers, e.g. 1,8)"
                ))),
            }
        })
        .collect::<Result<Vec<_>>>()?;
    if out.is_empty() {
        return Err(Error::invalid("--batch needs at least one size"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_records_count_every_frame_of_a_batch() {
        // The per-layer GFLOP/s of a batch divide a record's FLOPs by the
        // batch's time, so every layer kind must count all frames.
        use crate::model::summary::with_recorder;
        use crate::model::{weights, Arch};
        let dev = Device::Cpu;
        for arch in [Arch::GrConvNet3, Arch::Ggcnn2] {
            let mut spec = ModelSpec::preset(arch);
            spec.input_size = 64;
            let net = weights::build_random(&spec, &dev).unwrap().1;
            let flops = |n: usize| -> Vec<u64> {
                let x = random_input(&spec, n, &dev).unwrap();
                let (out, recs) = with_recorder(|| net.forward_t(&x, false));
                out.unwrap();
                recs.iter().map(|r| r.flops).collect()
            };
            let (one, three) = (flops(1), flops(3));
            assert_eq!(one.len(), three.len());
            for (a, b) in one.iter().zip(&three) {
                assert_eq!(3 * a, *b, "{arch:?}");
            }
        }
    }

    #[test]
    fn summary_of_odd_and_even_samples() {
        assert_eq!(summarize(&[3.0, 1.0, 2.0]), (2.0, 1.0, 3.0));
        assert_eq!(summarize(&[4.0, 1.0, 2.0, 3.0]), (2.5, 1.0, 4.0));
    }

    #[test]
    fn batches_parse_and_reject() {
        assert_eq!(parse_batches("1, 8").unwrap(), vec![1, 8]);
        assert!(parse_batches("1,0").is_err());
        assert!(parse_batches("x").is_err());
        assert!(parse_batches("").is_err());
    }

    #[test]
    fn pseudo_random_is_deterministic_and_bounded() {
        let a = pseudo_random(1000, 3);
        assert_eq!(a, pseudo_random(1000, 3));
        assert_ne!(a, pseudo_random(1000, 4));
        assert!(a.iter().all(|v| (-1.0..1.0).contains(v)));
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        assert!(mean.abs() < 0.1, "mean {mean}");
    }

    #[test]
    fn sgemm_peak_is_positive() {
        let g = sgemm_peak_gflops(64, 2, &Device::Cpu).unwrap();
        assert!(g.is_finite() && g > 0.0, "{g}");
    }
}
