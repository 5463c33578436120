//! The renderer: meshes with poses and K at W×H → per-pixel camera depth (mm, 0 = background), model-frame
//! coordinates (mm), instance ids (visible part, 0 = background) and Lambertian-shaded RGB, z-buffered on the
//! GPU ([`mesh`]); per-object full silhouettes by rendering objects alone. [`cpu`] is the f64 ray-caster the
//! tests hold it against. [`depth`] renders many poses of one mesh to depth only, in batches (for VSD). Every
//! entry point checks the size against the device's texture limit and the context's memory budget
//! ([`check_render_size`], [`depth_batch_bytes`]) before it allocates, and turns a device out-of-memory error
//! into an error.

mod common;
pub mod cpu;
pub mod depth;
pub mod mesh;

pub(crate) use common::gpu_twins;
pub use common::{GpuMesh, Renderer};
pub use depth::depth_batch_bytes;
pub use mesh::{check_render_size, render_bytes, RenderItem, RenderOptions};

/// What one render produced, row-major, `width × height` pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOutput {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Camera-frame z of the nearest surface, mm; 0 where nothing was drawn.
    pub depth_mm: Vec<f32>,
    /// Model-frame coordinates of the nearest surface, mm; 0 where nothing was drawn.
    pub xyz_mm: Vec<[f32; 3]>,
    /// Instance id of the nearest surface; 0 where nothing was drawn.
    pub instance: Vec<u32>,
    /// Shaded colour (empty for the CPU ray-caster, which does not shade).
    pub rgb: Vec<[u8; 3]>,
}

impl RenderOutput {
    /// The visible mask of instance `id` (pixels where it is the nearest surface).
    pub fn visible_mask(&self, id: u32) -> Vec<bool> {
        self.instance.iter().map(|&i| i == id).collect()
    }

    /// Pixels where anything was drawn.
    pub fn foreground_mask(&self) -> Vec<bool> {
        self.instance.iter().map(|&i| i != 0).collect()
    }

    /// Number of pixels showing instance `id`.
    pub fn count(&self, id: u32) -> u64 {
        self.instance.iter().filter(|&&i| i == id).count() as u64
    }

    /// Converts camera depth to distance from the camera centre along each pixel's ray (what BOP's VSD compares).
    pub fn distance_mm(&self, k: &crate::Intrinsics) -> Vec<f32> {
        let w = self.width as usize;
        self.depth_mm
            .iter()
            .enumerate()
            .map(|(i, &z)| {
                if z == 0.0 {
                    return 0.0;
                }
                let r = k.unproject((i % w) as f64, (i / w) as f64);
                (z as f64 * r.norm()) as f32
            })
            .collect()
    }
}
