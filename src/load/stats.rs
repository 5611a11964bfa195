//! Pure statistics over the samples of a load run: no clocks, no I/O, so every
//! number in the report can be checked against hand-computed values.
//! Percentiles come from an HDR histogram (the `hdrhistogram` crate), as in
//! ghz and wrk2.

use std::collections::BTreeMap;
use std::time::Duration;

use hdrhistogram::Histogram;
use serde::Serialize;

/// One finished request: how long it took and how it ended.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub latency: Duration,
    /// gRPC code name ("Ok", "Unavailable", ...) or HTTP status ("200", "429", ...).
    pub status: String,
    /// Set when the request failed (transport error or non-success status).
    pub error: Option<String>,
}

/// One histogram bar: requests whose latency is `<= upper_ms` and above the previous bar.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Bucket {
    pub upper_ms: f64,
    pub count: u64,
}

/// Summary of a run, as printed by `graspd load` (`--format json` serialises this).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub count: u64,
    pub total_s: f64,
    pub rps: f64,
    pub fastest_ms: f64,
    pub slowest_ms: f64,
    pub mean_ms: f64,
    /// (percentile, latency ms) for p50, p90, p95, p99, p99.9.
    pub percentiles: Vec<(f64, f64)>,
    pub histogram: Vec<Bucket>,
    pub status: BTreeMap<String, u64>,
    /// Per status, (percentile, latency ms) for p50, p90, p99 and the slowest
    /// (100): a burst's refusals and answers have very different latencies.
    pub status_latency: BTreeMap<String, Vec<(f64, f64)>>,
    pub errors: BTreeMap<String, u64>,
}

pub const PERCENTILES: [f64; 5] = [50.0, 90.0, 95.0, 99.0, 99.9];
pub const HISTOGRAM_BUCKETS: usize = 10;
pub const STATUS_PERCENTILES: [f64; 4] = [50.0, 90.0, 99.0, 100.0];

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Latencies are recorded in microseconds with three significant digits
/// (hdrhistogram): a percentile is then within 0.1 % of an observed latency,
/// in constant memory whatever the run's length.
const SIGNIFICANT_DIGITS: u8 = 3;
const SLOWEST_RECORDABLE_US: u64 = 3_600_000_000;

/// An empty latency histogram of the resolution above.
pub fn latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, SLOWEST_RECORDABLE_US, SIGNIFICANT_DIGITS)
        .expect("static histogram bounds are valid")
}

/// Adds one latency (a sub-microsecond one counts as 1 us; one past an hour
/// as an hour).
pub fn record(h: &mut Histogram<u64>, d: Duration) {
    let us = (d.as_micros() as u64).clamp(1, SLOWEST_RECORDABLE_US);
    h.saturating_record(us);
}

/// Nearest-rank percentile: the smallest recorded latency with at least `p`
/// percent of the samples at or below it, to the histogram's resolution (the
/// highest value equivalent to it). Zero when nothing was recorded.
pub fn percentile(h: &Histogram<u64>, p: f64) -> Duration {
    if h.is_empty() {
        return Duration::ZERO;
    }
    Duration::from_micros(h.value_at_quantile((p / 100.0).clamp(0.0, 1.0)))
}

/// `buckets` equal-width bars from `fastest` to `slowest` (ms); the last bar's
/// upper edge is exactly the slowest, so every recorded latency lands in one
/// bar. A value is placed by the lowest latency its histogram slot holds, so
/// a latency exactly on an edge stays in the bar below it.
pub fn histogram(h: &Histogram<u64>, fastest: f64, slowest: f64, buckets: usize) -> Vec<Bucket> {
    if h.is_empty() || buckets == 0 {
        return Vec::new();
    }
    let width = (slowest - fastest) / buckets as f64;
    let mut out: Vec<Bucket> = (1..=buckets)
        .map(|i| Bucket {
            upper_ms: if i == buckets {
                slowest
            } else {
                fastest + width * i as f64
            },
            count: 0,
        })
        .collect();
    for v in h.iter_recorded() {
        let at = (h.lowest_equivalent(v.value_iterated_to()) as f64 / 1e3).clamp(fastest, slowest);
        let idx = if width > 0.0 {
            (((at - fastest) / width).ceil() as usize).clamp(1, buckets) - 1
        } else {
            0
        };
        // Floating error at a bar edge: move to the bar whose edge really covers it.
        let idx = (idx..buckets)
            .find(|&j| at <= out[j].upper_ms)
            .unwrap_or(buckets - 1);
        out[idx].count += v.count_at_value();
    }
    out
}

/// A percentile in ms, kept inside the exact observed range: the histogram's
/// slot of the slowest latency may reach 0.1 % past it.
fn clamped(h: &Histogram<u64>, p: f64, fastest_ms: f64, slowest_ms: f64) -> f64 {
    ms(percentile(h, p)).clamp(fastest_ms, slowest_ms)
}

