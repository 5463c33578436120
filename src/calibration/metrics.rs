//! The calibration and scoring-rule metrics of uncertainty-toolbox (metrics_calibration.py,
//! metrics_scoring_rule.py), number for number with its definitions and defaults, plus Kuleshov's calibration
//! error and the paper's UCS in one call ([`all_metrics`]). Takes (y_pred, y_std, y_true); gives scalars.
//!
//! Toolbox conventions kept exactly: residual r = y_pred − y_true; expected proportions p = linspace(0, 1,
//! num_bins) (default 100); "interval" observed proportion = share with Φ⁻¹(0.5 − p/2) ≤ r/σ ≤ Φ⁻¹(0.5 + p/2)
//! (the miscalibration area uses the equivalent |r|/σ ≤ Φ⁻¹(0.5 + p/2), as the toolbox does); "quantile" = share
//! with r/σ ≤ Φ⁻¹(p). Sharpness = √mean(σ²). NLL = mean of −log N(r; 0, σ²). CRPS (closed form) = mean of
//! σ·(z(2Φ(z) − 1) + 2φ(z) − 1/√π), z = (y − μ)/σ. Check score: mean over q ∈ linspace(0.01, 0.99, 99) of
//! mean((𝟙(q̂ ≥ y) − q)(q̂ − y)), q̂ = μ + σΦ⁻¹(q). Interval score: mean over p ∈ linspace(0.01, 0.99, 99) of
//! mean((u − l) + 2/(1 − p)·(l − y)·𝟙(l > y) + 2/(1 − p)·(y − u)·𝟙(y > u)), [l, u] the central p-interval.
//! Kuleshov's calibration error: Σ_j (p_j − p̂_j)² with unit weights, p̂_j from the paper's quantile diagram
//! (F_t(y_t) ≤ p_j) at the same linspace(0, 1, num_bins) levels.

use super::reliability::{reliability_diagram, ProportionType};
use super::ucs::ucs;
use super::{linspace, linspace01, stable, std_normal_cdf, std_normal_pdf, std_normal_ppf, validate_inputs};
use crate::{Error, Result};
use serde::Serialize;
use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// Options of [`all_metrics`], defaulting to the toolbox's and the paper's values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricsConfig {
    /// Expected proportions linspace(0, 1, num_bins) for the calibration errors (toolbox default 100).
    pub num_bins: usize,
    /// Which proportions the calibration errors count (toolbox default "interval").
    pub prop_type: ProportionType,
    /// Δp of the UCS grid (paper: 0.1).
    pub ucs_step: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig { num_bins: 100, prop_type: ProportionType::Interval, ucs_step: 0.1 }
    }
}

/// Every metric of one prediction set (lower is better except `ucs`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ToolboxMetrics {
    /// Number of triples.
    pub count: usize,
    /// The paper's UCS (quantile diagram, Δp from the config).
    pub ucs: f64,
    /// Its trapezoidal area A.
    pub ucs_area: f64,
    /// Root-mean-squared calibration error.
    pub rms_cal: f64,
    /// Mean absolute calibration error (ECE).
    pub ma_cal: f64,
    /// Miscalibration area (exact trapezoids, crossings handled).
    pub miscal_area: f64,
    /// RMS of σ.
    pub sharpness: f64,
    /// Mean Gaussian negative log likelihood.
    pub nll: f64,
    /// Mean CRPS (closed form).
    pub crps: f64,
    /// Mean check (pinball) score over 99 quantiles.
    pub check: f64,
    /// Mean interval score over 99 central intervals.
    pub interval: f64,
    /// Kuleshov et al.'s Σ (p_j − p̂_j)².
    pub kuleshov_cal: f64,
}

/// Most expected proportions of the calibration errors: 10⁶ levels, 1e-6 apart (10⁴× the toolbox's default 100);
/// more only moves RMSCE / MACE / miscalibration area closer to their continuum limits, by O(1/bins). Costs two
/// f64 vectors (16 MB) and one binary search per level and metric.
pub const MAX_BINS: usize = 1_000_000;

