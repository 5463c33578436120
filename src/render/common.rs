//! What the full render (mesh.rs) and the depth-only batch (depth.rs) share, so that neither imports the
//! other and their depths cannot drift apart: the uploaded mesh and its vertex layout, the camera and object
//! uniforms of src/render/mesh.wgsl, the near/far planes, the one pipeline builder over that shader's vertex
//! stage, the size check both start with, and [`Renderer`], the pipelines built once per device.

use crate::gpu::GpuContext;
use crate::{Error, Mesh, Pose, Result};

/// A mesh uploaded once and drawn many times.
pub struct GpuMesh {
    pub(super) vertices: wgpu::Buffer,
    pub(super) indices: wgpu::Buffer,
    pub(super) n_indices: u32,
    pub(super) has_colors: bool,
    /// Centre of the vertices' bounding box, mm (for near/far planes).
    pub center_mm: nalgebra::Vector3<f64>,
    /// Radius of a sphere around `center_mm` holding every vertex, mm.
    pub radius_mm: f64,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct Vertex {
    pos: [f32; 3],
    normal: [f32; 3],
    color: [f32; 3],
}

impl GpuMesh {
    /// Uploads `mesh` (validated first: an empty mesh or an out-of-range index is an error).
    pub fn new(ctx: &GpuContext, mesh: &Mesh, label: &str) -> Result<Self> {
        mesh.validate()?;
        let n = mesh.positions_mm.len();
        let verts: Vec<Vertex> = (0..n)
            .map(|i| Vertex {
                pos: mesh.positions_mm[i],
                normal: mesh.normals.as_ref().map_or([0.0; 3], |v| v[i]),
                color: mesh.colors.as_ref().map_or([0.0; 3], |v| v[i]),
            })
            .collect();
        let mut lo = nalgebra::Vector3::repeat(f64::INFINITY);
        let mut hi = nalgebra::Vector3::repeat(f64::NEG_INFINITY);
        for p in &mesh.positions_mm {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a] as f64);
                hi[a] = hi[a].max(p[a] as f64);
            }
        }
        let center = (lo + hi) * 0.5;
        let radius = mesh
            .positions_mm
            .iter()
            .map(|p| (nalgebra::Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - center).norm())
            .fold(0.0, f64::max);
        let indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        let vertices =
            ctx.buffer_init(&format!("{label} vertices"), bytemuck::cast_slice(&verts), wgpu::BufferUsages::VERTEX);
        let index_buf =
            ctx.buffer_init(&format!("{label} indices"), bytemuck::cast_slice(&indices), wgpu::BufferUsages::INDEX);
        Ok(GpuMesh {
            vertices,
            indices: index_buf,
            n_indices: indices.len() as u32,
            has_colors: mesh.colors.is_some(),
            center_mm: center,
            radius_mm: radius,
        })
    }
}

/// The camera uniform (`struct Camera` in mesh.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct CameraUniform {
    pub(super) fx: f32,
    pub(super) fy: f32,
    pub(super) cx: f32,
    pub(super) cy: f32,
    pub(super) skew: f32,
    /// Target width, px.
    pub(super) width: f32,
    /// Target height, px.
    pub(super) height: f32,
    pub(super) near_mm: f32,
    pub(super) far_mm: f32,
    pub(super) ambient: f32,
    pub(super) _pad0: f32,
    pub(super) _pad1: f32,
    /// Unit vector towards the light, camera frame (w unused).
    pub(super) light_dir_cam: [f32; 4],
}

impl CameraUniform {
    /// K, the target size and the clip planes; no light or ambient term (set them where the render shades).
    pub(super) fn new(k: &crate::Intrinsics, width: u32, height: u32, near_mm: f32, far_mm: f32) -> Self {
        CameraUniform {
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            skew: k.skew as f32,
            width: width as f32,
            height: height as f32,
            near_mm,
            far_mm,
            ..Default::default()
        }
    }
}

/// One object of a draw (`struct Object` in mesh.wgsl).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct ObjectUniform {
    /// Rows of [R | t] (t in mm in w).
    pub(super) rt0: [f32; 4],
    pub(super) rt1: [f32; 4],
    pub(super) rt2: [f32; 4],
    /// RGB; w = 1 to use the mesh's vertex colours instead.
    pub(super) albedo: [f32; 4],
    /// x = instance id.
    pub(super) id: [u32; 4],
}

impl ObjectUniform {
    /// The pose's rows, albedo and instance id.
    pub(super) fn new(pose: &Pose, albedo: [f32; 4], instance_id: u32) -> Self {
        let [rt0, rt1, rt2] = pose_rows(pose);
        ObjectUniform { rt0, rt1, rt2, albedo, id: [instance_id, 0, 0, 0] }
    }
}

