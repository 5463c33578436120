//! P3P: three bearing ↔ model-point correspondences → up to four camera poses, solved with **Lambda Twist**
//! (Persson & Nordberg, ECCV 2018, Algorithm 1) plus safeguards that single precision needs. The CPU path here
//! is f64 with PoseLib's calling convention (slices in, caller-owned `Vec<Pose>` cleared and filled, count
//! returned, degenerate input → 0 solutions); the GPU path (src/hypotheses/lambda_twist.wgsl, dispatched by
//! [`solve_gpu`]) is the same algorithm step by step in f32 with a fixed four-slot output per triplet plus a count.
//!
//! Equations solved: for unit bearings y_i and unknown depths λ_i > 0 with x_cam = λ_i·y_i = R·X_i + t,
//! ‖λ_i y_i − λ_j y_j‖² = ‖X_i − X_j‖², i.e. λ_i² − 2 b_ij λ_i λ_j + λ_j² = a_ij with b_ij = y_i·y_j and
//! a_ij = ‖X_i − X_j‖². Two of the three quadrics, written as 3×3 symmetric matrices D1, D2 in (λ1, λ2, λ3),
//! define a pencil D1 + γ·D2; a real root γ of the cubic det(D1 + γ D2) = 0 gives a degenerate conic that splits
//! into two planes through the origin (its eigen-decomposition with one known zero eigenvalue); each plane cut
//! with a second conic of the pencil gives the depth directions, the distance equations their scale, and Newton
//! steps on the three original equations polish λ; R follows from the two difference vectors and their cross
//! product.
//!
//! The safeguards (why f32 needed them, measured on 100 000 random problems in tests/it/p3p.rs): the model points
//! are normalised (shift to X1, unit RMS distance); every candidate root of the cubic (the three real ones, or
//! Cardano's root plus the real part of its complex pair) is re-solved in the eigenframe of its estimate, best
//! conditioned (largest |p'(γ)|) first, the next one only while none is a clean root: when D1 + γ D2 is close to
//! rank 1 the root is ill-conditioned in the expanded cubic (p'(γ) = σ1·σ2·(e3ᵀ D2 e3) is small) while in that
//! frame the small eigenvalues are plain matrix entries, and near a root cluster f32 may even turn the real root
//! complex, so the winner is the candidate that Newton calls closest to a root (q = |f/f'|); the eigenvectors are
//! the longest cross product of two rows of M − σI (no division by a component that can vanish); when D0 is nearly
//! rank 1 (ratio < 1e-2) or γ is no clean root, the two lines are uncertain but every solution lies near the plane
//! e0·λ = 0, so a fan of eight lines tilted towards e1 and e2 seeds Newton as well; each line is parametrised
//! orthonormally (no division by its smallest coefficient); both intersections are always tried (a clamped
//! discriminant gives the tangent point); Newton uses the cancellation-free c_ij = 1 − b_ij = ½‖y_i − y_j‖²; a
//! residual check drops unconverged candidates and duplicates are merged.
//!
//! One step is f32-only: near the danger cylinder the distance equations' Jacobian is near-singular, and f32
//! Newton stalls with residuals of ~1e-7, i.e. rotation errors up to 1e-2, far above what the f32 input itself
//! allows. There the kernel polishes each solution with three Newton steps on the caller's un-normalised input
//! whose residuals are evaluated in double-f32 (two-sum, Dekker's two-product), guarded against compiler
//! re-association (`p3p_opaque` in the kernel; the launch's `opaque_zero` uniform must be 0). This path needs no
//! such polish: its Newton already runs in f64.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

use crate::gpu::launch::{dispatch, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::split::workgroup_grid;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Pose, Result};
use nalgebra::{Matrix3, Vector3};