fn check_bins(num_bins: usize) -> Result<()> {
    if num_bins < 2 {
        return Err(Error::invalid("bins", format!("need at least 2 expected proportions, got {num_bins}")));
    }
    if num_bins > MAX_BINS {
        return Err(Error::invalid("bins", format!("at most {MAX_BINS} expected proportions, got {num_bins}")));
    }
    Ok(())
}

fn sorted_normalised_residuals(y_pred: &[f64], y_std: &[f64], y_true: &[f64]) -> Vec<f64> {
    let mut z: Vec<f64> =
        (0..y_pred.len()).map(|i| stable::residual_over_std(y_pred[i], y_std[i], y_true[i])).collect();
    z.sort_by(f64::total_cmp);
    z
}

/// The toolbox's `get_proportion_lists(_vectorized)`: (expected, observed) proportions.
pub fn proportion_lists(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    num_bins: usize,
    prop_type: ProportionType,
) -> Result<(Vec<f64>, Vec<f64>)> {
    validate_inputs("proportions", y_pred, y_std, y_true)?;
    check_bins(num_bins)?;
    let z = sorted_normalised_residuals(y_pred, y_std, y_true);
    let n = z.len() as f64;
    let exp = linspace01(num_bins);
    let obs = exp
        .iter()
        .map(|&p| match prop_type {
            ProportionType::Interval => {
                let lo = std_normal_ppf(0.5 - p / 2.0);
                let hi = std_normal_ppf(0.5 + p / 2.0);
                (z.partition_point(|&v| v <= hi).saturating_sub(z.partition_point(|&v| v < lo))) as f64 / n
            }
            ProportionType::Quantile => {
                let b = std_normal_ppf(p);
                z.partition_point(|&v| v <= b) as f64 / n
            }
        })
        .collect();
    Ok((exp, obs))
}

/// The toolbox's `root_mean_squared_calibration_error`.
pub fn rms_calibration_error(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    num_bins: usize,
    prop_type: ProportionType,
) -> Result<f64> {
    let (e, o) = proportion_lists(y_pred, y_std, y_true, num_bins, prop_type)?;
    Ok((e.iter().zip(&o).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / e.len() as f64).sqrt())
}

/// The toolbox's `mean_absolute_calibration_error` (ECE).
pub fn mean_absolute_calibration_error(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    num_bins: usize,
    prop_type: ProportionType,
) -> Result<f64> {
    let (e, o) = proportion_lists(y_pred, y_std, y_true, num_bins, prop_type)?;
    Ok(e.iter().zip(&o).map(|(a, b)| (a - b).abs()).sum::<f64>() / e.len() as f64)
}

/// The toolbox's `miscalibration_area`: observed proportions as in its own body (interval: |r|/σ ≤
/// Φ⁻¹(0.5 + p/2)), then [`miscalibration_area_from_proportions`].
pub fn miscalibration_area(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    num_bins: usize,
    prop_type: ProportionType,
) -> Result<f64> {
    validate_inputs("miscalibration_area", y_pred, y_std, y_true)?;
    check_bins(num_bins)?;
    let exp = linspace01(num_bins);
    let n = y_pred.len() as f64;
    let mut m: Vec<f64> = match prop_type {
        ProportionType::Interval => {
            (0..y_pred.len()).map(|i| stable::residual_over_std(y_pred[i], y_std[i], y_true[i]).abs()).collect()
        }
        ProportionType::Quantile => {
            (0..y_pred.len()).map(|i| stable::residual_over_std(y_pred[i], y_std[i], y_true[i])).collect()
        }
    };
    m.sort_by(f64::total_cmp);
    let obs: Vec<f64> = exp
        .iter()
        .map(|&p| {
            let b = match prop_type {
                ProportionType::Interval => std_normal_ppf(0.5 + p / 2.0),
                ProportionType::Quantile => std_normal_ppf(p),
            };
            m.partition_point(|&v| v <= b) as f64 / n
        })
        .collect();
    Ok(miscalibration_area_from_proportions(&exp, &obs))
}

/// The toolbox's `miscalibration_area_from_proportions`: Σ over consecutive levels of the area between the
/// curve and the diagonal, as a trapezoid, or as two triangles where the curve crosses the diagonal.
pub fn miscalibration_area_from_proportions(exp: &[f64], obs: &[f64]) -> f64 {
    (1..exp.len().min(obs.len()))
        .map(|j| trapezoid_area(exp[j - 1], exp[j - 1], obs[j - 1], exp[j], exp[j], obs[j]))
        .sum()
}

