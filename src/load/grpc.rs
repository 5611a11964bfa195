//! gRPC side of the load client: one HTTP/2 connection per `--connections`,
//! shared by the workers assigned to it (multiplexed streams).
//!
//! Every call of a run sends the same message, so it is encoded once, gRPC's
//! 5-byte frame header included, and each call sends that buffer (a `Bytes`
//! clone: no copy). Encoding it per call through tonic's codec made the client
//! the bottleneck of a burst: 128 concurrent calls of a 1.6 MB Cornell frame
//! spent 79 % of the client's CPU faulting in and clearing fresh pages for
//! the encode buffers (`perf record`), on the cores the server shares in a
//! loopback benchmark. The wire format is gRPC over HTTP/2 as tonic speaks it
//! (`application/grpc`, `te: trailers`, `grpc-timeout`); status comes from
//! the trailers, or from the headers of a trailers-only answer.

use std::time::{Duration, Instant};

use bytes::{BufMut, Bytes, BytesMut};
use http_body_util::{BodyExt, Full};
use hyper::client::conn::http2::SendRequest;
use hyper::header::{HeaderMap, HeaderValue, CONTENT_TYPE, TE};
use hyper::{Method, Request, Uri};
use hyper_util::rt::{TokioExecutor, TokioIo};
use percent_encoding::percent_decode_str;
use prost::Message;

use super::{Frame, LoadConfig, Sample};
use crate::error::{Error, Result};
use crate::proto::v1::{DetectRequest, Image, ImageEncoding};

const DETECT_PATH: &str = "/graspd.v1.GraspDetector/Detect";

#[derive(Clone)]
pub struct GrpcClient {
    conn: SendRequest<Full<Bytes>>,
    uri: Uri,
    /// The framed message: compression flag, big-endian length, protobuf.
    body: Bytes,
    timeout: Duration,
}

impl GrpcClient {
    /// `body` is [`body`]'s buffer, built once for every connection of a run.
    pub async fn connect(cfg: &LoadConfig, body: Bytes) -> Result<Self> {
        let base = cfg.target.base_uri();
        let uri: Uri = format!("{base}{DETECT_PATH}")
            .parse()
            .map_err(|e| Error::invalid(format!("bad gRPC target {base}: {e}")))?;
        let addr = (cfg.target.host.as_str(), cfg.target.port);
        let tcp = tokio::time::timeout(cfg.timeout, tokio::net::TcpStream::connect(addr))
            .await
            .map_err(|_| Error::invalid(format!("cannot connect to {base}: timed out")))?
            .map_err(|e| Error::invalid(format!("cannot connect to {base}: {e}")))?;
        tcp.set_nodelay(true)
            .map_err(|e| Error::invalid(format!("cannot connect to {base}: {e}")))?;
        let (conn, driver) =
            hyper::client::conn::http2::handshake(TokioExecutor::new(), TokioIo::new(tcp))
                .await
                .map_err(|e| Error::invalid(format!("cannot connect to {base}: {e}")))?;
        tokio::spawn(driver);
        Ok(GrpcClient {
            conn,
            uri,
            body,
            timeout: cfg.timeout,
        })
    }

    pub async fn send(&self) -> Sample {
        let req = Request::builder()
            .method(Method::POST)
            .uri(self.uri.clone())
            .header(CONTENT_TYPE, HeaderValue::from_static("application/grpc"))
            .header(TE, HeaderValue::from_static("trailers"))
            // Lets the server drop the entry once it expires.
            .header(
                "grpc-timeout",
                format!("{}m", self.timeout.as_millis().max(1)),
            )
            .body(Full::new(self.body.clone()));
        let req = match req {
            Ok(r) => r,
            Err(e) => return transport_error(Duration::ZERO, e),
        };
        let mut conn = self.conn.clone();
        let t0 = Instant::now();
        let call = async {
            let resp = conn.send_request(req).await?;
            let head = resp.headers().clone();
            // The body is part of the latency: a call is done when fully read.
            let trailers = resp.into_body().collect().await?.trailers().cloned();
            Ok::<_, hyper::Error>(status_of(&head, trailers.as_ref()))
        };
        // The local timeout also covers a server that ignores grpc-timeout.
        let res = tokio::time::timeout(self.timeout, call).await;
        let latency = t0.elapsed();
        match res {
            Ok(Ok((tonic::Code::Ok, _))) => Sample {
                latency,
                status: "OK".into(),
                error: None,
            },
            // A tonic server's own grpc-timeout timer answers CANCELLED
            // "Timeout expired"; ghz and graspd call that DEADLINE_EXCEEDED.
            Ok(Ok((tonic::Code::Cancelled, message))) if message == "Timeout expired" => Sample {
                latency,
                status: "DEADLINE_EXCEEDED".into(),
                error: Some("client timeout".into()),
            },
            Ok(Ok((code, message))) => Sample {
                latency,
                status: code_name(code).into(),
                error: Some(format!("{}: {message}", code_name(code))),
            },
            Ok(Err(e)) => transport_error(latency, e),
            Err(_) => Sample {
                latency,
                status: "DEADLINE_EXCEEDED".into(),
                error: Some("client timeout".into()),
            },
        }
    }
}

