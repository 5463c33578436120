//! The one way a compute kernel is launched. [`record`] binds buffers at bindings 0..n−1 and a typed uniform block
//! at binding n, checks the grid against the device's limits and records the dispatch into the caller's encoder;
//! [`dispatch`] is `record` plus one submission. Stages that chain kernels record them all into one encoder and
//! submit once ([`GpuContext::submit`] counts it).

use super::pipeline::Kernel;
use super::split::workgroup_grid;
use super::GpuContext;
use crate::{Error, Result};

/// A buffer bound to one binding: all of it, or a byte range (offset aligned to the device's
/// `min_storage_buffer_offset_alignment`).
#[derive(Clone, Copy)]
pub struct Bind<'a> {
    buffer: &'a wgpu::Buffer,
    range: Option<(u64, u64)>,
}

impl<'a> Bind<'a> {
    /// The whole buffer.
    pub fn whole(buffer: &'a wgpu::Buffer) -> Self {
        Bind { buffer, range: None }
    }

    /// `size_bytes` from `offset_bytes` on.
    pub fn range(buffer: &'a wgpu::Buffer, offset_bytes: u64, size_bytes: u64) -> Self {
        Bind { buffer, range: Some((offset_bytes, size_bytes)) }
    }

    fn resource(&self) -> wgpu::BindingResource<'a> {
        match self.range {
            None => self.buffer.as_entire_binding(),
            Some((offset, size)) => wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: self.buffer,
                offset,
                size: std::num::NonZeroU64::new(size),
            }),
        }
    }
}

impl<'a> From<&'a wgpu::Buffer> for Bind<'a> {
    fn from(buffer: &'a wgpu::Buffer) -> Self {
        Bind::whole(buffer)
    }
}

/// The workgroups of one dispatch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Groups {
    /// An (x, y) grid the kernel indexes directly; each dimension must be within the device's limit.
    Xy(u32, u32),
    /// `n` workgroups laid out by [`workgroup_grid`] (kernels linearise `wg.y * num_workgroups.x + wg.x` and skip
    /// indices ≥ n).
    Linear(u32),
    /// An (x, y, z) grid the kernel indexes directly (the convolutions put images or column tiles on z); each
    /// dimension must be within the device's limit.
    Xyz(u32, u32, u32),
}

impl Groups {
    /// The (x, y, z) grid to dispatch, or an error naming `op` when it exceeds `max_per_dim`.
    pub fn grid(self, op: &str, limits: &super::WorkLimits) -> Result<(u32, u32, u32)> {
        let lim = limits.max_workgroups_per_dim;
        match self {
            Groups::Linear(n) => {
                let (x, y) = workgroup_grid(n, limits);
                Ok((x, y, 1))
            }
            Groups::Xy(x, y) => {
                if x > lim || y > lim {
                    return Err(Error::invalid(op, format!("{x}×{y} workgroups exceed {lim} per dimension")));
                }
                Ok((x, y, 1))
            }
            Groups::Xyz(x, y, z) => {
                if x > lim || y > lim || z > lim {
                    return Err(Error::invalid(op, format!("{x}×{y}×{z} workgroups exceed {lim} per dimension")));
                }
                Ok((x, y, z))
            }
        }
    }
}

/// Records `kernel` over `groups` into `encoder`, with `buffers` at bindings 0..n−1 and `params` (a
/// `#[repr(C)]` Pod struct, the Rust twin of the kernel's uniform struct, a multiple of 16 bytes) at binding n.
/// Validation errors of the bind group come back as `Error::Gpu` naming `op`; an empty grid records nothing.
pub fn record<P: bytemuck::Pod>(
    ctx: &GpuContext,
    encoder: &mut wgpu::CommandEncoder,
    kernel: &Kernel,
    op: &str,
    buffers: &[Bind],
    params: &P,
    groups: Groups,
) -> Result<()> {
    let bytes = bytemuck::bytes_of(params);
    if bytes.is_empty() || bytes.len() % 16 != 0 {
        return Err(Error::invalid(
            op,
            format!("uniform block of {} bytes: must be a positive multiple of 16", bytes.len()),
        ));
    }
    let (gx, gy, gz) = groups.grid(op, &ctx.work_limits)?;
    if gx == 0 || gy == 0 || gz == 0 {
        return Ok(());
    }
    let bind = ctx.checked(op, || {
        let ub = ctx.buffer_init(&format!("{op} params"), bytes, wgpu::BufferUsages::UNIFORM);
        let mut entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.resource() })
            .collect();
        entries.push(wgpu::BindGroupEntry { binding: buffers.len() as u32, resource: ub.as_entire_binding() });
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(op),
            layout: &kernel.layout,
            entries: &entries,
        })
    })?;
    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(op), timestamp_writes: None });
    pass.set_pipeline(&kernel.pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, gz);
    Ok(())
}

/// A new command encoder labelled `op`.
pub fn encoder(ctx: &GpuContext, op: &str) -> wgpu::CommandEncoder {
    ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(op) })
}

/// Finishes `encoder` and submits it once; errors name `op`.
pub fn submit(ctx: &GpuContext, op: &str, encoder: wgpu::CommandEncoder) -> Result<()> {
    ctx.checked(op, || ctx.submit([encoder.finish()]))
}

/// A new encoder, `record_into` it, one submission: the single-stage form of every `record_*` stage function.
pub fn submit_recorded(
    ctx: &GpuContext,
    op: &str,
    record_into: impl FnOnce(&mut wgpu::CommandEncoder) -> Result<()>,
) -> Result<()> {
    let mut enc = encoder(ctx, op);
    record_into(&mut enc)?;
    submit(ctx, op, enc)
}

/// [`record`] plus one submission.
pub fn dispatch<P: bytemuck::Pod>(
    ctx: &GpuContext,
    kernel: &Kernel,
    op: &str,
    buffers: &[Bind],
    params: &P,
    groups: Groups,
) -> Result<()> {
    let mut enc = encoder(ctx, op);
    record(ctx, &mut enc, kernel, op, buffers, params, groups)?;
    submit(ctx, op, enc)
}
