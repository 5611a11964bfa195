//! A multipart `POST /v1/detect` body: the first line is the boundary, the
//! rest the body; parsed by the server's own multipart path, then decoded.
#![no_main]
use graspd::service::{decode_images, ServiceLimits};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some(nl) = data.iter().position(|&b| b == b'\n') else {
        return;
    };
    let Ok(boundary) = std::str::from_utf8(&data[..nl]) else {
        return;
    };
    let ctype = format!("multipart/form-data; boundary={boundary}");
    let body = bytes::Bytes::copy_from_slice(&data[nl + 1..]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let Ok(input) = rt.block_on(graspd::server::detect_input_from_multipart(&ctype, body)) else {
        return;
    };
    let scale = input.depth_scale.unwrap_or(0.001) as f32;
    let _ = decode_images(&ServiceLimits::default(), input.rgb, input.depth, scale);
});
