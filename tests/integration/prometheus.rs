//! A real Prometheus (Debian's `prometheus`, installed by .ci/run or here)
//! scraping a real graspd on loopback: after some traffic its HTTP API answers
//! the queries an SRE's dashboards and alerts run. `promtool` checks and
//! unit-tests deploy/prometheus/alerts.yml, and every PromQL expression of
//! deploy/grafana/graspd.json must parse in Prometheus and name only metrics
//! the live `/metrics` exports.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use serde_json::Value;
use tokio::time::{Duration, Instant};

use crate::common;
use common::*;

fn deploy(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy").join(p)
}

/// Debian's prometheus and promtool, installed through apt when missing.
fn ensure_prometheus() {
    ensure_debian("prometheus", &["prometheus", "promtool"]);
}

fn promtool(args: &[&str], dir: &Path) {
    let out = Command::new("promtool")
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    let text = output_text(&out);
    assert!(out.status.success(), "promtool {args:?}:\n{text}");
    println!("promtool {args:?}: {}", text.lines().last().unwrap_or(""));
}

struct Prometheus {
    child: Child,
    addr: SocketAddr,
}

impl Drop for Prometheus {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap()
}

async fn start_prometheus(graspd: SocketAddr, dir: &Path) -> Prometheus {
    std::fs::copy(deploy("prometheus/alerts.yml"), dir.join("alerts.yml")).unwrap();
    let config = format!(
        "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\nrule_files: [alerts.yml]\n\
         scrape_configs:\n  - job_name: graspd\n    static_configs:\n      - targets: [\"{graspd}\"]\n"
    );
    std::fs::write(dir.join("prometheus.yml"), config).unwrap();
    let addr = free_port();
    let child = Command::new("prometheus")
        .current_dir(dir)
        .arg("--config.file=prometheus.yml")
        .arg(format!(
            "--storage.tsdb.path={}",
            dir.join("data").display()
        ))
        .arg(format!("--web.listen-address={addr}"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("prometheus.log")).unwrap())
        .spawn()
        .expect("prometheus starts");
    let p = Prometheus { child, addr };
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60) {
        if get(addr, "/-/ready").await.is_ok_and(|r| r.status == 200) {
            return p;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    panic!(
        "prometheus not ready: {}",
        std::fs::read_to_string(dir.join("prometheus.log")).unwrap_or_default()
    );
}

fn encode(q: &str) -> String {
    q.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// An instant query's result vector (the API's error, if any, fails the test).
async fn query(p: &Prometheus, q: &str) -> Vec<Value> {
    let r = get(p.addr, &format!("/api/v1/query?query={}", encode(q)))
        .await
        .unwrap();
    let v = r.json();
    assert_eq!(v["status"], "success", "{q}: {v}");
    v["data"]["result"].as_array().cloned().unwrap_or_default()
}

fn value(sample: &Value) -> f64 {
    sample["value"][1].as_str().unwrap().parse().unwrap()
}

/// Polls until `check` accepts the query's result (scrapes arrive every second).
async fn eventually(p: &Prometheus, q: &str, check: impl Fn(&[Value]) -> bool) -> Vec<Value> {
    let t0 = Instant::now();
    loop {
        let r = query(p, q).await;
        if check(&r) {
            println!("{q} -> {}", Value::from(r.clone()));
            return r;
        }
        if t0.elapsed() > Duration::from_secs(90) {
            let raw = query(
                p,
                "{__name__=~\"graspd_batch_size_count|graspd_inferences_total\"}[20s]",
            )
            .await;
            panic!("{q}: still {r:?}\nthe last scrapes: {}", Value::from(raw));
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// Metric names an expression reads (histogram suffixes taken off).
fn metric_names(expr: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let bytes = expr.as_bytes();
    let mut i = 0;
    while let Some(at) = expr[i..].find("graspd_") {
        let start = i + at;
        let mut end = start;
        while end < bytes.len() && (bytes[end].is_ascii_alphanumeric() || bytes[end] == b'_') {
            end += 1;
        }
        let name = &expr[start..end];
        let base = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| name.strip_suffix(s))
            .unwrap_or(name);
        out.insert(base.to_string());
        i = end;
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn prometheus_scrapes_graspd_and_answers_dashboard_and_alert_queries() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("prometheus") else {
        return;
    };
    tokio::task::spawn_blocking(ensure_prometheus)
        .await
        .unwrap();
    let rules = deploy("prometheus");
    promtool(&["check", "rules", "alerts.yml"], &rules);
    promtool(&["test", "rules", "alerts_test.yml"], &rules);
    promtool(&["check", "config", "prometheus.yml"], &rules);

    let srv = Server::start(config(&shared, &camera_dir("prom", "cams"))).await;
    let dir = temp_dir("prom", "tsdb");
    let prom = start_prometheus(srv.http, &dir).await;

    // Traffic until the queries below have their answers, so rate() always
    // has scrapes to work on: two concurrent gRPC clients (they batch) and
    // HTTP refusals (404).
    let tiff = depth(&shared, 100);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut clients = Vec::new();
    for _ in 0..2 {
        let (mut c, tiff, stop) = (srv.client().await, tiff.clone(), stop.clone());
        clients.push(tokio::spawn(async move {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                c.detect(grpc_request(&tiff, "cornell")).await.unwrap();
            }
        }));
    }
    let (http, stop_http) = (srv.http, stop.clone());
    let v = serde_json::json!({ "camera_id": "no-such-camera", "depth": base64_of(&tiff) });
    clients.push(tokio::spawn(async move {
        while !stop_http.load(std::sync::atomic::Ordering::Relaxed) {
            assert_eq!(post_json(http, "/v1/detect", &v).await.status, 404);
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    }));

    eventually(&prom, "rate(graspd_inferences_total[1m]) > 0", |r| {
        !r.is_empty()
    })
    .await;
    let p90 = eventually(
        &prom,
        "histogram_quantile(0.9, sum by (le) (rate(graspd_request_duration_seconds_bucket{method=\"Detect\"}[1m])))",
        |r| r.first().is_some_and(|s| value(s).is_finite() && value(s) > 0.0),
    )
    .await;
    assert!(value(&p90[0]) < 30.0);
    // When every batch held one frame (a slow CI machine rarely fills a
    // second slot), all observations sit in the first bucket (le=1) and
    // histogram_quantile interpolates inside it from 0: the answer is then
    // 0.99, not 1. So the check is (0, max_batch], which any real batch-size
    // histogram of this server meets and an empty or broken one does not.
    eventually(
        &prom,
        "histogram_quantile(0.99, sum by (le) (rate(graspd_batch_size_bucket[1m])))",
        |r| r.first().is_some_and(|s| value(s) > 0.0 && value(s) <= 4.0),
    )
    .await;
    let codes = eventually(&prom, "sum by (code) (graspd_requests_total)", |r| {
        let has = |c: &str| r.iter().any(|s| s["metric"]["code"] == c && value(s) > 0.0);
        has("Ok") && has("404")
    })
    .await;
    assert!(codes.len() >= 2);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for c in clients {
        c.await.unwrap();
    }

    // The dashboard: every expression parses and names exported metrics only.
    let exported = metrics_text(srv.http).await;
    let dash: Value =
        serde_json::from_slice(&std::fs::read(deploy("grafana/graspd.json")).unwrap()).unwrap();
    let mut exprs = Vec::new();
    for panel in dash["panels"].as_array().unwrap() {
        for t in panel["targets"].as_array().unwrap() {
            exprs.push(t["expr"].as_str().unwrap().to_string());
        }
    }
    assert!(exprs.len() >= 8, "{exprs:?}");
    for e in &exprs {
        for name in metric_names(e) {
            assert!(
                exported.contains(&format!("# TYPE {name} ")),
                "the dashboard reads {name}, which graspd does not export ({e})"
            );
        }
        let q = e
            .replace("$__rate_interval", "1m")
            .replace("$instance", ".*");
        let r = query(&prom, &q).await;
        println!("dashboard: {q} -> {} series", r.len());
    }
    // Inferences and requests are non-zero now, so those panels show data.
    let q = "sum(rate(graspd_inferences_total{instance=~\".*\"}[1m]))";
    assert!(query(&prom, q)
        .await
        .first()
        .is_some_and(|s| value(s) > 0.0));
    drop(prom);
    srv.stop().await;
}

fn base64_of(b: &[u8]) -> String {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.encode(b)
}
