//! Crash safety of camera writes (issue 20, part 4): the real `graspd serve`
//! binary is killed with SIGKILL at random moments while a client streams
//! camera PUTs at it, 200 times. After every restart the profile on disk must
//! parse, the server must serve exactly it, and it must be a version the
//! client sent that is no older than the last one the server acknowledged: the
//! last acknowledged one, or the one in flight when the kill came (its write
//! may have reached the disk before its answer left). Counts only; no timing.

use std::io::BufRead;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use graspd::geometry::CameraProfile;
use tokio::time::Duration;

use crate::common;
use common::{http, temp_dir};

/// One PUT on a fresh connection: the status, or `None` when the server died
/// before answering (the shared helper panics on a cut-off answer).
async fn put(addr: SocketAddr, path: &str, body: &[u8]) -> Option<u16> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.ok()?;
    let head = format!(
        "PUT {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).await.ok()?;
    s.write_all(body).await.ok()?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.ok()?;
    let text = String::from_utf8_lossy(&buf);
    if !text.contains("\r\n\r\n") {
        return None;
    }
    text.split(' ').nth(1)?.parse().ok()
}

const KILLS: u32 = 200;
const ID: &str = "cell-1";

/// Version `k` of the profile: its depth scale encodes k exactly.
fn version(base: &CameraProfile, k: u64) -> CameraProfile {
    let mut p = base.clone();
    p.id = ID.into();
    p.depth_scale = 0.001 + k as f64 * 1e-7;
    p
}

fn version_of(p: &CameraProfile) -> u64 {
    ((p.depth_scale - 0.001) / 1e-7).round() as u64
}

fn start(exe: &str, weights: &Path, cameras: &Path) -> (Child, SocketAddr) {
    let mut child = Command::new(exe)
        .args([
            "serve",
            "--http-addr",
            "127.0.0.1:0",
            "--grpc-addr",
            "127.0.0.1:0",
        ])
        .args(["--log-level", "warn", "--model", "ggcnn2", "--weights"])
        .arg(weights)
        .arg("--cameras")
        .arg(cameras)
        .env("GRASPD_BATCHING_MAX_BATCH_SIZE", "1")
        .env("GRASPD_SERVER_THREADS", "1")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in stderr.lines() {
            let line = line.unwrap_or_default();
            if line.contains("http on ") {
                let _ = tx.send(line.clone());
            }
        }
    });
    let line = rx
        .recv_timeout(std::time::Duration::from_secs(300))
        .expect("graspd serve printed its address");
    (child, common::listen_addrs(&line).0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_profiles_survive_200_kills_mid_write() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("crash_safety") else {
        return;
    };
    let exe = env!("CARGO_BIN_EXE_graspd");
    let weights = shared.join("weights/ggcnn2-cornell-d.safetensors");
    let cameras = temp_dir("crash", "cameras");
    let base = CameraProfile::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cameras/realsense-d435.toml"),
    )
    .unwrap();
    version(&base, 0).save_atomic(&cameras).unwrap();
    let acked = Arc::new(AtomicU64::new(0));
    let sent = Arc::new(AtomicU64::new(0));
    let mut rng = 0x9e3779b97f4a7c15u64;
    let (mut puts_acked, mut in_flight_kept) = (0u64, 0u32);
    for round in 0..=KILLS {
        let (mut child, addr) = start(exe, &weights, &cameras);
        // What survived the last kill: on disk, and as the server serves it.
        let file = cameras.join(format!("{ID}.toml"));
        let on_disk = CameraProfile::load(&file)
            .unwrap_or_else(|e| panic!("round {round}: {ID}.toml does not parse: {e}"));
        let k = version_of(&on_disk);
        let (last_acked, last_sent) = (acked.load(Ordering::SeqCst), sent.load(Ordering::SeqCst));
        assert!(
            k == last_acked || k == last_sent,
            "round {round}: version {k} on disk; last acknowledged {last_acked}, last sent {last_sent}"
        );
        in_flight_kept += u32::from(k != last_acked);
        acked.store(k, Ordering::SeqCst);
        sent.store(k, Ordering::SeqCst);
        let served = http(addr, "GET", &format!("/v1/cameras/{ID}"), &[], b"")
            .await
            .unwrap();
        assert_eq!(served.status, 200, "round {round}");
        let served: CameraProfile = serde_json::from_slice(&served.body).unwrap();
        assert_eq!(
            served, on_disk,
            "round {round}: the server serves what is on disk"
        );
        if round == KILLS {
            child.kill().unwrap();
            child.wait().unwrap();
            break;
        }
        // A client streaming new versions, until the server is gone.
        let writer = {
            let (acked, sent, base) = (acked.clone(), sent.clone(), base.clone());
            tokio::spawn(async move {
                let mut n = 0u64;
                loop {
                    let k = sent.load(Ordering::SeqCst) + 1;
                    sent.store(k, Ordering::SeqCst);
                    let body = serde_json::to_vec(&version(&base, k)).unwrap();
                    match put(addr, &format!("/v1/cameras/{ID}"), &body).await {
                        Some(200) => {
                            acked.store(k, Ordering::SeqCst);
                            n += 1;
                        }
                        Some(other) => panic!("PUT of version {k} answered {other}"),
                        None => return n,
                    }
                }
            })
        };
        // A kill at a pseudo-random moment, 0-60 ms into the stream of writes.
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        tokio::time::sleep(Duration::from_micros(rng % 60_000)).await;
        child.kill().unwrap();
        child.wait().unwrap();
        puts_acked += writer.await.unwrap();
    }
    let leftovers = std::fs::read_dir(&cameras)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".tmp.")
        })
        .count();
    println!(
        "crash safety: {KILLS} kills, {puts_acked} PUTs acknowledged, the in-flight version \
         was the durable one after {in_flight_kept} kills, {leftovers} temp files left behind"
    );
    assert!(
        puts_acked > 0,
        "no PUT was ever acknowledged: the kills came too early"
    );
}
