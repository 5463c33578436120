#![no_main]
//! The BOP scene JSONs and the targets file; the first byte picks the reader.
use libfuzzer_sys::fuzz_target;
#[path = "common.rs"]
mod common;
use posemble::io::bop;

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else { return };
    let path = common::scratch("json", body);
    match which % 4 {
        0 => drop(bop::read_scene_camera(&path)),
        1 => drop(bop::read_scene_gt(&path)),
        2 => drop(bop::read_scene_gt_info(&path)),
        _ => drop(bop::read_targets(&path)),
    }
});