/// The toolbox's `utils.trapezoid_area` (absolute=True) for one vertical-sided quadrilateral (xl, al) – (xl, bl)
/// – (xr, br) – (xr, ar): a trapezoid when the sides do not cross, else an hourglass of two triangles meeting at
/// the intersection of the lines (xl, bl)–(xr, br) and (xl, al)–(xr, ar).
pub fn trapezoid_area(xl: f64, al: f64, bl: f64, xr: f64, ar: f64, br: f64) -> f64 {
    let dl = bl - al;
    let dr = br - ar;
    let cross = dl * dr < 0.0;
    if !cross {
        return ((xr - xl) * 0.5 * (dl + dr)).abs();
    }
    // Line–line intersection (same formula as the toolbox's `intersection`), x only.
    let (x1, y1, x2, y2, x3, y3, x4, y4) = (xl, bl, xr, br, xl, al, xr, ar);
    let d = (x1 - x2) * (y3 - y4) - (y1 - y2) * (x3 - x4);
    let x = ((x1 * y2 - y1 * x2) * (x3 - x4) - (x1 - x2) * (x3 * y4 - y3 * x4)) / d;
    let a = (0.5 * dl * (x - xl)).abs() + (0.5 * dr * (xr - x)).abs();
    if a.is_nan() {
        0.0 // the toolbox's nan_to_num (degenerate, parallel case)
    } else {
        a
    }
}

/// The toolbox's `sharpness`: √mean(σ²), without overflow or underflow of σ² ([`stable::root_mean_square`]).
/// Errors on an empty set, non-finite or σ ≤ 0.
pub fn sharpness(y_std: &[f64]) -> Result<f64> {
    validate_inputs("sharpness", y_std, y_std, y_std)?;
    Ok(stable::root_mean_square(y_std))
}

/// One row's Gaussian NLL ½ln(2π) + ln σ + ½z², z = (μ − y)/σ, with ½z² as (z/√2)² where ½·z·z overflows.
fn nll_term(mu: f64, sigma: f64, y: f64) -> f64 {
    let z = stable::residual_over_std(mu, sigma, y);
    let mut half_z2 = 0.5 * z * z;
    if !half_z2.is_finite() {
        let h = z * FRAC_1_SQRT_2;
        half_z2 = h * h;
    }
    0.5 * (2.0 * PI).ln() + sigma.ln() + half_z2
}

/// The toolbox's `nll_gaussian` (scaled): mean of ½ln(2π) + ln σ + ½(r/σ)². Errors (naming the row with the
/// largest term) when the mean is beyond f64, e.g. r/σ ≈ 1e300.
pub fn nll_gaussian(y_pred: &[f64], y_std: &[f64], y_true: &[f64]) -> Result<f64> {
    nll_gaussian_rows(y_pred, y_std, y_true, &stable::default_row_name(y_pred, y_std, y_true))
}

fn nll_gaussian_rows(y_pred: &[f64], y_std: &[f64], y_true: &[f64], row: &dyn Fn(usize) -> String) -> Result<f64> {
    validate_inputs("nll", y_pred, y_std, y_true)?;
    let term = |i: usize| nll_term(y_pred[i], y_std[i], y_true[i]);
    stable::representable("nll", stable::mean_by(y_pred.len(), term), y_pred.len(), term, row)
}

/// |z| beyond which Φ(z) rounds to 0 or 1 and φ(z) underflows: there the CRPS is |y − μ| − σ/√π to f64 precision.
const CRPS_TAIL_Z: f64 = 40.0;

/// One row's closed-form CRPS σ·(z(2Φ(z) − 1) + 2φ(z) − 1/√π), z = (y − μ)/σ; in the tails (|z| > 40, z
/// possibly beyond f64) the equal |y − μ| − σ/√π.
fn crps_term(mu: f64, sigma: f64, y: f64) -> f64 {
    let inv_sqrt_pi = 1.0 / PI.sqrt();
    let z = -stable::residual_over_std(mu, sigma, y);
    if z.abs() > CRPS_TAIL_Z {
        (y - mu).abs() - sigma * inv_sqrt_pi
    } else {
        sigma * (z * (2.0 * std_normal_cdf(z) - 1.0) + 2.0 * std_normal_pdf(z) - inv_sqrt_pi)
    }
}

