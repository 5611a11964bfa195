//! `graspd load` against dummy servers on loopback: a tonic GraspDetector and a
//! hyper HTTP/1.1 server, each failing every 4th request, so counts, status
//! distributions and the run bounds (-n, -z, --rps) are checked end to end.

use std::convert::Infallible;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use graspd::load::{self, frames, LoadConfig, Target};
use graspd::proto::v1::grasp_detector_server::{GraspDetector, GraspDetectorServer};
use graspd::proto::v1::*;
use http_body_util::{BodyExt, Full};
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

/// Counts Detect calls; every 4th is refused as overload, a frame without both
/// images is INVALID_ARGUMENT.
struct Dummy {
    seen: Arc<AtomicU64>,
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<DetectResponse, Status>> + Send>>;

#[tonic::async_trait]
impl GraspDetector for Dummy {
    async fn detect(&self, r: Request<DetectRequest>) -> Result<Response<DetectResponse>, Status> {
        let n = self.seen.fetch_add(1, Ordering::SeqCst) + 1;
        let req = r.into_inner();
        if req.camera_id == "slow" {
            tokio::time::sleep(Duration::from_secs(30)).await;
        }
        let ok = |i: &Option<Image>| i.as_ref().is_some_and(|i| i.data.starts_with(b"\x89PNG"));
        if !ok(&req.rgb) || !ok(&req.depth) {
            return Err(Status::invalid_argument("missing image"));
        }
        if n.is_multiple_of(4) {
            return Err(Status::resource_exhausted("queue full"));
        }
        Ok(Response::new(DetectResponse {
            camera_id: req.camera_id,
            batch_size: 1,
            ..Default::default()
        }))
    }

    type DetectStreamStream = ResponseStream;

