//! Local refinement (SurfEmb §4.10) and depth refinement (§4.11).
//!
//! Refinement: the surface visible at the initial pose (rendered at the crop's full resolution with K_crop) gives
//! N model points X_i with keys k_i; a log-partition image logZ(p) over S random surface keys is precomputed with
//! the GPU log-sum-exp kernel; the objective E(θ) = −½·[mean_i q(π(X_i))·k_i − mean_i logZ(π(X_i))] (bilinear
//! sampling with border clamping, as `grid_sample(align_corners=False, padding_mode='border')`) is minimised by
//! BFGS with an Armijo line search over θ = (ω, t): R = exp(\[ω\]×)·R0, with its analytic gradient
//! (∂(R y)/∂ω = −\[R y\]× J_l(ω)). The objective and gradient run either in the WGSL kernel of
//! shaders/hypotheses/refine.wgsl (f32; all items of a call batched per BFGS step, see [`refine_poses`]) or on the
//! host in f64 ([`Objective::eval`], the reference).
//!
//! Depth refinement: shift t along the ray of the weighted centroid by the median of (sensor − rendered) depth over
//! the most confident pixels.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

use crate::correspondence::cpu::dot;
use crate::correspondence::EMB_DIM;
use crate::geometry::rotation::{matrix_from_rotvec, skew};
use crate::{Error, Intrinsics, Pose, Result};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Dense per-pixel images the objective samples.
#[derive(Clone, Copy)]
pub struct RefineImages<'a> {
    /// Side of the crop, px.
    pub res_px: usize,
    /// res² × 12 queries.
    pub queries: &'a [f32],
    /// res² log-partition values.
    pub logz: &'a [f32],
}

/// The fixed visible surface: model points (mm) and their keys (N × 12).
pub struct RefineSurface {
    /// Model points, mm.
    pub points_mm: Vec<Vector3<f64>>,
    /// Their keys, N × 12.
    pub keys: Vec<f32>,
}

/// Bilinear sample with border clamping and its derivative in (u, v): (value, ∂/∂u, ∂/∂v) of
/// Σ_c img_c·w_c + b·img_b, evaluated through a per-pixel scalar function `f(pixel)`.
fn bilinear(res: usize, u: f64, v: f64, f: impl Fn(usize) -> f64) -> (f64, f64, f64) {
    let max = (res - 1) as f64;
    let (uc, vc) = (u.clamp(0.0, max), v.clamp(0.0, max));
    let (x0, y0) = ((uc.floor() as usize).min(res.saturating_sub(2)), (vc.floor() as usize).min(res.saturating_sub(2)));
    let (x1, y1) = ((x0 + 1).min(res - 1), (y0 + 1).min(res - 1));
    let (fx, fy) = (uc - x0 as f64, vc - y0 as f64);
    let (a, b, c, d) = (f(y0 * res + x0), f(y0 * res + x1), f(y1 * res + x0), f(y1 * res + x1));
    let val = (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy;
    let du = if u > 0.0 && u < max { (b - a) * (1.0 - fy) + (d - c) * fy } else { 0.0 };
    let dv = if v > 0.0 && v < max { (c - a) * (1.0 - fx) + (d - b) * fx } else { 0.0 };
    (val, du, dv)
}

/// SO(3) left Jacobian J_l(ω) = I + (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×².
pub(crate) fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let th = w.norm();
    let k = skew(w);
    if th < 1e-8 {
        return Matrix3::identity() + k * 0.5 + k * k / 6.0;
    }
    Matrix3::identity() + k * ((1.0 - th.cos()) / (th * th)) + k * k * ((th - th.sin()) / (th * th * th))
}

/// The refinement objective of §4.10 at θ = (ω, t_mm) around `r0`, and its gradient.
pub struct Objective<'a> {
    /// Images sampled.
    pub images: RefineImages<'a>,
    /// The fixed surface.
    pub surface: &'a RefineSurface,
    /// Crop intrinsics.
    pub k: Intrinsics,
    /// Rotation θ's ω perturbs.
    pub r0: Matrix3<f64>,
}

