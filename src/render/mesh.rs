//! The wgpu render pipeline: one draw per object into four colour targets (depth, xyz, id, rgb) and a
//! Depth32Float z-buffer. Dispatches src/render/mesh.wgsl.

use super::common::{check_render_dims, clip_planes_mm, mesh_pipeline, CameraUniform, ObjectUniform};
use super::common::{GpuMesh, Renderer};
use super::RenderOutput;
use crate::gpu::GpuContext;
use crate::{Error, Intrinsics, Pose, Result};

/// One object to draw.
pub struct RenderItem<'a> {
    /// The uploaded mesh.
    pub mesh: &'a GpuMesh,
    /// Model → camera.
    pub pose: Pose,
    /// Written to the instance image; must be ≥ 1 (0 is the background).
    pub instance_id: u32,
    /// Colour when the mesh has no vertex colours (linear [0, 1]).
    pub albedo: [f32; 3],
}

/// Lighting and background.
#[derive(Clone, Copy, Debug)]
pub struct RenderOptions {
    /// Direction towards the light in the camera frame (normalised on use).
    pub light_dir_cam: [f32; 3],
    /// Ambient share of the shading, in [0, 1].
    pub ambient: f32,
    /// Colour of background pixels in the RGB image.
    pub background_rgb: [u8; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { light_dir_cam: [0.0, 0.0, -1.0], ambient: 0.3, background_rgb: [0, 0, 0] }
    }
}

const FORMATS: [wgpu::TextureFormat; 4] = [
    wgpu::TextureFormat::R32Float,
    wgpu::TextureFormat::Rgba32Float,
    wgpu::TextureFormat::R32Uint,
    wgpu::TextureFormat::Rgba8Unorm,
];
const BYTES_PER_PIXEL: [u32; 4] = [4, 16, 4, 4];