/// Largest |cos| between two bearings still treated as distinct (closer rays make the triplet degenerate).
const MAX_BEARING_COS: f64 = 1.0 - 1e-12;
/// Smallest ‖(X1−X2)×(X1−X3)‖² / (a12·a13) of a non-collinear triplet (sin² of the angle at X1).
const MIN_SIN2_COLLINEAR: f64 = 1e-14;
/// Most negative eigenvalue ratio −σ2/σ1 still read as a (double) real line (as the f32 kernel).
const RATIO_TOL: f64 = 0.1;
/// Most negative line ∩ conic discriminant, relative to its terms, still read as a tangent point.
const DISC_TOL: f64 = 0.1;
/// Most Newton steps on the distance equations (they stop at NEWTON_STOP; near a double root Newton converges only
/// linearly, which is what the headroom is for).
const NEWTON_STEPS: usize = 40;
/// Relative residual Σ|r| / Σa below which Newton stops, and the one a solution must reach (f32: 1e-7, 1e-4).
const NEWTON_STOP: f64 = 1e-15;
const MAX_RESIDUAL: f64 = 1e-8;
/// Two solutions whose depths agree within this (relative) are one: tight, so the two solutions of a near-double
/// root stay two (the f32 kernel uses 1e-4, what its unpolished depths are good to).
const SAME_DEPTH: f64 = 1e-8;
/// Eigenframe re-solves of γ (each of two safeguarded Newton steps).
const FRAME_PASSES: usize = 4;
/// Below this eigenvalue ratio, or with a root quality q above FAN_Q·(1 + |γ|), the lines are also seeded as a
/// fan (tilts FAN_TILT_SMALL and FAN_TILT_LARGE towards e1 and e2): as the f32 kernel.
const FAN_RATIO: f64 = 1e-2;
const FAN_Q: f64 = 1e-4;
const FAN_TILT_SMALL: f64 = 0.02;
const FAN_TILT_LARGE: f64 = 0.06;

