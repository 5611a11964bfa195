//! Pure statistics over the samples of a load run: no clocks, no I/O, so every
//! number in the report can be checked against hand-computed values.

use std::collections::BTreeMap;
use std::time::Duration;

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

/// Nearest-rank percentile of ascending `sorted`: the smallest value with at
/// least `p` percent of the samples at or below it (no interpolation, so the
/// answer is always a latency that was actually observed).
pub fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let n = sorted.len();
    let rank = ((p / 100.0) * n as f64).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// `buckets` equal-width bars from fastest to slowest; the last bar's upper edge
/// is exactly the slowest, so every sample lands in one bar.
pub fn histogram(sorted: &[Duration], buckets: usize) -> Vec<Bucket> {
    if sorted.is_empty() || buckets == 0 {
        return Vec::new();
    }
    let lo = ms(sorted[0]);
    let hi = ms(sorted[sorted.len() - 1]);
    let width = (hi - lo) / buckets as f64;
    let mut out: Vec<Bucket> = (1..=buckets)
        .map(|i| Bucket {
            upper_ms: if i == buckets {
                hi
            } else {
                lo + width * i as f64
            },
            count: 0,
        })
        .collect();
    for &d in sorted {
        let v = ms(d);
        let idx = if width > 0.0 {
            (((v - lo) / width).ceil() as usize).clamp(1, buckets) - 1
        } else {
            0
        };
        // Floating error at a bar edge: move to the bar whose edge really covers v.
        let idx = (idx..buckets)
            .find(|&j| v <= out[j].upper_ms)
            .unwrap_or(buckets - 1);
        out[idx].count += 1;
    }
    out
}

/// Builds the summary; `wall` is the run's elapsed time (throughput denominator).
pub fn summarize(samples: &[Sample], wall: Duration) -> Summary {
    let mut lat: Vec<Duration> = samples.iter().map(|s| s.latency).collect();
    lat.sort_unstable();
    let count = lat.len() as u64;
    let total_s = wall.as_secs_f64();
    let sum: f64 = lat.iter().map(|&d| ms(d)).sum();
    let mut status = BTreeMap::new();
    let mut errors = BTreeMap::new();
    let mut per_status: BTreeMap<String, Vec<Duration>> = BTreeMap::new();
    for s in samples {
        *status.entry(s.status.clone()).or_insert(0) += 1;
        per_status
            .entry(s.status.clone())
            .or_default()
            .push(s.latency);
        if let Some(e) = &s.error {
            *errors.entry(e.clone()).or_insert(0) += 1;
        }
    }
    Summary {
        count,
        total_s,
        rps: if total_s > 0.0 {
            count as f64 / total_s
        } else {
            0.0
        },
        fastest_ms: lat.first().map_or(0.0, |&d| ms(d)),
        slowest_ms: lat.last().map_or(0.0, |&d| ms(d)),
        mean_ms: if count > 0 { sum / count as f64 } else { 0.0 },
        percentiles: PERCENTILES
            .iter()
            .map(|&p| (p, ms(percentile(&lat, p))))
            .collect(),
        histogram: histogram(&lat, HISTOGRAM_BUCKETS),
        status,
        status_latency: per_status
            .into_iter()
            .map(|(k, mut v)| {
                v.sort_unstable();
                let ps = STATUS_PERCENTILES
                    .iter()
                    .map(|&p| (p, ms(percentile(&v, p))))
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

    #[test]
    fn nearest_rank_percentiles_of_1_to_100() {
        let v: Vec<Duration> = (1..=100).map(d).collect();
        assert_eq!(percentile(&v, 50.0), d(50));
        assert_eq!(percentile(&v, 90.0), d(90));
        assert_eq!(percentile(&v, 99.0), d(99));
        // ceil(0.999 * 100) = 100
        assert_eq!(percentile(&v, 99.9), d(100));
        assert_eq!(percentile(&v, 0.0), d(1));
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
        assert_eq!(
            s.status_latency["ResourceExhausted"],
            vec![(50.0, 2.0), (90.0, 4.0), (99.0, 4.0), (100.0, 4.0)]
        );
        assert_eq!(s.status_latency["OK"][0], (50.0, 500.0));
        assert_eq!(s.status_latency["OK"][3], (100.0, 1000.0));
        assert!(render_text(&s)
            .contains("[ResourceExhausted]\t4 responses\t(ms: p50=2.0 p90=4.0 p99=4.0 p100=4.0)"));
    }

    #[test]
    fn percentiles_of_small_sample() {
        // 5 samples: p50 -> rank ceil(2.5)=3, p90 -> ceil(4.5)=5, p20 -> rank 1.
        let v = [d(10), d(20), d(30), d(40), d(50)];
        assert_eq!(percentile(&v, 50.0), d(30));
        assert_eq!(percentile(&v, 90.0), d(50));
        assert_eq!(percentile(&v, 20.0), d(10));
        assert_eq!(percentile(&v, 40.0), d(20));
        assert_eq!(percentile(&[], 50.0), Duration::ZERO);
    }

    #[test]
    fn histogram_buckets_split_range_evenly() {
        // 0..=10 ms step 1, 5 bars of width 2: (<=2]: 0,1,2 ; (2,4]: 3,4 ; ...
        let v: Vec<Duration> = (0..=10).map(d).collect();
        let h = histogram(&v, 5);
        let counts: Vec<u64> = h.iter().map(|b| b.count).collect();
        assert_eq!(counts, vec![3, 2, 2, 2, 2]);
        let edges: Vec<f64> = h.iter().map(|b| b.upper_ms).collect();
        assert_eq!(edges, vec![2.0, 4.0, 6.0, 8.0, 10.0]);
    }

    #[test]
    fn histogram_of_equal_latencies_is_one_bar() {
        let v = vec![d(7); 4];
        let h = histogram(&v, 3);
        assert_eq!(h.iter().map(|b| b.count).collect::<Vec<_>>(), vec![4, 0, 0]);
        assert_eq!(h[2].upper_ms, 7.0);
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
        assert_eq!(sum.percentiles[0], (50.0, 20.0));
        assert_eq!(sum.status["Ok"], 3);
        assert_eq!(sum.status["Unavailable"], 1);
        assert_eq!(sum.errors["draining"], 1);
        assert_eq!(sum.histogram.iter().map(|b| b.count).sum::<u64>(), 4);
        let text = render_text(&sum);
        assert!(text.contains("[Unavailable]\t1 responses"), "{text}");
    }
}
