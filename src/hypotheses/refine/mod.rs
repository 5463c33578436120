//! Local refinement (SurfEmb §4.10) and depth refinement (§4.11).
//!
//! Refinement: the surface visible at the initial pose (rendered at the crop's full resolution with K_crop) gives
//! N model points X_i with keys k_i; a log-partition image logZ(p) over S random surface keys is precomputed with
//! the GPU log-sum-exp kernel; the objective E(θ) = −½·[mean_i q(π(X_i))·k_i − mean_i logZ(π(X_i))] (bilinear
//! sampling with border clamping, as `grid_sample(align_corners=False, padding_mode='border')`) is minimised by
//! BFGS with an Armijo line search over θ = (ω, t): R = exp(\[ω\]×)·R0, with its analytic gradient
//! (∂(R y)/∂ω = −\[R y\]× J_l(ω)). The objective and gradient run either in the WGSL kernel of
//! refine.wgsl ([`gpu`]) (f32; all items of a call batched per BFGS step, see [`refine_poses`]) or on the
//! host in f64 ([`Objective::eval`], the reference).
//!
//! Depth refinement: shift t along the ray of the weighted centroid by the median of (sensor − rendered) depth over
//! the most confident pixels.
//!
//! Files: `objective` (the f64 objective, the reference), `bfgs` (the optimiser), `gpu` + refine.wgsl (the
//! batched GPU evaluation); this file drives them.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

mod bfgs;
pub mod gpu;
mod objective;

pub use bfgs::{bfgs, BfgsReport, BfgsSettings, BfgsState};
pub use objective::{Objective, RefineImages, RefineSurface};

use crate::correspondence::EMB_DIM;
use crate::geometry::rotation::matrix_from_rotvec;
use crate::{Error, Intrinsics, Pose, Result};
use nalgebra::{Matrix3, SVector, Vector3};

/// Where the refinement objective and gradient are evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum RefineBackend {
    /// The WGSL kernel (f32), every item of a call evaluated in one dispatch per BFGS step.
    #[default]
    Gpu,
    /// [`Objective::eval`] in f64 on the host, item by item.
    Cpu,
}

/// One item to refine: the images, the fixed visible surface, crop intrinsics and the initial pose.
pub struct RefineProblem<'a> {
    /// Images sampled.
    pub images: RefineImages<'a>,
    /// The visible surface at `pose`.
    pub surface: &'a RefineSurface,
    /// Crop intrinsics.
    pub k: Intrinsics,
    /// Initial pose.
    pub pose: Pose,
}

/// Checks one problem and gives its objective, optimiser scale and θ0.
fn setup<'a>(p: &'a RefineProblem<'a>) -> Result<(Objective<'a>, SVector<f64, 6>, SVector<f64, 6>)> {
    let surface = p.surface;
    if surface.points_mm.is_empty() {
        return Err(Error::invalid("refinement surface", "no visible surface points at the initial pose"));
    }
    if surface.keys.len() != surface.points_mm.len() * EMB_DIM {
        return Err(Error::shape("refinement keys", &[surface.points_mm.len(), EMB_DIM], &[surface.keys.len()]));
    }
    let images = &p.images;
    let n = images.res_px * images.res_px;
    if images.res_px < 2 || images.queries.len() != n * EMB_DIM || images.logz.len() != n {
        return Err(Error::shape("refinement images", &[images.res_px, images.res_px], &[images.logz.len()]));
    }
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    if !(finite(images.queries) && finite(images.logz) && finite(&surface.keys)) {
        return Err(Error::invalid("refinement inputs", "non-finite query, log Z or key value"));
    }
    let obj = Objective { images: p.images, surface, k: p.k, r0: p.pose.r };
    // Units of ~1 px of image motion: t in z/fx mm, ω in 1/(object radius in px) rad.
    let z = p.pose.t_mm.z.max(1.0);
    let radius = surface.points_mm.iter().map(|x| x.norm()).fold(0.0, f64::max).max(1.0);
    let (st, sr) = (z / p.k.fx, z / (p.k.fx * radius));
    let scale = SVector::<f64, 6>::new(sr, sr, sr, st, st, st);
    let mut theta0 = SVector::<f64, 6>::zeros();
    theta0.fixed_rows_mut::<3>(3).copy_from(&p.pose.t_mm);
    Ok((obj, scale, theta0))
}

fn pose_of(theta: &SVector<f64, 6>, r0: &Matrix3<f64>) -> Pose {
    let r = matrix_from_rotvec(&Vector3::new(theta[0], theta[1], theta[2])) * r0;
    Pose::new(r, Vector3::new(theta[3], theta[4], theta[5]))
}