    async fn detect_stream(
        &self,
        _: Request<Streaming<DetectRequest>>,
    ) -> Result<Response<ResponseStream>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
    async fn list_cameras(
        &self,
        _: Request<ListCamerasRequest>,
    ) -> Result<Response<ListCamerasResponse>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
    async fn get_camera(
        &self,
        _: Request<GetCameraRequest>,
    ) -> Result<Response<CameraProfile>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
    async fn put_camera(
        &self,
        _: Request<PutCameraRequest>,
    ) -> Result<Response<PutCameraResponse>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
    async fn import_camera(
        &self,
        _: Request<ImportCameraRequest>,
    ) -> Result<Response<ImportCameraResponse>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
    async fn delete_camera(
        &self,
        _: Request<DeleteCameraRequest>,
    ) -> Result<Response<DeleteCameraResponse>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
    async fn get_model(&self, _: Request<GetModelRequest>) -> Result<Response<ModelInfo>, Status> {
        Err(Status::unimplemented("not in the dummy"))
    }
}

async fn grpc_server() -> (u16, Arc<AtomicU64>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let seen = Arc::new(AtomicU64::new(0));
    let svc = GraspDetectorServer::new(Dummy { seen: seen.clone() });
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(svc)
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    (port, seen)
}

/// HTTP/1.1 keep-alive server: 200 JSON for a multipart body with both files,
/// 429 `{"error","kind"}` on every 4th request, 400 for anything else.
async fn http_server() -> (u16, Arc<AtomicU64>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let seen = Arc::new(AtomicU64::new(0));
    let counter = seen.clone();
    tokio::spawn(async move {
        loop {
            let (stream, _) = listener.accept().await.unwrap();
            let counter = counter.clone();
            tokio::spawn(async move {
                let svc = hyper::service::service_fn(
                    move |req: hyper::Request<hyper::body::Incoming>| {
                        let counter = counter.clone();
                        async move {
                            let n = counter.fetch_add(1, Ordering::SeqCst) + 1;
                            let multipart = req
                                .headers()
                                .get("content-type")
                                .and_then(|v| v.to_str().ok())
                                .is_some_and(|v| v.starts_with("multipart/form-data; boundary="));
                            let path_ok = req.uri().path() == "/v1/detect";
                            let body = req.into_body().collect().await.unwrap().to_bytes();
                            let has = |s: &str| body.windows(s.len()).any(|w| w == s.as_bytes());
                            let (code, text) = if !(multipart
                                && path_ok
                                && has("name=\"rgb\"")
                                && has("name=\"depth\""))
                            {
                                (400, r#"{"error":"bad form","kind":"invalid_input"}"#)
                            } else if n.is_multiple_of(4) {
                                (429, r#"{"error":"queue full","kind":"overloaded"}"#)
                            } else {
                                (200, r#"{"grasps":[]}"#)
                            };
                            Ok::<_, Infallible>(
                                hyper::Response::builder()
                                    .status(code)
                                    .header("content-type", "application/json")
                                    .body(Full::new(Bytes::from(text)))
                                    .unwrap(),
                            )
                        }
                    },
                );
                let io = hyper_util::rt::TokioIo::new(stream);
                let _ = hyper::server::conn::http1::Builder::new()
                    .serve_connection(io, svc)
                    .await;
            });
        }
    });
    (port, seen)
}

fn config(target: &str) -> LoadConfig {
    LoadConfig {
        target: Target::parse(target).unwrap(),
        concurrency: 4,
        total: None,
        duration: None,
        rps: None,
        connections: 2,
        camera_id: "d435".into(),
        top_k: 3,
        timeout: Duration::from_secs(10),
        allow_remote: false,
    }
}

fn frame() -> frames::Frame {
    frames::synthetic(64, 48).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_total_is_exact_and_statuses_are_counted() {
    let (port, seen) = grpc_server().await;
    let mut cfg = config(&format!("grpc://127.0.0.1:{port}"));
    cfg.total = Some(40);
    let s = load::run(&cfg, &frame()).await.unwrap();
    assert_eq!(s.count, 40);
    assert_eq!(seen.load(Ordering::SeqCst), 40);
    assert_eq!(s.status.get("OK"), Some(&30), "{:?}", s.status);
    assert_eq!(
        s.status.get("RESOURCE_EXHAUSTED"),
        Some(&10),
        "{:?}",
        s.status
    );
    assert_eq!(s.errors.get("RESOURCE_EXHAUSTED: queue full"), Some(&10));
    assert_eq!(s.histogram.iter().map(|b| b.count).sum::<u64>(), 40);
    assert!(s.fastest_ms <= s.percentiles[0].1 && s.percentiles[0].1 <= s.slowest_ms);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_total_is_exact_and_statuses_are_counted() {
    let (port, seen) = http_server().await;
    let mut cfg = config(&format!("http://127.0.0.1:{port}"));
    cfg.total = Some(20);
    let s = load::run(&cfg, &frame()).await.unwrap();
    assert_eq!(s.count, 20);
    assert_eq!(seen.load(Ordering::SeqCst), 20);
    assert_eq!(s.status.get("200"), Some(&15), "{:?}", s.status);
    assert_eq!(s.status.get("429"), Some(&5), "{:?}", s.status);
    assert_eq!(s.errors.get("429 overloaded"), Some(&5), "{:?}", s.errors);
    assert!(
        !s.status.contains_key("400"),
        "form rejected: {:?}",
        s.status
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn per_request_timeout_is_deadline_exceeded() {
    let (port, seen) = grpc_server().await;
    let mut cfg = config(&format!("grpc://127.0.0.1:{port}"));
    cfg.camera_id = "slow".into();
    cfg.total = Some(3);
    cfg.concurrency = 3;
    cfg.connections = 1;
    cfg.timeout = Duration::from_millis(200);
    let s = load::run(&cfg, &frame()).await.unwrap();
    assert_eq!(s.count, 3);
    assert_eq!(
        s.status.get("DEADLINE_EXCEEDED"),
        Some(&3),
        "{:?}",
        s.status
    );
    assert_eq!(s.errors.get("client timeout"), Some(&3), "{:?}", s.errors);
    assert_eq!(seen.load(Ordering::SeqCst), 3);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rps_and_duration_bound_the_run() {
    let (port, seen) = grpc_server().await;
    let mut cfg = config(&format!("grpc://127.0.0.1:{port}"));
    cfg.duration = Some(Duration::from_secs(1));
    cfg.rps = Some(50.0);
    let s = load::run(&cfg, &frame()).await.unwrap();
    // The pacer hands out start slots 20 ms apart from t=0 and none at or past
    // 1 s, so at most 50 requests start (a slow machine may start fewer).
    assert!(s.count <= 51 && s.count >= 5, "count {}", s.count);
    // A request still in flight at the stop time is abandoned, not counted.
    let seen = seen.load(Ordering::SeqCst);
    assert!(seen >= s.count && seen <= s.count + cfg.concurrency as u64);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duration_alone_ends_the_run() {
    let (port, _) = http_server().await;
    let mut cfg = config(&format!("http://127.0.0.1:{port}"));
    cfg.duration = Some(Duration::from_millis(300));
    let s = load::run(&cfg, &frame()).await.unwrap();
    assert!(s.count > 0);
    assert_eq!(s.status.values().sum::<u64>(), s.count);
}

#[tokio::test]
async fn remote_and_unbounded_runs_are_refused_before_connecting() {
    // 192.0.2.0/24 is TEST-NET-1: nothing answers there, so only the refusal
    // can make this return quickly and with this message.
    let mut cfg = config("grpc://192.0.2.1:50051");
    cfg.total = Some(1);
    let err = load::run(&cfg, &frame()).await.unwrap_err().to_string();
    assert!(err.contains("--allow-remote"), "{err}");
    let unbounded = config("grpc://127.0.0.1:1");
    let err = load::run(&unbounded, &frame())
        .await
        .unwrap_err()
        .to_string();
    assert!(err.contains("bounded"), "{err}");
}

#[test]
fn cli_refuses_remote_target_and_missing_bound() {
    let bin = env!("CARGO_BIN_EXE_graspd");
    let out = std::process::Command::new(bin)
        .args(["load", "--target", "http://8.8.8.8:80", "-n", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--allow-remote"));
    let out = std::process::Command::new(bin)
        .args(["load", "--target", "grpc://127.0.0.1:1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cli_json_report_against_dummy_grpc() {
    let (port, seen) = grpc_server().await;
    let bin = env!("CARGO_BIN_EXE_graspd");
    let target = format!("grpc://127.0.0.1:{port}");
    let out = tokio::process::Command::new(bin)
        .args(["load", "--target", &target, "-c", "2", "-n", "8"])
        .args(["--synthetic", "32x24", "--format", "json"])
        .output()
        .await
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["count"], 8);
    assert_eq!(v["status"]["OK"], 6);
    assert_eq!(v["status"]["RESOURCE_EXHAUSTED"], 2);
    assert_eq!(v["percentiles"].as_array().unwrap().len(), 5);
    assert_eq!(seen.load(Ordering::SeqCst), 8);
}
