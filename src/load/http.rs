//! HTTP side of the load client: `POST /v1/detect` as multipart/form-data with
//! `rgb` and `depth` file parts (the body is built once and shared), over a
//! keep-alive HTTP/1.1 pool per `--connections`.

use std::time::{Duration, Instant};

use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper::header::{HeaderValue, CONTENT_TYPE};
use hyper::{Method, Request, Uri};
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::client::legacy::Client;
use hyper_util::rt::TokioExecutor;

use super::{Frame, LoadConfig, Sample};
use crate::error::{Error, Result};

const BOUNDARY: &str = "graspd-load-7c1e9b2f4a";
const CONTENT_TYPE_VALUE: &str = "multipart/form-data; boundary=graspd-load-7c1e9b2f4a";

#[derive(Clone)]
pub struct HttpClient {
    client: Client<HttpConnector, Full<Bytes>>,
    uri: Uri,
    body: Bytes,
    timeout: Duration,
}

impl HttpClient {
    /// `body` is [`multipart_body`]'s, built once for every pool of a run.
    pub fn new(cfg: &LoadConfig, body: Bytes) -> Result<Self> {
        let uri: Uri = format!("{}/v1/detect", cfg.target.base_uri())
            .parse()
            .map_err(|e| Error::invalid(format!("bad HTTP target: {e}")))?;
        let mut connector = HttpConnector::new();
        connector.set_connect_timeout(Some(cfg.timeout));
        connector.set_nodelay(true);
        let client = Client::builder(TokioExecutor::new()).build(connector);
        Ok(HttpClient {
            client,
            uri,
            body,
            timeout: cfg.timeout,
        })
    }

    pub async fn send(&self) -> Sample {
        let req = Request::builder()
            .method(Method::POST)
            .uri(self.uri.clone())
            .header(CONTENT_TYPE, HeaderValue::from_static(CONTENT_TYPE_VALUE))
            // Lets the server drop work the client no longer waits for.
            .header("x-deadline-ms", self.timeout.as_millis().to_string())
            .body(Full::new(self.body.clone()));
        let req = match req {
            Ok(r) => r,
            Err(e) => return failed(Duration::ZERO, "request", e),
        };
        let t0 = Instant::now();
        let fut = async {
            let resp = self
                .client
                .request(req)
                .await
                .map_err(|e| ("transport", e.to_string()))?;
            let status = resp.status();
            // The body is part of the latency: a response is done when fully read.
            let body = resp
                .into_body()
                .collect()
                .await
                .map_err(|e| ("body", e.to_string()))?
                .to_bytes();
            Ok::<_, (&str, String)>((status, body))
        };
        match tokio::time::timeout(self.timeout, fut).await {
            Ok(Ok((status, body))) => {
                let latency = t0.elapsed();
                let error = (!status.is_success()).then(|| error_label(status.as_u16(), &body));
                Sample {
                    latency,
                    status: status.as_u16().to_string(),
                    error,
                }
            }
            Ok(Err((what, e))) => failed(t0.elapsed(), what, e),
            Err(_) => Sample {
                latency: t0.elapsed(),
                status: "timeout".into(),
                error: Some("client timeout".into()),
            },
        }
    }
}

fn failed(latency: Duration, what: &str, e: impl std::fmt::Display) -> Sample {
    Sample {
        latency,
        status: "transport error".into(),
        error: Some(format!("{what}: {e}")),
    }
}

/// `"<status> <kind>"` from the server's `{"error", "kind"}` body; falls back
/// to the status alone so odd bodies cannot blow up the error table.
fn error_label(status: u16, body: &[u8]) -> String {
    let kind = serde_json::from_slice::<serde_json::Value>(body)
        .ok()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_owned));
    match kind {
        Some(k) => format!("{status} {k}"),
        None => format!("{status}"),
    }
}

/// The multipart form the server's `/v1/detect` expects.
pub fn multipart_body(cfg: &LoadConfig, frame: &Frame) -> Vec<u8> {
    let mut b = Vec::with_capacity(frame.rgb.len() + frame.depth.len() + 1024);
    let mut field = |name: &str, value: &str| {
        b.extend_from_slice(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n{value}\r\n"
            )
            .as_bytes(),
        );
    };
    if !cfg.camera_id.is_empty() {
        field("camera_id", &cfg.camera_id);
    }
    if cfg.top_k > 0 {
        field("top_k", &cfg.top_k.to_string());
    }
    for (name, data) in [("rgb", &frame.rgb), ("depth", &frame.depth)] {
        b.extend_from_slice(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"; \
                 filename=\"{name}.png\"\r\nContent-Type: application/octet-stream\r\n\r\n"
            )
            .as_bytes(),
        );
        b.extend_from_slice(data);
        b.extend_from_slice(b"\r\n");
    }
    b.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
    b
}
