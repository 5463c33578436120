//! Depth-only batched renders (what VSD needs): many poses of one mesh with one K and image size → one
//! camera-depth image per pose (mm, 0 = background), row-major `width × height`. Each pose is drawn alone into
//! its own layer of one R32Float texture array, all passes in one command encoder, and only depth (4 B/px) is
//! read back, in one copy and one map per submission. A batch is split into several submissions when the texture
//! array or the readback buffer would pass the device's limits (`max_texture_array_layers`, `max_buffer_size`) or
//! [`DEPTH_BATCH_BYTES_BUDGET`]. Same vertex stage, near/far planes and depth interpolant as
//! [`Renderer::render`] with the pose as its only item, so the depth is the same (the tests demand bit equality).
//! Dispatches `fs_depth` of src/render/mesh.wgsl.

use super::common::{check_render_dims, clip_planes_mm, mesh_pipeline, CameraUniform, ObjectUniform};
use super::common::{DepthPipeline, GpuMesh, Renderer};
use crate::gpu::GpuContext;
use crate::{Error, Intrinsics, Pose, Result};

/// Most bytes one submission's depth texture array (and its readback buffer, the same size) may take: keeps
/// the batch's memory bounded on large images (1920×1080: 16 poses per submission; 640×480: 109).
pub const DEPTH_BATCH_BYTES_BUDGET: u64 = 128 << 20;

/// What the readback buffer holds before the copy (a NaN), so a layer that was not copied cannot pass for depth.
const POISON_BITS: u32 = 0x7fc0_dead;

impl DepthPipeline {
    fn new(ctx: &GpuContext) -> Result<Self> {
        let device = &ctx.device;
        let align = device.limits().min_uniform_buffer_offset_alignment as u64;
        let camera_stride = (std::mem::size_of::<CameraUniform>() as u64).div_ceil(align) * align;
        ctx.checked("build depth batch pipeline", || {
            let target = wgpu::ColorTargetState {
                format: wgpu::TextureFormat::R32Float,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            };
            let (pipeline, layout) = mesh_pipeline(device, "render depth batch", true, "fs_depth", &[Some(target)]);
            DepthPipeline { pipeline, layout, camera_stride }
        })
    }
}

/// Bytes of one depth row in the readback buffer (padded to wgpu's copy alignment).
fn padded_row_bytes(width: u32) -> u32 {
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    (width * 4).div_ceil(align) * align
}

/// How many poses of a `width × height` depth batch fit in one submission under `limits`, `cap` and
/// [`DEPTH_BATCH_BYTES_BUDGET`] (at least 1 when one layer fits the buffer limit at all, else 0).
pub fn depth_poses_per_submission(limits: &wgpu::Limits, width: u32, height: u32, cap: usize) -> usize {
    let layer_bytes = padded_row_bytes(width) as u64 * height as u64;
    if layer_bytes == 0 || layer_bytes > limits.max_buffer_size {
        return 0;
    }
    let by_buffer = limits.max_buffer_size / layer_bytes;
    let by_budget = (DEPTH_BATCH_BYTES_BUDGET / layer_bytes).max(1);
    let by_layers = limits.max_texture_array_layers as u64;
    by_buffer.min(by_budget).min(by_layers).min(cap as u64) as usize
}

/// Bytes a depth batch of `n_poses` poses at `width × height` takes at its peak with `per_submission` poses per
/// submission, None when that overflows u64: every output image (4 B/px each, on the host), the z-buffer (4 B/px),
/// and per pose of one submission its texture layer (4 B/px) and three padded rows per row (download buffer, its
/// mapped host copy, the poison fill).
pub fn depth_batch_bytes(width: u32, height: u32, n_poses: usize, per_submission: usize) -> Option<u64> {
    let px = (width as u64).checked_mul(height as u64)?;
    let fixed = px.checked_mul(4)?.checked_mul((n_poses as u64).checked_add(1)?)?;
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT as u64;
    let padded_rows = (width as u64 * 4).div_ceil(align) * align * height as u64;
    let per_pose = px.checked_mul(4)?.checked_add(padded_rows.checked_mul(3)?)?;
    fixed.checked_add(per_pose.checked_mul(per_submission.max(1) as u64)?)
}

/// Most poses per submission that keep [`depth_batch_bytes`] within `budget` (0 when not even one fits).
fn poses_within_budget(budget: u64, width: u32, height: u32, n_poses: usize) -> usize {
    let (Some(one), Some(two)) =
        (depth_batch_bytes(width, height, n_poses, 1), depth_batch_bytes(width, height, n_poses, 2))
    else {
        return 0;
    };
    match budget.checked_sub(one) {
        None => 0,
        Some(room) => (1 + room / (two - one).max(1)).min(usize::MAX as u64) as usize,
    }
}

