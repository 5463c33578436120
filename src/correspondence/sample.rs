//! GPU sampling of 4-point correspondence sets (sample.wgsl): per item the CDF over cells of Σ_j W(u, j)^α, then
//! per draw d = 4h + k a cell (uniform u32_at(2d)) and a surface sample within it from W(u, ·)^α (uniform
//! u32_at(2d + 1)) of the item's `CounterRng` stream, which [`super::cpu::sample_cpu`] replays.

use super::batch::BatchParams;
use super::GpuBatch;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::Result;

/// Draws one workgroup of `draw` makes (64 invocations × 4; `DRAWS_PER_INVOCATION` in sample.wgsl).
pub const DRAWS_PER_GROUP: usize = 256;

fn bindings() -> [Binding; 7] {
    use Binding::*;
    [StorageRead, StorageRead, StorageRead, StorageRead, StorageReadWrite, StorageReadWrite, Uniform]
}

/// Records the kernels that write `batch.cdf` and `batch.draws` (after `batch.logz`) into `encoder`.
pub fn record_sample(ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, batch: &GpuBatch) -> Result<()> {
    let src = crate::gpu::shaders::CORRESPONDENCE_SAMPLE;
    let cdf_k = ctx.pipelines.kernel(&ctx.device, "correspondence/sample cell_cdf", src, "cell_cdf", &bindings());
    let draw_k = ctx.pipelines.kernel(&ctx.device, "correspondence/sample draw", src, "draw", &bindings());
    let b = &batch;
    let bufs = [
        Bind::whole(&b.items.buffer),
        Bind::whole(&b.cells.buffer),
        Bind::whole(&b.keys),
        Bind::whole(&b.logz.buffer),
        Bind::whole(&b.cdf.buffer),
        Bind::whole(&b.draws.buffer),
    ];
    let gx = (4 * batch.max_hyp).div_ceil(DRAWS_PER_GROUP).max(1) as u32;
    let gy = batch.len() as u32;
    let params = BatchParams::new(batch.len(), gx);
    launch::record(ctx, encoder, &cdf_k, "correspondence cell cdf", &bufs, &params, Groups::Xy(gy, 1))?;
    if batch.max_hyp == 0 {
        return Ok(());
    }
    launch::record(ctx, encoder, &draw_k, "correspondence draw", &bufs, &params, Groups::Xy(gx, gy))
}

/// Writes `batch.cdf` and `batch.draws` (needs `batch.logz`; one submission).
pub fn sample_gpu(ctx: &GpuContext, batch: &GpuBatch) -> Result<()> {
    launch::submit_recorded(ctx, "correspondence sampling", |enc| record_sample(ctx, enc, batch))
}

/// The uniform of src/rng_check.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct RngCheckParams {
    pub(crate) key: [u32; 4],
    pub(crate) first: u32,
    pub(crate) n: u32,
    pub(crate) groups_x: u32,
    pub(crate) _pad: u32,
}

/// Draws `first..first + n` of the stream with key `key` from src/rng.wgsl: (u32, uniform f32) per
/// draw. Tests hold them against `CounterRng::u32_at` and `next_f32`.
pub fn rng_check_gpu(ctx: &GpuContext, key: [u32; 4], first: u32, n: usize) -> Result<(Vec<u32>, Vec<f32>)> {
    use crate::gpu::GpuBuffer;
    let src = crate::gpu::shaders::RNG_CHECK;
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
    let params = RngCheckParams { key, first, n: n as u32, groups_x: gx, _pad: 0 };
    let bufs = [Bind::whole(&out_u.buffer), Bind::whole(&out_f.buffer)];
    launch::dispatch(ctx, &k, "rng check", &bufs, &params, Groups::Xy(gx, gy))?;
    Ok((out_u.read(ctx)?, out_f.read(ctx)?))
}
