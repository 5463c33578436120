//! Visible Surface Discrepancy (spec: bop.md §4.3, toolkit `pose_error.vsd` + `visibility.py`, "bop19" mode,
//! "step" cost): takes the test depth image, the depth renders of the model at the estimated and the GT pose, K,
//! δ, the τ list and the diameter, and gives one error in [0, 1] per τ. The renders come from
//! [`crate::render::Renderer`] (GPU; the runner renders the estimates and GTs of one image and object in one depth
//! batch, [`render_distances_mm`]) with bop_toolkit's pixel-centre convention ([`toolkit_render_k`]); the
//! comparison runs on the CPU in f64 exactly as the toolkit's NumPy code:
//! distances along the ray from f32 depth (f64 arithmetic), the visibility test on f32 distance differences.

use super::pose_error::overlapping_sphere_projections;
use crate::gpu::GpuContext;
use crate::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use crate::{Error, Intrinsics, Pose, Result};

/// VSD settings: BOP19 uses δ = 15 mm (ITODD 5 mm), τ = [`super::VSD_TAUS`], normalisation by the diameter.
#[derive(Clone, Debug, PartialEq)]
pub struct VsdParams {
    /// Visibility tolerance δ, mm.
    pub delta_mm: f64,
    /// Misalignment tolerances τ (fractions of the diameter when `normalized_by_diameter`, else mm).
    pub taus: Vec<f64>,
    /// Divide the pixel distances by the diameter before comparing with τ (BOP19: true).
    pub normalized_by_diameter: bool,
}

impl Default for VsdParams {
    fn default() -> Self {
        VsdParams { delta_mm: super::VSD_DELTA_MM, taus: super::VSD_TAUS.to_vec(), normalized_by_diameter: true }
    }
}

/// The K the VSD renders use: bop_toolkit's renderer (vispy, `eval_calc_errors.py`'s default: OpenGL with the
/// `_calc_calib_proj` projection) samples pixel (u, v) at the image point (u + ½, v + ½), where posemble's renderer (OpenCV convention) samples
/// (u, v). Rendering with the principal point shifted by −½ px, (cx − ½, cy − ½), reproduces the toolkit's depth
/// maps; the distance maps are then computed with the unshifted K, as `depth_im_to_dist_im_fast` does. Used only
/// for VSD; every other render keeps the OpenCV convention.
pub fn toolkit_render_k(k: &Intrinsics) -> Intrinsics {
    Intrinsics { cx: k.cx - 0.5, cy: k.cy - 0.5, ..*k }
}

/// Depth (mm, 0 = none) → distance from the camera centre, as `misc.depth_im_to_dist_im_fast`:
/// X = (u − cx)·z·(1/fx), Y = (v − cy)·z·(1/fy), dist = √(X² + Y² + z²), in f64; 0 stays 0.
pub fn depth_to_distance_mm(depth_mm: &[f32], width: u32, k: &Intrinsics) -> Vec<f64> {
    let w = width.max(1) as usize;
    let (ifx, ify) = (1.0 / k.fx, 1.0 / k.fy);
    depth_mm
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            let z = z as f64;
            let x = ((i % w) as f64 - k.cx) * z * ifx;
            let y = ((i / w) as f64 - k.cy) * z * ify;
            (x * x + y * y + z * z).sqrt()
        })
        .collect()
}

/// bop19 visibility of a rendered distance map against the test one: rendered there (d_model > 0) and either
/// d_model − d_test ≤ δ (in f32, as the toolkit's `astype(np.float32)`) or the test has no depth (d_test = 0).
fn visible(d_test: f64, d_model: f64, delta_mm: f64) -> bool {
    d_model > 0.0 && ((d_model as f32 - d_test as f32) <= delta_mm as f32 || d_test == 0.0)
}

