//! A gRPC DetectRequest message as it comes off the wire: protobuf decoding,
//! the conversion to the service's request, then its images through the
//! limits and the decoders.
#![no_main]
use graspd::proto::v1 as pb;
use graspd::service::{decode_images, ServiceLimits};
use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(msg) = pb::DetectRequest::decode(data) else {
        return;
    };
    let Ok(input) = graspd::server::detect_input(msg, None) else {
        return;
    };
    let scale = input.depth_scale.unwrap_or(0.001) as f32;
    let _ = decode_images(&ServiceLimits::default(), input.rgb, input.depth, scale);
});
