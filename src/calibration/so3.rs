//! SO(3)-aware calibration: rotation treated as a rotation, not as 9, 4 or 3 separate numbers. Takes one
//! detection's aligned member rotations (and translations) and the aligned GT; gives a Gaussian on the tangent
//! space so(3) at the mean rotation (and a full 3×3 Gaussian of the translation), the GT's squared Mahalanobis
//! distance d², and d²'s χ²(3) CDF value, which is uniform on [0, 1] when the Gaussians are calibrated. Over a
//! data set those values give the same reliability diagram and UCS as the per-component Gaussians
//! ([`pit_ucs`]): p̂(p) is the share of GT poses inside the p-probability ellipsoid of their ensemble.
//!
//! Conventions:
//! - Log map at the mean: ξ_i = log(R̄ᵀ·R_i) ∈ ℝ³ (rad, body frame: R_i = R̄·exp(\[ξ_i\]×)), R̄ the ensemble's mean
//!   rotation (chordal by default), each R_i aligned through the object's symmetries; ξ_gt likewise for the
//!   aligned GT. The Gaussian is N(ξ̄, Σ) with ξ̄ the mean of the ξ_i and Σ their covariance with the statistics'
//!   ddof (0 = ÷N, as the per-component σ); the translation's is N(t̄, Σ_t) over the members' t (mm).
//! - d² = (x − μ)ᵀ Σ⁻¹ (x − μ) (Cholesky); the calibration value is F_χ²(3)(d²) = erf(√(d²/2)) −
//!   √(2d²/π)·e^(−d²/2).
//! - **Continuous symmetries**: aligning the members (and the GT) through a continuous symmetry about the model
//!   axis a removes every rotation about a, so the log-map coordinates along a carry no information (they are ~0
//!   for every member). The rotation Gaussian then lives on the k = 2 directions ⊥ a (the body-frame tangent
//!   direction of a rotation about the model axis a is a itself) and d² follows χ²(2), CDF 1 − e^(−d²/2).
//! - **Degenerate covariances** (fewer than k + 1 members — N points span at most N − 1 dimensions, so 4 for
//!   k = 3 — or a smallest eigenvalue below the floor, e.g. members that agree exactly) are regularised as
//!   Σ + λ·I with λ = max(floor, [`REGULARISER_SHARE`]·tr Σ / k), floor = [`ROTATION_VARIANCE_FLOOR_RAD2`] or
//!   [`TRANSLATION_VARIANCE_FLOOR_MM2`], and counted (`regularised`); d² is then finite, never NaN.
//! - A finite ensemble: if the GT were one more draw from the members' own distribution, d² would not be χ²(3)
//!   but Hotelling's T²: (N − k)/(k(N − 1))·N/(N + 1)·d²₁ ~ F(k, N − k), with d²₁ under the ddof-1 covariance.
//!   [`exchangeable_cdf`] gives that CDF (N > k, not regularised) so small-N effects can be told apart from
//!   real miscalibration.

use super::reliability::{ProportionType, ReliabilityDiagram};
use super::ucs::{ucs_from_diagram, ucs_levels, Ucs};
use crate::geometry::rotation::rotvec_from_matrix;
use crate::{Error, Result};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use std::f64::consts::PI;

/// Variance floor of the rotation Gaussian, rad²: (1 mrad)², 0.057°, far below any RGB pose spread.
pub const ROTATION_VARIANCE_FLOOR_RAD2: f64 = 1e-6;

/// Variance floor of the translation Gaussian, mm²: (0.01 mm)².
pub const TRANSLATION_VARIANCE_FLOOR_MM2: f64 = 1e-4;

/// The regulariser's share of the mean variance tr Σ / 3 (1 %: a shrinkage towards the isotropic Gaussian).
pub const REGULARISER_SHARE: f64 = 0.01;

/// A Gaussian of an ensemble's 3-D samples over the directions that are observable: all of ℝ³, or the
/// orthogonal complement of the given fixed axes (a continuous symmetry's axis, about which the alignment has
/// already removed every rotation), k = 3 − rank(axes) dimensions.
#[derive(Clone, Debug, PartialEq)]
pub struct Gaussian3 {
    /// Mean μ (ℝ³).
    pub mean: Vector3<f64>,
    /// Orthonormal basis of the observable directions (k vectors).
    pub basis: Vec<Vector3<f64>>,
    /// Covariance in that basis (k × k), as used (regularised when degenerate).
    pub cov: DMatrix<f64>,
    /// Number of samples N.
    pub samples: usize,
    /// The ddof of the covariance.
    pub ddof: usize,
    /// λ added to the diagonal; 0 when the covariance was not degenerate.
    pub regulariser: f64,
}

