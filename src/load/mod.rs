//! `graspd load`: a bounded, loopback-by-default load generator for the graspd
//! gRPC and HTTP endpoints, in the spirit of ghz. Workers share a request budget
//! (`total`) or a stop time (`duration`), an optional pacer (`rps`) and a small
//! pool of connections; every finished request becomes one [`stats::Sample`].

pub mod frames;
pub mod grpc;
pub mod http;
pub mod stats;

use std::net::IpAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::Mutex;

use crate::error::{Error, Result};
pub use frames::Frame;
pub use stats::{Sample, Summary};

/// Most requests one run may send.
pub const MAX_TOTAL: u64 = 1_000_000;
/// Longest run.
pub const MAX_DURATION: Duration = Duration::from_secs(3600);
/// Most concurrent workers / connections.
pub const MAX_CONCURRENCY: usize = 10_000;

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Protocol {
    Grpc,
    Http,
}

/// A parsed `--target`: `grpc://host:port` or `http://host:port`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Target {
    pub protocol: Protocol,
    pub host: String,
    pub port: u16,
}

impl Target {
    pub fn parse(s: &str) -> Result<Self> {
        let (protocol, rest) = if let Some(r) = s.strip_prefix("grpc://") {
            (Protocol::Grpc, r)
        } else if let Some(r) = s.strip_prefix("http://") {
            (Protocol::Http, r)
        } else {
            return Err(Error::invalid(format!(
                "target '{s}' must start with grpc:// or http://"
            )));
        };
        let rest = rest.trim_end_matches('/');
        let bad = || Error::invalid(format!("target '{s}' is not scheme://host:port"));
        let (host, port) = if let Some(r) = rest.strip_prefix('[') {
            let (h, p) = r.split_once("]:").ok_or_else(bad)?;
            (h.to_string(), p)
        } else {
            let (h, p) = rest.rsplit_once(':').ok_or_else(bad)?;
            (h.to_string(), p)
        };
        let port = port.parse::<u16>().map_err(|_| bad())?;
        if host.is_empty() || host.contains('/') {
            return Err(bad());
        }
        Ok(Target {
            protocol,
            host,
            port,
        })
    }

    /// `localhost` or a loopback IP literal; any other name could resolve anywhere.
    pub fn is_loopback(&self) -> bool {
        self.host.eq_ignore_ascii_case("localhost")
            || self.host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
    }

    /// Base URI without path (IPv6 literals bracketed).
    pub fn base_uri(&self) -> String {
        let host = if self.host.contains(':') {
            format!("[{}]", self.host)
        } else {
            self.host.clone()
        };
        format!("http://{host}:{}", self.port)
    }
}

/// Everything one run needs; checked by [`LoadConfig::validate`].
#[derive(Clone, Debug)]
pub struct LoadConfig {
    pub target: Target,
    pub concurrency: usize,
    pub total: Option<u64>,
    pub duration: Option<Duration>,
    pub rps: Option<f64>,
    pub connections: usize,
    pub camera_id: String,
    pub top_k: u32,
    pub timeout: Duration,
    pub allow_remote: bool,
}

