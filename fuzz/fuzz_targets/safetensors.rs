#![no_main]
//! posemble's member files (safetensors) through the state-dict reader and the member loader.
use libfuzzer_sys::fuzz_target;
#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch("safetensors", data);
    let _ = posemble::nets::weights::read_state_dict(&path);
    let _ = posemble::nets::weights::load_member(&path);
});