impl Renderer {
    /// Camera depth (mm, 0 = background) of `mesh` alone at each of `poses`, with intrinsics `k` at
    /// `width × height`, in pose order; as many poses per submission as the device allows. A pose whose model
    /// centre is not in front of the camera gives an all-zero image (it is not drawn; the toolkit's renderer clips
    /// it), where [`Renderer::render`] would refuse it. Errors: a size of 0 or above the device's texture limit, a
    /// batch needing more than the memory budget ([`depth_batch_bytes`], checked before anything is allocated), a
    /// pose that is not a rotation and a translation, an invalid K, an out-of-memory error of the device.
    pub fn render_depth_batch(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        poses: &[Pose],
        k: &Intrinsics,
        width: u32,
        height: u32,
    ) -> Result<Vec<Vec<f32>>> {
        self.render_depth_batch_chunked(ctx, mesh, poses, k, width, height, usize::MAX)
    }

    /// [`Renderer::render_depth_batch`] with intrinsics per pose (`ks[i]` for `poses[i]`): the crops of many
    /// detections of one object in one batch (each layer has its own camera uniform already).
    pub fn render_depth_batch_per_pose(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        poses: &[Pose],
        ks: &[Intrinsics],
        width: u32,
        height: u32,
    ) -> Result<Vec<Vec<f32>>> {
        if ks.len() != poses.len() {
            return Err(Error::shape("depth batch intrinsics (one per pose)", &[poses.len()], &[ks.len()]));
        }
        self.depth_batch(ctx, mesh, poses, ks, width, height, usize::MAX)
    }

    /// [`Renderer::render_depth_batch`] with at most `max_poses_per_submission` poses (≥ 1) per submission (the
    /// device's limits may lower it further): bounds memory, and lets tests split small batches.
    #[allow(clippy::too_many_arguments)]
    pub fn render_depth_batch_chunked(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        poses: &[Pose],
        k: &Intrinsics,
        width: u32,
        height: u32,
        max_poses_per_submission: usize,
    ) -> Result<Vec<Vec<f32>>> {
        let ks = vec![*k; poses.len()];
        self.depth_batch(ctx, mesh, poses, &ks, width, height, max_poses_per_submission)
    }

    /// The depth batch with one K per pose (`ks.len() == poses.len()`).
    #[allow(clippy::too_many_arguments)]
    fn depth_batch(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        poses: &[Pose],
        ks: &[Intrinsics],
        width: u32,
        height: u32,
        max_poses_per_submission: usize,
    ) -> Result<Vec<Vec<f32>>> {
        for (i, k) in ks.iter().enumerate() {
            k.validate().map_err(|e| e.context(format!("depth batch pose {i} intrinsics")))?;
        }
        let limits = ctx.device.limits();
        let what = check_render_dims(ctx, width, height)?;
        if max_poses_per_submission == 0 {
            return Err(Error::invalid("depth batch", "at most 0 poses per submission"));
        }
        let per_submission = depth_poses_per_submission(&limits, width, height, max_poses_per_submission);
        if per_submission == 0 {
            return Err(Error::invalid(what, "one depth image exceeds the device's buffer limit"));
        }
        // The memory budget, before anything is allocated: the whole batch with one pose per submission must fit,
        // and a submission takes no more poses than the budget leaves room for.
        ctx.check_memory(
            &format!("{what} (depth batch of {} poses)", poses.len()),
            depth_batch_bytes(width, height, poses.len(), 1),
            "4 B/px per pose's output, the z-buffer, and per pose of a submission its layer, download buffer, \
             host copy and poison fill",
        )?;
        let per_submission =
            per_submission.min(poses_within_budget(ctx.memory_budget_bytes, width, height, poses.len()));
        for (i, p) in poses.iter().enumerate() {
            p.validate(crate::geometry::pose::FILE_R_ORTHONORMAL_TOL)
                .map_err(|e| e.context(format!("depth batch pose {i}")))?;
        }
        let n_px = width as usize * height as usize;
        let in_front: Vec<bool> = poses.iter().map(|p| p.transform_vec(&mesh.center_mm).z > 0.0).collect();
        let mut out: Vec<Vec<f32>> = in_front.iter().map(|&f| if f { Vec::new() } else { vec![0.0; n_px] }).collect();
        let drawn: Vec<usize> = (0..poses.len()).filter(|&i| in_front[i]).collect();
        if drawn.is_empty() {
            return Ok(out);
        }
        let pipe = match self.depth.get() {
            Some(p) => p,
            None => {
                let p = DepthPipeline::new(ctx)?;
                self.depth.get_or_init(|| p)
            }
        };
        for chunk in drawn.chunks(per_submission) {
            let chunk_poses: Vec<Pose> = chunk.iter().map(|&i| poses[i]).collect();
            let chunk_ks: Vec<Intrinsics> = chunk.iter().map(|&i| ks[i]).collect();
            let images = render_chunk(ctx, pipe, mesh, &chunk_poses, &chunk_ks, width, height)?;
            for (&i, img) in chunk.iter().zip(images) {
                out[i] = img;
            }
        }
        Ok(out)
    }
}

