//! Hypothesis generation on the GPU (src/hypotheses/generate.wgsl): per hypothesis, P3P on its first three
//! sampled correspondences, the 4th choosing among the solutions (or SurfEmb's random pick), then pruning.

use crate::correspondence::batch::BatchParams;
use crate::correspondence::GpuBatch;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::Result;

/// Hypothesis status codes written by the kernels (and by the CPU reference).
pub mod status {
    /// Kept: goes on to scoring.
    pub const KEPT: u32 = 0;
    /// A draw found no cell (every cell weighs 0: empty mask).
    pub const INVALID_DRAW: u32 = 1;
    /// P3P found no pose.
    pub const NO_SOLUTION: u32 = 2;
    /// The first three cells are closer than dist_2d_min·side.
    pub const SPREAD: u32 = 3;
    /// t_z outside (z_min, z_max).
    pub const DEPTH: u32 = 4;
    /// A first-three sample faces away from the camera.
    pub const FACING: u32 = 5;
}

/// Writes `batch.hyps` (needs `batch.draws`; one submission).
pub fn generate_gpu(ctx: &GpuContext, batch: &GpuBatch) -> Result<()> {
    launch::submit_recorded(ctx, "hypotheses generate", |enc| record_generate(ctx, enc, batch))
}

/// Records the kernel that writes `batch.hyps` (after `batch.draws`) into `encoder`.
pub fn record_generate(ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, batch: &GpuBatch) -> Result<()> {
    if batch.max_hyp == 0 {
        return Ok(());
    }
    use Binding::*;
    let src = crate::gpu::shaders::HYPOTHESES_GENERATE;
    let k = ctx.pipelines.kernel(
        &ctx.device,
        "hypotheses/generate",
        src,
        "main",
        &[StorageRead, StorageRead, StorageRead, StorageRead, StorageReadWrite, Uniform],
    );
    let gx = batch.max_hyp.div_ceil(64) as u32;
    launch::record(
        ctx,
        encoder,
        &k,
        "hypotheses generate",
        &[
            Bind::whole(&batch.items.buffer),
            Bind::whole(&batch.draws.buffer),
            Bind::whole(&batch.points),
            Bind::whole(&batch.normals),
            Bind::whole(&batch.hyps.buffer),
        ],
        &BatchParams::new(batch.len(), gx),
        Groups::Xy(gx, batch.len() as u32),
    )
}
