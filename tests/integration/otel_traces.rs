//! OpenTelemetry traces from `graspd serve` (the real binary, configured by
//! GRASPD_TRACING_OTLP_ENDPOINT) to an OTLP receiver built on the official
//! protobuf definitions (tests/peers/otlp_receiver.py: PyPI
//! opentelemetry-proto with grpcio). Callers' W3C `traceparent` over gRPC
//! metadata and HTTP headers continues their traces; each request is one span
//! with decode, queue, inference and postprocess children, and inference
//! links to the batch span it ran in.

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Command, Stdio};

use graspd::proto::v1 as pb;
use serde_json::Value;
use tokio::time::{Duration, Instant};

use crate::common;
use common::*;

const TRACE_GRPC: &str = "4bf92f3577b34da6a3ce929d0e0e4736";
const TRACE_HTTP: &str = "0af7651916cd43dd8448eb211c80319c";
const TRACE_OIP: &str = "6e0c63257de34c92bf9efcd03927272e";
const CALLER_SPAN: &str = "00f067aa0ba902b7";

fn traceparent(trace: &str) -> String {
    format!("00-{trace}-{CALLER_SPAN}-01")
}

/// `graspd serve` on port 0; its addresses from the line it prints.
fn serve(
    shared: &Path,
    cameras: &Path,
    endpoint: &str,
) -> (std::process::Child, SocketAddr, SocketAddr) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_graspd"));
    cmd.args(["serve", "--model", "ggcnn2", "--weights"])
        .arg(shared.join("weights/ggcnn2-cornell-d.safetensors"))
        .env("GRASPD_TRACING_OTLP_ENDPOINT", endpoint)
        .env("GRASPD_CAMERAS_DIR", cameras)
        .env("GRASPD_LOGGING_LEVEL", "warn");
    serve_child(cmd)
}

fn spans(file: &Path) -> Vec<Value> {
    std::fs::read_to_string(file)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn children<'a>(all: &'a [Value], parent: &Value) -> Vec<&'a Value> {
    all.iter()
        .filter(|s| s["parent_span_id"] == parent["span_id"] && s["trace_id"] == parent["trace_id"])
        .collect()
}

