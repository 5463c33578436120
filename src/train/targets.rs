//! The training targets of one crop (spec surfemb-training.md §1.4, §1.5) and the whole per-item pipeline
//! (§1.2): takes a [`TrainInstance`], its image and mask, the object's mesh and a key (seed, step, item); gives a
//! [`TrainItem`]: the warped RGB crop, the amodal object-coordinate image rendered by posemble's renderer at the GT
//! pose with K_crop, the positive pixels and the negative surface points.
//!
//! K_crop's 2×2 is s·R(θ)·K₂ₓ₂, not upper triangular, while [`Renderer::render`] takes (fx, skew, fy, cx, cy).
//! The render is made exact by an RQ decomposition K_crop₂ₓ₂ = U·Q (U upper triangular with a positive diagonal,
//! Q a 2-D rotation): it uses intrinsics U with K_crop's principal point, and the pose turned about the camera z
//! axis by Q (R' = Q_z·R, t' = Q_z·t), so that pixel = U·Q·(x/z, y/z) + c = K_crop·(x/z, y/z, 1). The renderer
//! honours skew and samples pixel centres at integer coordinates (src/render/mesh.wgsl maps image u to NDC
//! 2(u + ½)/W − 1), which is SurfEmb's convention (its projection maps [−½, W − ½] to NDC), so K_crop needs no
//! shift.
//!
//! Every random draw comes from [`CounterRng`] streams keyed by (seed, purpose, step, item), one per purpose
//! ([`stream`]), so that changing one part (say n_pos) leaves the others' draws as they were.

use super::crop::{define_crop, warp_affine, CropDefinition, CropDraw, Interpolation, TrainCropConfig};
use super::dataset::{TrainDataset, TrainInstance};
use crate::geometry::Mesh;
use crate::gpu::GpuContext;
use crate::io::bop;
use crate::io::models::ModelSet;
use crate::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Pose, Result};
use nalgebra::{Matrix3, Vector3};

/// Stream words of the per-item draws.
pub mod stream {
    /// θ, scale, shift ("CROP").
    pub const CROP: u32 = 0x4352_4f50;
    /// The warp's interpolation ("INTP").
    pub const INTERP: u32 = 0x494e_5450;
    /// Pre-crop photometric ops, handed to the hook ("AUGA").
    pub const PRE_CROP: u32 = 0x4155_4741;
    /// Post-crop photometric ops, handed to the hook ("AUGB").
    pub const POST_CROP: u32 = 0x4155_4742;
    /// Positive pixels ("POSI").
    pub const POSITIVES: u32 = 0x504f_5349;
    /// Negative surface points ("NEGA").
    pub const NEGATIVES: u32 = 0x4e45_4741;
}

/// Hook for the pre-crop photometric ops: the full image, the clipped AABB_crop (x0, y0, x1, y1; x1, y1
/// exclusive) to change, and the item's [`stream::PRE_CROP`] stream.
pub type PreCropHook<'a> = &'a mut dyn FnMut(&mut image::RgbImage, [u32; 4], &mut CounterRng);
/// Hook for the post-crop photometric ops: the res×res crop and the item's [`stream::POST_CROP`] stream.
pub type PostCropHook<'a> = &'a mut dyn FnMut(&mut image::RgbImage, &mut CounterRng);

/// Which draws an item uses: training is deterministic given these.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ItemKey {
    /// Run seed.
    pub seed: u64,
    /// Optimizer step (or any counter the caller chooses).
    pub step: u32,
    /// Item within the step.
    pub item: u32,
}

impl ItemKey {
    /// The stream of one purpose ([`stream`]).
    pub fn rng(&self, purpose: u32) -> CounterRng {
        CounterRng::new(self.seed, [purpose, self.step, self.item])
    }
}

/// A 2×2 matrix, row-major.
pub type Mat2 = [[f64; 2]; 2];

/// L = U·Q for a 2×2 L with det L > 0: U upper triangular with U₀₀, U₁₁ > 0, Q = [[cos, −sin], [sin, cos]].
/// Errors when det L ≤ 0 or an entry is not finite.
pub fn rq_decompose_2x2(l: Mat2) -> Result<(Mat2, Mat2)> {
    let [[a, b], [c, d]] = l;
    let u11 = c.hypot(d);
    let det = a * d - b * c;
    if !(l.iter().flatten().all(|v| v.is_finite()) && u11 > 0.0 && det > 0.0) {
        return Err(Error::invalid("K_crop", format!("2×2 part {l:?} must be finite with a positive determinant")));
    }
    let (sq, cq) = (c / u11, d / u11);
    let u = [[a * cq - b * sq, a * sq + b * cq], [0.0, u11]];
    Ok((u, [[cq, -sq], [sq, cq]]))
}

