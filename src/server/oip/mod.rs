//! The Open Inference Protocol (KServe v2, as Triton's clients speak it): one
//! more front end on the one request path. `infer.rs` turns a protocol request
//! into frames for [`crate::service::DetectService::detect`] and the outcomes
//! into tensors; `grpc.rs` and `rest.rs` are the two bindings.

mod grpc;
mod infer;
mod model;
mod rest;
mod rest_info;
mod rows;
mod tensor;

pub(crate) use grpc::OipGrpc;
pub(crate) use rest::routes;

use crate::service::{ImageInput, ServiceError};

/// A frame's images as an OIP request carries them (RGB, depth).
pub type OipFrame = (Option<ImageInput>, Option<ImageInput>);

/// A `ModelInferRequest` protobuf as it comes off the wire, through the
/// request path's checks, to its frames (public for the fuzz target).
pub fn oip_frames_from_grpc(bytes: &[u8], max_batch: usize) -> Result<Vec<OipFrame>, ServiceError> {
    grpc::frames(bytes, max_batch)
}

/// A REST infer body (JSON, then binary tensor data after `header_len`
/// bytes when the `Inference-Header-Content-Length` header is given), through
/// the request path's checks, to its frames (public for the fuzz target).
pub fn oip_frames_from_rest(
    body: &[u8],
    header_len: Option<usize>,
    max_batch: usize,
) -> Result<Vec<OipFrame>, ServiceError> {
    rest::frames(body, header_len, max_batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fuzz target's seeds (fuzz/make_seeds.py) are requests the path
    /// takes, so fuzzing starts past the parsers' first refusals.
    #[test]
    fn fuzz_seeds_are_accepted_requests() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus/oip_request");
        let mut seen = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let bytes = std::fs::read(&path).unwrap();
            let (sel, rest) = bytes.split_first().unwrap();
            let frames = match sel {
                0 => oip_frames_from_grpc(rest, 8),
                1 => oip_frames_from_rest(rest, None, 8),
                _ => {
                    let n = u16::from_le_bytes([rest[0], rest[1]]) as usize;
                    oip_frames_from_rest(&rest[2..], Some(n), 8)
                }
            };
            let frames = frames.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(frames.len(), 1, "{}", path.display());
            let (rgb, depth) = &frames[0];
            assert!(rgb.is_some() || depth.is_some(), "{}", path.display());
            seen += 1;
        }
        assert_eq!(seen, 4);
    }
}
