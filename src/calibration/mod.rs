//! Calibration of Gaussian predictive distributions over a data set (CPU, f64). Takes, per data point t, a
//! predicted mean μ_t, a predicted standard deviation σ_t and the target y_t (e.g. one pose component over a
//! test set); gives reliability diagrams ([`reliability`]), the paper's uncertainty calibration score
//! ([`ucs`](mod@ucs)), the metrics of uncertainty-toolbox ([`metrics`]) and the paper's σ-simulation
//! ([`simulation`]).
//!
//! Conventions (named once, used everywhere here):
//! - The predictive distribution of point t is N(μ_t, σ_t²); F_t is its CDF, Φ the standard normal CDF.
//! - **Paper / Kuleshov reliability diagram** ([`reliability_diagram`]): p̂_j = |{t : F_t(y_t) ≤ p_j}| / T, with
//!   F_t(y_t) = Φ((y_t − μ_t)/σ_t); the "interval" variant counts |y_t − μ_t|/σ_t ≤ Φ⁻¹(0.5 + p_j/2).
//! - **uncertainty-toolbox conventions** ([`metrics`]): residual = y_pred − y_true (= μ − y, the opposite sign
//!   of the Kuleshov curve); expected proportions `linspace(0, 1, num_bins)` (endpoints included, default 100);
//!   "interval" counts |residual|/σ ≤ Φ⁻¹(0.5 + p/2), "quantile" counts residual/σ ≤ Φ⁻¹(p); sharpness is the
//!   RMS of σ (not its mean); NLL, CRPS, check and interval scores are means over the points ("scaled").
//! - Φ⁻¹(0) = −∞ and Φ⁻¹(1) = +∞ exactly, so the level p = 1 always counts every point and, for "quantile", the
//!   level p = 0 counts none.
//!
//! Edge cases: every function here rejects an empty set, mismatched lengths, any non-finite μ, σ or y, and any
//! σ ≤ 0, with an [`Error`] naming the array and the index. (A σ of 0 makes F_t a step function whose value at
//! y = μ is undefined, so it is refused rather than guessed; callers that pool many components, such as the
//! dataset evaluation, drop such entries explicitly and report how many.)
//!
//! Extreme but finite inputs ([`stable`]): (μ − y)/σ, means, σ² and the degree-1 scores are computed so that an
//! intermediate overflow or underflow never changes the result (μ = 1e308 with y = −1e308, σ = 1e-300 or 1e308
//! give the exact value to rounding). Where the exact metric itself is beyond f64 (the NLL of (μ − y)/σ = 1e300 is 5e599), the function
//! errors, naming the metric and the row with the largest contribution; a metric is never NaN or ±∞.

pub mod acts_plots;
pub mod detections;
pub mod evaluation;
pub mod failure;
pub mod metrics;
pub mod ranking;
pub mod recalibrate;
pub mod reliability;
pub mod simulation;
pub mod so3;
pub mod so3_report;
pub mod stable;
pub mod stage_plots;
pub mod stage_sweep;
pub mod stages;
pub mod ucs;

pub use metrics::{all_metrics, all_metrics_rows, MetricsConfig, ToolboxMetrics};
pub use reliability::{reliability_diagram, uniform_levels, ProportionType, ReliabilityDiagram};
pub use ucs::{ucs, ucs_from_diagram, ucs_levels, Ucs, A_MAX};

use crate::{Error, Result};
use std::f64::consts::{FRAC_1_SQRT_2, PI, SQRT_2};

/// Φ(z), the standard normal CDF, as 0.5·erfc(−z/√2) (accurate in both tails).
pub fn std_normal_cdf(z: f64) -> f64 {
    if z == f64::INFINITY {
        return 1.0;
    }
    if z == f64::NEG_INFINITY {
        return 0.0;
    }
    0.5 * statrs::function::erf::erfc(-z * FRAC_1_SQRT_2)
}

/// φ(z), the standard normal density.
pub fn std_normal_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * PI).sqrt()
}

/// Φ⁻¹(p) for p ∈ [0, 1] (scipy's `norm.ppf`): −∞ at 0, +∞ at 1, NaN outside [0, 1] or for NaN.
pub fn std_normal_ppf(p: f64) -> f64 {
    if p.is_nan() || !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    if p == 0.0 {
        return f64::NEG_INFINITY;
    }
    if p == 1.0 {
        return f64::INFINITY;
    }
    -SQRT_2 * statrs::function::erf::erfc_inv(2.0 * p)
}

/// Checks one calibration input set: same non-zero length, all finite, every σ > 0. Errors name the array
/// (`what.y_pred`, `what.y_std`, `what.y_true`) and the first bad index.
pub fn validate_inputs(what: &str, y_pred: &[f64], y_std: &[f64], y_true: &[f64]) -> Result<()> {
    if y_pred.is_empty() {
        return Err(Error::invalid(what, "empty set: at least one (y_pred, y_std, y_true) triple is needed"));
    }
    if y_std.len() != y_pred.len() {
        return Err(Error::shape(format!("{what}.y_std"), &[y_pred.len()], &[y_std.len()]));
    }
    if y_true.len() != y_pred.len() {
        return Err(Error::shape(format!("{what}.y_true"), &[y_pred.len()], &[y_true.len()]));
    }
    for (name, arr) in [("y_pred", y_pred), ("y_std", y_std), ("y_true", y_true)] {
        if let Some(i) = arr.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("{what}.{name}[{i}]"), format!("not finite: {}", arr[i])));
        }
    }
    if let Some(i) = y_std.iter().position(|&s| s <= 0.0) {
        return Err(Error::invalid(
            format!("{what}.y_std[{i}]"),
            format!("standard deviation must be > 0, got {}", y_std[i]),
        ));
    }
    Ok(())
}

/// `numpy.linspace(0, 1, n)`: n ≥ 2 evenly spaced levels with both endpoints (n = 1 gives \[0\], as numpy).
pub fn linspace01(n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![0.0],
        _ => {
            let d = 1.0 / (n - 1) as f64;
            (0..n).map(|i| if i + 1 == n { 1.0 } else { i as f64 * d }).collect()
        }
    }
}

/// `numpy.linspace(a, b, n)` with both endpoints, for the toolbox's check/interval score levels.
pub fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![a],
        _ => {
            let d = (b - a) / (n - 1) as f64;
            (0..n).map(|i| if i + 1 == n { b } else { a + i as f64 * d }).collect()
        }
    }
}
