#![no_main]
//! NumPy .npy arrays (f32 and the typed reader's shape check).
use libfuzzer_sys::fuzz_target;
#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch("npy", data);
    let _ = posemble::io::npy::read_npy_f32(&path);
    let _ = posemble::io::npy::read_npy_shaped::<f32>(&path, &[4, 4, 3]);
});
