//! Inference statistics in the shape Triton's `ModelStatistics` reports them
//! (counts and cumulative nanoseconds per stage, per batch size), read from the
//! service's own metrics and the engine's counters rather than kept twice.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::{SystemTime, UNIX_EPOCH};

use super::metrics::Metrics;
use super::stats::StatsSnapshot;

/// How many, and their total duration.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CountNs {
    pub count: u64,
    pub ns: u64,
}

/// Forward passes of one batch size.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchSizeStats {
    pub batch_size: u64,
    /// Batches of this size and their wall time on the engine thread.
    pub compute_infer: CountNs,
}

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct InferenceStats {
    /// Detect requests answered, and their total time in the service.
    pub success: CountNs,
    /// Detect requests refused or failed.
    pub fail: CountNs,
    /// Per answered frame: waiting for a batch, decoding and pre-processing,
    /// the forward pass it shared, post-processing and poses.
    pub queue: CountNs,
    pub compute_input: CountNs,
    pub compute_infer: CountNs,
    pub compute_output: CountNs,
    /// Milliseconds since the Unix epoch of the last answered request; 0 before.
    pub last_inference_ms: u64,
    /// Frames through the network, and the forward passes that ran them.
    pub inference_count: u64,
    pub execution_count: u64,
    /// Batch sizes that ran at least once, smallest first.
    pub batches: Vec<BatchSizeStats>,
}

/// Request outcomes, counted by the request path.
#[derive(Debug, Default)]
pub(crate) struct OutcomeTally {
    success_count: AtomicU64,
    success_ns: AtomicU64,
    fail_count: AtomicU64,
    fail_ns: AtomicU64,
    last_ms: AtomicU64,
}

impl OutcomeTally {
    pub(crate) fn record(&self, ok: bool, elapsed: std::time::Duration) {
        let ns = elapsed.as_nanos() as u64;
        if ok {
            self.success_count.fetch_add(1, Relaxed);
            self.success_ns.fetch_add(ns, Relaxed);
            let now = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64);
            self.last_ms.fetch_max(now, Relaxed);
        } else {
            self.fail_count.fetch_add(1, Relaxed);
            self.fail_ns.fetch_add(ns, Relaxed);
        }
    }
}

fn stage(metrics: &Metrics, name: &str) -> CountNs {
    let (count, seconds) = metrics.stage_total(name);
    CountNs {
        count,
        ns: (seconds * 1e9).round() as u64,
    }
}

pub(crate) fn gather(
    tally: &OutcomeTally,
    metrics: &Metrics,
    engine: &StatsSnapshot,
) -> InferenceStats {
    let pair = |c: &AtomicU64, n: &AtomicU64| CountNs {
        count: c.load(Relaxed),
        ns: n.load(Relaxed),
    };
    let batches = engine
        .batches_by_size
        .iter()
        .zip(&engine.batch_ns_by_size)
        .enumerate()
        .filter(|(_, (&count, _))| count > 0)
        .map(|(i, (&count, &ns))| BatchSizeStats {
            batch_size: i as u64 + 1,
            compute_infer: CountNs { count, ns },
        })
        .collect();
    InferenceStats {
        success: pair(&tally.success_count, &tally.success_ns),
        fail: pair(&tally.fail_count, &tally.fail_ns),
        queue: stage(metrics, "queue"),
        compute_input: stage(metrics, "decode"),
        compute_infer: stage(metrics, "inference"),
        compute_output: stage(metrics, "postprocess"),
        last_inference_ms: tally.last_ms.load(Relaxed),
        inference_count: engine.frames,
        execution_count: engine.batches(),
        batches,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_and_batches_come_from_metrics_and_engine() {
        let m = Metrics::new();
        m.record_stage("queue", 0.5);
        m.record_stage("queue", 0.25);
        m.record_stage("inference", 0.001);
        let t = OutcomeTally::default();
        t.record(true, std::time::Duration::from_millis(3));
        t.record(false, std::time::Duration::from_micros(7));
        let engine = StatsSnapshot {
            batches_by_size: vec![2, 0, 1],
            batch_ns_by_size: vec![40, 0, 90],
            frames: 5,
            ..StatsSnapshot::default()
        };
        let s = gather(&t, &m, &engine);
        assert_eq!(
            s.queue,
            CountNs {
                count: 2,
                ns: 750_000_000
            }
        );
        assert_eq!(
            s.compute_infer,
            CountNs {
                count: 1,
                ns: 1_000_000
            }
        );
        assert_eq!(s.compute_output, CountNs::default());
        assert_eq!(
            s.success,
            CountNs {
                count: 1,
                ns: 3_000_000
            }
        );
        assert_eq!(
            s.fail,
            CountNs {
                count: 1,
                ns: 7_000
            }
        );
        assert!(s.last_inference_ms > 0);
        assert_eq!((s.inference_count, s.execution_count), (5, 3));
        let sizes: Vec<_> = s
            .batches
            .iter()
            .map(|b| (b.batch_size, b.compute_infer.count, b.compute_infer.ns))
            .collect();
        assert_eq!(sizes, [(1, 2, 40), (3, 1, 90)]);
    }
}
