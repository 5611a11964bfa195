//! Camera profiles as TOML (files, the camera directory) and JSON (the camera
//! API). A profile that parses and validates must survive its own round trip:
//! what the server writes it must read back as the same profile.
#![no_main]
use graspd::geometry::CameraProfile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(p) = CameraProfile::from_toml_str(text) {
        if p.validate().is_ok() {
            let again = CameraProfile::from_toml_str(&p.to_toml_string().unwrap()).unwrap();
            assert_eq!(again, p, "TOML round trip");
        }
    }
    if let Ok(p) = serde_json::from_slice::<CameraProfile>(data) {
        if p.validate().is_ok() {
            let again = CameraProfile::from_toml_str(&p.to_toml_string().unwrap()).unwrap();
            assert_eq!(again, p, "JSON profile through TOML");
        }
    }
});