/// A detect span's four children, and inference's link to a real batch span.
fn check_detect_tree(all: &[Value], detect: &Value) {
    let kids = children(all, detect);
    let by_name: HashMap<&str, &Value> = kids
        .iter()
        .map(|s| (s["name"].as_str().unwrap(), *s))
        .collect();
    for name in ["decode", "queue", "inference", "postprocess"] {
        assert!(
            by_name.contains_key(name),
            "detect has no {name} child: {kids:?}"
        );
    }
    let (q, inf) = (by_name["queue"], by_name["inference"]);
    assert!(
        q["end"].as_u64() <= inf["start"].as_u64().map(|s| s + 1_000_000),
        "queue ends before inference"
    );
    let size = inf["attributes"]["batch.size"]
        .as_i64()
        .expect("inference has batch.size");
    let link = &inf["links"][0];
    let batch = all
        .iter()
        .find(|s| s["span_id"] == link["span_id"] && s["trace_id"] == link["trace_id"])
        .unwrap_or_else(|| panic!("inference links to no exported span: {inf}"));
    assert_eq!(batch["name"], "batch");
    assert_eq!(batch["attributes"]["batch.size"].as_i64(), Some(size));
    assert_eq!(detect["resource"]["service.name"], "graspd");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn traces_continue_the_callers_context_with_stage_and_batch_spans() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("otel_traces") else {
        return;
    };
    let python = tokio::task::spawn_blocking(|| {
        python_venv(
            "py-otlp",
            &["grpcio==1.86.1", "opentelemetry-proto==1.46.2"],
            "import grpc, opentelemetry.proto.collector.trace.v1.trace_service_pb2_grpc",
        )
    })
    .await
    .unwrap();
    let dir = temp_dir("otel", "spans");
    let file = dir.join("spans.jsonl");
    let mut receiver = Command::new(python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/otlp_receiver.py"))
        .arg(&file)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut port = String::new();
    BufReader::new(receiver.stdout.take().unwrap())
        .read_line(&mut port)
        .unwrap();
    let endpoint = format!("http://127.0.0.1:{}", port.trim());

    let cameras = camera_dir("otel", "cams");
    let (mut server, http_addr, grpc_addr) = serve(&shared, &cameras, &endpoint);
    let t0 = Instant::now();
    while !get(http_addr, "/readyz")
        .await
        .is_ok_and(|r| r.status == 200)
    {
        assert!(t0.elapsed() < Duration::from_secs(120), "never ready");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let tiff = depth(&shared, 100);

    // gRPC Detect with the caller's traceparent in metadata.
    let mut client = graspd::proto::v1::grasp_detector_client::GraspDetectorClient::connect(
        format!("http://{grpc_addr}"),
    )
    .await
    .unwrap();
    let mut req = tonic::Request::new(grpc_request(&tiff, "cornell"));
    req.metadata_mut()
        .insert("traceparent", traceparent(TRACE_GRPC).parse().unwrap());
    client.detect(req).await.unwrap();
    // And one without: its own root trace, no error.
    client.detect(grpc_request(&tiff, "cornell")).await.unwrap();

    // HTTP /v1/detect with the header.
    let (ctype, body) = multipart(&[("depth", &tiff)], &[("camera_id", "cornell")]);
    let tp = traceparent(TRACE_HTTP);
    let r = http(
        http_addr,
        "POST",
        "/v1/detect",
        &[("content-type", &ctype), ("traceparent", &tp)],
        &body,
    )
    .await
    .unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));

    // OIP REST infer, two rows.
    let one: Vec<u8> = [(tiff.len() as u32).to_le_bytes().to_vec(), tiff.clone()].concat();
    let head = serde_json::json!({
        "inputs": [{"name": "DEPTH_ENCODED", "datatype": "BYTES", "shape": [2],
                    "parameters": {"binary_data_size": 2 * one.len()}}],
        "parameters": {"camera_id": "cornell"},
    })
    .to_string();
    let body = [head.as_bytes(), &one, &one].concat();
    let tp = traceparent(TRACE_OIP);
    let len = head.len().to_string();
    let r = http(
        http_addr,
        "POST",
        "/v2/models/graspd/infer",
        &[
            ("inference-header-content-length", &len),
            ("traceparent", &tp),
        ],
        &body,
    )
    .await
    .unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let _ = pb::DetectResponse::default();

    // SIGTERM: the server drains and flushes its spans before exiting.
    assert!(Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .unwrap()
        .success());
    let status = tokio::task::spawn_blocking(move || server.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "serve exited with {status}");

    let t0 = Instant::now();
    let all = loop {
        let all = spans(&file);
        let roots = all
            .iter()
            .filter(|s| s["name"] == "detect" || s["name"] == "oip_infer")
            .count();
        if roots >= 6 || t0.elapsed() > Duration::from_secs(30) {
            break all;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let _ = receiver.kill();
    let _ = receiver.wait();

    let in_trace = |t: &str, name: &str| -> Vec<&Value> {
        all.iter()
            .filter(|s| s["trace_id"] == t && s["name"] == name)
            .collect()
    };
    for trace in [TRACE_GRPC, TRACE_HTTP] {
        let d = in_trace(trace, "detect");
        assert_eq!(d.len(), 1, "one detect span in trace {trace}: {all:?}");
        assert_eq!(
            d[0]["parent_span_id"], CALLER_SPAN,
            "the caller's span is the parent"
        );
        check_detect_tree(&all, d[0]);
    }
    let infer = in_trace(TRACE_OIP, "oip_infer");
    assert_eq!(infer.len(), 1, "{all:?}");
    assert_eq!(infer[0]["parent_span_id"], CALLER_SPAN);
    let rows: Vec<&Value> = children(&all, infer[0])
        .into_iter()
        .filter(|s| s["name"] == "detect")
        .collect();
    assert_eq!(rows.len(), 2, "one detect span per row");
    for r in rows {
        check_detect_tree(&all, r);
    }
    // The call without a traceparent started a trace of its own.
    let ours = [TRACE_GRPC, TRACE_HTTP, TRACE_OIP];
    let own = all
        .iter()
        .filter(|s| s["name"] == "detect" && !ours.contains(&s["trace_id"].as_str().unwrap()))
        .count();
    assert_eq!(own, 1, "{all:?}");
}