/// Solves P3P from the first three correspondences of `bearings` (unit vectors in the camera frame; they are
/// normalised again here) and `points` (model frame): every pose with λ_i·bearing_i = R·point_i + t, λ_i > 0 is
/// written to `out` (cleared first), at most 4. Returns the number of solutions. Fewer than three
/// correspondences, non-finite input, coincident bearings or points, and collinear points give 0.
pub fn p3p(bearings: &[Vector3<f64>], points: &[Vector3<f64>], out: &mut Vec<Pose>) -> usize {
    out.clear();
    if bearings.len() < 3 || points.len() < 3 {
        return 0;
    }
    let mut y = [Vector3::zeros(); 3];
    for i in 0..3 {
        let n = bearings[i].norm();
        if !(n.is_finite() && n > 0.0) || !points[i].iter().all(|v| v.is_finite()) {
            return 0;
        }
        y[i] = bearings[i] / n;
    }
    let x = [points[0], points[1], points[2]];
    // Normalised model points: shifted to x0, unit RMS pairwise distance.
    let ms = ((x[0] - x[1]).norm_squared() + (x[0] - x[2]).norm_squared() + (x[1] - x[2]).norm_squared()) / 3.0;
    if !(ms > 0.0 && ms.is_finite()) {
        return 0;
    }
    let scale = ms.sqrt();
    let (d12, d13, d23) = ((x[0] - x[1]) / scale, (x[0] - x[2]) / scale, (x[1] - x[2]) / scale);
    let (a12, a13, a23) = (d12.norm_squared(), d13.norm_squared(), d23.norm_squared());
    let (b12, b13, b23) = (y[0].dot(&y[1]), y[0].dot(&y[2]), y[1].dot(&y[2]));
    if [b12, b13, b23].iter().any(|b| b.abs() > MAX_BEARING_COS) {
        return 0;
    }
    let n_x = d12.cross(&d13);
    if !(a12 > 0.0 && a13 > 0.0 && a23 > 0.0) || n_x.norm_squared() <= MIN_SIN2_COLLINEAR * a12 * a13 {
        return 0;
    }
    // The two quadrics (λ1²−2b12λ1λ2+λ2²=a12 combined with the others) as matrices: λᵀ D1 λ = 0, λᵀ D2 λ = 0.
    let d1 = Matrix3::new(a23, -a23 * b12, 0.0, -a23 * b12, a23 - a12, a12 * b23, 0.0, a12 * b23, -a12);
    let d2 = Matrix3::new(a23, 0.0, -a23 * b13, 0.0, -a13, a13 * b23, -a23 * b13, a13 * b23, a23 - a13);
    // c_ij = 1 − b_ij = ½‖y_i − y_j‖² and s_ij = 1 − b_ij² = c_ij (2 − c_ij), without cancellation.
    let c =
        [(y[0] - y[1]).norm_squared() / 2.0, (y[0] - y[2]).norm_squared() / 2.0, (y[1] - y[2]).norm_squared() / 2.0];
    let sv = c.map(|c| c * (2.0 - c));
    // det(D1 + γ D2) = c3 γ³ + c2 γ² + c1 γ + c0 (Jacobi's formula for the middle terms).
    let c3 = -a13 * a23 * (a23 * sv[1] - a13 * sv[2]);
    let c2 = d1.component_mul(&cofactor(&d2)).sum();
    let c1 = d2.component_mul(&cofactor(&d1)).sum();
    let c0 = -a12 * a23 * (a23 * sv[0] - a12 * sv[2]);
    if !(c3.abs() > 0.0) {
        return 0;
    }
    // Candidate roots re-solved in their eigenframes, best-conditioned first; the next one is tried only while none
    // is a clean root, and the one Newton calls closest to a root wins.
    let (roots, n_roots) = cubic_candidates(c2 / c3, c1 / c3, c0 / c3);
    let mut best: Option<FrameRoot> = None;
    for &g in &roots[..n_roots] {
        if best.as_ref().is_some_and(|b| b.q <= FAN_Q * (1.0 + b.gamma.abs())) {
            break;
        }
        if let Some(f) = frame_solve(&d1, &d2, g) {
            if f.ratio >= -RATIO_TOL && best.as_ref().is_none_or(|b| f.q < b.q) {
                best = Some(f);
            }
        }
    }
    let Some(fs) = best else { return 0 };
    let (gamma, e0, e1, ratio) = (fs.gamma, fs.e0, fs.e1, fs.ratio);
    let s0 = ratio.max(0.0).sqrt();
    // The second conic: the pencil member farther from D0 = D1 + γ D2.
    let k = if gamma.abs() * d2.norm() > d1.norm() { d1 } else { d2 };
    let xx = Matrix3::from_columns(&[d12, d13, n_x]);
    let Some(xx_inv) = xx.try_inverse() else { return 0 };
    let a = [a12, a13, a23];
    let mut lams: Vec<Vector3<f64>> = Vec::with_capacity(4);
    // The two lines e0 ∓ s0·e1 of the degenerate conic, plus, when D0 is nearly rank 1 or γ is no clean root, a
    // fan of lines tilted towards e1 and e2 (as the f32 kernel; every seed still has to pass Newton's residual check).
    let mut lines = [Vector3::zeros(); 10];
    lines[0] = e0 - e1 * s0;
    lines[1] = e0 + e1 * s0;
    let mut n_lines = if s0 == 0.0 { 1 } else { 2 };
    if ratio < FAN_RATIO || fs.q > FAN_Q * (1.0 + gamma.abs()) {
        let e2 = e0.cross(&e1);
        for h in [FAN_TILT_SMALL, FAN_TILT_LARGE] {
            lines[n_lines..n_lines + 4].copy_from_slice(&[e0 + e1 * h, e0 - e1 * h, e0 + e2 * h, e0 - e2 * h]);
            n_lines += 4;
        }
    }
    for line in &lines[..n_lines] {
        // The line u·λ = 0, parametrised as λ ∝ t·p + q with p, q orthonormal and orthogonal to u.
        let u = line.normalize();
        let axis = if u.y.abs() <= u.x.abs() && u.y.abs() <= u.z.abs() {
            Vector3::y()
        } else if u.z.abs() <= u.x.abs() && u.z.abs() <= u.y.abs() {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let p = u.cross(&axis).normalize();
        let q = u.cross(&p);
        // (t p + q)ᵀ K (t p + q) = A t² + 2B t + C = 0.
        let (qa, qb, qc) = (p.dot(&(k * p)), p.dot(&(k * q)), q.dot(&(k * q)));
        let disc = qb * qb - qa * qc;
        if !(disc >= -DISC_TOL * (qb * qb + (qa * qc).abs())) {
            continue;
        }
        let r1 = -(qb + if qb >= 0.0 { 1.0 } else { -1.0 } * disc.max(0.0).sqrt());
        if r1 == 0.0 {
            continue;
        }
        // Roots t = r1/A, C/r1 (or, when |C| > |A|, 1/t = r1/C, A/r1) without cancellation.
        let dirs = if qa.abs() >= qc.abs() {
            [p * (r1 / qa) + q, p * (qc / r1) + q]
        } else {
            [p + q * (r1 / qc), p + q * (qa / r1)]
        };
        for d in dirs {
            if !d.iter().all(|v| v.is_finite()) {
                continue;
            }
            // Depth scale from the distance equation with the largest a_ij.
            let pair = |i: usize, j: usize, c: f64| (d[i] - d[j]).powi(2) + 2.0 * d[i] * d[j] * c;
            let (qd, ad) = if a23 > a12 && a23 > a13 {
                (pair(1, 2, c[2]), a23)
            } else if a13 > a12 {
                (pair(0, 2, c[1]), a13)
            } else {
                (pair(0, 1, c[0]), a12)
            };
            if !(qd > 0.0) {
                continue;
            }
            let mut l = d * (ad / qd).sqrt();
            if l.sum() < 0.0 {
                l = -l;
            }
            if !(l.iter().all(|v| *v >= 0.0 && v.is_finite())) {
                continue;
            }
            let (l, res) = refine_lambda(l, a, c);
            if !(l.iter().all(|v| *v > 0.0)) || !(res <= MAX_RESIDUAL * (a12 + a13 + a23)) {
                continue;
            }
            if lams.iter().any(|o| (o - l).amax() <= SAME_DEPTH * l.amax()) || out.len() >= 4 {
                continue;
            }
            let v1 = y[0] * l[0] - y[1] * l[1];
            let v2 = y[0] * l[0] - y[2] * l[2];
            let r = Matrix3::from_columns(&[v1, v2, v1.cross(&v2)]) * xx_inv;
            // Back to the caller's units: t = s·t' − R·x0 with t' = λ1'·y0 (the shifted x0 is the origin).
            let t = y[0] * (l[0] * scale) - r * x[0];
            if r.iter().chain(t.iter()).all(|v| v.is_finite()) {
                lams.push(l);
                out.push(Pose::new(r, t));
            }
        }
    }
    out.len()
}

/// The cofactor matrix (for symmetric M it equals the adjugate): columns are cross products of M's columns.
fn cofactor(m: &Matrix3<f64>) -> Matrix3<f64> {
    let (c0, c1, c2) = (m.column(0).into_owned(), m.column(1).into_owned(), m.column(2).into_owned());
    Matrix3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)])
}

