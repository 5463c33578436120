#![no_main]
//! Wavefront OBJ through the model loader (materials are never read).
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = posemble::io::obj::parse_obj(data, Path::new("fuzz.obj"));
});
