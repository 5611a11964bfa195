//! TLS, client certificates, bearer tokens and rate limits, end to end: a real
//! server on 127.0.0.1:0 with certificates from a throwaway CA made here
//! (rcgen), reached by tonic over TLS, by curl (the HTTP client people use),
//! and by a raw rustls client that reads which certificate the server shows,
//! to see a reload take effect.

use crate::common;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use common::{camera_dir, config, depth, grpc_request, output_text, python_venv, temp_dir};
use graspd::proto::v1 as pb;
use graspd::proto::v1::grasp_detector_client::GraspDetectorClient;
use graspd::security::auth::token_hash_hex;
use graspd::server::{run, Listeners};
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair, KeyUsagePurpose,
};
use tokio::time::Duration;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};
use tonic::Code;

struct Pem {
    cert: String,
    key: String,
}

struct Ca {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

impl Ca {
    fn new(name: &str) -> Ca {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.distinguished_name.push(DnType::CommonName, name);
        p.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        Ca {
            issuer: CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap(),
        }
    }

    fn pem(&self) -> String {
        self.issuer.pem()
    }

    /// A leaf for `names`; `expired` puts its validity wholly in the past.
    fn leaf(&self, cn: &str, names: &[&str], expired: bool) -> Pem {
        let mut p = CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            .unwrap();
        p.distinguished_name.push(DnType::CommonName, cn);
        if expired {
            p.not_before = rcgen::date_time_ymd(2020, 1, 1);
            p.not_after = rcgen::date_time_ymd(2021, 1, 1);
        }
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &self.issuer).unwrap();
        Pem {
            cert: cert.pem(),
            key: key.serialize_pem(),
        }
    }
}

const ROBOT: &str = "robot-token-1";
const OPS: &str = "ops-token-2";

struct Fixture {
    dir: PathBuf,
    ca: Ca,
    client: Pem,
}

impl Fixture {
    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }
}

fn fixture(name: &str) -> Fixture {
    let dir = temp_dir("security", name);
    let ca = Ca::new("graspd test CA");
    let server = ca.leaf("graspd", &["localhost", "127.0.0.1"], false);
    let client = ca.leaf("robot-1", &["robot-1"], false);
    let f = Fixture { dir, ca, client };
    f.write("ca.crt", &f.ca.pem());
    f.write("server.crt", &server.cert);
    f.write("server.key", &server.key);
    f.write(
        "tokens",
        &format!(
            "# name scopes sha256\nrobot-1 detect {}\nops admin {}\n",
            token_hash_hex(ROBOT),
            token_hash_hex(OPS)
        ),
    );
    f
}

struct TlsServer {
    http: std::net::SocketAddr,
    grpc: std::net::SocketAddr,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<graspd::Result<()>>,
}

async fn start(cfg: graspd::config::Config, f: &Fixture) -> TlsServer {
    let http = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let grpc = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let (h, g) = (http.local_addr().unwrap(), grpc.local_addr().unwrap());
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(run(cfg, Listeners { http, grpc }, async {
        let _ = rx.await;
    }));
    // Ready when the (token-free) readiness probe answers 200 over TLS.
    for _ in 0..2400 {
        assert!(!task.is_finished(), "server stopped: {:?}", task.await);
        if curl(f, h, "/readyz", &["--cert-type", "PEM"]).await.0 == 200 {
            return TlsServer {
                http: h,
                grpc: g,
                stop,
                task,
            };
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("server never became ready");
}

/// curl over TLS with the test CA and the client certificate; extra args
/// appended. (status, body, headers); status 0 when curl could not connect.
async fn curl(
    f: &Fixture,
    addr: std::net::SocketAddr,
    path: &str,
    extra: &[&str],
) -> (u16, String, String) {
    let (cert, key) = (f.path("client.crt"), f.path("client.key"));
    if !cert.exists() {
        f.write("client.crt", &f.client.cert);
        f.write("client.key", &f.client.key);
    }
    let url = format!("https://localhost:{}{path}", addr.port());
    let resolve = format!("localhost:{}:127.0.0.1", addr.port());
    let headers = f.path(&format!("headers-{}", rand_suffix()));
    let out = tokio::process::Command::new("curl")
        .args(["-sS", "--max-time", "60", "--resolve", &resolve, "--cacert"])
        .arg(f.path("ca.crt"))
        .arg("--cert")
        .arg(&cert)
        .arg("--key")
        .arg(&key)
        .arg("-D")
        .arg(&headers)
        .args(["-w", "\n%{http_code}"])
        .args(extra)
        .arg(&url)
        .output()
        .await
        .expect("curl is installed (.ci/run installs it where it is missing)");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let (body, code) = text.rsplit_once('\n').unwrap_or(("", "0"));
    let head = std::fs::read_to_string(&headers).unwrap_or_default();
    let _ = std::fs::remove_file(&headers);
    (code.trim().parse().unwrap_or(0), body.to_string(), head)
}

fn rand_suffix() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    N.fetch_add(1, Ordering::Relaxed)
}

async fn channel(
    f: &Fixture,
    addr: std::net::SocketAddr,
    identity: Option<&Pem>,
) -> Result<Channel, tonic::transport::Error> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(f.ca.pem()))
        .domain_name("localhost");
    if let Some(id) = identity {
        tls = tls.identity(Identity::from_pem(&id.cert, &id.key));
    }
    Channel::from_shared(format!("https://127.0.0.1:{}", addr.port()))
        .unwrap()
        .tls_config(tls)?
        .connect()
        .await
}

