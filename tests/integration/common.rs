//! Helpers shared by the integration tests that run the service: temporary
//! camera directories, a real server on 127.0.0.1:0 (GG-CNN2, Cornell), a
//! minimal HTTP/1.1 client over real sockets, and metric readers.
#![allow(dead_code)] // helpers some test areas use and others do not

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use graspd::config::Config;
use graspd::model::Arch;
use graspd::proto::v1 as pb;
use graspd::proto::v1::grasp_detector_client::GraspDetectorClient;
use graspd::server::{run, Listeners};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::Duration;

/// A fresh, empty temporary directory unique to this test process.
pub fn temp_dir(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("graspd-{prefix}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A camera directory holding copies of the shipped example profiles.
pub fn camera_dir(prefix: &str, name: &str) -> PathBuf {
    let d = temp_dir(prefix, name);
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cameras");
    for f in ["cornell.toml", "realsense-d435.toml"] {
        std::fs::copy(src.join(f), d.join(f)).unwrap();
    }
    d
}

pub const BODY_LIMIT: u64 = 4 << 20;

pub fn config(shared: &Path, cameras: &Path) -> Config {
    let mut c = Config::default();
    c.model.arch = Arch::Ggcnn2;
    c.model.weights = Some(shared.join("weights/ggcnn2-cornell-d.safetensors"));
    c.cameras.dir = cameras.to_path_buf();
    c.batching.max_batch_size = 4;
    c.batching.max_wait_ms = 20.0;
    c.server.max_body_bytes = BODY_LIMIT;
    c.server.drain_timeout_ms = 20_000;
    // Five servers share two cores while the suite runs: no deadline should be
    // what a test measures unless it sets one.
    c.limits.default_deadline_ms = 30_000;
    c
}

pub struct Server {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    pub stop: Option<tokio::sync::oneshot::Sender<()>>,
    pub task: tokio::task::JoinHandle<graspd::Result<()>>,
}

impl Server {
    pub async fn start(config: Config) -> Server {
        let http = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let grpc = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (h, g) = (http.local_addr().unwrap(), grpc.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(run(config, Listeners { http, grpc }, async {
            let _ = rx.await;
        }));
        let s = Server {
            http: h,
            grpc: g,
            stop: Some(tx),
            task,
        };
        // Liveness answers at once; readiness only after warm-up, which takes a
        // while when the suite's servers share two cores.
        for _ in 0..2400 {
            if s.task.is_finished() {
                panic!("the server stopped: {:?}", s.task.await);
            }
            if let Ok(r) = get(s.http, "/readyz").await {
                if r.status == 200 {
                    return s;
                }
                assert_eq!(r.status, 503, "readyz before warm-up");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("server never became ready");
    }

    pub async fn client(&self) -> GraspDetectorClient<tonic::transport::Channel> {
        GraspDetectorClient::connect(format!("http://{}", self.grpc))
            .await
            .unwrap()
    }

    pub async fn stop(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        self.task.await.unwrap().unwrap();
    }
}

pub struct HttpResponse {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpResponse {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&self.body)))
    }
}

/// One HTTP/1.1 exchange on a fresh connection (`Connection: close`, so the body
/// is everything up to EOF when no length is given).
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> std::io::Result<HttpResponse> {
    let mut s = tokio::net::TcpStream::connect(addr).await?;
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).await?;
    // The server may answer (413) before reading all of a big body.
    let _ = s.write_all(body).await;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await?;
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("header end");
    let head = String::from_utf8_lossy(&buf[..split]).to_string();
    let mut lines = head.split("\r\n");
    let status = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
        .collect();
    let mut body = buf[split + 4..].to_vec();
    if let Some((_, n)) = headers
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case("content-length"))
    {
        body.truncate(n.parse().unwrap());
    }
    Ok(HttpResponse {
        status,
        headers,
        body,
    })
}

pub async fn get(addr: SocketAddr, path: &str) -> std::io::Result<HttpResponse> {
    http(addr, "GET", path, &[], b"").await
}

pub async fn post_json(addr: SocketAddr, path: &str, v: &Value) -> HttpResponse {
    let body = serde_json::to_vec(v).unwrap();
    http(
        addr,
        "POST",
        path,
        &[("Content-Type", "application/json")],
        &body,
    )
    .await
    .unwrap()
}

