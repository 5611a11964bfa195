//! `graspd bench train`: what one optimizer step of `graspd train` costs (train-mode
//! forward, the smooth-L1 loss, backward, Adam), through the trainer's own
//! [`train_step`], and the process's peak resident memory. `tools/bench_train_vs_torch.sh`
//! runs it alternately with the PyTorch mirror's step (`tools/train_torch.py --bench`).

use std::time::Instant;

use candle_core::Device;
use serde::Serialize;

use super::{ms, summarize, time_ms, RunPlan};
use crate::error::{Error, Result};
use crate::model::weights::build_random;
use crate::model::ModelSpec;
use crate::rng::Rng;
use crate::train::adam::{Adam, AdamConfig};
use crate::train::init::init_varmap;
use crate::train::parity::synthetic_batches;
use crate::train::step::train_step;

/// One network at one batch size.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TrainBenchResult {
    pub model: String,
    pub batch: usize,
    pub threads: usize,
    pub input_size: usize,
    pub ms_per_step_median: f64,
    pub ms_per_step_min: f64,
    pub ms_per_step_max: f64,
    /// The first (untimed) step: first-touch page faults and the kernels'
    /// one-off preparations land here.
    pub ms_first_step: f64,
    /// Peak resident set of the process after this batch size's steps (Linux
    /// `VmHWM`; `None` elsewhere). It is the process's peak so far, so with several
    /// batch sizes in one process it covers the earlier ones too (up to the
    /// kernel's approximate per-CPU RSS counting).
    pub peak_rss_mib: Option<f64>,
}

/// `plan.warmup` (at least one) untimed then `plan.runs` timed training steps
/// per batch size, from the trainer's seeded initialisation, on seeded random
/// batches (inputs uniform in [-1, 1], targets drawn from random rectangles),
/// the whole batch at once as `graspd train` runs it without `--micro-batch`.
pub fn bench_train(
    spec: &ModelSpec,
    batches: &[usize],
    threads: usize,
    plan: RunPlan,
    device: &Device,
) -> Result<Vec<TrainBenchResult>> {
    plan.validate()?;
    let (varmap, net) = build_random(spec, device)?;
    init_varmap(&varmap, &mut Rng::new(0))?;
    let mut adam = Adam::new(&varmap, AdamConfig::default())?;
    let mut out = Vec::with_capacity(batches.len());
    for &n in batches {
        if n == 0 {
            return Err(Error::invalid("batch sizes must be at least 1"));
        }
        // Distinct batches in turn, as an epoch feeds them; two are enough to
        // keep any cache of the inputs honest.
        let data = synthetic_batches(spec, n, 2, 17 + n as u64);
        let mut i = 0;
        let mut step = || {
            i += 1;
            train_step(net.as_ref(), &mut adam, &data[i % 2], spec, n, device).map(|_| ())
        };
        let t = Instant::now();
        step()?;
        let first = ms(t.elapsed());
        let rest = RunPlan {
            warmup: plan.warmup.saturating_sub(1),
            runs: plan.runs,
        };
        let (median, min, max) = summarize(&time_ms(rest, &mut step)?);
        out.push(TrainBenchResult {
            model: spec.id(),
            batch: n,
            threads,
            input_size: spec.input_size,
            ms_per_step_median: median,
            ms_per_step_min: min,
            ms_per_step_max: max,
            ms_first_step: first,
            peak_rss_mib: peak_rss_mib(),
        });
    }
    Ok(out)
}

/// Peak resident set size of this process in MiB, from `/proc/self/status`.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_vm_hwm(&status)
}

fn parse_vm_hwm(status: &str) -> Option<f64> {
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line
        .trim_start_matches("VmHWM:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Arch;

    #[test]
    fn reads_the_peak_from_proc_status() {
        let s = "Name:\tgraspd\nVmPeak:\t 9000 kB\nVmHWM:\t    2048 kB\nVmRSS:\t 1024 kB\n";
        assert_eq!(parse_vm_hwm(s), Some(2.0));
        assert_eq!(parse_vm_hwm("VmRSS:\t1 kB\n"), None);
    }

    #[test]
    fn times_each_batch_size() {
        let mut spec = ModelSpec::preset(Arch::GrConvNet3);
        spec.input_size = 32;
        spec.channel_size = 4;
        spec.dropout = 0.0;
        let plan = RunPlan { warmup: 0, runs: 2 };
        let r = bench_train(&spec, &[1, 2], 1, plan, &Device::Cpu).unwrap();
        assert_eq!(r.iter().map(|x| x.batch).collect::<Vec<_>>(), [1, 2]);
        for x in &r {
            assert!(x.ms_per_step_min <= x.ms_per_step_median);
            assert!(x.ms_per_step_median <= x.ms_per_step_max);
            assert!(x.ms_first_step > 0.0);
        }
        // Only presence and sign: the kernel's VmHWM is max(hiwater, current RSS)
        // and current RSS comes from per-CPU counters that are read approximately,
        // so two readings in a multi-threaded test process need not be ordered
        // (CI saw the second below the first).
        if cfg!(target_os = "linux") {
            assert!(r.iter().all(|x| x.peak_rss_mib.is_some_and(|m| m > 0.0)));
        }
        assert!(bench_train(&spec, &[0], 1, plan, &Device::Cpu).is_err());
    }
}
