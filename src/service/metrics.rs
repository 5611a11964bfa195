//! The service's Prometheus metrics, kept in a `prometheus-client` registry
//! and rendered in the Prometheus text exposition format (0.0.4), which every
//! Prometheus scrapes.
//!
//! Values the engine already keeps (queue depth, in flight, batch sizes,
//! frames, its drops) are mirrored in at scrape time by
//! [`Metrics::sync_engine`] and encoded by a collector from that one snapshot,
//! rather than counted twice, so the two can never disagree.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric, NoLabelSet};
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::{Family, MetricConstructor};
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::Registry;

use super::StatsSnapshot;

/// Request and stage latency buckets, seconds: 0.5 ms .. 10 s.
pub const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0,
];

const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    protocol: String,
    method: String,
    code: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StageLabels {
    stage: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct DropLabels {
    reason: String,
}

/// New latency histograms for a family's label sets.
#[derive(Clone, Debug)]
struct LatencyHistogram;

impl MetricConstructor<Histogram> for LatencyHistogram {
    fn new_metric(&self) -> Histogram {
        Histogram::new(LATENCY_BUCKETS.iter().copied())
    }
}

/// What the collector encodes at scrape time: the engine's last snapshot and
/// the drops the service counts itself.
#[derive(Debug, Default)]
struct Mirror {
    engine: StatsSnapshot,
    ready: bool,
    /// The service's drops of the engine's reasons (`deadline` before a frame
    /// reached the queue), added to the engine's count for that reason.
    early: Vec<(String, u64)>,
    /// Drops only the service decides on (e.g. `stale_stream`).
    service_drops: BTreeMap<String, u64>,
}

impl Mirror {
    fn dropped(&self) -> BTreeMap<String, u64> {
        let mut out = self.service_drops.clone();
        for (reason, engine) in [
            ("deadline", self.engine.dropped_deadline),
            ("cancelled", self.engine.dropped_cancelled),
        ] {
            let early: u64 = self
                .early
                .iter()
                .filter(|(r, _)| r == reason)
                .map(|(_, n)| n)
                .sum();
            *out.entry(reason.to_string()).or_default() += engine + early;
        }
        out
    }
}

#[derive(Debug)]
struct MirrorCollector(Arc<Mutex<Mirror>>);

impl Collector for MirrorCollector {
    fn encode(&self, mut enc: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let m = lock(&self.0);
        let gauges = [
            (
                "graspd_queue_depth",
                "Frames waiting for a batch.",
                m.engine.queue_depth as i64,
            ),
            (
                "graspd_in_flight",
                "Requests admitted to the engine and not yet answered.",
                m.engine.in_flight as i64,
            ),
            (
                "graspd_model_ready",
                "1 when the weights are loaded, warm-up is done and the server is not draining.",
                i64::from(m.ready),
            ),
        ];
        for (name, help, v) in gauges {
            ConstGauge::new(v).encode(enc.encode_descriptor(
                name,
                help,
                None,
                MetricType::Gauge,
            )?)?;
        }
        ConstCounter::new(m.engine.frames).encode(enc.encode_descriptor(
            "graspd_inferences",
            "Frames that went through the network.",
            None,
            MetricType::Counter,
        )?)?;
        ConstCounter::new(m.engine.backend_errors).encode(enc.encode_descriptor(
            "graspd_backend_errors",
            "Frames whose forward pass failed or panicked (each answered INTERNAL).",
            None,
            MetricType::Counter,
        )?)?;
        let mut family = enc.encode_descriptor(
            "graspd_dropped",
            "Requests dropped before inference, by reason (deadline, cancelled, stale_stream).",
            None,
            MetricType::Counter,
        )?;
        for (reason, n) in m.dropped() {
            ConstCounter::new(n).encode(family.encode_family(&DropLabels { reason })?)?;
        }
        // Bucket i of the engine's tally is batch size i + 1.
        let mut buckets: Vec<(f64, u64)> = BATCH_BUCKETS.iter().map(|&b| (b, 0)).collect();
        let (mut sum, mut count, mut over) = (0.0, 0, 0);
        for (i, &n) in m.engine.batches_by_size.iter().enumerate() {
            let size = (i + 1) as f64;
            match buckets.iter_mut().find(|(b, _)| size <= *b) {
                Some((_, c)) => *c += n,
                None => over += n,
            }
            sum += size * n as f64;
            count += n;
        }
        buckets.push((f64::INFINITY, over));
        enc.encode_descriptor(
            "graspd_batch_size",
            "Frames per forward pass.",
            None,
            MetricType::Histogram,
        )?
        .encode_histogram::<NoLabelSet>(sum, count, &buckets, None)
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Metrics are best effort: a panic elsewhere must not stop scrapes.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The service's metrics. Cheap to update (atomics, or one short lock for a
/// new label set); encoded on scrape.
pub struct Metrics {
    registry: Registry,
    requests: Family<RequestLabels, Counter>,
    request_duration: Family<RequestLabels, Histogram, LatencyHistogram>,
    stage_duration: Family<StageLabels, Histogram, LatencyHistogram>,
    admitted: Gauge,
    mirror: Arc<Mutex<Mirror>>,
    /// Per stage, observations and summed seconds, for OIP's statistics:
    /// prometheus-client's histograms do not expose their sum and count
    /// outside its test-util feature.
    stage_totals: Mutex<BTreeMap<String, (u64, f64)>>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Metrics {
        let mut registry = Registry::default();
        let requests = Family::<RequestLabels, Counter>::default();
        registry.register(
            "graspd_requests",
            "Requests answered, by protocol, method and status code.",
            requests.clone(),
        );
        let request_duration = Family::new_with_constructor(LatencyHistogram);
        registry.register(
            "graspd_request_duration_seconds",
            "Request latency from arrival to answer, by protocol, method and status code \
             (so rejections' latency shows apart from answers').",
            request_duration.clone(),
        );
        let stage_duration = Family::new_with_constructor(LatencyHistogram);
        registry.register(
            "graspd_stage_duration_seconds",
            "Time per request in each stage (decode, queue, inference, postprocess).",
            stage_duration.clone(),
        );
        let admitted = Gauge::default();
        registry.register(
            "graspd_admitted",
            "Unary detect requests past the front door's admission (reading their body, \
             decoding, queued or running); at batching.max_in_flight new ones are refused \
             from their headers.",
            admitted.clone(),
        );
        let mirror = Arc::new(Mutex::new(Mirror::default()));
        registry.register_collector(Box::new(MirrorCollector(mirror.clone())));
        Metrics {
            registry,
            requests,
            request_duration,
            stage_duration,
            admitted,
            mirror,
            stage_totals: Mutex::new(BTreeMap::new()),
        }
    }

    pub fn record_request(&self, protocol: &str, method: &str, code: &str, seconds: f64) {
        let labels = RequestLabels {
            protocol: protocol.into(),
            method: method.into(),
            code: code.into(),
        };
        self.requests.get_or_create(&labels).inc();
        self.request_duration
            .get_or_create(&labels)
            .observe(seconds);
    }

    pub fn record_stage(&self, stage: &str, seconds: f64) {
        self.stage_duration
            .get_or_create(&StageLabels {
                stage: stage.into(),
            })
            .observe(seconds);
        // Four stages per request: allocate the name only the first time.
        let mut totals = lock(&self.stage_totals);
        match totals.get_mut(stage) {
            Some((n, sum)) => (*n, *sum) = (*n + 1, *sum + seconds),
            None => {
                totals.insert(stage.to_string(), (1, seconds));
            }
        }
    }

    /// Drops the service decides on itself, e.g. `stale_stream`. Not for `deadline` or
    /// `cancelled`: those are mirrored from the engine by [`Self::sync_engine`].
    pub fn record_drop(&self, reason: &str) {
        *lock(&self.mirror)
            .service_drops
            .entry(reason.to_string())
            .or_default() += 1;
    }

    /// Requests past the front door's admission, set at scrape time.
    pub fn set_admitted(&self, n: usize) {
        self.admitted.set(n as i64);
    }

    /// Mirrors the engine's counters in. `early` are the service's own drops
    /// of the engine's reasons, added to the engine's for the same reason.
    pub fn sync_engine(&self, s: &StatsSnapshot, ready: bool, early: &[(&str, u64)]) {
        let mut m = lock(&self.mirror);
        m.engine = s.clone();
        m.ready = ready;
        m.early = early.iter().map(|&(r, n)| (r.to_string(), n)).collect();
    }

    /// Requests answered with this protocol, method and code.
    pub fn requests(&self, protocol: &str, method: &str, code: &str) -> u64 {
        let labels = RequestLabels {
            protocol: protocol.into(),
            method: method.into(),
            code: code.into(),
        };
        self.requests.get(&labels).map_or(0, |c| c.get())
    }

    /// Observations of a stage and their summed seconds.
    pub fn stage_total(&self, stage: &str) -> (u64, f64) {
        lock(&self.stage_totals)
            .get(stage)
            .copied()
            .unwrap_or((0, 0.0))
    }

    /// Drops by reason as last mirrored (engine and service together).
    pub fn dropped(&self, reason: &str) -> u64 {
        lock(&self.mirror)
            .dropped()
            .get(reason)
            .copied()
            .unwrap_or(0)
    }

    /// Frames through the network as last mirrored.
    pub fn inferences(&self) -> u64 {
        lock(&self.mirror).engine.frames
    }

    /// The Prometheus text exposition format (0.0.4).
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative_and_labels_escaped() {
        let m = Metrics::new();
        for v in [0.0004, 0.0005, 0.003, 50.0] {
            m.record_stage("decode", v);
        }
        m.record_request("http", "detect", "4\"0\\0", 0.1);
        m.record_request("http", "detect", "4\"0\\0", 0.2);
        let text = m.render();
        for line in [
            "graspd_stage_duration_seconds_bucket{stage=\"decode\",le=\"0.0005\"} 2",
            "graspd_stage_duration_seconds_bucket{stage=\"decode\",le=\"0.002\"} 2",
            "graspd_stage_duration_seconds_bucket{stage=\"decode\",le=\"0.005\"} 3",
            "graspd_stage_duration_seconds_bucket{stage=\"decode\",le=\"10\"} 3",
            "graspd_stage_duration_seconds_bucket{stage=\"decode\",le=\"+Inf\"} 4",
            "graspd_stage_duration_seconds_count{stage=\"decode\"} 4",
            "graspd_requests_total{protocol=\"http\",method=\"detect\",code=\"4\\\"0\\\\0\"} 2",
            "graspd_model_ready 0",
        ] {
            assert!(text.lines().any(|l| l == line), "missing {line}\n{text}");
        }
        let sum: f64 = text
            .lines()
            .find(|l| l.starts_with("graspd_stage_duration_seconds_sum"))
            .and_then(|l| l.rsplit_once(' '))
            .map(|(_, v)| v.parse().unwrap())
            .unwrap();
        assert!((sum - 50.0039).abs() < 1e-9, "{sum}");
    }

    #[test]
    fn engine_snapshot_is_mirrored() {
        let m = Metrics::new();
        let s = StatsSnapshot {
            queue_depth: 3,
            in_flight: 5,
            batches_by_size: vec![2, 0, 1],
            frames: 5,
            dropped_deadline: 4,
            dropped_cancelled: 1,
            backend_errors: 2,
            ..StatsSnapshot::default()
        };
        m.sync_engine(&s, true, &[("deadline", 2)]);
        let text = m.render();
        for line in [
            "graspd_batch_size_bucket{le=\"1\"} 2",
            "graspd_batch_size_bucket{le=\"2\"} 2",
            "graspd_batch_size_bucket{le=\"4\"} 3",
            "graspd_batch_size_sum 5.0",
            "graspd_batch_size_count 3",
            "graspd_dropped_total{reason=\"deadline\"} 6",
            "graspd_dropped_total{reason=\"cancelled\"} 1",
            "graspd_queue_depth 3",
            "graspd_in_flight 5",
            "graspd_inferences_total 5",
            "graspd_backend_errors_total 2",
            "graspd_model_ready 1",
        ] {
            assert!(text.lines().any(|l| l == line), "missing {line}\n{text}");
        }
    }
}