/// The renderer's intrinsics and the camera-z rotation Q_z that together project exactly as `k_crop` does
/// (module doc). The last row of `k_crop` must be (0, 0, 1).
pub fn render_intrinsics(k_crop: &[[f64; 3]; 3]) -> Result<(Intrinsics, Matrix3<f64>)> {
    if k_crop[2] != [0.0, 0.0, 1.0] {
        return Err(Error::invalid("K_crop", format!("last row must be (0, 0, 1), got {:?}", k_crop[2])));
    }
    let (u, q) = rq_decompose_2x2([[k_crop[0][0], k_crop[0][1]], [k_crop[1][0], k_crop[1][1]]])?;
    let k = Intrinsics { fx: u[0][0], fy: u[1][1], cx: k_crop[0][2], cy: k_crop[1][2], skew: u[0][1] };
    k.validate()?;
    let qz = Matrix3::new(q[0][0], q[0][1], 0.0, q[1][0], q[1][1], 0.0, 0.0, 0.0, 1.0);
    Ok((k, qz))
}

/// Area-uniform points on a mesh in normalised coordinates: trimesh's `sample` (face chosen with probability ∝
/// area, then a uniform point by folding the unit square onto the triangle).
#[derive(Clone, Debug)]
pub struct SurfaceSampler {
    /// Normalised triangle corners.
    triangles: Vec<[Vector3<f64>; 3]>,
    /// Running sum of the face areas.
    cdf: Vec<f64>,
}

impl SurfaceSampler {
    /// From a mesh in mm and its normalisation (v − centre)/radius. Errors on an invalid mesh, a radius ≤ 0, or
    /// zero total area.
    pub fn new(mesh: &Mesh, center_mm: [f64; 3], radius_mm: f64) -> Result<Self> {
        mesh.validate()?;
        if !(radius_mm.is_finite() && radius_mm > 0.0) {
            return Err(Error::invalid("normalisation radius", format!("{radius_mm} mm: must be > 0")));
        }
        let c = Vector3::from(center_mm);
        let v = |i: u32| (mesh.vertex(i as usize).unwrap_or_else(Vector3::zeros) - c) / radius_mm;
        let triangles: Vec<[Vector3<f64>; 3]> = mesh.triangles.iter().map(|t| [v(t[0]), v(t[1]), v(t[2])]).collect();
        let mut total = 0.0;
        let cdf: Vec<f64> = triangles
            .iter()
            .map(|[a, b, c]| {
                total += 0.5 * (b - a).cross(&(c - a)).norm();
                total
            })
            .collect();
        if !(total.is_finite() && total > 0.0) {
            return Err(Error::invalid("mesh", format!("cannot sample a surface of area {total}")));
        }
        Ok(SurfaceSampler { triangles, cdf })
    }

