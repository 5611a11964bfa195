//! Reliability over the wire on a real server: overload refused at once with a
//! retry hint, expired deadlines answered without running the model, fairness
//! between two cameras, departed clients skipped, drain on shutdown, and the
//! `graspd serve` binary's lifecycle. All assertions count; none time.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use graspd::proto::v1 as pb;
use tokio::time::Duration;

use crate::common;
use common::*;

fn camera_dir(name: &str) -> std::path::PathBuf {
    common::camera_dir("srv-load", name)
}

/// A raw depth frame just over the 300 px crop: decoding and pre-processing
/// cost next to nothing, so requests reach admission far faster than they run.
fn tiny(camera: &str) -> pb::DetectRequest {
    let data = (0..320 * 300).flat_map(|i| (1.0f32 + (i % 7) as f32 * 0.01).to_le_bytes());
    pb::DetectRequest {
        camera_id: camera.into(),
        depth: Some(pb::Image {
            data: data.collect(),
            encoding: pb::ImageEncoding::RawF32 as i32,
            width: 320,
            height: 300,
        }),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_refused_at_once_on_both_transports_and_every_request_answered() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_overload") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("overload"));
    // Two admitted requests fill the queue and wait (up to 1 s) for company;
    // the in-flight limit is far away, so every refusal is the queue's.
    cfg.batching.max_batch_size = 4;
    cfg.batching.max_in_flight = 64;
    cfg.batching.queue_capacity = 2;
    cfg.batching.max_wait_ms = 1000.0;
    let srv = Server::start(cfg).await;
    let client = srv.client().await;
    let tiff = depth(&shared, 100);
    let held: Vec<_> = (0..2)
        .map(|_| {
            let (mut c, r) = (client.clone(), grpc_request(&tiff, ""));
            tokio::spawn(async move { c.detect(r).await })
        })
        .collect();
    wait_metric(srv.http, "graspd_queue_depth", 2.0).await;

    let grpc: Vec<_> = (0..4)
        .map(|_| {
            let mut c = client.clone();
            tokio::spawn(async move { c.detect(tiny("")).await })
        })
        .collect();
    let raw: Vec<u8> = tiny("").depth.unwrap().data.to_vec();
    let web: Vec<_> = (0..4)
        .map(|_| {
            let (addr, body) = (srv.http, raw.clone());
            tokio::spawn(async move {
                let b64 = base64::Engine::encode(&base64::engine::general_purpose::STANDARD, body);
                let j = serde_json::json!({"depth": {"data": b64, "encoding": "raw_f32",
                    "width": 320, "height": 300}});
                post_json(addr, "/v1/detect", &j).await
            })
        })
        .collect();
    for t in grpc {
        let e = t.await.unwrap().unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
        assert!(e.message().contains("queue full"), "{e:?}");
        assert_eq!(e.metadata().get("retry-after").unwrap(), "1");
    }
    for t in web {
        let r = t.await.unwrap();
        assert_eq!(
            (r.status, r.kind().as_str()),
            (429, "overloaded"),
            "{}",
            r.text()
        );
        let secs: u64 = r.header("retry-after").unwrap().parse().unwrap();
        assert!(secs >= 1);
    }
    for t in held {
        let r = t
            .await
            .unwrap()
            .expect("admitted work is answered")
            .into_inner();
        assert_eq!(r.batch_size, 2, "the two held frames ran together");
    }
    let text = metrics_text(srv.http).await;
    assert_eq!(
        requests_total(&text, "code=\"ResourceExhausted\""),
        4.0,
        "{text}"
    );
    assert_eq!(requests_total(&text, "code=\"429\""), 4.0, "{text}");
    assert_eq!(requests_total(&text, "method=\"Detect\",code=\"Ok\""), 2.0);
    // The rejections' latency is a series of its own, apart from the answers'.
    let latency = "graspd_request_duration_seconds_count";
    for (labels, n) in [
        (
            "protocol=\"grpc\",method=\"Detect\",code=\"ResourceExhausted\"",
            4.0,
        ),
        ("protocol=\"http\",method=\"/v1/detect\",code=\"429\"", 4.0),
        ("protocol=\"grpc\",method=\"Detect\",code=\"Ok\"", 2.0),
    ] {
        assert_eq!(
            metric(&text, &format!("{latency}{{{labels}}}")),
            n,
            "{text}"
        );
    }
    assert_eq!(metric(&text, "graspd_inferences_total"), 2.0);
    // Overload passed: the same request now succeeds.
    let mut c = client.clone();
    assert!(c.detect(grpc_request(&tiff, "")).await.is_ok());
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expired_deadlines_are_answered_without_running_the_model() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_deadlines") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("deadline"));
    // A lone frame waits 1 s for company, longer than any deadline below, and
    // the server caps every deadline (gRPC timeouts included) at 300 ms.
    cfg.batching.max_wait_ms = 1000.0;
    cfg.limits.default_deadline_ms = 300;
    cfg.limits.max_deadline_ms = 300;
    let srv = Server::start(cfg).await;
    let tiff = depth(&shared, 100);
    let files = [("depth", tiff.as_slice())];

    // Already expired: refused before decoding.
    let r = post_multipart(srv.http, &files, &[], &[("x-deadline-ms", "0")]).await;
    assert_eq!((r.status, r.kind().as_str()), (504, "deadline_exceeded"));
    // Expires while queued.
    let r = post_multipart(srv.http, &files, &[], &[("x-deadline-ms", "150")]).await;
    assert_eq!((r.status, r.kind().as_str()), (504, "deadline_exceeded"));
    let mut client = srv.client().await;
    // A generous client timeout is capped by the server's maximum; no timeout
    // at all gets the server default.
    let mut long = tonic::Request::new(grpc_request(&tiff, ""));
    long.set_timeout(Duration::from_secs(30));
    let e = client.detect(long).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::DeadlineExceeded, "{e:?}");
    let e = client.detect(grpc_request(&tiff, "")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::DeadlineExceeded, "{e:?}");

    // Each queued one is dropped (and counted) when the scheduler next looks.
    let text = wait_metric(srv.http, "graspd_dropped_total{reason=\"deadline\"}", 4.0).await;
    assert_eq!(
        metric(&text, "graspd_inferences_total"),
        0.0,
        "the model never ran"
    );
    assert_eq!(metric(&text, "graspd_queue_depth"), 0.0);
    assert_eq!(requests_total(&text, "code=\"504\""), 2.0);
    assert_eq!(requests_total(&text, "code=\"DeadlineExceeded\""), 2.0);
    assert_eq!(get(srv.http, "/readyz").await.unwrap().status, 200);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_camera_does_not_starve_another() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_fairness") else {
        return;
    };
    let dir = camera_dir("fair");
    // Two cameras for the small raw frames: Cornell's calibration, cropped.
    let profile = std::fs::read_to_string(dir.join("cornell.toml")).unwrap();
    let small = profile
        .replace("width = 640", "width = 320")
        .replace("height = 480", "height = 300")
        .replace("cx = 320.0", "cx = 160.0")
        .replace("cy = 240.0", "cy = 150.0");
    for id in ["cam-a", "cam-b"] {
        let p = small.replace("id = \"cornell\"", &format!("id = \"{id}\""));
        std::fs::write(dir.join(format!("{id}.toml")), p).unwrap();
    }
    let mut cfg = config(&shared, &dir);
    // One frame per batch, so the order frames run in is the order served.
    cfg.batching.max_batch_size = 1;
    cfg.batching.max_wait_ms = 0.0;
    cfg.batching.queue_capacity = 64;
    cfg.batching.max_in_flight = 64;
    // The flood is served one frame at a time on a shared machine: no deadline
    // should cut it short.
    cfg.limits.default_deadline_ms = 600_000;
    cfg.limits.max_deadline_ms = 600_000;
    let srv = Server::start(cfg).await;
    let client = srv.client().await;
    const FLOOD: usize = 24;
    let a_done = Arc::new(AtomicUsize::new(0));
    let flood: Vec<_> = (0..FLOOD)
        .map(|_| {
            let (mut c, r, n) = (client.clone(), tiny("cam-a"), a_done.clone());
            tokio::spawn(async move {
                let r = c.detect(r).await;
                n.fetch_add(1, Ordering::SeqCst);
                r
            })
        })
        .collect();
    wait_metric(srv.http, "graspd_queue_depth", 12.0).await;
    let mut c = client.clone();
    let mut waited = Vec::new();
    for i in 0..3 {
        let before = a_done.load(Ordering::SeqCst);
        let mut r = tiny("cam-b");
        r.request_id = format!("b{i}");
        let got = c.detect(r).await.unwrap().into_inner();
        assert_eq!(got.request_id, format!("b{i}"));
        assert_eq!(got.camera_id, "cam-b");
        waited.push(a_done.load(Ordering::SeqCst) - before);
    }
    // First come, first served would put each of camera B's frames behind the
    // whole backlog (at least 12); round-robin puts it behind at most the frame
    // running, one turn of A, and what finished while it was being decoded.
    println!("camera A frames answered while each camera B frame was served: {waited:?}");
    assert!(
        waited.iter().all(|&n| n <= 5),
        "A frames served meanwhile: {waited:?}"
    );
    let a_before_b_finished = a_done.load(Ordering::SeqCst);
    assert!(a_before_b_finished < FLOOD, "the flood was still queued");
    for t in flood {
        t.await.unwrap().expect("every flooded request is answered");
    }
    let text = metrics_text(srv.http).await;
    assert_eq!(metric(&text, "graspd_inferences_total"), (FLOOD + 3) as f64);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_departed_clients_queued_frame_is_skipped() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_departed") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("departed"));
    cfg.batching.max_wait_ms = 1000.0;
    let srv = Server::start(cfg).await;
    let tiff = depth(&shared, 100);
    let cancelled = "graspd_dropped_total{reason=\"cancelled\"}";

    // gRPC: the call is dropped while its frame waits; the stream is reset.
    let mut c = srv.client().await;
    let req = grpc_request(&tiff, "");
    let call = tokio::spawn(async move { c.detect(req).await });
    wait_metric(srv.http, "graspd_queue_depth", 1.0).await;
    call.abort();
    let text = wait_metric(srv.http, cancelled, 1.0).await;
    assert_eq!(metric(&text, "graspd_inferences_total"), 0.0);

    // HTTP: the client closes its connection while the frame waits.
    let (ct, body) = multipart(&[("depth", &tiff)], &[]);
    let addr = srv.http;
    let call = tokio::spawn(async move {
        http(addr, "POST", "/v1/detect", &[("Content-Type", &ct)], &body).await
    });
    wait_metric(srv.http, "graspd_queue_depth", 1.0).await;
    call.abort();
    let text = wait_metric(srv.http, cancelled, 2.0).await;
    assert_eq!(
        metric(&text, "graspd_inferences_total"),
        0.0,
        "neither frame ran"
    );
    assert_eq!(metric(&text, "graspd_in_flight"), 0.0);
    // Nothing is stuck: the next request is served.
    let mut c = srv.client().await;
    assert!(c.detect(grpc_request(&tiff, "")).await.is_ok());
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_drains_in_flight_detects_and_returns_ok() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_shutdown") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("shutdown"));
    // Small batches so some of the frames are still queued when the signal comes.
    cfg.batching.max_batch_size = 2;
    let srv = Server::start(cfg).await;
    let client = srv.client().await;
    // Frames 100 and 102 both have grasps above the default quality threshold.
    let frames: Vec<u32> = [100, 102, 100, 102, 100, 102].into();
    let tasks: Vec<_> = frames
        .iter()
        .map(|&n| {
            let mut c = client.clone();
            let req = grpc_request(&depth(&shared, n), "");
            tokio::spawn(async move { c.detect(req).await })
        })
        .collect();
    // Wait until the engine has admitted all of them, so each
    // is work the drain must finish rather than new work it may refuse.
    let mut admitted = 0.0;
    for _ in 0..4000 {
        let text = String::from_utf8(get(srv.http, "/metrics").await.unwrap().body).unwrap();
        let in_flight: f64 = text
            .lines()
            .find_map(|l| l.strip_prefix("graspd_in_flight "))
            .unwrap()
            .parse()
            .unwrap();
        // Answered requests, not inferences: a frame can be counted as inferred
        // while its ticket still counts as in flight, which would overcount.
        let done = requests_total(&text, "method=\"Detect\",code=\"Ok\"");
        admitted = in_flight + done;
        if admitted >= frames.len() as f64 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(admitted >= frames.len() as f64, "admitted {admitted}");
    let Server {
        http: http_addr,
        stop,
        task,
        ..
    } = srv;
    stop.unwrap().send(()).unwrap();
    for t in tasks {
        let r = t
            .await
            .unwrap()
            .expect("an in-flight detect failed during drain");
        assert!(!r.into_inner().grasps.is_empty());
    }
    task.await
        .unwrap()
        .expect("run() returns Ok after draining");
    assert!(
        get(http_addr, "/healthz").await.is_err(),
        "listener closed after run()"
    );
}