impl LoadConfig {
    /// The bounds: a run must end on its own, stay modest, and stay on this host
    /// unless the caller explicitly allows otherwise.
    pub fn validate(&self) -> Result<()> {
        if self.total.is_none() && self.duration.is_none() {
            return Err(Error::invalid(
                "give -n/--total or -z/--duration: a load run must be bounded",
            ));
        }
        if let Some(n) = self.total {
            if n == 0 || n > MAX_TOTAL {
                return Err(Error::invalid(format!(
                    "--total {n} out of range 1..={MAX_TOTAL}"
                )));
            }
        }
        if let Some(z) = self.duration {
            if z.is_zero() || z > MAX_DURATION {
                return Err(Error::invalid(format!(
                    "--duration {z:?} out of range (0, {}s]",
                    MAX_DURATION.as_secs()
                )));
            }
        }
        if self.concurrency == 0 || self.concurrency > MAX_CONCURRENCY {
            return Err(Error::invalid(format!(
                "--concurrency out of range 1..={MAX_CONCURRENCY}"
            )));
        }
        if self.connections == 0 || self.connections > self.concurrency {
            return Err(Error::invalid("--connections must be in 1..=concurrency"));
        }
        if let Some(r) = self.rps {
            if !(r.is_finite() && r > 0.0) {
                return Err(Error::invalid("--rps must be a positive number"));
            }
        }
        if self.timeout.is_zero() {
            return Err(Error::invalid("--timeout must be positive"));
        }
        if !self.target.is_loopback() && !self.allow_remote {
            return Err(Error::invalid(format!(
                "target host '{}' is not loopback; pass --allow-remote to load another host",
                self.target.host
            )));
        }
        Ok(())
    }
}

