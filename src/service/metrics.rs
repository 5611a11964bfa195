//! A small Prometheus registry of our own: labelled counters, gauges and
//! fixed-bucket histograms, rendered in the text exposition format (0.0.4).
//!
//! Values the engine already keeps (queue depth, in flight, batch sizes, frames)
//! are mirrored in at scrape time by [`Metrics::sync_engine`] rather than counted
//! twice, so the two can never disagree.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::{Mutex, MutexGuard};

use super::StatsSnapshot;

/// Request and stage latency buckets, seconds: 0.5 ms .. 10 s.
pub const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0,
];

#[derive(Clone, Debug, Default)]
struct Histogram {
    /// Non-cumulative: `counts[i]` observations fell in `(bounds[i-1], bounds[i]]`,
    /// the last slot is +Inf.
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Counter,
    Gauge,
    Histogram,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Counter => "counter",
            Kind::Gauge => "gauge",
            Kind::Histogram => "histogram",
        }
    }
}

struct Family {
    help: &'static str,
    kind: Kind,
    label_names: &'static [&'static str],
    buckets: &'static [f64],
    /// Keyed by label values, in `label_names` order.
    scalars: BTreeMap<Vec<String>, f64>,
    histograms: BTreeMap<Vec<String>, Histogram>,
}

/// The service's metrics. Cheap to update (one short lock); render on scrape.
pub struct Metrics {
    families: Mutex<BTreeMap<&'static str, Family>>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];

/// name, help, kind, label names, histogram buckets.
type Def = (
    &'static str,
    &'static str,
    Kind,
    &'static [&'static str],
    &'static [f64],
);

impl Metrics {
    pub fn new() -> Metrics {
        let m = Metrics {
            families: Mutex::new(BTreeMap::new()),
        };
        use Kind::*;
        let defs: [Def; 10] = [
            (
                "graspd_requests_total",
                "Requests answered, by protocol, method and status code.",
                Counter,
                &["protocol", "method", "code"],
                &[],
            ),
            (
                "graspd_request_duration_seconds",
                "Request latency from arrival to answer, by protocol, method and status code \
                 (so rejections' latency shows apart from answers').",
                Histogram,
                &["protocol", "method", "code"],
                LATENCY_BUCKETS,
            ),
            (
                "graspd_stage_duration_seconds",
                "Time per request in each stage (decode, queue, inference, postprocess).",
                Histogram,
                &["stage"],
                LATENCY_BUCKETS,
            ),
            (
                "graspd_batch_size",
                "Frames per forward pass.",
                Histogram,
                &[],
                BATCH_BUCKETS,
            ),
            (
                "graspd_inferences_total",
                "Frames that went through the network.",
                Counter,
                &[],
                &[],
            ),
            (
                "graspd_queue_depth",
                "Frames waiting for a batch.",
                Gauge,
                &[],
                &[],
            ),
            (
                "graspd_in_flight",
                "Requests admitted to the engine and not yet answered.",
                Gauge,
                &[],
                &[],
            ),
            (
                "graspd_admitted",
                "Unary detect requests past the front door's admission (reading their body, \
                 decoding, queued or running); at batching.max_in_flight new ones are refused \
                 from their headers.",
                Gauge,
                &[],
                &[],
            ),
            (
                "graspd_model_ready",
                "1 when the weights are loaded, warm-up is done and the server is not draining.",
                Gauge,
                &[],
                &[],
            ),
            (
                "graspd_dropped_total",
                "Requests dropped before inference, by reason (deadline, cancelled, stale_stream).",
                Counter,
                &["reason"],
                &[],
            ),
        ];
        {
            let mut f = m.lock();
            for (name, help, kind, label_names, buckets) in defs {
                f.insert(
                    name,
                    Family {
                        help,
                        kind,
                        label_names,
                        buckets,
                        scalars: BTreeMap::new(),
                        histograms: BTreeMap::new(),
                    },
                );
            }
        }
        m.set_gauge("graspd_model_ready", &[], 0.0);
        m
    }

