//! Dataset label files: Cornell `pcd*cpos.txt` rectangles and Jacquard
//! `*_grasps.txt` lines.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = graspd::data::cornell::parse_rects(text, "fuzz");
    let _ = graspd::data::jacquard::parse_grasps(text, "fuzz");
});