impl Renderer {
    /// Builds the pipeline.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        let device = &ctx.device;
        ctx.checked("build render pipeline", || {
            let targets: Vec<Option<wgpu::ColorTargetState>> = FORMATS
                .iter()
                .map(|&format| Some(wgpu::ColorTargetState { format, blend: None, write_mask: wgpu::ColorWrites::ALL }))
                .collect();
            let (pipeline, layout) = mesh_pipeline(device, "render/mesh", false, "fs_main", &targets);
            Renderer { pipeline, layout, depth: std::sync::OnceLock::new() }
        })
    }

    /// The full silhouette of each item (as if it were alone), in item order: what BOP's mask/ files hold.
    pub fn silhouettes(
        &self,
        ctx: &GpuContext,
        items: &[RenderItem],
        k: &Intrinsics,
        width: u32,
        height: u32,
    ) -> Result<Vec<Vec<bool>>> {
        items
            .iter()
            .map(|it| {
                let alone = RenderItem { mesh: it.mesh, pose: it.pose, instance_id: 1, albedo: it.albedo };
                Ok(self.render(ctx, &[alone], k, width, height, &RenderOptions::default())?.visible_mask(1))
            })
            .collect()
    }

    /// Renders `items` with intrinsics `k` into a `width × height` image. Errors: no items, a zero instance id,
    /// a size of 0, above the device's texture limit or needing more than the memory budget
    /// ([`check_render_size`]; checked before anything is allocated), a pose whose model centre is not in front of
    /// the camera, and an out-of-memory error of the device.
    pub fn render(
        &self,
        ctx: &GpuContext,
        items: &[RenderItem],
        k: &Intrinsics,
        width: u32,
        height: u32,
        opts: &RenderOptions,
    ) -> Result<RenderOutput> {
        k.validate()?;
        check_render_size(ctx, width, height)?;
        if items.is_empty() {
            return Err(Error::invalid("render items", "nothing to render"));
        }
        let (mut near, mut far) = (f64::INFINITY, 0.0f64);
        for (i, it) in items.iter().enumerate() {
            it.pose
                .validate(crate::geometry::pose::FILE_R_ORTHONORMAL_TOL)
                .map_err(|e| e.context(format!("render item {i} pose")))?;
            if it.instance_id == 0 {
                return Err(Error::invalid(format!("render item {i}"), "instance id 0 is reserved for the background"));
            }
            let c = it.pose.transform_vec(&it.mesh.center_mm);
            if c.z <= 0.0 {
                return Err(Error::invalid(
                    format!("render item {i} pose"),
                    format!("behind the camera: the model's centre is at z = {:.1} mm", c.z),
                ));
            }
            near = near.min(c.z - it.mesh.radius_mm);
            far = far.max(c.z + it.mesh.radius_mm);
        }
        let (near, far) = clip_planes_mm(near, far);
        let l = opts.light_dir_cam;
        let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt().max(1e-12);
        let cam = CameraUniform {
            ambient: opts.ambient,
            light_dir_cam: [l[0] / ln, l[1] / ln, l[2] / ln, 0.0],
            ..CameraUniform::new(k, width, height, near, far)
        };
        let objects: Vec<ObjectUniform> = items
            .iter()
            .map(|it| {
                let a = it.albedo;
                ObjectUniform::new(
                    &it.pose,
                    [a[0], a[1], a[2], if it.mesh.has_colors { 1.0 } else { 0.0 }],
                    it.instance_id,
                )
            })
            .collect();
        let device = &ctx.device;
        let extent = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
        let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        // Every texture and buffer first, in their own scope: an out-of-memory error ends here, before anything
        // is submitted or mapped.
        let (bind, textures, zbuf, staging) = ctx.checked("allocate render targets", || {
            let cam_buf = ctx.buffer_init("render camera", bytemuck::bytes_of(&cam), wgpu::BufferUsages::UNIFORM);
            let obj_buf =
                ctx.buffer_init("render objects", bytemuck::cast_slice(&objects), wgpu::BufferUsages::STORAGE);
            let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("render bind"),
                layout: &self.layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: cam_buf.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 1, resource: obj_buf.as_entire_binding() },
                ],
            });
            let make = |format, label: &str, usage| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size: extent,
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                })
            };
            let colour_usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
            let names = ["render depth_mm", "render xyz_mm", "render instance", "render rgb"];
            let textures: Vec<wgpu::Texture> =
                FORMATS.iter().zip(names).map(|(&f, n)| make(f, n, colour_usage)).collect();
            let zbuf =
                make(wgpu::TextureFormat::Depth32Float, "render z-buffer", wgpu::TextureUsages::RENDER_ATTACHMENT);
            // Download: one staging buffer per target, rows padded to COPY_BYTES_PER_ROW_ALIGNMENT.
            let staging: Vec<(wgpu::Buffer, u32, u32)> = BYTES_PER_PIXEL
                .iter()
                .map(|&bpp| {
                    let padded = (width * bpp).div_ceil(align) * align;
                    let buf = device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("render download"),
                        size: padded as u64 * height as u64,
                        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                        mapped_at_creation: false,
                    });
                    (buf, padded, bpp)
                })
                .collect();
            (bind, textures, zbuf, staging)
        })?;
        let out = ctx.checked("render", || -> Result<RenderOutput> {
            let views: Vec<wgpu::TextureView> = textures.iter().map(|t| t.create_view(&Default::default())).collect();
            let zview = zbuf.create_view(&Default::default());
            let bg = opts.background_rgb;
            let clears = [
                wgpu::Color::TRANSPARENT,
                wgpu::Color::TRANSPARENT,
                wgpu::Color::TRANSPARENT,
                wgpu::Color { r: bg[0] as f64 / 255.0, g: bg[1] as f64 / 255.0, b: bg[2] as f64 / 255.0, a: 1.0 },
            ];
            let attachments: Vec<Option<wgpu::RenderPassColorAttachment>> = views
                .iter()
                .zip(clears)
                .map(|(view, c)| {
                    Some(wgpu::RenderPassColorAttachment {
                        view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations { load: wgpu::LoadOp::Clear(c), store: wgpu::StoreOp::Store },
                    })
                })
                .collect();
            let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("render") });
            {
                let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("render meshes"),
                    color_attachments: &attachments,
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &zview,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &bind, &[]);
                for (slot, it) in items.iter().enumerate() {
                    pass.set_vertex_buffer(0, it.mesh.vertices.slice(..));
                    pass.set_index_buffer(it.mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
                    pass.draw_indexed(0..it.mesh.n_indices, 0, slot as u32..slot as u32 + 1);
                }
            }
            for (tex, (buf, padded, _)) in textures.iter().zip(&staging) {
                enc.copy_texture_to_buffer(
                    wgpu::TexelCopyTextureInfo {
                        texture: tex,
                        mip_level: 0,
                        origin: wgpu::Origin3d::ZERO,
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::TexelCopyBufferInfo {
                        buffer: buf,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset: 0,
                            bytes_per_row: Some(*padded),
                            rows_per_image: Some(height),
                        },
                    },
                    extent,
                );
            }
            ctx.submit([enc.finish()]);
            let mut planes: Vec<Vec<u8>> = Vec::new();
            for (buf, padded, bpp) in &staging {
                let raw: Vec<u8> = crate::gpu::buffer::map_read(ctx, buf, "render download")?;
                let row = (width * bpp) as usize;
                let mut packed = Vec::with_capacity(row * height as usize);
                for y in 0..height as usize {
                    packed.extend_from_slice(&raw[y * *padded as usize..y * *padded as usize + row]);
                }
                planes.push(packed);
            }
            let depth_mm: Vec<f32> = bytemuck::pod_collect_to_vec(&planes[0]);
            let xyzw: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&planes[1]);
            let instance: Vec<u32> = bytemuck::pod_collect_to_vec(&planes[2]);
            let rgb: Vec<[u8; 3]> = planes[3].chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect();
            Ok(RenderOutput {
                width,
                height,
                depth_mm,
                xyz_mm: xyzw.iter().map(|v| [v[0], v[1], v[2]]).collect(),
                instance,
                rgb,
            })
        })??;
        Ok(out)
    }
}