/// multipart/form-data with `files` as file parts and `fields` as text parts.
pub fn multipart(files: &[(&str, &[u8])], fields: &[(&str, &str)]) -> (String, Vec<u8>) {
    let b = "graspd-test-boundary-7f3a";
    let mut body = Vec::new();
    for (name, data) in files {
        body.extend_from_slice(
            format!(
                "--{b}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}.tiff\"\r\nContent-Type: application/octet-stream\r\n\r\n"
            )
            .as_bytes(),
        );
        body.extend_from_slice(data);
        body.extend_from_slice(b"\r\n");
    }
    for (name, v) in fields {
        body.extend_from_slice(
            format!("--{b}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n{v}\r\n")
                .as_bytes(),
        );
    }
    body.extend_from_slice(format!("--{b}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={b}"), body)
}

pub fn depth(shared: &Path, n: u32) -> Vec<u8> {
    std::fs::read(shared.join(format!("data/cornell/01/pcd{n:04}d.tiff"))).unwrap()
}

pub fn grpc_request(tiff: &[u8], camera: &str) -> pb::DetectRequest {
    pb::DetectRequest {
        camera_id: camera.into(),
        depth: Some(pb::Image {
            data: tiff.to_vec().into(),
            ..Default::default()
        }),
        top_k: 5,
        ..Default::default()
    }
}

/// (quality, x, y, angle, opening) per grasp from the HTTP JSON schema.
pub fn http_grasps(v: &Value) -> Vec<[f64; 5]> {
    v["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            let f = |v: &Value| v.as_f64().unwrap();
            [
                f(&g["quality"]),
                f(&g["center_px"][0]),
                f(&g["center_px"][1]),
                f(&g["angle_rad"]),
                f(&g["opening_px"]),
            ]
        })
        .collect()
}

pub fn grpc_grasps(r: &pb::DetectResponse) -> Vec<[f64; 5]> {
    r.grasps
        .iter()
        .map(|g| [g.quality, g.center_x, g.center_y, g.angle_rad, g.opening_px].map(|x| x as f64))
        .collect()
}

pub fn assert_same(a: &[[f64; 5]], b: &[[f64; 5]]) {
    assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        for (p, q) in x.iter().zip(y) {
            // JSON carries f32 through f64 text; 1e-6 relative is plenty.
            assert!((p - q).abs() <= 1e-5 * q.abs().max(1.0), "{x:?} vs {y:?}");
        }
    }
}

/// `graspd_requests_total{...}` summed over series whose labels contain `needle`.
pub fn requests_total(metrics: &str, needle: &str) -> f64 {
    metrics
        .lines()
        .filter(|l| l.starts_with("graspd_requests_total{") && l.contains(needle))
        .map(|l| l.rsplit(' ').next().unwrap().parse::<f64>().unwrap())
        .sum()
}

/// Every non-comment line is `name{labels} value` with a float value, and every
/// sample's family has a `# TYPE` line before it.
pub fn check_prometheus(text: &str) {
    let mut typed = std::collections::HashSet::new();
    for line in text.lines().filter(|l| !l.is_empty()) {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let mut it = rest.split(' ');
            typed.insert(it.next().unwrap().to_owned());
            let kind = it.next().unwrap();
            assert!(["counter", "gauge", "histogram"].contains(&kind), "{line}");
            continue;
        }
        if line.starts_with('#') {
            continue;
        }
        let (series, value) = line.rsplit_once(' ').unwrap_or_else(|| panic!("{line}"));
        value
            .parse::<f64>()
            .unwrap_or_else(|_| panic!("value in {line}"));
        let name = series.split('{').next().unwrap();
        assert!(name.starts_with("graspd_"), "{line}");
        let family = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| name.strip_suffix(s).filter(|f| typed.contains(*f)))
            .unwrap_or(name);
        assert!(typed.contains(family), "no # TYPE before {line}");
        if series.contains('{') {
            assert!(series.ends_with('}'), "{line}");
        }
    }
}

pub async fn put_json(addr: SocketAddr, path: &str, v: &Value) -> HttpResponse {
    let body = serde_json::to_vec(v).unwrap();
    http(
        addr,
        "PUT",
        path,
        &[("Content-Type", "application/json")],
        &body,
    )
    .await
    .unwrap()
}

/// POST /v1/detect as multipart with extra headers.
pub async fn post_multipart(
    addr: SocketAddr,
    files: &[(&str, &[u8])],
    fields: &[(&str, &str)],
    headers: &[(&str, &str)],
) -> HttpResponse {
    let (ct, body) = multipart(files, fields);
    let mut h = vec![("Content-Type", ct.as_str())];
    h.extend_from_slice(headers);
    http(addr, "POST", "/v1/detect", &h, &body).await.unwrap()
}