/// The Rust twins of mesh.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    use crate::gpu::layout::gpu_twin;
    let f = "render/mesh.wgsl";
    vec![
        gpu_twin!(
            CameraUniform,
            f,
            "Camera",
            [fx, fy, cx, cy, skew, width, height, near_mm, far_mm, ambient, _pad0, _pad1, light_dir_cam]
        ),
        gpu_twin!(ObjectUniform, f, "Object", [rt0, rt1, rt2, albedo, id]),
    ]
}

/// Near and far planes (mm) around geometry spanning camera depths `nearest_mm..farthest_mm`: a little outside
/// it, never in front of z = 1 mm (closer geometry is clipped). Shared by the full render and the depth batch, so
/// their depths are bit-identical.
pub(super) fn clip_planes_mm(nearest_mm: f64, farthest_mm: f64) -> (f32, f32) {
    ((nearest_mm * 0.99).max(1.0) as f32, (farthest_mm * 1.01 + 1.0) as f32)
}

/// Rows of [R | t] as the shader's object uniform holds them.
pub(super) fn pose_rows(pose: &Pose) -> [[f32; 4]; 3] {
    let (r, t) = (&pose.r, &pose.t_mm);
    std::array::from_fn(|i| [r[(i, 0)] as f32, r[(i, 1)] as f32, r[(i, 2)] as f32, t[i] as f32])
}

/// The render pipeline over src/render/mesh.wgsl's vertex stage (one vertex buffer of [`Vertex`], triangle
/// lists, no culling, Depth32Float with `Less`) with fragment entry `fs_entry` writing `targets`, and its bind group
/// layout (0: camera uniform, with a dynamic offset when `camera_dynamic_offset`; 1: the objects' storage buffer).
/// Shared by the full render and the depth-only batch, so their depths cannot drift apart.
pub(super) fn mesh_pipeline(
    device: &wgpu::Device,
    label: &str,
    camera_dynamic_offset: bool,
    fs_entry: &str,
    targets: &[Option<wgpu::ColorTargetState>],
) -> (wgpu::RenderPipeline, wgpu::BindGroupLayout) {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(crate::gpu::shaders::RENDER_MESH.into()),
    });
    let camera_min = camera_dynamic_offset.then(|| wgpu::BufferSize::new(std::mem::size_of::<CameraUniform>() as u64));
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
        entries: &[
            wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: camera_dynamic_offset,
                    min_binding_size: camera_min.flatten(),
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 1,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: true },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            },
        ],
    });
    let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(label),
        layout: Some(&pl),
        vertex: wgpu::VertexState {
            module: &module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3],
            })],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            cull_mode: None,
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: wgpu::TextureFormat::Depth32Float,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: &module,
            entry_point: Some(fs_entry),
            compilation_options: Default::default(),
            targets,
        }),
        multiview_mask: None,
        cache: None,
    });
    (pipeline, layout)
}

/// The render pipelines, built once per device: the full render's (`new`, `render`, `silhouettes` in mesh.rs)
/// and, on first use, the depth batch's (`render_depth_batch` in depth.rs).
pub struct Renderer {
    /// The full render's pipeline (four colour targets, `fs_main`).
    pub(super) pipeline: wgpu::RenderPipeline,
    /// Its bind group layout.
    pub(super) layout: wgpu::BindGroupLayout,
    /// The depth-only batch pipeline, built on first use.
    pub(super) depth: std::sync::OnceLock<DepthPipeline>,
}

/// The depth-only pipeline, built once per [`Renderer`] on first use.
pub(super) struct DepthPipeline {
    pub(super) pipeline: wgpu::RenderPipeline,
    pub(super) layout: wgpu::BindGroupLayout,
    /// Bytes between two poses' cameras in the uniform buffer (dynamic offsets must be aligned).
    pub(super) camera_stride: u64,
}

/// The size checks every render entry point shares: each side in 1..= the device's texture limit. Returns the
/// subject of a size error, "render size W×H".
pub(super) fn check_render_dims(ctx: &GpuContext, width: u32, height: u32) -> Result<String> {
    let max_dim = ctx.device.limits().max_texture_dimension_2d;
    let what = format!("render size {width}×{height}");
    if width == 0 || height == 0 || width > max_dim || height > max_dim {
        return Err(Error::invalid(
            what,
            format!("each side must be in 1..={max_dim} px (the device's texture limit)"),
        ));
    }
    Ok(what)
}