#[test]
fn serve_cli_starts_answers_and_exits_zero_on_sigterm() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("serve_cli") else {
        return;
    };
    let exe = env!("CARGO_BIN_EXE_graspd");
    let no_weights = std::process::Command::new(exe)
        .args([
            "serve",
            "--http-addr",
            "127.0.0.1:0",
            "--grpc-addr",
            "127.0.0.1:0",
            "--model",
            "ggcnn2",
        ])
        .env_remove("GRASPD_MODEL_WEIGHTS")
        .output()
        .unwrap();
    // The embedded default is MCFG-Net; another architecture needs its file.
    assert_eq!(no_weights.status.code(), Some(2));
    let err = String::from_utf8_lossy(&no_weights.stderr);
    assert!(
        err.contains("model.weights (--weights) is required for ggcnn2"),
        "{err}"
    );

    let dir = camera_dir("cli");
    let weights = shared.join("weights/ggcnn2-cornell-d.safetensors");
    let mut child = std::process::Command::new(exe)
        .args([
            "serve",
            "--http-addr",
            "127.0.0.1:0",
            "--grpc-addr",
            "127.0.0.1:0",
        ])
        .args(["--log-format", "json", "--log-level", "info"])
        .args(["--model", "ggcnn2", "--weights"])
        .arg(&weights)
        .arg("--cameras")
        .arg(&dir)
        // Two batch sizes to warm up, not eight: the debug binary is slow.
        .env("GRASPD_BATCHING_MAX_BATCH_SIZE", "2")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Read stderr on its own thread to the end, so the child never blocks on a
    // full pipe. Log lines (JSON, as asked) come first, then
    // "graspd serve: http on 127.0.0.1:P, grpc on 127.0.0.1:Q".
    let stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufRead::lines(stderr) {
            if tx.send(line.unwrap_or_default()).is_err() {
                break;
            }
        }
    });
    let mut logs = Vec::new();
    let line = loop {
        let line = rx
            .recv()
            .unwrap_or_else(|_| panic!("serve exited early; stderr: {logs:?}"));
        if line.contains("http on ") {
            break line;
        }
        logs.push(line);
    };
    let listening = logs
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["fields"]["message"] == "listening");
    let listening = listening.unwrap_or_else(|| panic!("no JSON 'listening' line in {logs:?}"));
    assert_eq!(listening["level"], "INFO");
    let http_addr = common::listen_addrs(&line).0;
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        for _ in 0..2400 {
            if let Ok(r) = get(http_addr, "/readyz").await {
                if r.status == 200 {
                    return;
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let more: Vec<String> = rx.try_iter().collect();
        panic!("graspd serve never became ready; stderr: {logs:?} {more:?}");
    });
    let kill = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "exit after SIGTERM");
}