/// Newton steps on γ³ + p2 γ² + p1 γ + p0 from `g`, each kept only if |p| decreases.
fn cubic_newton(p2: f64, p1: f64, p0: f64, mut g: f64) -> f64 {
    let f = |g: f64| ((g + p2) * g + p1) * g + p0;
    let dp = |g: f64| (3.0 * g + 2.0 * p2) * g + p1;
    let mut fg = f(g);
    for _ in 0..4 {
        let df = dp(g);
        if df == 0.0 {
            break;
        }
        let n = g - fg / df;
        let fnew = f(n);
        if !(fnew.abs() < fg.abs()) {
            break;
        }
        (g, fg) = (n, fnew);
    }
    g
}

/// Candidate real roots of γ³ + p2 γ² + p1 γ + p0, Newton-polished, largest |p'| first: the three of the trigonometric form, or
/// Cardano's real root plus the real part of its complex pair (next to a near-double pair a real root may come out
/// complex in finite precision; the eigenframe re-solve decides which candidate is a root).
/// Returns the candidates and their count.
fn cubic_candidates(p2: f64, p1: f64, p0: f64) -> ([f64; 3], usize) {
    let a = p1 - p2 * p2 / 3.0;
    let b = (2.0 * p2 * p2 * p2 - 9.0 * p2 * p1) / 27.0 + p0;
    let c = b * b / 4.0 + a * a * a / 27.0;
    let (mut g, n) = if c > 0.0 {
        let c = c.sqrt();
        let hb = -0.5 * b;
        let uv = (hb + c).cbrt() + (hb - c).cbrt();
        ([uv - p2 / 3.0, -0.5 * uv - p2 / 3.0, 0.0], 2)
    } else if a < 0.0 {
        let arg = (3.0 * b / (2.0 * a) * (-3.0 / a).sqrt()).clamp(-1.0, 1.0);
        let (amp, th) = (2.0 * (-a / 3.0).sqrt(), arg.acos() / 3.0);
        (std::array::from_fn(|k| amp * (th - 2.0943951023931953 * k as f64).cos() - p2 / 3.0), 3)
    } else {
        ([-p2 / 3.0, 0.0, 0.0], 1) // triple root
    };
    let mut kept = 0;
    for k in 0..n {
        let r = cubic_newton(p2, p1, p0, g[k]);
        if r.is_finite() {
            g[kept] = r;
            kept += 1;
        }
    }
    // Best-conditioned (largest |p'|) first.
    let dp = |g: f64| ((3.0 * g + 2.0 * p2) * g + p1).abs();
    g[..kept].sort_by(|a, b| dp(*b).total_cmp(&dp(*a)));
    (g, kept)
}

