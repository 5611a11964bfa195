//! The JSON body of `POST /v1/detect` (base64 images, declared sizes,
//! encodings), then its images through the limits and the decoders.
#![no_main]
use graspd::service::{decode_images, ServiceLimits};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(input) = graspd::server::detect_input_from_json(data) else {
        return;
    };
    let scale = input.depth_scale.unwrap_or(0.001) as f32;
    let _ = decode_images(&ServiceLimits::default(), input.rgb, input.depth, scale);
});