impl Objective<'_> {
    /// E(θ) and ∂E/∂θ (θ = ω (rad), t (mm)). Points behind the camera contribute nothing.
    pub fn eval(&self, theta: &SVector<f64, 6>) -> (f64, SVector<f64, 6>) {
        let w = Vector3::new(theta[0], theta[1], theta[2]);
        let t = Vector3::new(theta[3], theta[4], theta[5]);
        let r = matrix_from_rotvec(&w) * self.r0;
        let jl = left_jacobian(&w);
        let res = self.images.res_px;
        let n = self.surface.points_mm.len().max(1) as f64;
        let (mut e, mut g) = (0.0, SVector::<f64, 6>::zeros());
        for (i, x) in self.surface.points_mm.iter().enumerate() {
            let ry = r * x;
            let p = ry + t;
            if p.z <= 1e-9 {
                continue;
            }
            let u = self.k.fx * p.x / p.z + self.k.cx;
            let v = self.k.fy * p.y / p.z + self.k.cy;
            let ki = &self.surface.keys[i * EMB_DIM..(i + 1) * EMB_DIM];
            let mut qk = [0f32; EMB_DIM];
            qk.copy_from_slice(ki);
            let f = |pix: usize| {
                let q: &[f32; EMB_DIM] =
                    self.images.queries[pix * EMB_DIM..(pix + 1) * EMB_DIM].try_into().unwrap_or(&[0.0; EMB_DIM]);
                dot(q, &qk) - self.images.logz[pix] as f64
            };
            let (val, du, dv) = bilinear(res, u, v, f);
            e += val;
            // ∂(u, v)/∂p.
            let dp = Vector3::new(
                du * self.k.fx / p.z,
                dv * self.k.fy / p.z,
                -(du * self.k.fx * p.x + dv * self.k.fy * p.y) / (p.z * p.z),
            );
            let dw = -(skew(&ry) * jl).transpose() * dp;
            g += SVector::<f64, 6>::new(dw.x, dw.y, dw.z, dp.x, dp.y, dp.z);
        }
        (-0.5 * e / n, g * (-0.5 / n))
    }
}

/// What BFGS did.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct BfgsReport {
    /// Iterations.
    pub iterations: usize,
    /// Objective evaluations.
    pub evaluations: usize,
    /// Initial and final objective.
    pub f_start: f64,
    /// Final objective.
    pub f_end: f64,
    /// Converged (‖∇‖∞ < gtol, or the relative decrease fell below 1e-10).
    pub converged: bool,
}

/// BFGS settings (scipy's defaults: gtol 1e-5 on ‖∇‖∞, 200·n iterations).
#[derive(Clone, Copy, Debug)]
pub struct BfgsSettings {
    /// Converged when ‖∇‖∞ (optimiser units) falls below this.
    pub gtol: f64,
    /// Iteration cap.
    pub max_iter: usize,
    /// Stalled (and converged) when an accepted step lowers f by at most `ftol_rel`·max(|f|, 1) (1e-10).
    pub ftol_rel: f64,
}

impl Default for BfgsSettings {
    fn default() -> Self {
        BfgsSettings { gtol: 1e-5, max_iter: 200, ftol_rel: 1e-10 }
    }
}

enum Phase {
    /// Needs f(x0).
    Start,
    /// Armijo backtracking along `p`: trying x + step·p (try `tries` of 40).
    Search {
        p: SVector<f64, 6>,
        step: f64,
        slope: f64,
        tries: usize,
    },
    Done,
}

/// One BFGS minimisation as a state machine that asks for one evaluation at a time ([`BfgsState::request`]) and
/// takes its result ([`BfgsState::feed`]), so many independent minimisations can share one batched GPU evaluation
/// per step. Inverse-Hessian update, Armijo backtracking; `scale` maps optimiser units to θ (θ = scale ⊙ x) to
/// balance rad and mm.
pub struct BfgsState {
    x: SVector<f64, 6>,
    fx: f64,
    g: SVector<f64, 6>,
    h: SMatrix<f64, 6, 6>,
    scale: SVector<f64, 6>,
    settings: BfgsSettings,
    phase: Phase,
    report: BfgsReport,
}

