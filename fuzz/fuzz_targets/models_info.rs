#![no_main]
//! models_info.json: diameters, bboxes, discrete and continuous symmetries.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = posemble::io::models_info::parse_models_info(text, Path::new("models_info.json"));
    }
});