/// A root γ of det(D1 + γ D2) re-solved in its eigenframe, with the two non-zero eigenvectors (world frame), their
/// ratio −σ2/σ1, and q = |f/f'| at γ in the final frame (≈ rounding for a root; large where γ sits at a local
/// minimum of |det| that is no root).
struct FrameRoot {
    gamma: f64,
    q: f64,
    e0: Vector3<f64>,
    e1: Vector3<f64>,
    ratio: f64,
}

/// Re-solves det(D1 + γ D2) = 0 in the eigenframe F of the current estimate, the frame following γ: when
/// D1 + γ D2 is close to rank 1 the root is ill-conditioned in the expanded cubic, while in F the small
/// eigenvalues are plain matrix entries.
fn frame_solve(d1: &Matrix3<f64>, d2: &Matrix3<f64>, mut gamma: f64) -> Option<FrameRoot> {
    let mut frame = Matrix3::identity();
    let mut eig = eig_known_zero(&(d1 + d2 * gamma))?;
    let mut q = f64::INFINITY;
    for _ in 0..FRAME_PASSES {
        let f0 = frame * eig.0;
        let f1e = frame * eig.1;
        let f1 = (f1e - f0 * f1e.dot(&f0)).normalize();
        frame = Matrix3::from_columns(&[f0, f1, f0.cross(&f1)]);
        let (ad1, ad2) = (frame.transpose() * d1 * frame, frame.transpose() * d2 * frame);
        let dfn = |g: f64| cofactor(&(ad1 + ad2 * g)).component_mul(&ad2).sum();
        let mut fg = (ad1 + ad2 * gamma).determinant();
        let mut dfg = dfn(gamma);
        for _ in 0..2 {
            if dfg == 0.0 {
                break;
            }
            let ng = gamma - fg / dfg;
            let nf = (ad1 + ad2 * ng).determinant();
            if !(nf.abs() < fg.abs()) {
                break;
            }
            (gamma, fg, dfg) = (ng, nf, dfn(ng));
        }
        q = if fg == 0.0 {
            0.0
        } else if dfg != 0.0 {
            (fg / dfg).abs()
        } else {
            f64::INFINITY
        };
        eig = eig_known_zero(&(ad1 + ad2 * gamma))?;
    }
    gamma.is_finite().then(|| FrameRoot { gamma, q, e0: frame * eig.0, e1: frame * eig.1, ratio: -eig.3 / eig.2 })
}

