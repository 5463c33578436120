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
pub mod depth_weights;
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

/// One item whose images are already on the device ([`refine_poses_on_device`]): its queries from float
/// `q_off` of the queries buffer, its log Z from cell `logz_off` of the log Z buffer.
pub struct DeviceRefineProblem<'a> {
    /// Crop side, px.
    pub res_px: usize,
    /// First f32 of the res²×12 queries.
    pub q_off: usize,
    /// First cell of the res² log Z values.
    pub logz_off: usize,
    /// The visible surface at `pose`.
    pub surface: &'a RefineSurface,
    /// Crop intrinsics.
    pub k: Intrinsics,
    /// Initial pose.
    pub pose: Pose,
}

/// Checks a visible surface and gives the optimiser scale and θ0 at `pose`.
fn start(surface: &RefineSurface, k: &Intrinsics, pose: &Pose) -> Result<(SVector<f64, 6>, SVector<f64, 6>)> {
    if surface.points_mm.is_empty() {
        return Err(Error::invalid("refinement surface", "no visible surface points at the initial pose"));
    }
    if surface.keys.len() != surface.points_mm.len() * EMB_DIM {
        return Err(Error::shape("refinement keys", &[surface.points_mm.len(), EMB_DIM], &[surface.keys.len()]));
    }
    // Units of ~1 px of image motion: t in z/fx mm, ω in 1/(object radius in px) rad.
    let z = pose.t_mm.z.max(1.0);
    let radius = surface.points_mm.iter().map(|x| x.norm()).fold(0.0, f64::max).max(1.0);
    let (st, sr) = (z / k.fx, z / (k.fx * radius));
    let scale = SVector::<f64, 6>::new(sr, sr, sr, st, st, st);
    let mut theta0 = SVector::<f64, 6>::zeros();
    theta0.fixed_rows_mut::<3>(3).copy_from(&pose.t_mm);
    Ok((scale, theta0))
}

/// Checks one host problem and gives its objective, optimiser scale and θ0.
fn setup<'a>(p: &'a RefineProblem<'a>) -> Result<(Objective<'a>, SVector<f64, 6>, SVector<f64, 6>)> {
    let (scale, theta0) = start(p.surface, &p.k, &p.pose)?;
    let images = &p.images;
    let n = images.res_px * images.res_px;
    if images.res_px < 2 || images.queries.len() != n * EMB_DIM || images.logz.len() != n {
        return Err(Error::shape("refinement images", &[images.res_px, images.res_px], &[images.logz.len()]));
    }
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    if !(finite(images.queries) && finite(images.logz) && finite(&p.surface.keys)) {
        return Err(Error::invalid("refinement inputs", "non-finite query, log Z or key value"));
    }
    Ok((Objective { images: p.images, surface: p.surface, k: p.k, r0: p.pose.r }, scale, theta0))
}

fn pose_of(theta: &SVector<f64, 6>, r0: &Matrix3<f64>) -> Pose {
    let r = matrix_from_rotvec(&Vector3::new(theta[0], theta[1], theta[2])) * r0;
    Pose::new(r, Vector3::new(theta[3], theta[4], theta[5]))
}

type Refined = Result<(Pose, BfgsReport)>;

/// Runs the BFGS of every item of `gpu` in lockstep from `starts` ((scale, θ0) per item), one evaluation
/// dispatch per step. An item whose evaluation is non-finite stops with that error; the others go on.
fn lockstep(
    ctx: &crate::gpu::GpuContext,
    gpu: &gpu::GpuObjectives,
    starts: &[(SVector<f64, 6>, SVector<f64, 6>)],
    r0: &[Matrix3<f64>],
) -> Result<Vec<Refined>> {
    // The same settings as the f64 path: a looser stall test (1e-6, about f32's resolution) stops BFGS after
    // its first, short step on real scenes; without it a run ends on a failed line search instead.
    let settings = BfgsSettings::default();
    let mut states: Vec<BfgsState> = starts.iter().map(|(sc, th)| BfgsState::new(*th, *sc, settings)).collect();
    let mut failed: Vec<Option<Error>> = starts.iter().map(|_| None).collect();
    loop {
        let reqs: Vec<(usize, SVector<f64, 6>)> = states
            .iter()
            .enumerate()
            .filter(|(j, _)| failed[*j].is_none())
            .filter_map(|(j, s)| s.request().map(|th| (j, th)))
            .collect();
        if reqs.is_empty() {
            break;
        }
        for ((j, _), v) in reqs.iter().zip(gpu.eval(ctx, &reqs)?) {
            match v {
                Ok((f, g)) => states[*j].feed(f, g),
                Err(e) => failed[*j] = Some(e),
            }
        }
    }
    Ok(states
        .iter()
        .zip(failed)
        .zip(r0)
        .map(|((st, f), r0)| match f {
            Some(e) => Err(e),
            None => {
                let (x, rep) = st.result();
                Ok((pose_of(&x, r0), rep))
            }
        })
        .collect())
}

