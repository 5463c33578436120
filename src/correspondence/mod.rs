//! Correspondences: per member and crop, the 3×3 down-sampled grid of pooled mask terms and queries
//! ([`grid`], SurfEmb §4.4), the distribution log p(x_j | u) = q̄_u·k_j − log Z_u over all m surface samples with
//! log Z from a fused, tiled online log-sum-exp that never stores the n × m matrix ([`logz`]), and GPU sampling of
//! 4-point correspondence sets from a counter-based RNG ([`sample`], §4.6).  [`cpu`] holds the f64 references the kernels are tested against.
//!
//! Memory per member and detection on the GPU, for n cells and m samples: cells 64·n B (q̄, L⁺, L⁻, P_mask),
//! log Z and log A 8·n B, cell CDF 4·n B, keys 48·m B, points and normals 32·m B, draws 32 B per hypothesis.
//! For n = 5 476, m = 50 000 that is 0.42 MB + 4.0 MB, against 1.1 GB for the n × m matrix in f32; nothing grows
//! with n·m.

pub mod batch;
pub mod cpu;
pub mod grid;
pub mod logz;
pub mod pool;
pub mod sample;
pub mod surfaces;

pub use batch::{BatchItem, GpuBatch, SelectMode};
pub use grid::{downsample, CellTerms, Grid, NetOutput};
pub use pool::{PooledItem, OUTPUT_FLOATS_PER_PX};
pub use surfaces::{SurfaceInput, SurfaceSet};

/// The Rust twins of the batch kernels' WGSL structs (tests/it/wgsl_layout.rs checks them against naga).
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    use crate::gpu::layout::gpu_twin;
    use batch::{BatchParams, GpuHyp, GpuItem};
    use sample::RngCheckParams;
    let b = "correspondence/batch.wgsl";
    vec![
        gpu_twin!(
            GpuItem,
            b,
            "Item",
            [
                key_off,
                m,
                point_off,
                cell_off,
                side,
                hyp_off,
                n_hyp,
                mode,
                out_off,
                res,
                scale,
                _pad0,
                k,
                rng_key,
                diameter_alpha_spread
            ]
        ),
        gpu_twin!(CellTerms, b, "Cell", [q, l_plus, l_minus, p_mask, _pad0]),
        gpu_twin!(GpuHyp, b, "Hyp", [rt, status, n_solutions, _pad0, _pad1]),
        gpu_twin!(BatchParams, b, "BatchParams", [n_items, groups_x, opaque_zero, _pad0]),
        gpu_twin!(RngCheckParams, "rng_check.wgsl", "Params", [key, first, n, groups_x, _pad]),
    ]
}

/// Dimension of queries and keys (SurfEmb's emb_dim).
pub const EMB_DIM: usize = 12;
/// The `CounterRng` stream word (third) of correspondence sampling: stream = [member, detection, SAMPLE_STREAM].
pub const SAMPLE_STREAM: u32 = 0x5a3b_0001;