/// The toolbox's `crps_gaussian` (scaled), the closed form of Gneiting et al. 2005 (overflow-safe: see
/// [`stable`]; errors when the mean is beyond f64).
pub fn crps_gaussian(y_pred: &[f64], y_std: &[f64], y_true: &[f64]) -> Result<f64> {
    crps_gaussian_rows(y_pred, y_std, y_true, &stable::default_row_name(y_pred, y_std, y_true))
}

fn crps_gaussian_rows(y_pred: &[f64], y_std: &[f64], y_true: &[f64], row: &dyn Fn(usize) -> String) -> Result<f64> {
    validate_inputs("crps", y_pred, y_std, y_true)?;
    let n = y_pred.len();
    let v = stable::rescaled(|k| stable::mean_by(n, |i| crps_term(y_pred[i] * k, y_std[i] * k, y_true[i] * k)));
    let term = |i: usize| stable::rescaled(|k| crps_term(y_pred[i] * k, y_std[i] * k, y_true[i] * k));
    stable::representable("crps", v, n, term, row)
}

/// The toolbox's `check_score` (scaled) at `resolution` quantiles linspace(start_q, end_q) (toolbox: 0.01,
/// 0.99, 99). Overflow-safe ([`stable::rescaled`]); errors when the score is beyond f64.
pub fn check_score_with(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    start_q: f64,
    end_q: f64,
    resolution: usize,
) -> Result<f64> {
    let row = stable::default_row_name(y_pred, y_std, y_true);
    check_score_rows(y_pred, y_std, y_true, start_q, end_q, resolution, &row)
}

fn check_score_rows(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    start_q: f64,
    end_q: f64,
    resolution: usize,
    row: &dyn Fn(usize) -> String,
) -> Result<f64> {
    validate_inputs("check", y_pred, y_std, y_true)?;
    if resolution == 0 {
        return Err(Error::invalid("check resolution", "must be ≥ 1"));
    }
    let n = y_pred.len();
    let qs = linspace(start_q, end_q, resolution);
    let ks: Vec<f64> = qs.iter().map(|&q| std_normal_ppf(q)).collect();
    let term = |i: usize, j: usize, scale: f64| {
        let diff = (y_pred[i] * scale + y_std[i] * scale * ks[j]) - y_true[i] * scale;
        let mask = if diff >= 0.0 { 1.0 } else { 0.0 } - qs[j];
        mask * diff
    };
    let score =
        |scale: f64| (0..qs.len()).map(|j| stable::mean_by(n, |i| term(i, j, scale))).sum::<f64>() / qs.len() as f64;
    let row_score = |i: usize| stable::rescaled(|k| (0..qs.len()).map(|j| term(i, j, k)).sum::<f64>());
    stable::representable("check", stable::rescaled(score), n, row_score, row)
}

/// [`check_score_with`] at the toolbox's defaults (0.01, 0.99, 99).
pub fn check_score(y_pred: &[f64], y_std: &[f64], y_true: &[f64]) -> Result<f64> {
    check_score_with(y_pred, y_std, y_true, 0.01, 0.99, 99)
}

/// The toolbox's `interval_score` (scaled) over central intervals p ∈ linspace(start_p, end_p, resolution)
/// (toolbox: 0.01, 0.99, 99). Overflow-safe ([`stable::rescaled`]); errors when the score is beyond f64.
pub fn interval_score_with(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    start_p: f64,
    end_p: f64,
    resolution: usize,
) -> Result<f64> {
    let row = stable::default_row_name(y_pred, y_std, y_true);
    interval_score_rows(y_pred, y_std, y_true, start_p, end_p, resolution, &row)
}