/// An orthonormal basis of the complement of `axes` in ℝ³ (Gram–Schmidt on the axes, then on e_x, e_y, e_z).
fn complement_basis(axes: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let mut all: Vec<Vector3<f64>> = Vec::new();
    let mut fixed = 0;
    for (i, v) in axes.iter().copied().chain([Vector3::x(), Vector3::y(), Vector3::z()]).enumerate() {
        let w = all.iter().fold(v, |w, b| w - b * b.dot(&w));
        if w.norm() > 1e-9 * v.norm() && all.len() < 3 {
            all.push(w.normalize());
            fixed += usize::from(i < axes.len());
        }
    }
    all.split_off(fixed)
}

impl Gaussian3 {
    /// Mean and covariance (÷(N − ddof)) of `samples` over the complement of `fixed_axes` (none: all of ℝ³),
    /// regularised when degenerate (see the module docs) with the given variance `floor`. Errors: N ≤ ddof,
    /// non-finite samples, a floor that is not finite and > 0, fixed axes that leave no direction.
    pub fn from_samples(
        what: &str,
        samples: &[Vector3<f64>],
        ddof: usize,
        floor: f64,
        fixed_axes: &[Vector3<f64>],
    ) -> Result<Gaussian3> {
        if samples.len() <= ddof || samples.is_empty() {
            return Err(Error::invalid(
                what,
                format!("{} sample(s) cannot give a covariance with ddof = {ddof}", samples.len()),
            ));
        }
        if !(floor.is_finite() && floor > 0.0) {
            return Err(Error::invalid(
                format!("{what} variance floor"),
                format!("must be finite and > 0, got {floor}"),
            ));
        }
        if let Some(i) = samples.iter().position(|s| !s.iter().all(|v| v.is_finite())) {
            return Err(Error::invalid(format!("{what}[{i}]"), "non-finite sample"));
        }
        let basis = complement_basis(fixed_axes);
        let k = basis.len();
        if k == 0 {
            return Err(Error::invalid(what, "the fixed axes leave no observable direction"));
        }
        let n = samples.len() as f64;
        let mean = samples.iter().sum::<Vector3<f64>>() / n;
        let mut cov = DMatrix::<f64>::zeros(k, k);
        for s in samples {
            let d = DVector::from_iterator(k, basis.iter().map(|b| b.dot(&(s - mean))));
            cov += &d * d.transpose();
        }
        cov /= n - ddof as f64;
        let min_eig = cov.clone().symmetric_eigenvalues().min();
        let degenerate = samples.len() < k + 1 || min_eig.is_nan() || min_eig < floor;
        let regulariser = if degenerate { floor.max(REGULARISER_SHARE * cov.trace() / k as f64) } else { 0.0 };
        if !(regulariser.is_finite() && cov.iter().all(|v| v.is_finite())) {
            return Err(Error::invalid(what, "covariance beyond the f64 range"));
        }
        for i in 0..k {
            cov[(i, i)] += regulariser;
        }
        Ok(Gaussian3 { mean, basis, cov, samples: samples.len(), ddof, regulariser })
    }

    /// Observable dimensions k (the χ² degrees of freedom).
    pub fn dims(&self) -> usize {
        self.basis.len()
    }

    /// Whether the covariance was regularised.
    pub fn regularised(&self) -> bool {
        self.regulariser > 0.0
    }

    /// The same Gaussian with the covariance scaled by s² (σ' = s·σ along every axis).
    pub fn scaled(&self, s: f64) -> Gaussian3 {
        Gaussian3 { cov: &self.cov * (s * s), ..self.clone() }
    }

    /// (x − μ)ᵀ Σ⁻¹ (x − μ) over the observable directions. Errors when Σ is not positive definite (only for
    /// non-finite or overflowing input).
    pub fn mahalanobis2(&self, x: &Vector3<f64>) -> Result<f64> {
        let chol = self
            .cov
            .clone()
            .cholesky()
            .ok_or_else(|| Error::invalid("covariance", format!("not positive definite: {}", self.cov)))?;
        let d = DVector::from_iterator(self.dims(), self.basis.iter().map(|b| b.dot(&(x - self.mean))));
        let y = chol.solve(&d);
        let d2 = d.dot(&y);
        if !d2.is_finite() {
            return Err(Error::invalid("Mahalanobis distance", format!("not finite for x − μ = {:?}", x - self.mean)));
        }
        Ok(d2.max(0.0))
    }

    /// Negative log density at x over the observable directions: ½·(k ln 2π + ln det Σ + d²).
    pub fn nll(&self, x: &Vector3<f64>) -> Result<f64> {
        let d2 = self.mahalanobis2(x)?;
        let k = self.dims() as f64;
        Ok(0.5 * (k * (2.0 * PI).ln() + self.cov.determinant().ln() + d2))
    }

    /// The χ²(k) CDF of d² (uniform when calibrated).
    pub fn cdf(&self, d2: f64) -> f64 {
        chi2_cdf(self.dims(), d2)
    }

