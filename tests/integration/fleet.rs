//! Two replicas behind client-side round robin (docs/fleet.md): grpcio from
//! PyPI with the documented service config spreads calls over both real
//! `graspd serve` processes, and when one gets SIGTERM under load the client,
//! retrying UNAVAILABLE, sees no failed request. The replica drains and exits 0.

use std::path::Path;
use std::process::Command;

use prost::Message;

use crate::common;
use common::*;

fn replica(
    shared: &Path,
    cameras: &Path,
) -> (
    std::process::Child,
    std::net::SocketAddr,
    std::net::SocketAddr,
) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_graspd"));
    cmd.args(["serve", "--model", "ggcnn2", "--weights"])
        .arg(shared.join("weights/ggcnn2-cornell-d.safetensors"))
        .arg("--cameras")
        .arg(cameras)
        .args(["--log-level", "warn"])
        .env("GRASPD_BATCHING_MAX_BATCH_SIZE", "2")
        .env("GRASPD_SERVER_THREADS", "1");
    serve_child(cmd)
}

#[test]
fn round_robin_spreads_over_two_replicas_and_sigterm_of_one_fails_no_request() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("fleet") else {
        return;
    };
    let dir = temp_dir("fleet", "run");
    let (mut a, http_a, grpc_a) = replica(&shared, &camera_dir("fleet", "a"));
    let (mut b, http_b, grpc_b) = replica(&shared, &camera_dir("fleet", "b"));
    let request = dir.join("detect.bin");
    std::fs::write(
        &request,
        grpc_request(&depth(&shared, 100), "").encode_to_vec(),
    )
    .unwrap();

    let python = python_venv("py-grpcio", &["grpcio==1.86.1"], "import grpc");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/grpcio_fleet.py");
    let out = Command::new(python)
        .arg(script)
        .arg(&request)
        .args([grpc_a, grpc_b, http_a, http_b].map(|a| a.to_string()))
        .arg(a.id().to_string())
        .output()
        .unwrap();
    let text = output_text(&out);
    println!("{text}");
    // A drains within its drain timeout once signalled; one the script never
    // signalled (it failed early) is killed so that the test cannot hang.
    let a_status = wait_or_kill(&mut a, std::time::Duration::from_secs(60));
    b.kill().ok();
    b.wait().ok();
    let report: serde_json::Value = text
        .lines()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no report from grpcio_fleet.py:\n{text}"));
    assert!(out.status.success(), "{text}");
    assert_eq!(report["failures"], serde_json::json!([]), "{report}");
    assert_eq!(report["killed"], true, "{report}");
    assert!(report["answered"].as_u64().unwrap() >= 40, "{report}");
    // Both replicas ran batches while both were up.
    let spread = &report["spread"];
    assert!(spread["a"].as_f64().unwrap() > 0.0, "{report}");
    assert!(spread["b"].as_f64().unwrap() > 0.0, "{report}");
    // The survivor took the load after A went.
    assert!(report["b_batches_after"].as_f64().unwrap() > spread["b"].as_f64().unwrap());
    // SIGTERM drains and exits 0.
    assert!(
        a_status.is_some_and(|s| s.success()),
        "replica A: {a_status:?}"
    );
}

/// The child's exit status within `limit`, else kill it and `None`.
fn wait_or_kill(
    child: &mut std::process::Child,
    limit: std::time::Duration,
) -> Option<std::process::ExitStatus> {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < limit {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    child.kill().ok();
    child.wait().ok();
    None
}