/// Eigenpairs of the two non-zero eigenvalues of a symmetric 3×3 `m` known to be singular, largest |σ| first:
/// σ² + p1 σ + p0 = 0 with p1 = −tr M and p0 the sum of principal 2×2 minors; each eigenvector is the longest
/// cross product of two rows of M − σI. None when the eigenvalues are complex or an eigenvector is undefined.
fn eig_known_zero(m: &Matrix3<f64>) -> Option<(Vector3<f64>, Vector3<f64>, f64, f64)> {
    let p1 = -m[(0, 0)] - m[(1, 1)] - m[(2, 2)];
    let p0 = -m[(0, 1)] * m[(0, 1)] - m[(0, 2)] * m[(0, 2)] - m[(1, 2)] * m[(1, 2)]
        + m[(0, 0)] * (m[(1, 1)] + m[(2, 2)])
        + m[(1, 1)] * m[(2, 2)];
    let disc2 = p1 * p1 / 4.0 - p0;
    if !(disc2 >= -1e-4 * p1 * p1) {
        return None;
    }
    let disc = disc2.max(0.0).sqrt();
    let (mut s1, mut s2) = (-p1 / 2.0 + disc, -p1 / 2.0 - disc);
    if s1.abs() < s2.abs() {
        std::mem::swap(&mut s1, &mut s2);
    }
    if !(s1.abs() > 0.0) {
        return None;
    }
    let vec_for = |s: f64| -> Option<Vector3<f64>> {
        let r = m - Matrix3::identity() * s;
        let (r0, r1, r2) = (r.row(0).transpose(), r.row(1).transpose(), r.row(2).transpose());
        let v = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)]
            .into_iter()
            .fold(Vector3::zeros(), |b: Vector3<f64>, v| if v.norm_squared() > b.norm_squared() { v } else { b });
        let v = v / v.norm();
        v.iter().all(|x| x.is_finite()).then_some(v)
    };
    Some((vec_for(s1)?, vec_for(s2)?, s1, s2))
}

