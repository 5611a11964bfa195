//! A network that panics or fails mid-batch, seen over the wire: a real server
//! with `[faults]` set answers every frame of a failed batch INTERNAL (gRPC)
//! or 500 `internal` (HTTP) with the reason, counts it in
//! `graspd_backend_errors_total`, stays ready, and answers the next batch.
//! All assertions count; none time (the one timeout only turns a hang into a
//! failure).

use std::net::SocketAddr;

use graspd::proto::v1 as pb;
use graspd::proto::v1::grasp_detector_client::GraspDetectorClient;
use tokio::time::Duration;

use crate::common;
use common::*;

/// A reply of either transport: Ok, or the message of an INTERNAL / 500.
#[derive(Debug)]
enum Reply {
    Ok,
    Internal(String),
}

/// The batch number an injected-fault message names.
fn batch_named(message: &str) -> u64 {
    let rest = message
        .split("injected fault: batch ")
        .nth(1)
        .unwrap_or_else(|| panic!("not an injected fault: {message}"));
    rest.split(' ').next().unwrap().parse().unwrap()
}

async fn grpc_detect(grpc: SocketAddr, tiff: Vec<u8>) -> Reply {
    let mut c = GraspDetectorClient::connect(format!("http://{grpc}"))
        .await
        .unwrap();
    match c.detect(grpc_request(&tiff, "")).await {
        Ok(r) => {
            let r: pb::DetectResponse = r.into_inner();
            assert!(r.timings.is_some(), "{r:?}");
            Reply::Ok
        }
        Err(s) => {
            assert_eq!(s.code(), tonic::Code::Internal, "{s:?}");
            Reply::Internal(s.message().to_string())
        }
    }
}

async fn http_detect(http: SocketAddr, tiff: Vec<u8>) -> Reply {
    let r = post_multipart(http, &[("depth", &tiff)], &[], &[]).await;
    match r.status {
        200 => Reply::Ok,
        500 => {
            let v = r.json();
            assert_eq!(v["kind"], "internal", "{v}");
            Reply::Internal(v["error"].as_str().unwrap().to_string())
        }
        s => panic!("HTTP {s}: {}", r.text()),
    }
}

async fn backend_errors(srv: &Server) -> f64 {
    metric(&metrics_text(srv.http).await, "graspd_backend_errors_total")
}

async fn assert_ready(srv: &Server) {
    assert_eq!(get(srv.http, "/readyz").await.unwrap().status, 200);
    assert!(!srv.task.is_finished(), "the server stopped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_batch_is_answered_internal_on_both_transports_and_the_next_runs() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_faults") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("srv-faults", "panic"));
    // Even-numbered batches panic. A lone request waits up to 1 s for
    // company, so four sent together share a batch (or, on a slow machine,
    // split into consecutive ones: the assertions below allow for that).
    cfg.faults.backend_panic_every = 2;
    cfg.batching.max_batch_size = 4;
    cfg.batching.max_wait_ms = 1000.0;
    let srv = Server::start(cfg).await;
    let tiff = depth(&shared, 100);
    let guard = Duration::from_secs(300);

    // One at a time: batches 1, 2, 3.
    assert!(matches!(
        grpc_detect(srv.grpc, tiff.clone()).await,
        Reply::Ok
    ));
    match http_detect(srv.http, tiff.clone()).await {
        Reply::Internal(m) => {
            assert_eq!(batch_named(&m), 2, "{m}");
            assert!(m.contains("panicked"), "{m}");
        }
        r => panic!("batch 2 should panic: {r:?}"),
    }
    assert_ready(&srv).await;
    assert!(matches!(
        grpc_detect(srv.grpc, tiff.clone()).await,
        Reply::Ok
    ));
    assert_eq!(backend_errors(&srv).await, 1.0);

    // Four together, two per transport, starting with batch 4 (which panics).
    let mut tasks = Vec::new();
    for _ in 0..2 {
        tasks.push(tokio::spawn(grpc_detect(srv.grpc, tiff.clone())));
        tasks.push(tokio::spawn(http_detect(srv.http, tiff.clone())));
    }
    let all = async {
        let mut replies = Vec::new();
        for t in tasks {
            replies.push(t.await.unwrap());
        }
        replies
    };
    let replies = tokio::time::timeout(guard, all)
        .await
        .expect("a request of a panicking batch was never answered");
    println!("four together: {replies:?}");
    let failed: Vec<u64> = replies
        .iter()
        .filter_map(|r| match r {
            Reply::Internal(m) => Some(batch_named(m)),
            Reply::Ok => None,
        })
        .collect();
    assert!(failed.contains(&4), "batch 4 panicked: {replies:?}");
    assert!(failed.iter().all(|n| n % 2 == 0), "{replies:?}");
    // Each failed frame was counted once, and each got its answer.
    assert_eq!(backend_errors(&srv).await, 1.0 + failed.len() as f64);
    assert_ready(&srv).await;

    // The engine carries on: of the next two batches one is odd and runs.
    let mut next = Vec::new();
    for _ in 0..2 {
        next.push(grpc_detect(srv.grpc, tiff.clone()).await);
    }
    assert!(next.iter().any(|r| matches!(r, Reply::Ok)), "{next:?}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_batch_is_answered_internal_and_readiness_stays() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_faults") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("srv-faults", "error"));
    cfg.faults.backend_error_every = 1;
    let srv = Server::start(cfg).await;
    let tiff = depth(&shared, 100);
    for (i, r) in [
        grpc_detect(srv.grpc, tiff.clone()).await,
        http_detect(srv.http, tiff.clone()).await,
    ]
    .into_iter()
    .enumerate()
    {
        match r {
            Reply::Internal(m) => {
                assert_eq!(batch_named(&m), i as u64 + 1, "{m}");
                assert!(m.contains("failed"), "{m}");
            }
            r => panic!("every batch fails: {r:?}"),
        }
        assert_ready(&srv).await;
    }
    assert_eq!(backend_errors(&srv).await, 2.0);
    srv.stop().await;
}
