//! Every Rust twin of a WGSL struct in the crate, collected from the modules that own them (each lists its own
//! next to the structs with `gpu::layout::gpu_twin!`). A module of its own so the registry imports the stages and
//! no stage imports the registry. tests/it/wgsl_layout.rs holds each against naga.

use crate::gpu::layout::TwinLayout;

/// The modules that own twins.
const SOURCES: &[fn() -> Vec<TwinLayout>] = &[
    crate::gpu::fill::gpu_twins,
    crate::render::gpu_twins,
    crate::nets::conv::gpu_twins,
    crate::nets::resample::gpu_twins,
    crate::nets::rotate::gpu_twins,
    crate::correspondence::gpu_twins,
    crate::hypotheses::gpu_twins,
    crate::bench::gpu_twins,
];

/// Every registered twin of the crate.
#[doc(hidden)]
pub fn all_twins() -> Vec<TwinLayout> {
    SOURCES.iter().flat_map(|twins| twins()).collect()
}