    /// The finite-ensemble reference CDF of d² ([`exchangeable_cdf`]); None when regularised or N < k + 1.
    pub fn exchangeable(&self, d2: f64) -> Option<f64> {
        if self.regularised() {
            return None;
        }
        exchangeable_cdf(d2, self.samples, self.ddof, self.dims())
    }
}

/// ξ_i = log(R̄ᵀ·R_i) for each rotation (rad), the tangent coordinates at `mean_r`.
pub fn tangent_at(mean_r: &Matrix3<f64>, rotations: &[Matrix3<f64>]) -> Vec<Vector3<f64>> {
    rotations.iter().map(|r| rotvec_from_matrix(&(mean_r.transpose() * r))).collect()
}

/// The χ²(3) CDF: erf(√(x/2)) − √(2x/π)·e^(−x/2); 0 for x ≤ 0, 1 for +∞.
pub fn chi2_3_cdf(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return 0.0;
    }
    if x == f64::INFINITY {
        return 1.0;
    }
    let a = (0.5 * x).sqrt();
    // statrs' erf (as the crate's Φ) is accurate to ~3e-11 absolute near a = 0.7.
    let v = statrs::function::erf::erf(a) - (2.0 * x / PI).sqrt() * (-0.5 * x).exp();
    v.clamp(0.0, 1.0)
}

/// The χ²(k) CDF for k = 1, 2, 3: erf(√(x/2)), 1 − e^(−x/2), [`chi2_3_cdf`]; the regularised lower incomplete
/// gamma function otherwise.
pub fn chi2_cdf(k: usize, x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return 0.0;
    }
    if x == f64::INFINITY {
        return 1.0;
    }
    match k {
        1 => statrs::function::erf::erf((0.5 * x).sqrt()),
        2 => -(-0.5 * x).exp_m1(),
        3 => chi2_3_cdf(x),
        _ => statrs::function::gamma::gamma_lr(0.5 * k as f64, 0.5 * x),
    }
    .clamp(0.0, 1.0)
}

/// The CDF of d² (k dimensions, covariance with `ddof`) for a GT that is one more draw from the N members' own
/// Gaussian: F(k, N − k) at (N − k)/(k(N − 1))·N/(N + 1)·d²₁, d²₁ = d²·(N − ddof)/(N − 1). `None` for N ≤ k.
pub fn exchangeable_cdf(d2: f64, n: usize, ddof: usize, k: usize) -> Option<f64> {
    if k == 0 || n <= k || n <= ddof || n < 2 {
        return None;
    }
    let (nf, kf) = (n as f64, k as f64);
    let d2_1 = d2 * (nf - ddof as f64) / (nf - 1.0);
    let f = (nf - kf) / (kf * (nf - 1.0)) * nf / (nf + 1.0) * d2_1;
    if f <= 0.0 {
        return Some(0.0);
    }
    // F(d1, d2) CDF = I_{d1·f/(d1·f + d2)}(d1/2, d2/2).
    let x = kf * f / (kf * f + nf - kf);
    Some(statrs::function::beta::beta_reg(0.5 * kf, 0.5 * (nf - kf), x).clamp(0.0, 1.0))
}

/// The paper's reliability diagram and UCS of probability-integral-transform values u_t ∈ [0, 1] (CDF values
/// that are uniform when calibrated): p̂_j = share of u_t ≤ p_j at p_j = j·Δp, UCS = 1 − A/0.25. Errors: an empty
/// set, a value outside [0, 1] or NaN.
pub fn pit_ucs(u: &[f64], step_p: f64) -> Result<Ucs> {
    if u.is_empty() {
        return Err(Error::invalid("CDF values", "empty set"));
    }
    if let Some(i) = u.iter().position(|v| !(0.0..=1.0).contains(v)) {
        return Err(Error::invalid(format!("CDF values[{i}]"), format!("must lie in [0, 1], got {}", u[i])));
    }
    let levels = ucs_levels(step_p)?;
    let mut s = u.to_vec();
    s.sort_by(f64::total_cmp);
    let t = s.len() as f64;
    let observed = levels.iter().map(|&p| s.partition_point(|&v| v <= p) as f64 / t).collect();
    let diagram = ReliabilityDiagram { kind: ProportionType::Quantile, expected: levels, observed, count: s.len() };
    let (ucs, area) = ucs_from_diagram(&diagram)?;
    Ok(Ucs { ucs, area, diagram })
}

/// Kolmogorov–Smirnov statistic D = sup |F̂(u) − u| of values in [0, 1] against the uniform distribution.
pub fn ks_uniform(u: &[f64]) -> f64 {
    let mut s = u.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len() as f64;
    s.iter().enumerate().fold(0.0f64, |d, (i, &v)| d.max((i as f64 + 1.0) / n - v).max(v - i as f64 / n))
}
