//! The front door (issue 20, part 1): with `batching.max_in_flight` unary
//! detect requests admitted, new ones are refused from their headers alone,
//! on both transports, before a body byte is read; health and readiness are
//! never behind it. The uploads that hold the door are requests whose body
//! never finishes, the case that used to make every rejection in a burst wait
//! for the whole burst's bytes. A refused HTTP/1 upload's connection survives
//! its client sending the rest of the body. Counts and hang guards only;
//! nothing is timed.

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::time::Duration;

use crate::common;
use common::*;

/// Headers of a 1 MB JSON detect upload, and its first bytes; the rest never comes.
async fn stalled_upload(addr: std::net::SocketAddr) -> TcpStream {
    let mut s = upload_headers(addr, 1_000_000).await;
    s.write_all(b"{\"depth\": {\"data\": \"AAAA").await.unwrap();
    s
}

/// A connection that has sent the headers of a JSON detect upload of `len`
/// bytes and nothing of its body.
async fn upload_headers(addr: std::net::SocketAddr, len: usize) -> TcpStream {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let head = format!(
        "POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n\
         Content-Length: {len}\r\n\r\n"
    );
    s.write_all(head.as_bytes()).await.unwrap();
    s
}

/// The next answer on `s` (as much as one read returns).
async fn answer(s: &mut TcpStream) -> String {
    let mut buf = vec![0u8; 65536];
    // A guard against a hang (the old behaviour waited for the body), not a timing.
    let n = tokio::time::timeout(Duration::from_secs(120), s.read(&mut buf))
        .await
        .expect("answered without the rest of the body")
        .unwrap();
    String::from_utf8_lossy(&buf[..n]).to_string()
}

/// What the server answers to a request whose body is never sent.
async fn answer_without_body(addr: std::net::SocketAddr) -> String {
    answer(&mut upload_headers(addr, 1_000_000).await).await
}

/// The status line of the next answer on `s`.
async fn status_line(s: &mut TcpStream) -> String {
    answer(s)
        .await
        .lines()
        .next()
        .unwrap_or_default()
        .to_owned()
}

/// A refused HTTP/1 upload whose client goes on sending its 4 MB body: the
/// server throws the body away instead of resetting the connection, so every
/// write succeeds and the same connection answers the next request. Returns
/// the refusal's status line and the next answer's.
async fn refused_upload_then_healthz(addr: std::net::SocketAddr) -> (String, String) {
    let mut s = upload_headers(addr, 4_000_000).await;
    let refusal = status_line(&mut s).await;
    let chunk = vec![b' '; 100_000];
    for i in 0..40 {
        s.write_all(&chunk)
            .await
            .unwrap_or_else(|e| panic!("body write {i} after the refusal: {e}"));
    }
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let next = status_line(&mut s).await;
    (refusal, next)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_front_door_refuses_from_the_headers_on_both_transports() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_front_door") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("srv-door", "full"));
    cfg.batching.max_batch_size = 2;
    cfg.batching.max_in_flight = 2;
    let srv = Server::start(cfg).await;
    let mut client = srv.client().await;
    let tiff = depth(&shared, 100);

    let held = vec![
        stalled_upload(srv.http).await,
        stalled_upload(srv.http).await,
    ];
    wait_metric(srv.http, "graspd_admitted", 2.0).await;

    let e = client.detect(grpc_request(&tiff, "")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    assert!(e.message().contains("2 requests already admitted"), "{e:?}");
    assert_eq!(e.metadata().get("retry-after").unwrap(), "1");

    let head = answer_without_body(srv.http).await;
    assert!(head.starts_with("HTTP/1.1 429"), "{head}");
    assert!(
        head.to_ascii_lowercase().contains("retry-after: 1"),
        "{head}"
    );
    assert!(head.contains("\"kind\":\"overloaded\""), "{head}");
    let (refusal, next) = refused_upload_then_healthz(srv.http).await;
    assert!(refusal.starts_with("HTTP/1.1 429"), "{refusal}");
    assert!(next.starts_with("HTTP/1.1 200"), "{next}");

    assert_eq!(get(srv.http, "/healthz").await.unwrap().status, 200);
    assert_eq!(get(srv.http, "/readyz").await.unwrap().status, 200);
    let text = metrics_text(srv.http).await;
    assert_eq!(metric(&text, "graspd_admitted"), 2.0);
    let latency = "graspd_request_duration_seconds_count";
    for labels in [
        "protocol=\"grpc\",method=\"Detect\",code=\"ResourceExhausted\"",
        "protocol=\"http\",method=\"/v1/detect\",code=\"429\"",
    ] {
        let refused = if labels.contains("http") { 2.0 } else { 1.0 };
        assert_eq!(
            metric(&text, &format!("{latency}{{{labels}}}")),
            refused,
            "{text}"
        );
    }
    // Nothing refused at the door reached the engine.
    assert_eq!(metric(&text, "graspd_in_flight"), 0.0);

    // The stalled clients leave: their places free up and detection works again.
    drop(held);
    let mut open = false;
    for _ in 0..2000 {
        if metric(&metrics_text(srv.http).await, "graspd_admitted") == 0.0 {
            open = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(open, "the door never reopened");
    let r = client
        .detect(grpc_request(&tiff, ""))
        .await
        .unwrap()
        .into_inner();
    assert!(!r.grasps.is_empty());
    srv.stop().await;
}