/// Bytes one [`Renderer::render`] at `width × height` takes at its peak, None when that overflows u64: the four
/// colour targets and the z-buffer (32 B/px), one download buffer per target (rows padded to wgpu's copy
/// alignment), their mapped host copies, the packed planes (28 B/px) and the output with its intermediate
/// (39 B/px): about 155 B/px.
pub fn render_bytes(width: u32, height: u32) -> Option<u64> {
    let px = (width as u64).checked_mul(height as u64)?;
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT as u64;
    let staging = BYTES_PER_PIXEL.iter().try_fold(0u64, |acc, &bpp| {
        acc.checked_add((width as u64 * bpp as u64).div_ceil(align) * align * height as u64)
    })?;
    let per_px: u64 = BYTES_PER_PIXEL.iter().map(|&b| b as u64).sum::<u64>() + 4; // targets + z-buffer
    let device = px.checked_mul(per_px)?.checked_add(staging)?;
    let host = staging.checked_add(px.checked_mul(28 + 39)?)?;
    device.checked_add(host)
}

/// Refuses a render size before anything is allocated: 0, above the device's texture limit, or needing more
/// than the context's memory budget ([`render_bytes`]). The error's subject is "render size W×H".
pub fn check_render_size(ctx: &GpuContext, width: u32, height: u32) -> Result<()> {
    let what = check_render_dims(ctx, width, height)?;
    ctx.check_memory(
        &what,
        render_bytes(width, height),
        "colour targets, z-buffer, download buffers and host copies, about 155 B/px",
    )
}
