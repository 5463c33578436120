//! Typed storage buffers: separate upload (write_buffer), work (the storage buffer) and download (a MAP_READ
//! staging buffer per readback). Every buffer carries a label.

use super::GpuContext;
use crate::{Error, Result};
use std::marker::PhantomData;

/// A storage buffer of `len` elements of `T`.
pub struct GpuBuffer<T: bytemuck::Pod> {
    /// The wgpu buffer (STORAGE | COPY_SRC | COPY_DST).
    pub buffer: wgpu::Buffer,
    len: usize,
    label: String,
    _t: PhantomData<T>,
}

const USAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

impl<T: bytemuck::Pod> GpuBuffer<T> {
    fn check_size(ctx: &GpuContext, label: &str, len: usize) -> Result<u64> {
        let bytes = (len as u64).saturating_mul(std::mem::size_of::<T>() as u64);
        let max = ctx.device.limits().max_buffer_size;
        if bytes > max {
            return Err(Error::gpu(
                format!("allocate {label}"),
                format!("{bytes} bytes exceed the device's max_buffer_size {max}; split the work"),
            ));
        }
        Ok(bytes.max(4))
    }

    /// A buffer holding `data`.
    pub fn from_slice(ctx: &GpuContext, label: &str, data: &[T]) -> Result<Self> {
        Self::check_size(ctx, label, data.len())?;
        let contents: &[u8] = if data.is_empty() { &[0u8; 4] } else { bytemuck::cast_slice(data) };
        let buffer = ctx.buffer_init(label, contents, USAGE);
        Ok(GpuBuffer { buffer, len: data.len(), label: label.to_string(), _t: PhantomData })
    }

    /// A buffer of `len` copies of `value` (use NaN-like patterns to poison outputs).
    pub fn filled(ctx: &GpuContext, label: &str, len: usize, value: T) -> Result<Self> {
        Self::from_slice(ctx, label, &vec![value; len])
    }

    /// An uninitialised (zeroed by wgpu) buffer of `len` elements.
    pub fn zeroed(ctx: &GpuContext, label: &str, len: usize) -> Result<Self> {
        let size = Self::check_size(ctx, label, len)?;
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: USAGE,
            mapped_at_creation: false,
        });
        Ok(GpuBuffer { buffer, len, label: label.to_string(), _t: PhantomData })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when it holds no elements.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Size in bytes.
    pub fn bytes(&self) -> u64 {
        (self.len * std::mem::size_of::<T>()) as u64
    }

    /// The label it was created with.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Overwrites the elements from `offset` on with `data`.
    pub fn write(&self, ctx: &GpuContext, offset: usize, data: &[T]) -> Result<()> {
        if offset + data.len() > self.len {
            return Err(Error::shape(format!("write into {}", self.label), &[self.len], &[offset + data.len()]));
        }
        ctx.write_buffer(&self.buffer, (offset * std::mem::size_of::<T>()) as u64, bytemuck::cast_slice(data));
        Ok(())
    }

    /// Reads the whole buffer back (waits for the queue).
    pub fn read(&self, ctx: &GpuContext) -> Result<Vec<T>> {
        read_buffer(ctx, &self.buffer, 0, self.bytes(), &self.label)
    }
}

/// Copies `bytes` from `src` at `offset` into a staging buffer and maps it.
pub fn read_buffer<T: bytemuck::Pod>(
    ctx: &GpuContext,
    src: &wgpu::Buffer,
    offset: u64,
    bytes: u64,
    label: &str,
) -> Result<Vec<T>> {
    if bytes == 0 {
        return Ok(Vec::new());
    }
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(&format!("{label} (download)")),
        size: bytes,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut enc = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(&format!("{label} readback")) });
    enc.copy_buffer_to_buffer(src, offset, &staging, 0, bytes);
    ctx.submit([enc.finish()]);
    map_read(ctx, &staging, label)
}

