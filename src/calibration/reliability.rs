//! Reliability diagrams (calibration plots) of Kuleshov et al. 2018 as the paper uses them. Takes (μ_t, σ_t, y_t)
//! and levels 0 ≤ p_1 < … < p_M ≤ 1; gives the observed levels p̂_j.
//!
//! - [`ProportionType::Quantile`] (the paper's Eq. 1): p̂_j = |{t : F_t(y_t) ≤ p_j}| / T with
//!   F_t(y_t) = Φ((y_t − μ_t)/σ_t).
//! - [`ProportionType::Interval`] (centred intervals): p̂_j = |{t : |y_t − μ_t|/σ_t ≤ Φ⁻¹(0.5 + p_j/2)}| / T, the
//!   share of targets inside the central p_j-interval.
//!
//! A calibrated forecaster gives p̂_j → p_j as T → ∞. Pooling (one curve per representation) is done by
//! concatenating the components' triples before calling [`reliability_diagram`].

use super::stable::residual_over_std;
use super::{std_normal_cdf, std_normal_ppf, validate_inputs};
use crate::{Error, Result};
use serde::Serialize;

/// Which event a level counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ProportionType {
    /// F_t(y_t) ≤ p (one-sided quantile; the paper's reliability diagram).
    Quantile,
    /// y_t inside the central interval of probability p.
    Interval,
}

impl ProportionType {
    /// Parses "quantile" or "interval" (the toolbox's `prop_type` strings).
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "quantile" => Ok(ProportionType::Quantile),
            "interval" => Ok(ProportionType::Interval),
            other => {
                Err(Error::invalid("prop_type", format!("expected \"quantile\" or \"interval\", got \"{other}\"")))
            }
        }
    }
}

/// Expected levels p_j and observed levels p̂_j of one set of predictions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReliabilityDiagram {
    /// What was counted.
    pub kind: ProportionType,
    /// Expected levels p_j, strictly increasing in [0, 1].
    pub expected: Vec<f64>,
    /// Observed levels p̂_j ∈ [0, 1], non-decreasing.
    pub observed: Vec<f64>,
    /// T, the number of (μ, σ, y) triples.
    pub count: usize,
}

/// Most intervals 1/Δp of a UCS grid: 10⁶ levels (Δp = 1e-6) are 10⁵× finer than the paper's and keep the
/// diagram that `calibrate` prints (two arrays of 1/Δp + 1 numbers) to tens of MB.
pub const MAX_UCS_INTERVALS: usize = 1_000_000;

/// Levels j·Δp for j = 0..=M with M = 1/Δp, the grid the paper's UCS integrates over (Δp = 0.1 → 11 levels).
/// 1/Δp must be an integer (within 1e-9 relative) no larger than [`MAX_UCS_INTERVALS`], so the grid ends exactly
/// at 1.
pub fn uniform_levels(step_p: f64) -> Result<Vec<f64>> {
    if !(step_p.is_finite() && step_p > 0.0 && step_p <= 1.0) {
        return Err(Error::invalid("ucs_step", format!("Δp must be in (0, 1], got {step_p}")));
    }
    let m_f = 1.0 / step_p;
    let m = m_f.round();
    if (m_f - m).abs() > 1e-9 * m_f || m > MAX_UCS_INTERVALS as f64 {
        return Err(Error::invalid(
            "ucs_step",
            format!("1/Δp must be an integer ≤ {MAX_UCS_INTERVALS}, got 1/{step_p} = {m_f}"),
        ));
    }
    let m = m as usize;
    Ok((0..=m).map(|j| if j == m { 1.0 } else { j as f64 / m as f64 }).collect())
}

fn validate_levels(levels: &[f64]) -> Result<()> {
    if levels.is_empty() {
        return Err(Error::invalid("levels", "no levels"));
    }
    for (j, &p) in levels.iter().enumerate() {
        if !(0.0..=1.0).contains(&p) {
            return Err(Error::invalid(format!("levels[{j}]"), format!("must lie in [0, 1], got {p}")));
        }
        if j > 0 && p <= levels[j - 1] {
            return Err(Error::invalid(format!("levels[{j}]"), "levels must be strictly increasing"));
        }
    }
    Ok(())
}

/// The reliability diagram of predictions N(y_pred_t, y_std_t²) against targets y_true_t at `levels`.
/// Inputs are validated as [`super::validate_inputs`] says (σ ≤ 0, NaN, empty, mismatched lengths → error).
/// Cost: O(T·log T + M) (the normalised scores are sorted once and each level is a binary search).
pub fn reliability_diagram(
    y_pred: &[f64],
    y_std: &[f64],
    y_true: &[f64],
    levels: &[f64],
    kind: ProportionType,
) -> Result<ReliabilityDiagram> {
    validate_inputs("reliability", y_pred, y_std, y_true)?;
    validate_levels(levels)?;
    let t = y_pred.len();
    let observed = match kind {
        ProportionType::Quantile => {
            // F_t(y_t) ≤ p_j, with F_t evaluated exactly as the paper writes it.
            // (y − μ)/σ = −(μ − y)/σ exactly; the overflow-safe form keeps extreme finite rows finite-signed.
            let mut f: Vec<f64> =
                (0..t).map(|i| std_normal_cdf(-residual_over_std(y_pred[i], y_std[i], y_true[i]))).collect();
            f.sort_by(f64::total_cmp);
            levels.iter().map(|&p| f.partition_point(|&v| v <= p) as f64 / t as f64).collect()
        }
        ProportionType::Interval => {
            let mut z: Vec<f64> = (0..t).map(|i| residual_over_std(y_pred[i], y_std[i], y_true[i]).abs()).collect();
            z.sort_by(f64::total_cmp);
            levels
                .iter()
                .map(|&p| {
                    let bound = std_normal_ppf(0.5 + p / 2.0);
                    z.partition_point(|&v| v <= bound) as f64 / t as f64
                })
                .collect()
        }
    };
    Ok(ReliabilityDiagram { kind, expected: levels.to_vec(), observed, count: t })
}