/// Builds the summary; `wall` is the run's elapsed time (throughput denominator).
pub fn summarize(samples: &[Sample], wall: Duration) -> Summary {
    let mut all = latency_histogram();
    // Per status: its histogram and its exact fastest and slowest.
    let mut per_status: BTreeMap<String, (Histogram<u64>, Duration, Duration)> = BTreeMap::new();
    let mut status = BTreeMap::new();
    let mut errors = BTreeMap::new();
    // Fastest, slowest and mean are exact (the percentiles are the histogram's).
    let (mut fastest, mut slowest, mut sum) = (Duration::MAX, Duration::ZERO, 0.0);
    for s in samples {
        record(&mut all, s.latency);
        let (h, lo, hi) = per_status
            .entry(s.status.clone())
            .or_insert_with(|| (latency_histogram(), Duration::MAX, Duration::ZERO));
        record(h, s.latency);
        (*lo, *hi) = ((*lo).min(s.latency), (*hi).max(s.latency));
        fastest = fastest.min(s.latency);
        slowest = slowest.max(s.latency);
        sum += ms(s.latency);
        *status.entry(s.status.clone()).or_insert(0) += 1;
        if let Some(e) = &s.error {
            *errors.entry(e.clone()).or_insert(0) += 1;
        }
    }
    let count = samples.len() as u64;
    let total_s = wall.as_secs_f64();
    let (fastest_ms, slowest_ms) = if count > 0 {
        (ms(fastest), ms(slowest))
    } else {
        (0.0, 0.0)
    };
    Summary {
        count,
        total_s,
        rps: if total_s > 0.0 {
            count as f64 / total_s
        } else {
            0.0
        },
        fastest_ms,
        slowest_ms,
        mean_ms: if count > 0 { sum / count as f64 } else { 0.0 },
        percentiles: PERCENTILES
            .iter()
            .map(|&p| (p, clamped(&all, p, fastest_ms, slowest_ms)))
            .collect(),
        histogram: histogram(&all, fastest_ms, slowest_ms, HISTOGRAM_BUCKETS),
        status,
        status_latency: per_status
            .into_iter()
            .map(|(k, (h, lo, hi))| {
                let ps = STATUS_PERCENTILES
                    .iter()
                    .map(|&p| (p, clamped(&h, p, ms(lo), ms(hi))))
                    .collect();
                (k, ps)
            })
            .collect(),
        errors,
    }
}