/// Maps a MAP_READ buffer and copies it out.
pub fn map_read<T: bytemuck::Pod>(ctx: &GpuContext, staging: &wgpu::Buffer, label: &str) -> Result<Vec<T>> {
    let slice = staging.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait()?;
    rx.recv()
        .map_err(|e| Error::gpu(format!("map {label}"), e.to_string()))?
        .map_err(|e| Error::gpu(format!("map {label}"), e.to_string()))?;
    let out = {
        let view = slice.get_mapped_range().map_err(|e| Error::gpu(format!("map {label}"), e.to_string()))?;
        bytemuck::pod_collect_to_vec(&view)
    };
    ctx.count_readback(staging.size());
    staging.unmap();
    Ok(out)
}

/// Byte ranges `(offset, bytes)` of one buffer, read in one submission and one map (each a multiple of 4 bytes).
pub fn read_ranges(ctx: &GpuContext, src: &wgpu::Buffer, ranges: &[(u64, u64)], label: &str) -> Result<Vec<Vec<u8>>> {
    for &(off, bytes) in ranges {
        if off % wgpu::COPY_BUFFER_ALIGNMENT != 0 {
            return Err(Error::invalid(format!("read {label}"), format!("{bytes} B at {off}: not multiples of 4")));
        }
        if off.checked_add(bytes).is_none_or(|end| end > src.size()) {
            return Err(Error::invalid(format!("read {label}"), format!("{bytes} B at {off} past {} B", src.size())));
        }
    }
    if ranges.iter().all(|&(_, bytes)| bytes == 0) {
        return Ok(ranges.iter().map(|_| Vec::new()).collect());
    }
    let encoder = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
    let copies: Vec<(&wgpu::Buffer, u64, u64)> = ranges.iter().map(|&(off, bytes)| (src, off, bytes)).collect();
    stage_and_map(ctx, encoder, &copies, label)
}

/// Finishes `encoder` with copies of every `(buffer, bytes)` in `sources` into one staging buffer, submits it
/// once and maps it once: one round trip for all of a batch's results. Returns each source's bytes.
pub fn read_buffers(
    ctx: &GpuContext,
    encoder: wgpu::CommandEncoder,
    sources: &[(&wgpu::Buffer, u64)],
    label: &str,
) -> Result<Vec<Vec<u8>>> {
    let copies: Vec<(&wgpu::Buffer, u64, u64)> = sources.iter().map(|&(b, bytes)| (b, 0, bytes)).collect();
    stage_and_map(ctx, encoder, &copies, label)
}

/// `encoder` plus a copy of every `(buffer, offset, bytes)` into one staging buffer, one submission, one map;
/// each copy's bytes in order. The one readback path of [`read_ranges`] and [`read_buffers`].
fn stage_and_map(
    ctx: &GpuContext,
    mut encoder: wgpu::CommandEncoder,
    copies: &[(&wgpu::Buffer, u64, u64)],
    label: &str,
) -> Result<Vec<Vec<u8>>> {
    let mut offsets = Vec::with_capacity(copies.len());
    let mut total = 0u64;
    for &(_, _, bytes) in copies {
        if bytes % wgpu::COPY_BUFFER_ALIGNMENT != 0 {
            return Err(Error::invalid(format!("read {label}"), format!("{bytes} B is not a multiple of 4")));
        }
        offsets.push(total);
        total += bytes;
    }
    if total == 0 {
        ctx.checked(label, || ctx.submit([encoder.finish()]))?;
        return Ok(copies.iter().map(|_| Vec::new()).collect());
    }
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(&format!("{label} (download)")),
        size: total,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    for (&(src, src_off, bytes), &off) in copies.iter().zip(&offsets) {
        if bytes > 0 {
            encoder.copy_buffer_to_buffer(src, src_off, &staging, off, bytes);
        }
    }
    ctx.checked(label, || ctx.submit([encoder.finish()]))?;
    let all: Vec<u8> = map_read(ctx, &staging, label)?;
    Ok(copies.iter().zip(&offsets).map(|(&(_, _, b), &o)| all[o as usize..(o + b) as usize].to_vec()).collect())
}