fn with_token<T>(msg: T, token: Option<&str>) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    if let Some(t) = token {
        r.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    r
}

async fn get_model(
    c: &mut GraspDetectorClient<Channel>,
    token: Option<&str>,
) -> Result<pb::ModelInfo, tonic::Status> {
    c.get_model(with_token(pb::GetModelRequest {}, token))
        .await
        .map(|r| r.into_inner())
}

fn secured_config(shared: &Path, f: &Fixture, name: &str) -> graspd::config::Config {
    let mut cfg = config(shared, &camera_dir("security-cameras", name));
    cfg.security.tls_cert = Some(f.path("server.crt"));
    cfg.security.tls_key = Some(f.path("server.key"));
    cfg.security.client_ca = Some(f.path("ca.crt"));
    cfg.security.tokens_file = Some(f.path("tokens"));
    cfg.security.reload_poll_ms = 200;
    cfg
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_mtls_tokens_and_scopes_on_both_transports() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_security") else {
        return;
    };
    let f = fixture("scopes");
    let srv = start(secured_config(&shared, &f, "scopes"), &f).await;
    let tiff = depth(&shared, 100);

    // gRPC, tonic over TLS with a client certificate.
    let ch = channel(&f, srv.grpc, Some(&f.client)).await.unwrap();
    let mut c = GraspDetectorClient::new(ch.clone());
    let mut health = tonic_health::pb::health_client::HealthClient::new(ch);
    let h = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("health needs no token")
        .into_inner();
    assert_eq!(
        h.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    let e = get_model(&mut c, None).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    assert!(e.message().contains("Bearer"), "{}", e.message());
    let e = get_model(&mut c, Some("not-a-token")).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let m = get_model(&mut c, Some(ROBOT)).await.unwrap();
    assert!(
        !m.id.is_empty() && m.weights_sha256.is_empty() && m.parameters == 0,
        "{m:?}"
    );
    let m = get_model(&mut c, Some(OPS)).await.unwrap();
    assert!(!m.weights_sha256.is_empty() && m.parameters > 0, "{m:?}");

    let r = c
        .detect(with_token(grpc_request(&tiff, "cornell"), Some(ROBOT)))
        .await;
    assert!(!r.unwrap().into_inner().grasps.is_empty());
    let e = c
        .detect(with_token(grpc_request(&tiff, "cornell"), Some(OPS)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
    assert!(e.message().contains("'detect' scope"), "{}", e.message());
    let e = c
        .delete_camera(with_token(
            pb::DeleteCameraRequest {
                id: "cornell".into(),
            },
            Some(ROBOT),
        ))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);

    // No client certificate, one from another CA, an expired one: no connection.
    let other = Ca::new("someone else's CA").leaf("intruder", &["intruder"], false);
    let expired = f.ca.leaf("old-robot", &["old-robot"], true);
    for (what, id) in [
        ("no certificate", None),
        ("wrong CA", Some(&other)),
        ("expired", Some(&expired)),
    ] {
        let refused = match channel(&f, srv.grpc, id).await {
            Err(_) => true,
            Ok(ch) => get_model(&mut GraspDetectorClient::new(ch), Some(OPS))
                .await
                .is_err(),
        };
        assert!(refused, "gRPC with {what} was served");
    }

    // HTTP, curl over TLS with the client certificate.
    let auth = |t: &str| format!("Authorization: Bearer {t}");
    let (code, body, head) = curl(&f, srv.http, "/v1/model", &[]).await;
    assert_eq!(code, 401, "{body}");
    assert!(
        head.to_ascii_lowercase()
            .contains("www-authenticate: bearer"),
        "{head}"
    );
    assert!(body.contains("\"kind\":\"unauthenticated\""), "{body}");
    let (code, body, _) = curl(&f, srv.http, "/v1/model", &["-H", &auth("wrong")]).await;
    assert_eq!(code, 401, "{body}");
    let (code, body, _) = curl(&f, srv.http, "/v1/model", &["-H", &auth(ROBOT)]).await;
    assert_eq!(code, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert!(
        v.get("id").is_some() && v.get("weights_sha256").is_none(),
        "{body}"
    );
    let (code, body, _) = curl(&f, srv.http, "/v1/model", &["-H", &auth(OPS)]).await;
    assert_eq!(code, 200);
    assert!(body.contains("weights_sha256"), "{body}");
    let depth_file = f.write("frame.tiff", "");
    std::fs::write(&depth_file, &tiff).unwrap();
    let form = format!("depth=@{}", depth_file.display());
    let detect = ["-F", form.as_str(), "-F", "camera_id=cornell"];
    let (code, body, _) = curl(
        &f,
        srv.http,
        "/v1/detect",
        &[&detect[..], &["-H", &auth(ROBOT)]].concat(),
    )
    .await;
    assert_eq!(code, 200, "{body}");
    let (code, body, _) = curl(
        &f,
        srv.http,
        "/v1/detect",
        &[&detect[..], &["-H", &auth(OPS)]].concat(),
    )
    .await;
    assert_eq!(code, 403, "{body}");
    assert!(body.contains("permission_denied"), "{body}");
    let (code, _, _) = curl(
        &f,
        srv.http,
        "/v1/cameras/cornell",
        &["-X", "DELETE", "-H", &auth(ROBOT)],
    )
    .await;
    assert_eq!(code, 403);
    let (code, body, _) = curl(&f, srv.http, "/metrics", &["-H", &auth(ROBOT)]).await;
    assert_eq!(code, 200);
    assert!(
        body.contains(
            r#"graspd_requests_total{protocol="grpc",method="GetModel",code="Unauthenticated"}"#
        ),
        "refusals are counted"
    );
    // Plain HTTP to the TLS port gets no answer.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(srv.http).await.unwrap();
        s.write_all(b"GET /readyz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
            .await
            .unwrap();
        let mut buf = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(20), s.read_to_end(&mut buf)).await;
        assert!(!buf.starts_with(b"HTTP/1.1 200"), "plain HTTP was answered");
    }
    // curl without a client certificate is refused in the handshake.
    let out = tokio::process::Command::new("curl")
        .args(["-sS", "--max-time", "20", "--cacert"])
        .arg(f.path("ca.crt"))
        .args([
            "--resolve",
            &format!("localhost:{}:127.0.0.1", srv.http.port()),
        ])
        .arg(format!("https://localhost:{}/readyz", srv.http.port()))
        .output()
        .await
        .unwrap();
    assert!(!out.status.success() || !String::from_utf8_lossy(&out.stdout).contains("ready"));

    grpcio_checks(&f, srv.grpc).await;

    srv.stop.send(()).unwrap();
    srv.task.await.unwrap().unwrap();
}

/// A venv with grpcio from PyPI, made once per target directory.
fn grpcio_python() -> PathBuf {
    python_venv("py-grpcio", &["grpcio==1.86.1"], "import grpc")
}

/// tests/peers/grpcio_tls.py: the reference gRPC stack with the same CA.
async fn grpcio_checks(f: &Fixture, grpc: std::net::SocketAddr) {
    let python = tokio::task::spawn_blocking(grpcio_python).await.unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/grpcio_tls.py");
    let out = tokio::process::Command::new(python)
        .arg(script)
        .arg(format!("127.0.0.1:{}", grpc.port()))
        .arg(f.path("ca.crt"))
        .arg(f.path("client.crt"))
        .arg(f.path("client.key"))
        .args([ROBOT, OPS])
        .output()
        .await
        .unwrap();
    let text = output_text(&out);
    assert!(out.status.success(), "grpcio checks failed:\n{text}");
    assert!(text.contains("grpcio: all checks passed"), "{text}");
}

/// The certificate a fresh TLS connection is shown.
async fn served_certificate(f: &Fixture, addr: std::net::SocketAddr) -> Vec<u8> {
    use rustls::pki_types::pem::PemObject;
    let mut roots = rustls::RootCertStore::empty();
    for c in rustls::pki_types::CertificateDer::pem_slice_iter(f.ca.pem().as_bytes()) {
        roots.add(c.unwrap()).unwrap();
    }
    let chain: Vec<_> = rustls::pki_types::CertificateDer::pem_slice_iter(f.client.cert.as_bytes())
        .map(Result::unwrap)
        .collect();
    let key = rustls::pki_types::PrivateKeyDer::from_pem_slice(f.client.key.as_bytes()).unwrap();
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let cfg = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_client_auth_cert(chain, key)
        .unwrap();
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
    let tls = tokio_rustls::TlsConnector::from(Arc::new(cfg))
        .connect(name, tcp)
        .await
        .unwrap();
    tls.get_ref().1.peer_certificates().unwrap()[0].to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn certificates_and_tokens_reload_when_the_files_change_and_rate_limits_answer_429() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_security_reload") else {
        return;
    };
    let f = fixture("reload");
    let mut cfg = secured_config(&shared, &f, "reload");
    // One request, then one per 100 s: the second within the test is refused.
    cfg.security.rate_limit_per_s = 0.01;
    cfg.security.rate_limit_burst = 1;
    let srv = start(cfg, &f).await;
    let first = served_certificate(&f, srv.grpc).await;

    // A new server certificate (same CA): new connections get it, on both listeners.
    let renewed =
        f.ca.leaf("graspd-renewed", &["localhost", "127.0.0.1"], false);
    f.write("server.key", &renewed.key);
    f.write("server.crt", &renewed.cert);
    let expect = rustls::pki_types::pem::PemObject::from_pem_slice(renewed.cert.as_bytes())
        .map(|c: rustls::pki_types::CertificateDer| c.to_vec())
        .unwrap();
    let mut seen = first.clone();
    for _ in 0..100 {
        seen = served_certificate(&f, srv.http).await;
        if seen != first {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(
        seen, expect,
        "the HTTP listener serves the renewed certificate"
    );
    assert_eq!(
        served_certificate(&f, srv.grpc).await,
        expect,
        "and so does gRPC"
    );

    // A broken certificate file keeps the last good one in use.
    f.write("server.crt", "not a certificate\n");
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(served_certificate(&f, srv.grpc).await, expect);

    // A token added to the file is accepted without a restart.
    let ch = channel(&f, srv.grpc, Some(&f.client)).await.unwrap();
    let mut c = GraspDetectorClient::new(ch);
    assert_eq!(
        get_model(&mut c, Some("late-token"))
            .await
            .unwrap_err()
            .code(),
        Code::Unauthenticated
    );
    let tokens = std::fs::read_to_string(f.path("tokens")).unwrap();
    f.write(
        "tokens",
        &format!("{tokens}late detect {}\n", token_hash_hex("late-token")),
    );
    let mut ok = false;
    for _ in 0..100 {
        if get_model(&mut c, Some("late-token")).await.is_ok() {
            ok = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(ok, "the new token was never accepted");

    // Rate limit: keyed by the token's name, whatever client_id the request claims.
    let tiff = depth(&shared, 100);
    let mut req = grpc_request(&tiff, "cornell");
    req.client_id = "a".into();
    c.detect(with_token(req.clone(), Some(ROBOT)))
        .await
        .unwrap();
    req.client_id = "b".into();
    let e = c.detect(with_token(req, Some(ROBOT))).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(e.message().contains("rate limit"), "{}", e.message());
    let retry: u64 = e
        .metadata()
        .get("retry-after")
        .unwrap()
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=100).contains(&retry), "{retry}");
    // Another token has its own bucket (over HTTP: the same limiter).
    let late = f.write("late.hdr", "Authorization: Bearer late-token");
    let depth_file = f.path("frame.tiff");
    std::fs::write(&depth_file, &tiff).unwrap();
    let form = format!("depth=@{}", depth_file.display());
    let hdr = format!("@{}", late.display());
    let args = [
        "-F",
        form.as_str(),
        "-F",
        "camera_id=cornell",
        "-H",
        hdr.as_str(),
    ];
    let (code, body, _) = curl(&f, srv.http, "/v1/detect", &args).await;
    assert_eq!(code, 200, "{body}");
    let (code, body, head) = curl(&f, srv.http, "/v1/detect", &args).await;
    assert_eq!(code, 429, "{body}");
    assert!(body.contains("rate_limited"), "{body}");
    assert!(head.to_ascii_lowercase().contains("retry-after:"), "{head}");

    srv.stop.send(()).unwrap();
    srv.task.await.unwrap().unwrap();
}
