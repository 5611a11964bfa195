//! Two replicas sharing camera profiles as Kubernetes shares a ConfigMap: a
//! read-only, watched directory whose files are symlinks into `..data`, which
//! the kubelet swaps atomically on an update. Both replicas serve the update
//! without a restart, keep the last good profile when a broken one arrives,
//! and refuse writes through the API with 409 / FAILED_PRECONDITION.

use std::os::unix::fs::symlink;
use std::path::Path;

use graspd::config::Config;
use graspd::proto::v1 as pb;
use serde_json::Value;
use tokio::time::{Duration, Instant};

use crate::common;
use common::*;

/// The kubelet's layout: `..<version>/<files>`, `..data -> ..<version>`, and
/// one `<file> -> ..data/<file>` link per key. `publish` writes a new version
/// and swaps `..data` with one rename, as the kubelet does.
fn publish(dir: &Path, version: u32, files: &[(&str, String)]) {
    let v = format!("..2026_12_20_{version:02}");
    std::fs::create_dir_all(dir.join(&v)).unwrap();
    for (name, text) in files {
        std::fs::write(dir.join(&v).join(name), text).unwrap();
    }
    let tmp = dir.join("..data_tmp");
    let _ = std::fs::remove_file(&tmp);
    symlink(&v, &tmp).unwrap();
    std::fs::rename(&tmp, dir.join("..data")).unwrap();
    for (name, _) in files {
        let link = dir.join(name);
        if link.symlink_metadata().is_err() {
            symlink(format!("..data/{name}"), &link).unwrap();
        }
    }
}

fn profile(fx: f64) -> String {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/cameras/cornell.toml"
    ))
    .unwrap();
    text.replace("fx = 585.0", &format!("fx = {fx}"))
}

fn replica_config(shared: &Path, dir: &Path) -> Config {
    let mut c = config(shared, dir);
    c.cameras.read_only = true;
    c.cameras.watch_poll_ms = 100;
    c
}

async fn fx(srv: &Server) -> Option<f64> {
    let r = get(srv.http, "/v1/cameras/cornell").await.unwrap();
    (r.status == 200).then(|| r.json()["intrinsics"]["fx"].as_f64().unwrap())
}

/// Polls both replicas until `want` holds on each (bounded: 20 s).
async fn until_both(a: &Server, b: &Server, want: Option<f64>) {
    let end = Instant::now() + Duration::from_secs(20);
    loop {
        let got = (fx(a).await, fx(b).await);
        if got == (want, want) {
            return;
        }
        assert!(
            Instant::now() < end,
            "replicas serve {got:?}, wanted {want:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_follow_a_configmap_and_refuse_writes() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_camera_watch") else {
        return;
    };
    let dir = temp_dir("srv-watch", "configmap");
    publish(&dir, 1, &[("cornell.toml", profile(585.0))]);
    let a = Server::start(replica_config(&shared, &dir)).await;
    let b = Server::start(replica_config(&shared, &dir)).await;
    until_both(&a, &b, Some(585.0)).await;

    // An update reaches both without a restart.
    publish(&dir, 2, &[("cornell.toml", profile(590.0))]);
    until_both(&a, &b, Some(590.0)).await;

    // A broken update is refused; the last good profile keeps serving.
    publish(
        &dir,
        3,
        &[("cornell.toml", "id = \"cornell\"\nwidth = 640\n".into())],
    );
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!((fx(&a).await, fx(&b).await), (Some(590.0), Some(590.0)));
    publish(&dir, 4, &[("cornell.toml", profile(595.0))]);
    until_both(&a, &b, Some(595.0)).await;

    // Writes through either transport are refused, saying where profiles come from.
    let body: Value = get(a.http, "/v1/cameras/cornell").await.unwrap().json();
    let r = put_json(a.http, "/v1/cameras/cornell", &body).await;
    assert_eq!(r.status, 409, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["kind"], "failed_precondition");
    assert!(r.json()["error"].as_str().unwrap().contains("read-only"));
    let r = http(b.http, "DELETE", "/v1/cameras/cornell", &[], b"")
        .await
        .unwrap();
    assert_eq!(r.status, 409);
    let mut client = b.client().await;
    let e = client
        .import_camera(pb::ImportCameraRequest {
            id: "cornell".into(),
            extrinsics: "1 0 0 0 0 1 0 0 0 0 1 1 0 0 0 1".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");

    // A key removed from the ConfigMap goes from both replicas.
    std::fs::remove_file(dir.join("cornell.toml")).unwrap();
    until_both(&a, &b, None).await;
    a.stop().await;
    b.stop().await;
}