    fn lock(&self) -> MutexGuard<'_, BTreeMap<&'static str, Family>> {
        // Metrics are best effort: a panic elsewhere must not stop scrapes.
        self.families.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn with_family(
        &self,
        name: &str,
        labels: &[&str],
        kind: Kind,
        f: impl FnOnce(&mut Family, Vec<String>),
    ) {
        let mut fams = self.lock();
        // A misnamed metric is a bug in the caller, but never worth failing a request over.
        let Some(fam) = fams.get_mut(name) else {
            debug_assert!(false, "metric {name} is not registered");
            return;
        };
        if fam.kind != kind || fam.label_names.len() != labels.len() {
            debug_assert!(
                false,
                "metric {name}: used as {kind:?} with {} labels",
                labels.len()
            );
            return;
        }
        f(fam, labels.iter().map(|s| s.to_string()).collect())
    }

    /// Adds `v` to a counter.
    pub fn inc_counter(&self, name: &str, labels: &[&str], v: f64) {
        self.with_family(name, labels, Kind::Counter, |f, key| {
            *f.scalars.entry(key).or_insert(0.0) += v;
        });
    }

    /// Sets a counter mirrored from a monotonic source (the engine's own counts).
    fn set_counter(&self, name: &str, labels: &[&str], v: f64) {
        self.with_family(name, labels, Kind::Counter, |f, key| {
            f.scalars.insert(key, v);
        });
    }

    pub fn set_gauge(&self, name: &str, labels: &[&str], v: f64) {
        self.with_family(name, labels, Kind::Gauge, |f, key| {
            f.scalars.insert(key, v);
        });
    }

    pub fn observe(&self, name: &str, labels: &[&str], v: f64) {
        self.with_family(name, labels, Kind::Histogram, |f, key| {
            let n = f.buckets.len() + 1;
            let slot = f.buckets.iter().position(|&b| v <= b).unwrap_or(n - 1);
            let h = f.histograms.entry(key).or_insert_with(|| Histogram {
                counts: vec![0; n],
                ..Histogram::default()
            });
            h.counts[slot] += 1;
            h.sum += v;
            h.count += 1;
        });
    }

    /// The current value of a counter or gauge (tests, readiness logic).
    pub fn value(&self, name: &str, labels: &[&str]) -> Option<f64> {
        let key: Vec<String> = labels.iter().map(|s| s.to_string()).collect();
        self.lock().get(name)?.scalars.get(&key).copied()
    }

    /// Observations in a histogram series.
    pub fn histogram_count(&self, name: &str, labels: &[&str]) -> Option<u64> {
        let key: Vec<String> = labels.iter().map(|s| s.to_string()).collect();
        Some(self.lock().get(name)?.histograms.get(&key)?.count)
    }

    /// Observations and their sum over every series of a histogram whose
    /// labels `keep` accepts (label values in the family's label order).
    pub fn histogram_total(&self, name: &str, keep: impl Fn(&[String]) -> bool) -> (u64, f64) {
        let families = self.lock();
        let Some(f) = families.get(name) else {
            return (0, 0.0);
        };
        f.histograms
            .iter()
            .filter(|(labels, _)| keep(labels))
            .fold((0, 0.0), |(n, s), (_, h)| (n + h.count, s + h.sum))
    }

    pub fn record_request(&self, protocol: &str, method: &str, code: &str, seconds: f64) {
        self.inc_counter("graspd_requests_total", &[protocol, method, code], 1.0);
        self.observe(
            "graspd_request_duration_seconds",
            &[protocol, method, code],
            seconds,
        );
    }

    pub fn record_stage(&self, stage: &str, seconds: f64) {
        self.observe("graspd_stage_duration_seconds", &[stage], seconds);
    }

    /// Drops the service decides on itself, e.g. `stale_stream`. Not for `deadline` or
    /// `cancelled`: those are mirrored from the engine by [`Self::sync_engine`].
    pub fn record_drop(&self, reason: &str) {
        self.inc_counter("graspd_dropped_total", &[reason], 1.0);
    }

    /// Mirrors the engine's counters in. `local_drops` are the service's own drops
    /// by reason, added to the engine's for the same reason.
    pub fn sync_engine(&self, s: &StatsSnapshot, ready: bool, local_drops: &[(&str, u64)]) {
        self.set_gauge("graspd_queue_depth", &[], s.queue_depth as f64);
        self.set_gauge("graspd_in_flight", &[], s.in_flight as f64);
        self.set_gauge("graspd_model_ready", &[], if ready { 1.0 } else { 0.0 });
        self.set_counter("graspd_inferences_total", &[], s.frames as f64);
        for (reason, engine) in [
            ("deadline", s.dropped_deadline),
            ("cancelled", s.dropped_cancelled),
        ] {
            let local: u64 = local_drops
                .iter()
                .filter(|(r, _)| *r == reason)
                .map(|(_, n)| n)
                .sum();
            self.set_counter("graspd_dropped_total", &[reason], (engine + local) as f64);
        }
        let mut fams = self.lock();
        let fam = fams.get_mut("graspd_batch_size").expect("registered");
        let mut h = Histogram {
            counts: vec![0; fam.buckets.len() + 1],
            ..Histogram::default()
        };
        for (i, &n) in s.batches_by_size.iter().enumerate() {
            let size = (i + 1) as f64;
            let slot = fam
                .buckets
                .iter()
                .position(|&b| size <= b)
                .unwrap_or(fam.buckets.len());
            h.counts[slot] += n;
            h.sum += size * n as f64;
            h.count += n;
        }
        fam.histograms.insert(Vec::new(), h);
    }

    /// The Prometheus text exposition format.
    pub fn render(&self) -> String {
        let fams = self.lock();
        let mut out = String::new();
        for (name, f) in fams.iter() {
            let _ = writeln!(out, "# HELP {name} {}", escape_help(f.help));
            let _ = writeln!(out, "# TYPE {name} {}", f.kind.name());
            for (key, v) in &f.scalars {
                let _ = writeln!(
                    out,
                    "{name}{} {}",
                    labels(f.label_names, key, None),
                    num(*v)
                );
            }
            for (key, h) in &f.histograms {
                let mut cum = 0;
                for (i, c) in h.counts.iter().enumerate() {
                    cum += c;
                    let le = f.buckets.get(i).map_or("+Inf".to_string(), |b| num(*b));
                    let l = labels(f.label_names, key, Some(&le));
                    let _ = writeln!(out, "{name}_bucket{l} {cum}");
                }
                let l = labels(f.label_names, key, None);
                let _ = writeln!(out, "{name}_sum{l} {}", num(h.sum));
                let _ = writeln!(out, "{name}_count{l} {}", h.count);
            }
        }
        out
    }
}

fn num(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "+Inf" } else { "-Inf" }.into()
    } else {
        format!("{v}")
    }
}