/// Refines every problem; per-problem input errors come back in their slot. `Cpu`: one f64 BFGS after another.
/// `Gpu`: all problems' BFGS runs step in lockstep, each step one dispatch that evaluates every unfinished
/// problem's requested θ (problems are split into groups whose images fit one storage binding).
pub fn refine_poses(
    ctx: &crate::gpu::GpuContext,
    problems: &[RefineProblem],
    backend: RefineBackend,
) -> Result<Vec<Refined>> {
    let mut out: Vec<Refined> = Vec::with_capacity(problems.len());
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
            let sizes = ready.iter().map(|(_, (o, _, _))| (o.images.res_px, o.surface.points_mm.len()));
            for group in gpu::binding_groups(ctx, sizes, true)? {
                let objs: Vec<&Objective> = group.iter().map(|&g| &ready[g].1 .0).collect();
                let gpu = gpu::GpuObjectives::new(ctx, &objs)?;
                let starts: Vec<_> = group.iter().map(|&g| (ready[g].1 .1, ready[g].1 .2)).collect();
                let r0: Vec<_> = objs.iter().map(|o| o.r0).collect();
                for (&g, r) in group.iter().zip(lockstep(ctx, &gpu, &starts, &r0)?) {
                    out[ready[g].0] = r;
                }
            }
        }
    }
    Ok(out)
}

/// [`refine_poses`] on the GPU for items whose images are already on the device (`queries`: the estimator's
/// outputs buffer; `logz`: the log-partition batch's cells): nothing of the images is uploaded or read back.
pub fn refine_poses_on_device(
    ctx: &crate::gpu::GpuContext,
    queries: &crate::gpu::GpuBuffer<f32>,
    logz: &crate::gpu::GpuBuffer<[f32; 2]>,
    problems: &[DeviceRefineProblem],
) -> Result<Vec<Refined>> {
    let mut out: Vec<Refined> = Vec::with_capacity(problems.len());
    let mut ready = Vec::new();
    for (i, p) in problems.iter().enumerate() {
        let finite_keys = p.surface.keys.iter().all(|x| x.is_finite());
        match start(p.surface, &p.k, &p.pose) {
            Ok(_) if !finite_keys => out.push(Err(Error::invalid("refinement inputs", "non-finite key value"))),
            Ok(s) => {
                ready.push((i, s));
                out.push(Err(Error::invalid("refinement", "not run")));
            }
            Err(e) => out.push(Err(e)),
        }
    }
    let sizes = ready.iter().map(|&(i, _)| (problems[i].res_px, problems[i].surface.points_mm.len()));
    for group in gpu::binding_groups(ctx, sizes, false)? {
        let items: Vec<gpu::DeviceItem> = group
            .iter()
            .map(|&g| {
                let p = &problems[ready[g].0];
                gpu::DeviceItem {
                    res_px: p.res_px,
                    q_off: p.q_off,
                    logz_off: p.logz_off,
                    surface: p.surface,
                    k: p.k,
                    r0: p.pose.r,
                }
            })
            .collect();
        let gpu = gpu::GpuObjectives::on_device(ctx, queries, logz, &items)?;
        let starts: Vec<_> = group.iter().map(|&g| ready[g].1).collect();
        let r0: Vec<_> = items.iter().map(|it| it.r0).collect();
        for (&g, r) in group.iter().zip(lockstep(ctx, &gpu, &starts, &r0)?) {
            out[ready[g].0] = r;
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
