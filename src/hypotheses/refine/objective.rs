//! The refinement objective of §4.10 in f64 — the reference the GPU evaluation (`gpu.rs`, refine.wgsl) is tested
//! against: E(θ) = −½·[mean_i q(π(X_i))·k_i − mean_i logZ(π(X_i))] with bilinear, border-clamped sampling, and
//! its analytic gradient.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

use crate::correspondence::cpu::dot;
use crate::correspondence::EMB_DIM;
use crate::geometry::rotation::{matrix_from_rotvec, skew};
use crate::Intrinsics;
use nalgebra::{Matrix3, SVector, Vector3};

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