    /// `n` points, normalised coordinates.
    pub fn sample(&self, n: usize, rng: &mut CounterRng) -> Vec<[f32; 3]> {
        let total = *self.cdf.last().unwrap_or(&0.0);
        (0..n)
            .map(|_| {
                let u = rng.next_f64() * total;
                let f = self.cdf.partition_point(|&c| c <= u).min(self.cdf.len() - 1);
                let (mut r1, mut r2) = (rng.next_f64(), rng.next_f64());
                if r1 + r2 > 1.0 {
                    (r1, r2) = (1.0 - r1, 1.0 - r2);
                }
                let [a, b, c] = &self.triangles[f];
                let p = a + (b - a) * r1 + (c - a) * r2;
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect()
    }
}

/// One object ready for training items: uploaded mesh, normalisation (the minimum bounding sphere, as
/// inference normalises the key-net input), surface sampler.
pub struct TrainObject {
    /// BOP object id.
    pub obj_id: u32,
    /// The mesh on the device.
    pub mesh: GpuMesh,
    /// Normalisation offset: the minimum bounding sphere's centre, mm.
    pub center_mm: [f64; 3],
    /// Normalisation scale: its radius, mm.
    pub radius_mm: f64,
    /// Negatives.
    pub sampler: SurfaceSampler,
}

/// The objects of a model set, in its (sorted id) order: index = obj_index.
pub struct TrainObjects {
    /// Per object.
    pub objects: Vec<TrainObject>,
}

impl TrainObjects {
    /// Uploads every model and computes its normalisation and sampler.
    pub fn new(ctx: &GpuContext, models: &ModelSet) -> Result<Self> {
        let objects = models
            .models
            .iter()
            .map(|m| {
                let s = m.mesh.bounding_sphere()?;
                let center_mm = [s.center_mm.x, s.center_mm.y, s.center_mm.z];
                Ok(TrainObject {
                    obj_id: m.id,
                    mesh: GpuMesh::new(ctx, &m.mesh, &format!("train obj {}", m.id))?,
                    center_mm,
                    radius_mm: s.radius_mm,
                    sampler: SurfaceSampler::new(&m.mesh, center_mm, s.radius_mm)?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(TrainObjects { objects })
    }
}

/// Renders `obj` alone at `pose` into a res×res image with `k_crop`: per pixel (row-major) the normalised model
/// coordinate of the nearest surface and alpha 1, or all zeros where the object is absent (the amodal mask).
pub fn render_obj_coords(
    ctx: &GpuContext,
    renderer: &Renderer,
    obj: &TrainObject,
    pose: &Pose,
    k_crop: &[[f64; 3]; 3],
    res_px: u32,
) -> Result<Vec<[f32; 4]>> {
    let (k, qz) = render_intrinsics(k_crop)?;
    let item =
        RenderItem { mesh: &obj.mesh, pose: Pose::new(qz * pose.r, qz * pose.t_mm), instance_id: 1, albedo: [1.0; 3] };
    let out = renderer.render(ctx, &[item], &k, res_px, res_px, &RenderOptions::default())?;
    let (c, r) = (obj.center_mm, obj.radius_mm);
    Ok(out
        .xyz_mm
        .iter()
        .zip(&out.instance)
        .map(|(p, &id)| {
            if id == 0 {
                return [0.0; 4];
            }
            let n = |i: usize| ((p[i] as f64 - c[i]) / r) as f32;
            [n(0), n(1), n(2), 1.0]
        })
        .collect())
}

/// `n` pixels (y, x) drawn uniformly from the mask pixels (alpha = 1 in `obj_coord`, row-major res×res), without
/// replacement, or with replacement when the mask has fewer than `n` (numpy's `choice`). Errors on an empty mask.
pub fn sample_positives(obj_coord: &[[f32; 4]], res_px: u32, n: usize, rng: &mut CounterRng) -> Result<Vec<[u32; 2]>> {
    let w = res_px as usize;
    let mut pool: Vec<u32> = obj_coord.iter().enumerate().filter(|(_, v)| v[3] == 1.0).map(|(i, _)| i as u32).collect();
    if pool.is_empty() {
        return Err(Error::invalid("object-coordinate render", "the object covers no pixel of the crop"));
    }
    let m = pool.len();
    let to_yx = |i: u32| [i / w as u32, i % w as u32];
    if n > m {
        return Ok((0..n).map(|_| to_yx(pool[rng.below(m as u32) as usize])).collect());
    }
    // Partial Fisher–Yates: the first n of a uniform random permutation.
    for i in 0..n {
        let j = i + rng.below((m - i) as u32) as usize;
        pool.swap(i, j);
    }
    Ok(pool[..n].iter().map(|&i| to_yx(i)).collect())
}

/// Per-item settings; the defaults are SurfEmb's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ItemConfig {
    /// The crop.
    pub crop: TrainCropConfig,
    /// Positive pixels per crop (1024).
    pub n_pos: usize,
    /// Negative surface points per crop (1024).
    pub n_neg: usize,
}

impl Default for ItemConfig {
    fn default() -> Self {
        ItemConfig { crop: TrainCropConfig::default(), n_pos: 1024, n_neg: 1024 }
    }
}

/// One training item, before normalisation (see [`TrainItem::input_chw`]).
#[derive(Clone, Debug)]
pub struct TrainItem {
    /// res×res RGB crop after the photometric ops.
    pub rgb_crop: image::RgbImage,
    /// res×res (row-major) normalised model coordinate xyz and alpha ∈ {0, 1} (the amodal mask).
    pub obj_coord: Vec<[f32; 4]>,
    /// Object index (decoder / key net).
    pub obj_index: usize,
    /// BOP object id.
    pub obj_id: u32,
    /// Positive pixels as (y, x).
    pub positives: Vec<[u32; 2]>,
    /// Negative points on the normalised mesh.
    pub negatives: Vec<[f32; 3]>,
    /// K_crop = [M; 0 0 1]·K.
    pub k_crop: [[f64; 3]; 3],
    /// The crop's geometry and draw.
    pub crop: CropDefinition,
    /// The warp's interpolation.
    pub interpolation: Interpolation,
}

impl TrainItem {
    /// SurfEmb's network input: x/255, ImageNet mean/std, CHW f32 ([`crate::nets::normalize_rgb`]).
    pub fn input_chw(&self) -> Vec<f32> {
        crate::nets::normalize_rgb(&self.rgb_crop)
    }
}

/// Builds training items (§1.2 steps 1–8) on one device.
pub struct ItemMaker<'a> {
    /// Device.
    pub ctx: &'a GpuContext,
    /// Its renderer.
    pub renderer: &'a Renderer,
    /// The objects, index = obj_index.
    pub objects: &'a TrainObjects,
    /// Settings.
    pub cfg: ItemConfig,
}

impl ItemMaker<'_> {
    /// The item of instance `index` of `ds`: read rgb and mask_visib, draw the crop, run `pre_crop` on the
    /// AABB_crop region of the full image (skipped when that region is empty), warp, render the targets, sample
    /// positives and negatives, run `post_crop` on the crop. Errors name the file (unreadable image, mask size ≠
    /// rgb size, empty mask) or the instance (object absent from the crop).
    pub fn make(
        &self,
        ds: &TrainDataset,
        index: usize,
        key: ItemKey,
        pre_crop: PreCropHook,
        post_crop: PostCropHook,
    ) -> Result<TrainItem> {
        let inst: &TrainInstance = ds
            .instances
            .get(index)
            .ok_or_else(|| Error::invalid("instance index", format!("{index} ≥ {} instances", ds.instances.len())))?;
        let img = ds.image_of(inst);
        let obj = self.objects.objects.get(inst.obj_index).filter(|o| o.obj_id == inst.obj_id).ok_or_else(|| {
            Error::invalid("train objects", format!("obj {} is not object {} of the set", inst.obj_id, inst.obj_index))
        })?;
        let mut rgb = bop::read_rgb(&img.rgb_path)?;
        let mask_path = ds.mask_visib_path(inst);
        let mask = bop::read_mask(&mask_path)?;
        if mask.size_px() != rgb.dimensions() {
            let (w, h) = rgb.dimensions();
            return Err(Error::parse(
                &mask_path,
                "image size",
                format!("is {}×{} px but {} is {w}×{h} px", mask.width_px, mask.height_px, img.rgb_path.display()),
            ));
        }
        let draw = CropDraw::draw(&self.cfg.crop, &mut key.rng(stream::CROP));
        let crop = define_crop(&mask, &img.k, &self.cfg.crop, &draw).map_err(|e| {
            Error::parse(
                &mask_path,
                "mask_visib",
                format!("{e} (scene_gt_info.json says px_count_visib = {})", inst.px_count_visib),
            )
        })?;
        let region = crop.aabb_clipped(rgb.width(), rgb.height());
        if region[0] < region[2] && region[1] < region[3] {
            pre_crop(&mut rgb, region, &mut key.rng(stream::PRE_CROP));
        }
        let res = self.cfg.crop.res_px;
        let interpolation = Interpolation::draw(&mut key.rng(stream::INTERP));
        let mut rgb_crop = warp_affine(&rgb, &crop.m, res, res, interpolation);
        let obj_coord = render_obj_coords(self.ctx, self.renderer, obj, &inst.pose, &crop.k_crop, res)?;
        let negatives = obj.sampler.sample(self.cfg.n_neg, &mut key.rng(stream::NEGATIVES));
        let positives =
            sample_positives(&obj_coord, res, self.cfg.n_pos, &mut key.rng(stream::POSITIVES)).map_err(|e| {
                Error::invalid(
                    format!("scene {} image {} gt {} (obj {})", img.scene_id, img.im_id, inst.gt_id, inst.obj_id),
                    e.to_string(),
                )
            })?;
        post_crop(&mut rgb_crop, &mut key.rng(stream::POST_CROP));
        Ok(TrainItem {
            rgb_crop,
            obj_coord,
            obj_index: inst.obj_index,
            obj_id: inst.obj_id,
            positives,
            negatives,
            k_crop: crop.k_crop,
            crop,
            interpolation,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rq_reproduces_the_matrix() {
        let (s, t) = (0.37f64, 2.1f64);
        let (fx, fy, sk) = (500.0, 620.0, 3.0);
        let r = [[t.cos(), -t.sin()], [t.sin(), t.cos()]];
        let k = [[fx, sk], [0.0, fy]];
        let l: [[f64; 2]; 2] =
            std::array::from_fn(|i| std::array::from_fn(|j| s * (r[i][0] * k[0][j] + r[i][1] * k[1][j])));
        let (u, q) = rq_decompose_2x2(l).expect("rq");
        assert!(u[0][0] > 0.0 && u[1][1] > 0.0 && u[1][0] == 0.0);
        for i in 0..2 {
            for j in 0..2 {
                let p = u[i][0] * q[0][j] + u[i][1] * q[1][j];
                assert!((p - l[i][j]).abs() < 1e-9, "{p} vs {}", l[i][j]);
            }
        }
        assert!((q[0][0] * q[1][1] - q[0][1] * q[1][0] - 1.0).abs() < 1e-12);
        assert!(rq_decompose_2x2([[1.0, 0.0], [0.0, -1.0]]).is_err());
    }
}