fn transport_error(latency: Duration, e: impl std::fmt::Display) -> Sample {
    Sample {
        latency,
        status: "UNAVAILABLE".into(),
        error: Some(format!("UNAVAILABLE: {e}")),
    }
}

/// The request every call of a run sends, framed.
pub fn body(cfg: &LoadConfig, frame: &Frame) -> Bytes {
    framed(&request(cfg, frame))
}

/// gRPC's length-prefixed message: no compression, big-endian length.
fn framed(msg: &DetectRequest) -> Bytes {
    let len = msg.encoded_len();
    let mut b = BytesMut::with_capacity(5 + len);
    b.put_u8(0);
    b.put_u32(len as u32);
    msg.encode(&mut b).expect("capacity reserved");
    b.freeze()
}

/// `grpc-status` and `grpc-message` from the trailers, else from the headers
/// (a trailers-only answer); neither means the server broke the protocol.
fn status_of(head: &HeaderMap, trailers: Option<&HeaderMap>) -> (tonic::Code, String) {
    let from = |m: &HeaderMap| {
        let code = m.get("grpc-status")?.to_str().ok()?.parse::<i32>().ok()?;
        let message = m
            .get("grpc-message")
            .and_then(|v| v.to_str().ok())
            .map(|v| percent_decode_str(v).decode_utf8_lossy().into_owned())
            .unwrap_or_default();
        Some((tonic::Code::from_i32(code), message))
    };
    trailers
        .and_then(from)
        .or_else(|| from(head))
        .unwrap_or((tonic::Code::Internal, "no grpc-status in the answer".into()))
}

fn request(cfg: &LoadConfig, frame: &Frame) -> DetectRequest {
    DetectRequest {
        camera_id: cfg.camera_id.clone(),
        rgb: Some(Image {
            data: frame.rgb.clone().into(),
            encoding: ImageEncoding::Unspecified as i32,
            width: frame.width,
            height: frame.height,
        }),
        depth: Some(Image {
            data: frame.depth.clone().into(),
            encoding: ImageEncoding::Unspecified as i32,
            width: frame.width,
            height: frame.height,
        }),
        top_k: cfg.top_k,
        client_id: "graspd-load".into(),
        ..Default::default()
    }
}

/// Canonical gRPC code names, as ghz and grpcurl print them.
pub fn code_name(c: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match c {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn framed_is_the_length_prefixed_message() {
        let msg = DetectRequest {
            camera_id: "cell-3".into(),
            top_k: 4,
            ..Default::default()
        };
        let b = framed(&msg);
        assert_eq!(b[0], 0, "uncompressed");
        let len = u32::from_be_bytes([b[1], b[2], b[3], b[4]]) as usize;
        assert_eq!(len, b.len() - 5);
        assert_eq!(DetectRequest::decode(&b[5..]).unwrap(), msg);
    }

    #[test]
    fn status_comes_from_trailers_else_headers() {
        let map = |code: &str, msg: &str| {
            let mut m = HeaderMap::new();
            m.insert("grpc-status", HeaderValue::from_str(code).unwrap());
            m.insert("grpc-message", HeaderValue::from_str(msg).unwrap());
            m
        };
        let head = map("8", "overloaded:%201%20admitted%20%E2%9C%93");
        // Trailers-only: the status is in the headers, percent-decoded.
        assert_eq!(
            status_of(&head, None),
            (
                tonic::Code::ResourceExhausted,
                "overloaded: 1 admitted \u{2713}".into()
            )
        );
        let trailers = map("0", "");
        assert_eq!(
            status_of(&HeaderMap::new(), Some(&trailers)).0,
            tonic::Code::Ok
        );
        assert_eq!(status_of(&HeaderMap::new(), None).0, tonic::Code::Internal);
    }
}