/// VSD from three distance maps of the same size (row-major): one error per τ. V_g = visible(dist_gt),
/// V_e = visible(dist_est) ∪ (V_g ∩ dist_est > 0); e = (#{p ∈ V_g∩V_e : cost ≥ τ} + |V_g∪V_e| − |V_g∩V_e|) / |V_g∪V_e|,
/// 1 when the union is empty. Errors on maps of different sizes or a diameter ≤ 0 when normalising.
pub fn vsd_from_distances(
    dist_test: &[f64],
    dist_est: &[f64],
    dist_gt: &[f64],
    diameter_mm: f64,
    params: &VsdParams,
) -> Result<Vec<f64>> {
    let n = dist_test.len();
    if dist_est.len() != n || dist_gt.len() != n {
        return Err(Error::shape("VSD distance maps", &[n, n, n], &[n, dist_est.len(), dist_gt.len()]));
    }
    if params.normalized_by_diameter && !(diameter_mm.is_finite() && diameter_mm > 0.0) {
        return Err(Error::invalid("VSD diameter", format!("{diameter_mm} is not a length > 0")));
    }
    let mut dists = Vec::new();
    let (mut union, mut inter) = (0usize, 0usize);
    for i in 0..n {
        let vg = visible(dist_test[i], dist_gt[i], params.delta_mm);
        let ve = visible(dist_test[i], dist_est[i], params.delta_mm) || (vg && dist_est[i] > 0.0);
        if vg || ve {
            union += 1;
        }
        if vg && ve {
            inter += 1;
            let d = (dist_gt[i] - dist_est[i]).abs();
            dists.push(if params.normalized_by_diameter { d / diameter_mm } else { d });
        }
    }
    if union == 0 {
        return Ok(vec![1.0; params.taus.len()]);
    }
    let comp = (union - inter) as f64;
    Ok(params
        .taus
        .iter()
        .map(|&tau| {
            let costs = dists.iter().filter(|&&d| d >= tau).count() as f64;
            (costs + comp) / union as f64
        })
        .collect())
}

/// Renders `mesh` alone at `pose` with bop_toolkit's pixel centres ([`toolkit_render_k`]) and returns its distance
/// map (f64 mm, 0 = background; distances with the unshifted `k`). A pose whose model centre
/// is behind the camera renders nothing (all zeros), as the toolkit's renderer clips it. One full
/// [`Renderer::render`] per pose: the path before depth batches, kept as the bench's baseline.
pub fn render_distance_mm(
    ctx: &GpuContext,
    renderer: &Renderer,
    mesh: &GpuMesh,
    pose: &Pose,
    k: &Intrinsics,
    width: u32,
    height: u32,
) -> Result<Vec<f64>> {
    if pose.transform_vec(&mesh.center_mm).z <= 0.0 {
        return Ok(vec![0.0; width as usize * height as usize]);
    }
    let item = RenderItem { mesh, pose: *pose, instance_id: 1, albedo: [1.0; 3] };
    let out = renderer.render(ctx, &[item], &toolkit_render_k(k), width, height, &RenderOptions::default())?;
    Ok(depth_to_distance_mm(&out.depth_mm, width, k))
}

/// Renders `mesh` alone at each of `poses` in GPU batches ([`Renderer::render_depth_batch`], bop_toolkit's pixel
/// centres: [`toolkit_render_k`]) and returns their distance maps in pose order: the same maps
/// [`render_distance_mm`] gives one pose at a time (poses behind the camera give all zeros in both).
pub fn render_distances_mm(
    ctx: &GpuContext,
    renderer: &Renderer,
    mesh: &GpuMesh,
    poses: &[Pose],
    k: &Intrinsics,
    width: u32,
    height: u32,
) -> Result<Vec<Vec<f64>>> {
    let depths = renderer.render_depth_batch(ctx, mesh, poses, &toolkit_render_k(k), width, height)?;
    Ok(depths.iter().map(|d| depth_to_distance_mm(d, width, k)).collect())
}

/// VSD of one estimate against one GT as `eval_calc_errors.py` computes it: 1 for every τ when the bounding-sphere
/// projections (radius = diameter / 2 at t_e and t_g) do not overlap, else the rendered comparison.
/// `dist_gt` may be passed when already rendered (it is rendered otherwise).
#[allow(clippy::too_many_arguments)]
pub fn vsd(
    ctx: &GpuContext,
    renderer: &Renderer,
    mesh: &GpuMesh,
    est: &Pose,
    gt: &Pose,
    dist_test: &[f64],
    k: &Intrinsics,
    width: u32,
    height: u32,
    diameter_mm: f64,
    params: &VsdParams,
) -> Result<Vec<f64>> {
    if !overlapping_sphere_projections(0.5 * diameter_mm, &est.t_mm, &gt.t_mm) {
        return Ok(vec![1.0; params.taus.len()]);
    }
    let maps = render_distances_mm(ctx, renderer, mesh, &[*est, *gt], k, width, height)?;
    vsd_from_distances(dist_test, &maps[0], &maps[1], diameter_mm, params)
}
