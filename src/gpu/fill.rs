//! Fill kernel: writes one u32 pattern over a buffer of any size, split into bindings and grids the device
//! accepts. Used to clear buffers and to poison outputs before a kernel under test.

use super::launch::{self, Bind, Groups};
use super::layout::{gpu_twin, TwinLayout};
use super::pipeline::Binding;
use super::split::{binding_chunks, workgroup_grid};
use super::{GpuBuffer, GpuContext, WorkLimits};
use crate::Result;

const WORKGROUP: u32 = 64;

/// fill.wgsl's `Params`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    len: u32,
    value: u32,
    _pad0: u32,
    _pad1: u32,
}

/// The Rust twins of fill.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<TwinLayout> {
    vec![gpu_twin!(Params, "gpu/fill.wgsl", "Params", [len, value, _pad0, _pad1])]
}

/// Fills every element of `buf` (any 4-byte Pod type) with the bit pattern `value`, within the device's limits.
pub fn fill_u32<T: bytemuck::Pod>(ctx: &GpuContext, buf: &GpuBuffer<T>, value: u32) -> Result<()> {
    fill_u32_with_limits(ctx, buf, value, &ctx.work_limits)
}

/// As [`fill_u32`], splitting by `limits` (lower than the device's in tests of the split path). One submission.
pub fn fill_u32_with_limits<T: bytemuck::Pod>(
    ctx: &GpuContext,
    buf: &GpuBuffer<T>,
    value: u32,
    limits: &WorkLimits,
) -> Result<()> {
    let words = buf.bytes() as usize / 4;
    let kernel = ctx.pipelines.kernel(
        &ctx.device,
        "gpu/fill",
        super::shaders::FILL,
        "main",
        &[Binding::StorageReadWrite, Binding::Uniform],
    );
    let mut enc = launch::encoder(ctx, "fill");
    for chunk in binding_chunks(words, 4, limits) {
        let n = chunk.len() as u32;
        let target = Bind::range(&buf.buffer, chunk.start as u64 * 4, n as u64 * 4);
        let params = Params { len: n, value, _pad0: 0, _pad1: 0 };
        // The grid is split by `limits`, not the device's, so the split path is testable.
        let (gx, gy) = workgroup_grid(n.div_ceil(WORKGROUP), limits);
        launch::record(ctx, &mut enc, &kernel, "fill", &[target], &params, Groups::Xy(gx, gy))?;
    }
    launch::submit(ctx, "fill", enc)
}