/// Newton on the three distance equations r_ij = (λi − λj)² + 2λiλj·c_ij − a_ij (c_ij = 1 − b_ij, the form that
/// stays exact for close rays), with the closed-form inverse of their sparse Jacobian; stops early once
/// Σ|r| ≤ NEWTON_STOP·Σa. Returns λ and its Σ|r|.
fn refine_lambda(l: Vector3<f64>, a: [f64; 3], c: [f64; 3]) -> (Vector3<f64>, f64) {
    let [a12, a13, a23] = a;
    let resid = |l: &Vector3<f64>| {
        let (d12, d13, d23) = (l[0] - l[1], l[0] - l[2], l[1] - l[2]);
        [
            d12 * d12 + 2.0 * l[0] * l[1] * c[0] - a12,
            d13 * d13 + 2.0 * l[0] * l[2] * c[1] - a13,
            d23 * d23 + 2.0 * l[1] * l[2] * c[2] - a23,
        ]
    };
    let mut l = l;
    for _ in 0..NEWTON_STEPS {
        let [r1, r2, r3] = resid(&l);
        if r1.abs() + r2.abs() + r3.abs() <= NEWTON_STOP * (a12 + a13 + a23) {
            break;
        }
        let (d12, d13, d23) = (l[0] - l[1], l[0] - l[2], l[1] - l[2]);
        let (x11, x12) = (d12 + l[1] * c[0], -d12 + l[0] * c[0]);
        let (x21, x23) = (d13 + l[2] * c[1], -d13 + l[0] * c[1]);
        let (x32, x33) = (d23 + l[2] * c[2], -d23 + l[1] * c[2]);
        let det = x11 * x23 * x32 + x12 * x21 * x33;
        if det == 0.0 {
            break;
        }
        let h = 0.5 / det;
        let n = l + Vector3::new(
            (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h,
            (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h,
            (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h,
        );
        if !n.iter().all(|v| v.is_finite()) {
            break;
        }
        l = n;
    }
    let r = resid(&l);
    (l, r[0].abs() + r[1].abs() + r[2].abs())
}

/// One P3P problem as the GPU reads it: three unit bearings and three model points, each padded to vec4.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuProblem {
    /// Bearings (x, y, z, 0).
    pub bearings: [[f32; 4]; 3],
    /// Model points (x, y, z, 0).
    pub points: [[f32; 4]; 3],
}

impl GpuProblem {
    /// From f64 vectors (rounded to f32).
    pub fn new(bearings: &[Vector3<f64>; 3], points: &[Vector3<f64>; 3]) -> Self {
        let v = |p: &Vector3<f64>| [p.x as f32, p.y as f32, p.z as f32, 0.0];
        GpuProblem { bearings: bearings.each_ref().map(v), points: points.each_ref().map(v) }
    }
}

/// One GPU solution slot: rows of [R | t] (row-major R, t in the fourth column).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuSolution {
    /// Row i is (R_i0, R_i1, R_i2, t_i).
    pub rt: [[f32; 4]; 3],
}

impl GpuSolution {
    /// As an f64 pose.
    pub fn pose(&self) -> Pose {
        let r = Matrix3::from_fn(|i, j| self.rt[i][j] as f64);
        let t = Vector3::new(self.rt[0][3] as f64, self.rt[1][3] as f64, self.rt[2][3] as f64);
        Pose::new(r, t)
    }
}

/// Solves many P3P problems on the GPU (f32): per problem, up to 4 poses. Returns one Vec per problem.
/// The uniform of src/hypotheses/p3p.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct P3pSolveParams {
    n: u32,
    groups_x: u32,
    /// Must be 0: read by the kernel's compensated arithmetic so the compiler cannot fold it.
    opaque_zero: u32,
    _pad1: u32,
}

/// The Rust twins of p3p_solve.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    use crate::gpu::layout::gpu_twin;
    let f = "hypotheses/p3p.wgsl";
    vec![
        gpu_twin!(GpuProblem, f, "Problem", [bearings, points]),
        gpu_twin!(GpuSolution, f, "Solution", [rt]),
        gpu_twin!(P3pSolveParams, f, "Params", [n, groups_x, opaque_zero, _pad1]),
    ]
}

/// Problems are dispatched in chunks that stay within the device's binding and workgroup limits.
pub fn solve_gpu(ctx: &GpuContext, problems: &[GpuProblem]) -> Result<Vec<Vec<Pose>>> {
    let (sols, counts) = solve_gpu_raw(ctx, problems)?;
    Ok(counts
        .iter()
        .enumerate()
        .map(|(i, &c)| (0..c.min(4) as usize).map(|k| sols[i * 4 + k].pose()).collect())
        .collect())
}

/// As [`solve_gpu`], returning the raw slots (4 per problem, unwritten slots poisoned with NaN) and counts
/// (poisoned with u32::MAX before the dispatch, so an unwritten problem is visible).
pub fn solve_gpu_raw(ctx: &GpuContext, problems: &[GpuProblem]) -> Result<(Vec<GpuSolution>, Vec<u32>)> {
    solve_gpu_raw_with(ctx, "hypotheses/p3p_solve", crate::gpu::shaders::HYPOTHESES_P3P, problems)
}

