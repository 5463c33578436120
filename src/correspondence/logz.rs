//! log Z_u = log Σ_j exp(q̄_u·k_j) and log A_u = log Σ_j exp(α q̄_u·k_j) per cell over all m keys, on the GPU
//! (logz.wgsl): 512 cells per workgroup, 8 per invocation (register blocking), keys streamed through workgroup
//! memory 64 at a time, an online (running-max) log-sum-exp per cell. Work O(n·m·12), memory O(n + m).

use super::batch::BatchParams;
use super::GpuBatch;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::Result;

/// Cells one workgroup of the kernel covers (64 invocations × 8 cells; `CELLS_PER_GROUP` in logz.wgsl).
pub const CELLS_PER_GROUP: usize = 512;

/// Records the kernel that writes `batch.logz` for every item into `encoder`.
pub fn record_logz(ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, batch: &GpuBatch) -> Result<()> {
    use Binding::*;
    let kernel = ctx.pipelines.kernel(
        &ctx.device,
        "correspondence/logz",
        crate::gpu::shaders::CORRESPONDENCE_LOGZ,
        "main",
        &[StorageRead, StorageRead, StorageRead, StorageReadWrite, Uniform],
    );
    let gx = batch.max_cells.div_ceil(CELLS_PER_GROUP) as u32;
    launch::record(
        ctx,
        encoder,
        &kernel,
        "correspondence log Z",
        &[
            Bind::whole(&batch.items.buffer),
            Bind::whole(&batch.cells.buffer),
            Bind::whole(&batch.keys),
            Bind::whole(&batch.logz.buffer),
        ],
        &BatchParams::new(batch.len(), gx),
        Groups::Xy(gx, batch.len() as u32),
    )
}

/// Writes `batch.logz` for every item (one submission).
pub fn logz_gpu(ctx: &GpuContext, batch: &GpuBatch) -> Result<()> {
    launch::submit_recorded(ctx, "correspondence log Z", |enc| record_logz(ctx, enc, batch))
}
