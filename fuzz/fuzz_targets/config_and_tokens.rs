//! `graspd.toml` (every section, validation included) and the token file.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(c) = graspd::config::Config::from_toml_str(text) {
        let _ = c.validate();
    }
    let _ = graspd::security::TokenTable::parse(text, "fuzz");
});