impl BfgsState {
    /// Starts at θ0 = `theta0`.
    pub fn new(theta0: SVector<f64, 6>, scale: SVector<f64, 6>, settings: BfgsSettings) -> Self {
        BfgsState {
            x: theta0.component_div(&scale),
            fx: f64::NAN,
            g: SVector::zeros(),
            h: SMatrix::identity(),
            scale,
            settings,
            phase: Phase::Start,
            report: BfgsReport { iterations: 0, evaluations: 0, f_start: f64::NAN, f_end: f64::NAN, converged: false },
        }
    }

    /// The θ to evaluate next, or None when finished.
    pub fn request(&self) -> Option<SVector<f64, 6>> {
        match &self.phase {
            Phase::Start => Some(self.x.component_mul(&self.scale)),
            Phase::Search { p, step, .. } => Some((self.x + p * *step).component_mul(&self.scale)),
            Phase::Done => None,
        }
    }

    /// Takes f and ∂f/∂θ at the requested θ.
    pub fn feed(&mut self, f: f64, grad_theta: SVector<f64, 6>) {
        let g_new = grad_theta.component_mul(&self.scale);
        self.report.evaluations += 1;
        match std::mem::replace(&mut self.phase, Phase::Done) {
            Phase::Done => {}
            Phase::Start => {
                (self.fx, self.g) = (f, g_new);
                self.report.f_start = f;
                self.report.f_end = f;
                if !f.is_finite() {
                    return;
                }
                self.start_iteration();
            }
            Phase::Search { p, step, slope, tries } => {
                if !(f.is_finite() && f <= self.fx + 1e-4 * step * slope) {
                    if tries + 1 < 40 {
                        self.phase = Phase::Search { p, step: step * 0.5, slope, tries: tries + 1 };
                    }
                    return;
                }
                let xn = self.x + p * step;
                // Relative decrease below ftol_rel: the piecewise-bilinear objective has stalled (scipy's gtol is
                // rarely met on it; SurfEmb's runs end on maxiter or a failed line search).
                let stalled = self.fx - f <= self.settings.ftol_rel * self.fx.abs().max(1.0);
                let s = xn - self.x;
                let y = g_new - self.g;
                let sy = s.dot(&y);
                if sy > 1e-12 {
                    let rho = 1.0 / sy;
                    let i = SMatrix::<f64, 6, 6>::identity();
                    self.h = (i - s * y.transpose() * rho) * self.h * (i - y * s.transpose() * rho)
                        + s * s.transpose() * rho;
                }
                (self.x, self.fx, self.g) = (xn, f, g_new);
                self.report.f_end = f;
                self.report.iterations += 1;
                if stalled {
                    self.report.converged = true;
                    return;
                }
                self.start_iteration();
            }
        }
    }

    fn start_iteration(&mut self) {
        if self.report.iterations >= self.settings.max_iter {
            return;
        }
        if self.g.amax() < self.settings.gtol {
            self.report.converged = true;
            return;
        }
        let mut p = -(self.h * self.g);
        if p.dot(&self.g) >= 0.0 {
            self.h = SMatrix::identity();
            p = -self.g;
        }
        self.phase = Phase::Search { slope: p.dot(&self.g), p, step: 1.0, tries: 0 };
    }

    /// True when finished.
    pub fn done(&self) -> bool {
        matches!(self.phase, Phase::Done)
    }

    /// The best θ so far and the report.
    pub fn result(&self) -> (SVector<f64, 6>, BfgsReport) {
        (self.x.component_mul(&self.scale), self.report)
    }
}

/// Minimises `f` from θ0 with BFGS (see [`BfgsState`]).
pub fn bfgs(
    f: impl Fn(&SVector<f64, 6>) -> (f64, SVector<f64, 6>),
    theta0: SVector<f64, 6>,
    scale: SVector<f64, 6>,
    settings: BfgsSettings,
) -> (SVector<f64, 6>, BfgsReport) {
    let mut st = BfgsState::new(theta0, scale, settings);
    while let Some(theta) = st.request() {
        let (v, g) = f(&theta);
        st.feed(v, g);
    }
    st.result()
}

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
            for group in super::refine_gpu::binding_groups(ctx, ready.iter().map(|(_, (o, _, _))| o))? {
                let objs: Vec<&Objective> = group.iter().map(|&g| &ready[g].1 .0).collect();
                let gpu = super::refine_gpu::GpuObjectives::new(ctx, &objs)?;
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