/// Parses `10s`, `500ms`, `2m`, `1h` or a bare number of seconds.
pub fn parse_duration(s: &str) -> Result<Duration> {
    let s = s.trim();
    let bad = || Error::invalid(format!("duration '{s}' is not like 10s, 500ms, 2m, 1h"));
    let (num, mult) = if let Some(v) = s.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = s.strip_suffix('s') {
        (v, 1.0)
    } else if let Some(v) = s.strip_suffix('m') {
        (v, 60.0)
    } else if let Some(v) = s.strip_suffix('h') {
        (v, 3600.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num.trim().parse().map_err(|_| bad())?;
    let secs = v * mult;
    if !secs.is_finite() || !(0.0..=1e9).contains(&secs) {
        return Err(bad());
    }
    Ok(Duration::from_secs_f64(secs))
}

/// One connection's way of sending the frame; cheap to clone per worker.
#[derive(Clone)]
pub enum Client {
    Grpc(grpc::GrpcClient),
    // Boxed: hyper's pooled client is several times the size of the gRPC side.
    Http(Box<http::HttpClient>),
}

impl Client {
    async fn send(&self) -> Sample {
        match self {
            Client::Grpc(c) => c.send().await,
            Client::Http(c) => c.send().await,
        }
    }
}

/// Spaces request start times `1/rps` apart across all workers. A slot is
/// reserved before sleeping, so the total never exceeds `rps * duration + 1`.
struct Pacer {
    interval: Duration,
    next: Mutex<Instant>,
}

impl Pacer {
    async fn slot(&self) -> Instant {
        let mut next = self.next.lock().await;
        let now = Instant::now();
        let at = (*next).max(now);
        *next = at + self.interval;
        at
    }
}

/// Runs the load and returns the summary. Validation happens first, so a
/// refused target never sees a single connection attempt.
pub async fn run(cfg: &LoadConfig, frame: &Frame) -> Result<Summary> {
    cfg.validate()?;
    // One request body for every connection: a frame is megabytes.
    let body = match cfg.target.protocol {
        Protocol::Grpc => grpc::body(cfg, frame),
        Protocol::Http => http::multipart_body(cfg, frame).into(),
    };
    let mut clients = Vec::with_capacity(cfg.connections);
    for _ in 0..cfg.connections {
        clients.push(match cfg.target.protocol {
            Protocol::Grpc => Client::Grpc(grpc::GrpcClient::connect(cfg, body.clone()).await?),
            Protocol::Http => Client::Http(Box::new(http::HttpClient::new(cfg, body.clone())?)),
        });
    }
    let start = Instant::now();
    let stop_at = cfg.duration.map(|z| start + z);
    let issued = Arc::new(AtomicU64::new(0));
    let pacer = cfg.rps.map(|r| {
        Arc::new(Pacer {
            interval: Duration::from_secs_f64(1.0 / r),
            next: Mutex::new(start),
        })
    });
    let mut workers = Vec::with_capacity(cfg.concurrency);
    for w in 0..cfg.concurrency {
        let client = clients[w % clients.len()].clone();
        let issued = issued.clone();
        let pacer = pacer.clone();
        let total = cfg.total;
        workers.push(tokio::spawn(async move {
            let mut out = Vec::new();
            loop {
                if let Some(n) = total {
                    if issued.fetch_add(1, Ordering::SeqCst) >= n {
                        break;
                    }
                }
                if let Some(p) = &pacer {
                    let at = p.slot().await;
                    if stop_at.is_some_and(|s| at >= s) {
                        break;
                    }
                    tokio::time::sleep_until(at.into()).await;
                }
                if stop_at.is_some_and(|s| Instant::now() >= s) {
                    break;
                }
                match stop_at {
                    // -z is a wall-clock bound: a request still running at the
                    // stop time is abandoned, not waited for (and not counted).
                    Some(s) => tokio::select! {
                        sample = client.send() => out.push(sample),
                        _ = tokio::time::sleep_until(s.into()) => break,
                    },
                    None => out.push(client.send().await),
                }
            }
            out
        }));
    }
    let mut samples = Vec::new();
    for w in workers {
        samples.extend(
            w.await
                .map_err(|e| Error::invalid(format!("load worker failed: {e}")))?,
        );
    }
    Ok(stats::summarize(&samples, start.elapsed()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(target: &str) -> LoadConfig {
        LoadConfig {
            target: Target::parse(target).unwrap(),
            concurrency: 2,
            total: Some(10),
            duration: None,
            rps: None,
            connections: 1,
            camera_id: String::new(),
            top_k: 0,
            timeout: Duration::from_secs(5),
            allow_remote: false,
        }
    }

    #[test]
    fn targets_parse_and_loopback_is_recognised() {
        let t = Target::parse("grpc://127.0.0.1:50051").unwrap();
        assert_eq!((t.protocol.clone(), t.port), (Protocol::Grpc, 50051));
        assert!(t.is_loopback());
        let v6 = Target::parse("http://[::1]:8080/").unwrap();
        assert!(v6.is_loopback());
        assert_eq!(v6.base_uri(), "http://[::1]:8080");
        assert!(Target::parse("http://localhost:1").unwrap().is_loopback());
        assert!(!Target::parse("http://10.0.0.5:8080").unwrap().is_loopback());
        assert!(!Target::parse("grpc://example.com:443")
            .unwrap()
            .is_loopback());
        assert!(Target::parse("ftp://127.0.0.1:1").is_err());
        assert!(Target::parse("http://127.0.0.1").is_err());
        assert!(Target::parse("http://127.0.0.1:99999").is_err());
    }

    #[test]
    fn bounds_are_enforced() {
        assert!(cfg("grpc://127.0.0.1:1").validate().is_ok());
        let mut c = cfg("grpc://127.0.0.1:1");
        c.total = None;
        assert!(c.validate().is_err(), "unbounded run accepted");
        c.total = Some(MAX_TOTAL + 1);
        assert!(c.validate().is_err());
        c.total = None;
        c.duration = Some(Duration::from_secs(3601));
        assert!(c.validate().is_err());
        let mut r = cfg("http://192.168.1.2:8080");
        assert!(r
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--allow-remote"));
        r.allow_remote = true;
        assert!(r.validate().is_ok());
        let mut k = cfg("grpc://127.0.0.1:1");
        k.connections = 3;
        assert!(k.validate().is_err());
        k.connections = 1;
        k.rps = Some(0.0);
        assert!(k.validate().is_err());
    }

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration("10s").unwrap(), Duration::from_secs(10));
        assert_eq!(parse_duration("250ms").unwrap(), Duration::from_millis(250));
        assert_eq!(parse_duration("2m").unwrap(), Duration::from_secs(120));
        assert_eq!(parse_duration("1h").unwrap(), Duration::from_secs(3600));
        assert_eq!(parse_duration("1.5").unwrap(), Duration::from_millis(1500));
        assert!(parse_duration("soon").is_err());
        assert!(parse_duration("-1s").is_err());
    }
}
