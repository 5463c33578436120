//! The 4-rotation test-time ensemble launchers (shaders/nets/rotate.wgsl), SurfEmb's `infer_cnn` on the device:
//! [`record_rotate_inputs`] turns B normalised crops into the 4B rotated crops the query net runs on (crop b's
//! rotation k at index 4b + k), and [`record_rotation_average`] rotates the 4B head outputs back and averages each
//! group of four (mask logits and queries alike, as SurfEmb does). The f64 references are
//! [`super::cpu::rotate_inputs`] and [`super::cpu::rotation_average`].

use crate::gpu::pipeline::Binding;
use crate::gpu::split::workgroup_grid;
use crate::gpu::GpuContext;
use crate::{Error, Result};
use wgpu::util::DeviceExt;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    n_crops: u32,
    channels: u32,
    _pad: u32,
}

fn record(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    entry: &str,
    name: &'static str,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    p: Params,
    total: usize,
) -> Result<()> {
    let total = u32::try_from(total).map_err(|_| {
        Error::invalid("rotation ensemble", format!("{total} elements exceed a u32 index; split the batch"))
    })?;
    let k = ctx.pipelines.kernel(
        &ctx.device,
        name,
        crate::gpu::shaders::NETS_ROTATE,
        entry,
        &[Binding::StorageRead, Binding::StorageReadWrite, Binding::Uniform],
    );
    let params = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("rotate params"),
        contents: bytemuck::bytes_of(&p),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("rotate bind"),
        layout: &k.layout,
        entries: &[
            wgpu::BindGroupEntry { binding: 0, resource: x.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 1, resource: y.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 2, resource: params.as_entire_binding() },
        ],
    });
    let (gx, gy) = workgroup_grid(total.div_ceil(64), &ctx.work_limits);
    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(name), timestamp_writes: None });
    pass.set_pipeline(&k.pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    Ok(())
}

/// Records the rotation of `n_crops` CHW crops (`channels` × `n` × `n` each) in `x` into `4·n_crops` crops in `y`
/// (crop b's rotation k by k·90° as SurfEmb's `rotate_batch` makes it, at index 4b + k).
pub fn record_rotate_inputs(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    channels: usize,
    n: usize,
    n_crops: usize,
) -> Result<()> {
    let p = Params { n: n as u32, n_crops: n_crops as u32, channels: channels as u32, _pad: 0 };
    record(ctx, enc, "rotate_inputs", "nets/rotate.inputs", x, y, p, 4 * n_crops * channels * n * n)
}

/// Records the average of `4·n_crops` head outputs in `x` (13·n² each: mask plane, then n²×12 queries), each
/// rotated back (`rotate_batch_back`), into `n_crops` head outputs in `y`.
pub fn record_rotation_average(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    n: usize,
    n_crops: usize,
) -> Result<()> {
    let p = Params { n: n as u32, n_crops: n_crops as u32, channels: 13, _pad: 0 };
    record(ctx, enc, "average", "nets/rotate.average", x, y, p, n_crops * 13 * n * n)
}
