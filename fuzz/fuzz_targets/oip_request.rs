//! An Open Inference Protocol infer request as it comes off the wire: byte 0
//! picks the binding (even: a gRPC `ModelInferRequest` protobuf; odd: a REST
//! body, whose JSON part is the first `u16` of bytes 1-2 bytes when byte 0 &
//! 2 is set, the whole body otherwise), then the request path's checks of
//! parameters, outputs and tensors, then every frame's images through the
//! limits and the decoders.
#![no_main]
use graspd::server::{oip_frames_from_grpc, oip_frames_from_rest};
use graspd::service::{decode_images, ServiceLimits};
use libfuzzer_sys::fuzz_target;

/// The shipped config's `batching.max_batch_size`.
const MAX_BATCH: usize = 8;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let frames = if sel & 1 == 0 {
        oip_frames_from_grpc(rest, MAX_BATCH)
    } else if sel & 2 != 0 && rest.len() >= 2 {
        let n = u16::from_le_bytes([rest[0], rest[1]]) as usize;
        oip_frames_from_rest(&rest[2..], Some(n), MAX_BATCH)
    } else {
        oip_frames_from_rest(rest, None, MAX_BATCH)
    };
    let Ok(frames) = frames else { return };
    for (rgb, depth) in frames {
        let _ = decode_images(&ServiceLimits::default(), rgb, depth, 0.001);
    }
});