/// Refines every problem; per-problem input errors come back in their slot. `Cpu`: one f64 BFGS after another.
/// `Gpu`: all problems' BFGS runs step in lockstep, each step one dispatch that evaluates every unfinished
/// problem's requested θ (problems are split into groups whose images fit one storage binding).
pub fn refine_poses(
    ctx: &crate::gpu::GpuContext,
    problems: &[RefineProblem],
    backend: RefineBackend,
) -> Result<Vec<Result<(Pose, BfgsReport)>>> {
    let mut out: Vec<Result<(Pose, BfgsReport)>> = Vec::with_capacity(problems.len());
    let mut ready = Vec::new();
    for (i, p) in problems.iter().enumerate() {
        match setup(p) {
            Ok(s) => {
                ready.push((i, s));
                out.push(Err(Error::invalid("refinement", "not run")));
            }
            Err(e) => out.push(Err(e)),
        }
    }
    match backend {
        RefineBackend::Cpu => {
            for (i, (obj, scale, theta0)) in &ready {
                let (x, rep) = bfgs(|th| obj.eval(th), *theta0, *scale, BfgsSettings::default());
                out[*i] = Ok((pose_of(&x, &obj.r0), rep));
            }
        }
        RefineBackend::Gpu => {
            // The same settings as the f64 path: a looser stall test (1e-6, about f32's resolution) stops BFGS after
            // its first, short step on real scenes; without it a run ends on a failed line search instead.
            let settings = BfgsSettings::default();
            for group in gpu::binding_groups(ctx, ready.iter().map(|(_, (o, _, _))| o))? {
                let objs: Vec<&Objective> = group.iter().map(|&g| &ready[g].1 .0).collect();
                let gpu = gpu::GpuObjectives::new(ctx, &objs)?;
                let mut states: Vec<BfgsState> =
                    group.iter().map(|&g| BfgsState::new(ready[g].1 .2, ready[g].1 .1, settings)).collect();
                loop {
                    let reqs: Vec<(usize, SVector<f64, 6>)> =
                        states.iter().enumerate().filter_map(|(j, s)| s.request().map(|th| (j, th))).collect();
                    if reqs.is_empty() {
                        break;
                    }
                    let vals = gpu.eval(ctx, &reqs)?;
                    for ((j, _), (v, g)) in reqs.iter().zip(vals) {
                        states[*j].feed(v, g);
                    }
                }
                for (&g, st) in group.iter().zip(&states) {
                    let (x, rep) = st.result();
                    let (i, (obj, _, _)) = &ready[g];
                    out[*i] = Ok((pose_of(&x, &obj.r0), rep));
                }
            }
        }
    }
    Ok(out)
}

/// Depth refinement of §4.11. `sensor_mm` and `valid` are the sensor depth and its validity warped into the crop
/// (valid only where the warped mask is exactly 1), `rendered_mm` the pose's rendered depth (0 = background),
/// `weights` ‖q‖·σ(mask logit) per pixel. Returns the new pose, or None (pose kept, counted as failed) when no
/// pixel has weight.
pub fn refine_depth(
    pose: &Pose,
    k_crop: &Intrinsics,
    res_px: usize,
    sensor_mm: &[f32],
    valid: &[f32],
    rendered_mm: &[f32],
    weights: &[f32],
) -> Result<Option<Pose>> {
    let n = res_px * res_px;
    for (what, len) in [
        ("sensor depth", sensor_mm.len()),
        ("valid", valid.len()),
        ("rendered depth", rendered_mm.len()),
        ("weights", weights.len()),
    ] {
        if len != n {
            return Err(Error::shape(format!("depth refinement {what}"), &[res_px, res_px], &[len]));
        }
    }
    let w: Vec<f64> = (0..n)
        .map(|i| {
            let ok = valid[i] == 1.0 && rendered_mm[i] > 0.0 && sensor_mm[i] > 0.0;
            if ok {
                weights[i].max(0.0) as f64
            } else {
                0.0
            }
        })
        .collect();
    let total: f64 = w.iter().sum();
    if !(total > 0.0) {
        return Ok(None);
    }
    let wmax = w.iter().cloned().fold(0.0, f64::max) / total;
    let mut diffs: Vec<f64> =
        (0..n).filter(|&i| w[i] / total > 0.8 * wmax).map(|i| sensor_mm[i] as f64 - rendered_mm[i] as f64).collect();
    diffs.sort_by(|a, b| a.total_cmp(b));
    // torch.median: the lower of the two middle values.
    let delta = diffs[(diffs.len() - 1) / 2];
    let (mut cx, mut cy) = (0.0, 0.0);
    for (i, wi) in w.iter().enumerate() {
        cx += wi / total * (i % res_px) as f64;
        cy += wi / total * (i / res_px) as f64;
    }
    let a = k_crop.unproject(cx, cy);
    let a = a / a.z;
    Ok(Some(Pose::new(pose.r, pose.t_mm + a * delta)))
}
