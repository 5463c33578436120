#![no_main]
//! PLY (ASCII, binary LE/BE): any bytes give a mesh or an error, never a panic, hang or huge allocation.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = posemble::io::ply::parse_ply(data, Path::new("fuzz.ply"));
});
