//! Per-layer timings of one forward, from the gaps between the layer
//! recorder's records (see [`crate::model::summary::with_timed_recorder`]).

use candle_core::Device;
use serde::Serialize;

use super::{ms, random_input, summarize};
use crate::error::Result;
use crate::model::summary::with_timed_recorder;
use crate::model::{GraspNet, ModelSpec};

/// One recorded layer call.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LayerTiming {
    pub name: String,
    pub kind: String,
    pub output_shape: Vec<usize>,
    /// Median over the timed forwards of the time since the previous record
    /// (so unrecorded glue such as GELU or a concatenation counts to the next layer).
    pub ms: f64,
    pub gflops: f64,
    pub percent: f64,
}

/// Median per-layer times over `runs` forwards at batch `batch` (after one
/// warm-up). `fused`: time the forward inference runs (fused kernels, each
/// timed on the first layer it covers); else every layer as its own op.
pub fn layer_timings(
    net: &dyn GraspNet,
    spec: &ModelSpec,
    batch: usize,
    runs: usize,
    fused: bool,
    device: &Device,
) -> Result<Vec<LayerTiming>> {
    let x = random_input(spec, batch, device)?;
    net.forward_t(&x, false)?;
    let mut per_run: Vec<Vec<f64>> = Vec::new();
    let mut records = Vec::new();
    for _ in 0..runs.max(1) {
        let (out, recs, start, times) = with_timed_recorder(fused, || net.forward_t(&x, false));
        out?;
        let mut prev = start;
        let gaps: Vec<f64> = times
            .iter()
            .map(|&t| {
                let d = ms(t.saturating_duration_since(prev));
                prev = t;
                d
            })
            .collect();
        per_run.push(gaps);
        records = recs;
    }
    let medians: Vec<f64> = (0..records.len())
        .map(|i| {
            let s: Vec<f64> = per_run.iter().filter_map(|r| r.get(i).copied()).collect();
            summarize(&s).0
        })
        .collect();
    let total: f64 = medians.iter().sum();
    Ok(records
        .into_iter()
        .zip(medians)
        .map(|(r, t)| LayerTiming {
            gflops: if t > 0.0 {
                r.flops as f64 / 1e9 / (t / 1e3)
            } else {
                0.0
            },
            percent: if total > 0.0 { 100.0 * t / total } else { 0.0 },
            name: r.name,
            kind: r.kind,
            output_shape: r.output_shape,
            ms: t,
        })
        .collect())
}

/// The `--layers` table.
pub fn format_table(rows: &[LayerTiming]) -> String {
    let mut s = format!(
        "{:<30} {:<16} {:<20} {:>9} {:>9} {:>7}\n",
        "layer", "kind", "output", "ms", "GFLOP/s", "%"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<30} {:<16} {:<20} {:>9.3} {:>9.1} {:>7.2}\n",
            r.name,
            r.kind,
            format!("{:?}", r.output_shape),
            r.ms,
            r.gflops,
            r.percent
        ));
    }
    let total: f64 = rows.iter().map(|r| r.ms).sum();
    s.push_str(&format!(
        "{:<30} {:<16} {:<20} {total:>9.3}\n",
        "total", "", ""
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{weights, Arch};

    #[test]
    fn every_recorded_layer_gets_a_row_and_shares_add_up() {
        let mut spec = ModelSpec::preset(Arch::Ggcnn);
        spec.input_size = 96;
        let (_vm, net) = weights::build_random(&spec, &Device::Cpu).unwrap();
        let info = crate::model::summary::with_recorder(|| {
            net.forward_t(&random_input(&spec, 1, &Device::Cpu).unwrap(), false)
        })
        .1;
        for fused in [true, false] {
            let rows = layer_timings(net.as_ref(), &spec, 1, 2, fused, &Device::Cpu).unwrap();
            assert_eq!(rows.len(), info.len());
            assert_eq!(rows[0].name, info[0].name);
            let pct: f64 = rows.iter().map(|r| r.percent).sum();
            assert!((pct - 100.0).abs() < 1e-6, "{pct}");
            assert!(format_table(&rows).lines().count() == rows.len() + 2);
        }
    }
}
