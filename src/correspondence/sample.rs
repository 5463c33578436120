//! GPU sampling of 4-point correspondence sets (shaders/correspondence/sample.wgsl): per item the CDF over cells
//! of Σ_j W(u, j)^α, then per draw d = 4h + k a cell (uniform u32_at(2d)) and a surface sample within it from
//! W(u, ·)^α (uniform u32_at(2d + 1)) of the item's `CounterRng` stream, which [`super::cpu::sample_cpu`] replays.

use super::GpuBatch;
use crate::gpu::launch::dispatch;
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::{Error, Result};

fn bindings() -> [Binding; 7] {
    use Binding::*;
    [StorageRead, StorageRead, StorageRead, StorageRead, StorageReadWrite, StorageReadWrite, Uniform]
}

/// Writes `batch.cdf` and `batch.draws` (needs `batch.logz`).
pub fn sample_gpu(ctx: &GpuContext, batch: &GpuBatch) -> Result<()> {
    let src = crate::gpu::shaders::CORRESPONDENCE_SAMPLE;
    let cdf_k = ctx.pipelines.kernel(&ctx.device, "correspondence/sample cell_cdf", src, "cell_cdf", &bindings());
    let draw_k = ctx.pipelines.kernel(&ctx.device, "correspondence/sample draw", src, "draw", &bindings());
    let b = &batch;
    let bufs = [&b.items.buffer, &b.cells.buffer, &b.keys.buffer, &b.logz.buffer, &b.cdf.buffer, &b.draws.buffer];
    let lim = ctx.work_limits.max_workgroups_per_dim;
    let gx = (4 * batch.max_hyp).div_ceil(64).max(1) as u32;
    let gy = batch.len() as u32;
    if gx > lim || gy > lim {
        return Err(Error::invalid("sampling batch", format!("{gx}×{gy} workgroups exceed {lim} per dimension")));
    }
    let params = [batch.len() as u32, gx, 0, 0];
    dispatch(ctx, &cdf_k, "correspondence cell cdf", &bufs, bytemuck::cast_slice(&params), (gy, 1))?;
    if batch.max_hyp == 0 {
        return Ok(());
    }
    dispatch(ctx, &draw_k, "correspondence draw", &bufs, bytemuck::cast_slice(&params), (gx, gy))
}

/// Draws `first..first + n` of the stream with key `key` from shaders/common/rng.wgsl: (u32, uniform f32) per
/// draw. Tests hold them against `CounterRng::u32_at` and `next_f32`.
pub fn rng_check_gpu(ctx: &GpuContext, key: [u32; 4], first: u32, n: usize) -> Result<(Vec<u32>, Vec<f32>)> {
    use crate::gpu::GpuBuffer;
    let src = crate::gpu::shaders::COMMON_RNG_CHECK;
    let k = ctx.pipelines.kernel(
        &ctx.device,
        "common/rng_check",
        src,
        "main",
        &[Binding::StorageReadWrite, Binding::StorageReadWrite, Binding::Uniform],
    );
    let out_u = GpuBuffer::filled(ctx, "rng check u32", n, 0xdead_beefu32)?;
    let out_f = GpuBuffer::filled(ctx, "rng check f32", n, f32::NAN)?;
    let (gx, gy) = crate::gpu::split::workgroup_grid((n as u32).div_ceil(64), &ctx.work_limits);
    let params = [key[0], key[1], key[2], key[3], first, n as u32, gx, 0];
    dispatch(ctx, &k, "rng check", &[&out_u.buffer, &out_f.buffer], bytemuck::cast_slice(&params), (gx, gy))?;
    Ok((out_u.read(ctx)?, out_f.read(ctx)?))
}