fn labels(names: &[&str], values: &[String], le: Option<&str>) -> String {
    let mut parts: Vec<String> = names
        .iter()
        .zip(values)
        .map(|(n, v)| format!("{n}=\"{}\"", escape_label(v)))
        .collect();
    if let Some(le) = le {
        parts.push(format!("le=\"{le}\""));
    }
    if parts.is_empty() {
        String::new()
    } else {
        format!("{{{}}}", parts.join(","))
    }
}

fn escape_label(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn escape_help(v: &str) -> String {
    v.replace('\\', "\\\\").replace('\n', "\\n")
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
        m.inc_counter("graspd_requests_total", &["http", "detect", "4\"0\\0"], 2.0);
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
            ..StatsSnapshot::default()
        };
        m.sync_engine(&s, true, &[("deadline", 2)]);
        let text = m.render();
        for line in [
            "graspd_batch_size_bucket{le=\"1\"} 2",
            "graspd_batch_size_bucket{le=\"2\"} 2",
            "graspd_batch_size_bucket{le=\"4\"} 3",
            "graspd_batch_size_sum 5",
            "graspd_batch_size_count 3",
            "graspd_dropped_total{reason=\"deadline\"} 6",
            "graspd_dropped_total{reason=\"cancelled\"} 1",
            "graspd_queue_depth 3",
            "graspd_in_flight 5",
            "graspd_inferences_total 5",
            "graspd_model_ready 1",
        ] {
            assert!(text.lines().any(|l| l == line), "missing {line}\n{text}");
        }
    }
}