/// [`solve_gpu_raw`] with the kernel compiled from `source` (resolved like any kernel file) under the cache name
/// `kernel_name` (same bindings as src/hypotheses/p3p.wgsl): lets diagnostics run a modified solver
/// without rebuilding the crate.
#[doc(hidden)]
pub fn solve_gpu_raw_with(
    ctx: &GpuContext,
    kernel_name: &'static str,
    source: &str,
    problems: &[GpuProblem],
) -> Result<(Vec<GpuSolution>, Vec<u32>)> {
    const WG: u32 = 64;
    if problems.is_empty() {
        return Ok((Vec::new(), Vec::new()));
    }
    use Binding::*;
    let kernel = ctx.pipelines.kernel(
        &ctx.device,
        kernel_name,
        source,
        "main",
        &[StorageRead, StorageReadWrite, StorageReadWrite, Uniform],
    );
    // Largest chunk whose 4-slot output fits one binding.
    let per_sol = std::mem::size_of::<GpuSolution>() as u64 * 4;
    let max_chunk = (ctx.work_limits.max_binding_bytes / per_sol).clamp(1, 1 << 22) as usize;
    let max_chunk = max_chunk / WG as usize * WG as usize;
    let mut all_sols = Vec::with_capacity(problems.len() * 4);
    let mut all_counts = Vec::with_capacity(problems.len());
    for chunk in problems.chunks(max_chunk.max(WG as usize)) {
        let n = chunk.len();
        let input = GpuBuffer::from_slice(ctx, "p3p problems", chunk)?;
        let nan = GpuSolution { rt: [[f32::NAN; 4]; 3] };
        let sols = GpuBuffer::filled(ctx, "p3p solutions", n * 4, nan)?;
        let counts = GpuBuffer::filled(ctx, "p3p counts", n, u32::MAX)?;
        let (gx, gy) = workgroup_grid((n as u32).div_ceil(WG), &ctx.work_limits);
        dispatch(
            ctx,
            &kernel,
            "p3p solve",
            &[Bind::whole(&input.buffer), Bind::whole(&sols.buffer), Bind::whole(&counts.buffer)],
            &P3pSolveParams { n: n as u32, groups_x: gx, opaque_zero: 0, _pad1: 0 },
            Groups::Xy(gx, gy),
        )?;
        all_sols.extend(sols.read(ctx)?);
        let c = counts.read(ctx)?;
        if let Some(i) = c.iter().position(|&c| c > 4) {
            return Err(Error::gpu("p3p solve", format!("problem {i} was not written (count {})", c[i])));
        }
        all_counts.extend(c);
    }
    Ok((all_sols, all_counts))
}

/// A P3P problem with its true pose, for tests and benches.
#[derive(Clone, Debug)]
pub struct RandomProblem {
    /// Unit bearings in the camera frame.
    pub bearings: [Vector3<f64>; 3],
    /// Model points.
    pub points: [Vector3<f64>; 3],
    /// The pose that generated them.
    pub truth: Pose,
}

/// A well-conditioned random problem as in the Lambda Twist paper's benchmark: camera-frame points uniform in
/// [−2, 2]² × [2, 10] (in units of `scale_mm`), a uniform random rotation, a translation uniform in [−1, 1]³·5 (same
/// units); model points X = Rᵀ(x_cam − t).
pub fn random_problem(rng: &mut crate::rng::CounterRng, scale_mm: f64) -> RandomProblem {
    let r = crate::geometry::rotation::random_rotation(rng);
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
    let t = Vector3::new(u(-5.0, 5.0), u(-5.0, 5.0), u(-5.0, 5.0)) * scale_mm;
    let cam: [Vector3<f64>; 3] =
        std::array::from_fn(|_| Vector3::new(u(-2.0, 2.0), u(-2.0, 2.0), u(2.0, 10.0)) * scale_mm);
    let points = cam.map(|c| r.transpose() * (c - t));
    RandomProblem { bearings: cam.map(|c| c.normalize()), points, truth: Pose::new(r, t) }
}

/// Rotation error (rad) and relative translation error of the solution in `sols` closest to `truth`
/// (∞ for none).
pub fn best_error(sols: &[Pose], truth: &Pose) -> (f64, f64) {
    sols.iter()
        .map(|s| {
            let rot = crate::geometry::rotation::geodesic_angle_rad(&s.r, &truth.r);
            let tr = (s.t_mm - truth.t_mm).norm() / truth.t_mm.norm().max(1e-300);
            (rot, tr)
        })
        .fold((f64::INFINITY, f64::INFINITY), |a, b| if b.0 + b.1 < a.0 + a.1 { b } else { a })
}