impl HttpResponse {
    /// The `kind` of a JSON error body.
    pub fn kind(&self) -> String {
        self.json()["kind"].as_str().unwrap_or_default().to_owned()
    }
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

pub async fn metrics_text(addr: SocketAddr) -> String {
    String::from_utf8(get(addr, "/metrics").await.unwrap().body).unwrap()
}

/// The value of the exact series `series` (e.g. `graspd_inferences_total` or
/// `graspd_dropped_total{reason="deadline"}`), 0 when absent.
pub fn metric(text: &str, series: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' '))
        .map(|v| v.parse().unwrap())
        .unwrap_or(0.0)
}

/// Polls `/metrics` until `series` reaches `at_least` (bounded by a count of
/// polls, not a time budget asserted on); returns the last scrape.
pub async fn wait_metric(addr: SocketAddr, series: &str, at_least: f64) -> String {
    for _ in 0..4000 {
        let text = metrics_text(addr).await;
        if metric(&text, series) >= at_least {
            return text;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!("{series} never reached {at_least}");
}

pub fn grpc_code<T>(r: Result<tonic::Response<T>, tonic::Status>) -> tonic::Code {
    r.map(|_| tonic::Code::Ok).unwrap_or_else(|e| e.code())
}

/// Cargo's target directory (`CARGO_TARGET_DIR`, else `target/`), where
/// peer venvs and test artefacts live.
pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target"))
}

/// A Python venv under the target directory holding `packages` from PyPI,
/// made once (reused while `check` imports cleanly); its interpreter's path.
/// Each peer program gets its own venv: their pins clash (tritonclient's
/// protobuf against grpcio-tools').
pub fn python_venv(name: &str, packages: &[&str], check: &str) -> PathBuf {
    let venv = target_dir().join(name);
    let python = venv.join("bin/python");
    let ok = |p: &Path| {
        std::process::Command::new(p)
            .args(["-c", check])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ok(&python) {
        let run = |cmd: &mut std::process::Command| {
            let st = cmd.status().expect("python3 runs");
            assert!(st.success(), "{cmd:?} failed");
        };
        run(std::process::Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv));
        run(std::process::Command::new(venv.join("bin/pip"))
            .args(["install", "-q", "--disable-pip-version-check"])
            .args(packages));
        assert!(
            ok(&python),
            "{packages:?} did not install into {}",
            venv.display()
        );
    }
    python
}

/// A finished program's stdout then stderr, for assertions and messages.
pub fn output_text(out: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Debian's `package`, installed through apt when one of `binaries` is
/// missing (`binary --version` must succeed afterwards).
pub fn ensure_debian(package: &str, binaries: &[&str]) {
    let have = |b: &str| {
        std::process::Command::new(b)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if binaries.iter().all(|b| have(b)) {
        return;
    }
    for args in [
        &["update", "-qq"][..],
        &["install", "-y", "-qq", "--no-install-recommends", package],
    ] {
        let st = std::process::Command::new("apt-get")
            .args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .status()
            .unwrap_or_else(|e| {
                panic!("apt-get runs (install Debian's {package} for this test): {e}")
            });
        assert!(st.success(), "apt-get {args:?} failed");
    }
    assert!(
        binaries.iter().all(|b| have(b)),
        "{package} did not install {binaries:?}"
    );
}

/// Starts `cmd` (the real `graspd` binary with `serve` and its model flags)
/// on port 0 for both listeners and returns the child with the HTTP and gRPC
/// addresses from the line it prints. stderr keeps being drained on a thread
/// so the child never blocks on a full pipe.
pub fn serve_child(
    mut cmd: std::process::Command,
) -> (std::process::Child, SocketAddr, SocketAddr) {
    use std::io::BufRead;
    let mut child = cmd
        .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let line = lines
        .by_ref()
        .map_while(Result::ok)
        .find(|l| l.starts_with("graspd serve: http on"))
        .expect("serve prints its addresses");
    std::thread::spawn(move || lines.for_each(drop));
    let (http, grpc) = listen_addrs(&line);
    (child, http, grpc)
}

/// The HTTP and gRPC addresses of serve's "graspd serve: http on A, grpc on B"
/// line (log lines before it do not contain "http on ").
pub fn listen_addrs(line: &str) -> (SocketAddr, SocketAddr) {
    let addr = |after: &str| -> SocketAddr {
        let rest = line
            .split(after)
            .nth(1)
            .unwrap_or_else(|| panic!("no {after:?} in {line:?}"));
        rest.split(',').next().unwrap().trim().parse().unwrap()
    };
    (addr("http on "), addr("grpc on "))
}
