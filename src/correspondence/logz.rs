//! log Z_u = log Σ_j exp(q̄_u·k_j) and log A_u = log Σ_j exp(α q̄_u·k_j) per cell over all m keys, on the GPU
//! (shaders/correspondence/logz.wgsl): 64 cells per workgroup, keys streamed through workgroup memory 64 at a time,
//! an online (running-max) log-sum-exp per invocation. Work O(n·m·12), memory O(n + m).

use super::GpuBatch;
use crate::gpu::launch::dispatch;
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::{Error, Result};

/// Writes `batch.logz` for every item.
pub fn logz_gpu(ctx: &GpuContext, batch: &GpuBatch) -> Result<()> {
    let kernel = ctx.pipelines.kernel(
        &ctx.device,
        "correspondence/logz",
        crate::gpu::shaders::CORRESPONDENCE_LOGZ,
        "main",
        &[
            Binding::StorageRead,
            Binding::StorageRead,
            Binding::StorageRead,
            Binding::StorageReadWrite,
            Binding::Uniform,
        ],
    );
    let gx = batch.max_cells.div_ceil(64) as u32;
    let gy = batch.len() as u32;
    let lim = ctx.work_limits.max_workgroups_per_dim;
    if gx > lim || gy > lim {
        return Err(Error::invalid("log Z batch", format!("{gx}×{gy} workgroups exceed {lim} per dimension")));
    }
    dispatch(
        ctx,
        &kernel,
        "correspondence log Z",
        &[&batch.items.buffer, &batch.cells.buffer, &batch.keys.buffer, &batch.logz.buffer],
        bytemuck::cast_slice(&[batch.len() as u32, 0, 0, 0]),
        (gx, gy),
    )
}