fn interval_score_rows(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    start_p: f64,
    end_p: f64,
    resolution: usize,
    row: &dyn Fn(usize) -> String,
) -> Result<f64> {
    validate_inputs("interval", y_pred, y_std, y_true)?;
    if resolution == 0 {
        return Err(Error::invalid("interval resolution", "must be ≥ 1"));
    }
    let n = y_pred.len();
    let ps = linspace(start_p, end_p, resolution);
    let ks: Vec<(f64, f64, f64)> =
        ps.iter().map(|&p| (std_normal_ppf(0.5 - p / 2.0), std_normal_ppf(0.5 + p / 2.0), 2.0 / (1.0 - p))).collect();
    let term = |i: usize, j: usize, scale: f64| {
        let (kl, ku, w) = ks[j];
        let (mu, sd, y) = (y_pred[i] * scale, y_std[i] * scale, y_true[i] * scale);
        let (l, u) = (mu + sd * kl, mu + sd * ku);
        let below = if l - y > 0.0 { 1.0 } else { 0.0 };
        let above = if y - u > 0.0 { 1.0 } else { 0.0 };
        (u - l) + w * (l - y) * below + w * (y - u) * above
    };
    let score =
        |scale: f64| (0..ps.len()).map(|j| stable::mean_by(n, |i| term(i, j, scale))).sum::<f64>() / ps.len() as f64;
    let row_score = |i: usize| stable::rescaled(|k| (0..ps.len()).map(|j| term(i, j, k)).sum::<f64>());
    stable::representable("interval", stable::rescaled(score), n, row_score, row)
}

/// [`interval_score_with`] at the toolbox's defaults (0.01, 0.99, 99).
pub fn interval_score(y_pred: &[f64], y_std: &[f64], y_true: &[f64]) -> Result<f64> {
    interval_score_with(y_pred, y_std, y_true, 0.01, 0.99, 99)
}

/// Kuleshov et al. 2018's calibration error Σ_j (p_j − p̂_j)² (unit weights) with p̂_j = share of F_t(y_t) ≤ p_j
/// at p_j = linspace(0, 1, num_bins).
pub fn kuleshov_calibration_error(y_pred: &[f64], y_std: &[f64], y_true: &[f64], num_bins: usize) -> Result<f64> {
    check_bins(num_bins)?;
    let d = reliability_diagram(y_pred, y_std, y_true, &linspace01(num_bins), ProportionType::Quantile)?;
    Ok(d.expected.iter().zip(&d.observed).map(|(p, q)| (p - q) * (p - q)).sum())
}

/// Every metric at once (see [`ToolboxMetrics`]); errors name rows as `row i (y_pred = …, …)`.
pub fn all_metrics(y_pred: &[f64], y_std: &[f64], y_true: &[f64], cfg: &MetricsConfig) -> Result<ToolboxMetrics> {
    all_metrics_rows(y_pred, y_std, y_true, cfg, &stable::default_row_name(y_pred, y_std, y_true))
}

/// [`all_metrics`] with the caller's names for rows in errors (e.g. the file and line a row came from).
pub fn all_metrics_rows(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    cfg: &MetricsConfig,
    row: &dyn Fn(usize) -> String,
) -> Result<ToolboxMetrics> {
    let u = ucs(y_pred, y_std, y_true, cfg.ucs_step)?;
    Ok(ToolboxMetrics {
        count: y_pred.len(),
        ucs: u.ucs,
        ucs_area: u.area,
        rms_cal: rms_calibration_error(y_pred, y_std, y_true, cfg.num_bins, cfg.prop_type)?,
        ma_cal: mean_absolute_calibration_error(y_pred, y_std, y_true, cfg.num_bins, cfg.prop_type)?,
        miscal_area: miscalibration_area(y_pred, y_std, y_true, cfg.num_bins, cfg.prop_type)?,
        sharpness: sharpness(y_std)?,
        nll: nll_gaussian_rows(y_pred, y_std, y_true, row)?,
        crps: crps_gaussian_rows(y_pred, y_std, y_true, row)?,
        check: check_score_rows(y_pred, y_std, y_true, 0.01, 0.99, 99, row)?,
        interval: interval_score_rows(y_pred, y_std, y_true, 0.01, 0.99, 99, row)?,
        kuleshov_cal: kuleshov_calibration_error(y_pred, y_std, y_true, cfg.num_bins)?,
    })
}