/// One submission: each pose into its own layer, one copy of all layers, one map.
fn render_chunk(
    ctx: &GpuContext,
    pipe: &DepthPipeline,
    mesh: &GpuMesh,
    poses: &[Pose],
    ks: &[Intrinsics],
    width: u32,
    height: u32,
) -> Result<Vec<Vec<f32>>> {
    let n = poses.len() as u32;
    let stride = pipe.camera_stride as usize;
    let mut cameras = vec![0u8; stride * poses.len()];
    let mut objects = Vec::with_capacity(poses.len());
    for (i, (pose, k)) in poses.iter().zip(ks).enumerate() {
        let c_z = pose.transform_vec(&mesh.center_mm).z;
        let (near, far) = clip_planes_mm(c_z - mesh.radius_mm, c_z + mesh.radius_mm);
        let cam =
            CameraUniform { light_dir_cam: [0.0, 0.0, -1.0, 0.0], ..CameraUniform::new(k, width, height, near, far) };
        cameras[i * stride..i * stride + std::mem::size_of::<CameraUniform>()]
            .copy_from_slice(bytemuck::bytes_of(&cam));
        objects.push(ObjectUniform::new(pose, [1.0; 4], 1));
    }
    let device = &ctx.device;
    let padded = padded_row_bytes(width);
    let size = padded as u64 * height as u64 * n as u64;
    // Every texture and buffer first, in their own scope: an out-of-memory error ends here, before anything is
    // submitted or mapped.
    let (bind, layers, zbuf, staging) = ctx.checked("allocate depth batch", || {
        let cam_buf = ctx.buffer_init("depth batch cameras", &cameras, wgpu::BufferUsages::UNIFORM);
        let obj_buf =
            ctx.buffer_init("depth batch objects", bytemuck::cast_slice(&objects), wgpu::BufferUsages::STORAGE);
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("depth batch bind"),
            layout: &pipe.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &cam_buf,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<CameraUniform>() as u64),
                    }),
                },
                wgpu::BindGroupEntry { binding: 1, resource: obj_buf.as_entire_binding() },
            ],
        });
        let layers = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("depth batch depth_mm"),
            size: wgpu::Extent3d { width, height, depth_or_array_layers: n },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let zbuf = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("depth batch z-buffer"),
            size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("depth batch download"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: true,
        });
        (bind, layers, zbuf, staging)
    })?;
    let images = ctx.checked("render depth batch", || -> Result<Vec<Vec<f32>>> {
        let zview = zbuf.create_view(&Default::default());
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("depth batch") });
        for layer in 0..n {
            let view = layers.create_view(&wgpu::TextureViewDescriptor {
                label: Some("depth batch layer"),
                dimension: Some(wgpu::TextureViewDimension::D2),
                base_array_layer: layer,
                array_layer_count: Some(1),
                ..Default::default()
            });
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("depth batch pose"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &zview,
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&pipe.pipeline);
            pass.set_bind_group(0, &bind, &[(layer as u64 * pipe.camera_stride) as u32]);
            pass.set_vertex_buffer(0, mesh.vertices.slice(..));
            pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..mesh.n_indices, 0, layer..layer + 1);
        }
        // One readback of every layer, poisoned first so a layer the copy missed shows up as NaN.
        {
            let mut view = staging
                .slice(..)
                .get_mapped_range_mut()
                .map_err(|e| Error::gpu("map depth batch download", e.to_string()))?;
            let poison = vec![POISON_BITS; (size / 4) as usize];
            view.copy_from_slice(bytemuck::cast_slice(&poison));
        }
        staging.unmap();
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &layers,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &staging,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d { width, height, depth_or_array_layers: n },
        );
        ctx.submit([enc.finish()]);
        let raw: Vec<f32> = crate::gpu::buffer::map_read(ctx, &staging, "depth batch download")?;
        let (row_words, w) = (padded as usize / 4, width as usize);
        Ok((0..n as usize)
            .map(|l| {
                let layer = &raw[l * row_words * height as usize..(l + 1) * row_words * height as usize];
                let mut img = Vec::with_capacity(w * height as usize);
                for y in 0..height as usize {
                    img.extend_from_slice(&layer[y * row_words..y * row_words + w]);
                }
                img
            })
            .collect())
    })??;
    Ok(images)
}