/// ghz-style text report.
pub fn render_text(s: &Summary) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(o, "Summary:");
    let _ = writeln!(o, "  Count:\t{}", s.count);
    let _ = writeln!(o, "  Total:\t{:.2} s", s.total_s);
    let _ = writeln!(o, "  Slowest:\t{:.3} ms", s.slowest_ms);
    let _ = writeln!(o, "  Fastest:\t{:.3} ms", s.fastest_ms);
    let _ = writeln!(o, "  Average:\t{:.3} ms", s.mean_ms);
    let _ = writeln!(o, "  Requests/sec:\t{:.2}", s.rps);
    let _ = writeln!(o, "\nResponse time histogram:");
    let max = s
        .histogram
        .iter()
        .map(|b| b.count)
        .max()
        .unwrap_or(0)
        .max(1);
    for b in &s.histogram {
        let bar = "∎".repeat(((b.count * 40).div_ceil(max)) as usize);
        let _ = writeln!(o, "  {:10.3} [{}]\t|{}", b.upper_ms, b.count, bar);
    }
    let _ = writeln!(o, "\nLatency distribution:");
    for (p, v) in &s.percentiles {
        let _ = writeln!(o, "  {p} % in {v:.3} ms");
    }
    let _ = writeln!(o, "\nStatus code distribution:");
    for (k, v) in &s.status {
        let lat: Vec<String> = s
            .status_latency
            .get(k)
            .into_iter()
            .flatten()
            .map(|(p, ms)| format!("p{p}={ms:.1}"))
            .collect();
        let _ = writeln!(o, "  [{k}]\t{v} responses\t(ms: {})", lat.join(" "));
    }
    if !s.errors.is_empty() {
        let _ = writeln!(o, "\nError distribution:");
        for (k, v) in &s.errors {
            let _ = writeln!(o, "  [{v}]\t{k}");
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }

    fn of(v: &[Duration]) -> Histogram<u64> {
        let mut h = latency_histogram();
        for &x in v {
            record(&mut h, x);
        }
        h
    }

    /// Within the histogram's resolution (0.1 %) of `want`.
    fn near(got: Duration, want: Duration) -> bool {
        let (g, w) = (got.as_secs_f64(), want.as_secs_f64());
        (g - w).abs() <= 1e-3 * w
    }

    #[test]
    fn nearest_rank_percentiles_of_1_to_100() {
        let h = of(&(1..=100).map(d).collect::<Vec<_>>());
        for (p, want) in [(50.0, 50), (90.0, 90), (99.0, 99), (99.9, 100), (0.0, 1)] {
            // ceil(0.999 * 100) = 100; p0 is the fastest.
            assert!(
                near(percentile(&h, p), d(want)),
                "p{p}: {:?}",
                percentile(&h, p)
            );
        }
    }

    #[test]
    fn latency_is_split_by_status() {
        let sample = |ms: u64, status: &str| Sample {
            latency: d(ms),
            status: status.into(),
            error: None,
        };
        let mut v: Vec<Sample> = (1..=10).map(|i| sample(i * 100, "OK")).collect();
        v.extend((1..=4).map(|i| sample(i, "ResourceExhausted")));
        let s = summarize(&v, d(1000));
        let refused: Vec<(f64, f64)> = s.status_latency["ResourceExhausted"].clone();
        let want = [(50.0, 2.0), (90.0, 4.0), (99.0, 4.0), (100.0, 4.0)];
        for ((p, got), (q, w)) in refused.iter().zip(want) {
            assert!(*p == q && (got - w).abs() <= 1e-3 * w, "{refused:?}");
        }
        assert!((s.status_latency["OK"][0].1 - 500.0).abs() <= 0.5);
        assert!((s.status_latency["OK"][3].1 - 1000.0).abs() <= 1.0);
        assert!(render_text(&s)
            .contains("[ResourceExhausted]\t4 responses\t(ms: p50=2.0 p90=4.0 p99=4.0 p100=4.0)"));
    }

    #[test]
    fn percentiles_of_small_sample() {
        // 5 samples: p50 -> rank ceil(2.5)=3, p90 -> ceil(4.5)=5, p20 -> rank 1.
        let h = of(&[d(10), d(20), d(30), d(40), d(50)]);
        for (p, want) in [(50.0, 30), (90.0, 50), (20.0, 10), (40.0, 20)] {
            assert!(
                near(percentile(&h, p), d(want)),
                "p{p}: {:?}",
                percentile(&h, p)
            );
        }
        assert_eq!(percentile(&latency_histogram(), 50.0), Duration::ZERO);
    }

    #[test]
    fn histogram_buckets_split_range_evenly() {
        // 0..=10 ms step 1 (0 ms counts as 1 us), 5 bars of width 2:
        // (<=2]: 0,1,2 ; (2,4]: 3,4 ; ...
        let v: Vec<Duration> = (0..=10).map(d).collect();
        let h = histogram(&of(&v), 0.0, 10.0, 5);
        let counts: Vec<u64> = h.iter().map(|b| b.count).collect();
        assert_eq!(counts, vec![3, 2, 2, 2, 2]);
        let edges: Vec<f64> = h.iter().map(|b| b.upper_ms).collect();
        assert_eq!(edges, vec![2.0, 4.0, 6.0, 8.0, 10.0]);
    }

    #[test]
    fn histogram_of_equal_latencies_is_one_bar() {
        let h = histogram(&of(&[d(7); 4]), 7.0, 7.0, 3);
        assert_eq!(h.iter().map(|b| b.count).collect::<Vec<_>>(), vec![4, 0, 0]);
        assert_eq!(h[2].upper_ms, 7.0);
    }

    #[test]
    fn a_long_run_is_summarised_in_constant_memory() {
        // A million latencies from 1 us to 10 s; the histogram does not grow
        // with them, and the tail percentiles stay within 0.1 %.
        let mut h = latency_histogram();
        let slots = h.distinct_values();
        for i in 1..=1_000_000u64 {
            record(&mut h, Duration::from_micros(i * 10));
        }
        assert_eq!(h.len(), 1_000_000);
        assert_eq!(h.distinct_values(), slots);
        assert!(near(percentile(&h, 99.0), Duration::from_micros(9_900_000)));
        assert!(near(percentile(&h, 99.9), Duration::from_micros(9_990_000)));
    }

    #[test]
    fn summary_counts_statuses_and_errors() {
        let s = |ms: u64, st: &str, e: Option<&str>| Sample {
            latency: d(ms),
            status: st.into(),
            error: e.map(Into::into),
        };
        let samples = vec![
            s(10, "Ok", None),
            s(20, "Ok", None),
            s(30, "Unavailable", Some("draining")),
            s(40, "Ok", None),
        ];
        let sum = summarize(&samples, Duration::from_secs(2));
        assert_eq!(sum.count, 4);
        assert_eq!(sum.rps, 2.0);
        assert_eq!(sum.fastest_ms, 10.0);
        assert_eq!(sum.slowest_ms, 40.0);
        assert_eq!(sum.mean_ms, 25.0);
        assert_eq!(sum.percentiles[0].0, 50.0);
        assert!((sum.percentiles[0].1 - 20.0).abs() <= 0.02);
        assert_eq!(sum.status["Ok"], 3);
        assert_eq!(sum.status["Unavailable"], 1);
        assert_eq!(sum.errors["draining"], 1);
        assert_eq!(sum.histogram.iter().map(|b| b.count).sum::<u64>(), 4);
        let text = render_text(&sum);
        assert!(text.contains("[Unavailable]\t1 responses"), "{text}");
    }
}
