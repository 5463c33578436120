//! The 4-rotation test-time ensemble launchers (src/nets/rotate.wgsl), SurfEmb's `infer_cnn` on the device:
//! [`record_rotate_inputs`] turns B normalised crops into the 4B rotated crops the query net runs on (crop b's
//! rotation k at index 4b + k), and [`record_rotation_average`] rotates the 4B head outputs back and averages each
//! group of four (mask logits and queries alike, as SurfEmb does). The f64 references are
//! [`super::cpu::rotate_inputs`] and [`super::cpu::rotation_average`]. Crops are split into groups whose ranges fit
//! one storage binding each.

use super::weights::HEAD_CHANNELS;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::layout::{gpu_twin, TwinLayout};
use crate::gpu::pipeline::Binding;
use crate::gpu::split::workgroup_grid;
use crate::gpu::{GpuContext, WorkLimits};
use crate::{Error, Result};

/// rotate.wgsl's `Params`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    n_crops: u32,
    channels: u32,
    _pad: u32,
}

/// The Rust twins of rotate.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<TwinLayout> {
    vec![gpu_twin!(Params, "nets/rotate.wgsl", "Params", [n, n_crops, channels, _pad])]
}

/// Crops `start..start + n` of `per` bytes each in `b`, as one binding.
fn crops(b: &wgpu::Buffer, per: u64, start: usize, n: usize) -> Bind<'_> {
    Bind::range(b, per * start as u64, per * n as u64)
}

/// Dispatches `entry` over crops `0..n_crops`, in groups whose input (`x_crop_bytes` per crop) and output
/// (`y_crop_bytes` per crop) ranges each fit one binding of `limits`; a group's bindings start at its first crop.
#[allow(clippy::too_many_arguments)]
fn record_split(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    (entry, name): (&str, &'static str),
    (x, x_crop_bytes): (&wgpu::Buffer, u64),
    (y, y_crop_bytes): (&wgpu::Buffer, u64),
    p: Params,
    threads_per_crop: u64,
    n_crops: usize,
    limits: &WorkLimits,
) -> Result<()> {
    if x_crop_bytes == 0 || y_crop_bytes == 0 {
        return Err(Error::invalid("rotation ensemble", "empty crop"));
    }
    let per = x_crop_bytes.max(y_crop_bytes);
    let by_index = u32::MAX as u64 / threads_per_crop.max(1);
    let group = (limits.max_binding_bytes / per).min(by_index) as usize;
    if group == 0 {
        return Err(Error::gpu(
            "rotation ensemble",
            format!("one crop needs a {per}-byte binding, above the {}-byte limit", limits.max_binding_bytes),
        ));
    }
    let align = limits.binding_offset_alignment.max(1) as u64;
    if group < n_crops && (x_crop_bytes % align != 0 || y_crop_bytes % align != 0) {
        return Err(Error::gpu(
            "rotation ensemble",
            format!("{n_crops} crops need splitting, but a crop's {x_crop_bytes}/{y_crop_bytes} bytes are not multiples of the {align}-byte binding alignment"),
        ));
    }
    let k = ctx.pipelines.kernel(
        &ctx.device,
        name,
        crate::gpu::shaders::NETS_ROTATE,
        entry,
        &[Binding::StorageRead, Binding::StorageReadWrite, Binding::Uniform],
    );
    for start in (0..n_crops).step_by(group) {
        let n = group.min(n_crops - start);
        let bufs = [crops(x, x_crop_bytes, start, n), crops(y, y_crop_bytes, start, n)];
        let params = Params { n_crops: n as u32, ..p };
        // The grid is split by `limits`, not the device's, so the split path is testable.
        let (gx, gy) = workgroup_grid((threads_per_crop * n as u64).div_ceil(64) as u32, limits);
        launch::record(ctx, enc, &k, name, &bufs, &params, Groups::Xy(gx, gy))?;
    }
    Ok(())
}

/// Records the rotation of `n_crops` CHW crops (`channels` × `n` × `n` each) in `x` into `4·n_crops` crops in `y`
/// (crop b's rotation k by k·90° as SurfEmb's `rotate_batch` makes it, at index 4b + k), split by `limits`
/// (`ctx.work_limits`, or lower ones in tests of the split path).
#[allow(clippy::too_many_arguments)]
pub fn record_rotate_inputs(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    channels: usize,
    n: usize,
    n_crops: usize,
    limits: &WorkLimits,
) -> Result<()> {
    let p = Params { n: n as u32, n_crops: 0, channels: channels as u32, _pad: 0 };
    let crop = (channels * n * n) as u64;
    let names = ("rotate_inputs", "nets/rotate.inputs");
    record_split(ctx, enc, names, (x, 4 * crop), (y, 16 * crop), p, 4 * crop, n_crops, limits)
}

/// Records the average of `4·n_crops` head outputs in `x` (13·n² each: mask plane, then n²×12 queries), each
/// rotated back (`rotate_batch_back`), into `n_crops` head outputs in `y`, split by `limits`.
pub fn record_rotation_average(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    n: usize,
    n_crops: usize,
    limits: &WorkLimits,
) -> Result<()> {
    let p = Params { n: n as u32, n_crops: 0, channels: HEAD_CHANNELS as u32, _pad: 0 };
    let head = (HEAD_CHANNELS * n * n) as u64;
    let names = ("average", "nets/rotate.average");
    record_split(ctx, enc, names, (x, 16 * head), (y, 4 * head), p, head, n_crops, limits)
}
