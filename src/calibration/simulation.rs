//! The paper's σ-simulation (§ Uncertainty Evaluation): T targets y_t ~ U[0, 1), predicted means
//! μ_t = y_t + σ_true·n_t with n_t ~ N(0, 1), and UCS of N(μ_t, σ_pred²) over a sweep of σ_pred, with and
//! without outliers. Takes a [`SigmaSimConfig`]; gives one [`SigmaSimRow`] per σ_pred.
//!
//! The paper's outliers are "0.01 % of T that successfully target the ground truth but where σ_pred ≠ σ_true":
//! here ⌊fraction·T + ½⌋ distinct entries (1 of 10 000) get μ_t = y_t exactly (zero error) while keeping the
//! sweep's σ_pred, i.e. their true spread is 0 but their predicted one is σ_pred. All σ_pred share the same
//! targets and noise draws (common random numbers), so the curve is smooth in σ_pred.
//!
//! [`expected_ucs_calibrated`] is the exact expectation of UCS for a perfectly calibrated forecaster with T
//! points (F_t(y_t) iid uniform, so T·p̂_j ~ Binomial(T, p_j)), from de Moivre's mean absolute deviation of the
//! binomial: it is the reference the simulation at σ_pred = σ_true is checked against (≈ 0.988 for T = 10 000 and
//! Δp = 0.1; the paper reports 0.990 from one run).

use super::reliability::uniform_levels;
use super::ucs::{ucs, A_MAX};
use crate::rng::CounterRng;
use crate::{Error, Result};
use serde::Serialize;
use statrs::function::gamma::ln_gamma;

/// Most targets T of one simulation: 10⁷ = 10³× the paper's 10⁴, where the UCS of a calibrated forecaster is
/// 1 − O(10⁻⁴) from its limit; the working set is about six f64/usize vectors of T (≈ 0.5 GB) and the time
/// O(|sweep|·T·log T).
pub const MAX_TARGETS: usize = 10_000_000;

/// What to simulate; [`Default`] is the paper's setting.
#[derive(Clone, Debug, PartialEq)]
pub struct SigmaSimConfig {
    /// T, the number of targets (paper: 10 000).
    pub t: usize,
    /// σ_true of the predicted means around the targets (paper: 0.3).
    pub sigma_true: f64,
    /// The σ_pred values to evaluate.
    pub sigma_pred: Vec<f64>,
    /// Share of outliers (paper: 0.01 % = 1e-4).
    pub outlier_fraction: f64,
    /// Δp of UCS (paper: 0.1).
    pub ucs_step: f64,
    /// Seed of the targets, the noise and the outlier choice.
    pub seed: u64,
}

/// The default sweep: σ_pred from 0.01 to 3 (σ_true = 0.3 included), dense near σ_true.
pub fn default_sigma_sweep() -> Vec<f64> {
    vec![0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5, 2.0, 3.0]
}

impl Default for SigmaSimConfig {
    fn default() -> Self {
        SigmaSimConfig {
            t: 10_000,
            sigma_true: 0.3,
            sigma_pred: default_sigma_sweep(),
            outlier_fraction: 1e-4,
            ucs_step: 0.1,
            seed: 0,
        }
    }
}

/// UCS at one σ_pred.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SigmaSimRow {
    /// The predicted σ.
    pub sigma_pred: f64,
    /// UCS without outliers.
    pub ucs: f64,
    /// UCS with the outliers.
    pub ucs_with_outliers: f64,
    /// Number of outlier entries.
    pub outliers: usize,
}

/// Runs the simulation (cost O(|sweep|·T·log T)).
pub fn simulate(cfg: &SigmaSimConfig) -> Result<Vec<SigmaSimRow>> {
    if cfg.t == 0 {
        return Err(Error::invalid("t", "need at least one target"));
    }
    if cfg.t > MAX_TARGETS {
        return Err(Error::invalid("t", format!("at most {MAX_TARGETS} targets, got {}", cfg.t)));
    }
    if !(cfg.sigma_true.is_finite() && cfg.sigma_true >= 0.0) {
        return Err(Error::invalid("sigma_true", format!("must be finite and ≥ 0, got {}", cfg.sigma_true)));
    }
    if !(0.0..=1.0).contains(&cfg.outlier_fraction) {
        return Err(Error::invalid("outlier_fraction", format!("must be in [0, 1], got {}", cfg.outlier_fraction)));
    }
    if cfg.sigma_pred.is_empty() {
        return Err(Error::invalid("sigma_pred", "empty sweep"));
    }
    let mut targets_rng = CounterRng::new(cfg.seed, [0x5167_0001, 0, 0]);
    let mut noise_rng = CounterRng::new(cfg.seed, [0x5167_0002, 0, 0]);
    let y: Vec<f64> = (0..cfg.t).map(|_| targets_rng.next_f64()).collect();
    let mu: Vec<f64> = y.iter().map(|&v| v + cfg.sigma_true * noise_rng.next_normal()).collect();
    let n_out = ((cfg.outlier_fraction * cfg.t as f64) + 0.5).floor() as usize;
    let mut mu_out = mu.clone();
    for i in choose_distinct(cfg.t, n_out, cfg.seed) {
        mu_out[i] = y[i];
    }
    let mut rows = Vec::with_capacity(cfg.sigma_pred.len());
    for (k, &s) in cfg.sigma_pred.iter().enumerate() {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(format!("sigma_pred[{k}]"), format!("must be finite and > 0, got {s}")));
        }
        let sd = vec![s; cfg.t];
        let a = ucs(&mu, &sd, &y, cfg.ucs_step)?;
        let b = ucs(&mu_out, &sd, &y, cfg.ucs_step)?;
        rows.push(SigmaSimRow { sigma_pred: s, ucs: a.ucs, ucs_with_outliers: b.ucs, outliers: n_out });
    }
    Ok(rows)
}

/// `k` distinct indices in 0..n, by a seeded partial Fisher–Yates shuffle.
fn choose_distinct(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut rng = CounterRng::new(seed, [0x5167_0003, 0, 0]);
    let mut idx: Vec<usize> = (0..n).collect();
    let k = k.min(n);
    for i in 0..k {
        let span = (n - i).min(u32::MAX as usize) as u32;
        let j = i + rng.below(span) as usize;
        idx.swap(i, j);
    }
    idx.truncate(k);
    idx
}

/// E|X/n − p| for X ~ Binomial(n, p), by de Moivre's formula
/// E|X − np| = 2·(m + 1)·C(n, m + 1)·p^(m+1)·(1 − p)^(n−m), m = ⌊np⌋ (0 for p ∈ {0, 1}).
pub fn binomial_mean_abs_dev(n: usize, p: f64) -> f64 {
    if p <= 0.0 || p >= 1.0 || n == 0 {
        return 0.0;
    }
    let nf = n as f64;
    let m = (nf * p).floor();
    if m + 1.0 > nf {
        return 0.0;
    }
    let ln_c = ln_gamma(nf + 1.0) - ln_gamma(m + 2.0) - ln_gamma(nf - m);
    let ln_v = (m + 1.0).ln() + ln_c + (m + 1.0) * p.ln() + (nf - m) * (1.0 - p).ln();
    2.0 * ln_v.exp() / nf
}

/// The exact expected UCS of a perfectly calibrated forecaster with `t` points at Δp = `step_p`:
/// 1 − Σ_j w_j·E|p̂_j − p_j| / A_max with the trapezoid weights w_j (Δp/2 at the ends, Δp inside).
pub fn expected_ucs_calibrated(t: usize, step_p: f64) -> Result<f64> {
    let levels = uniform_levels(step_p)?;
    let m = levels.len();
    let mut a = 0.0;
    for (j, &p) in levels.iter().enumerate() {
        let w = if j == 0 || j + 1 == m { 0.5 * step_p } else { step_p };
        a += w * binomial_mean_abs_dev(t, p);
    }
    Ok(1.0 - a / A_MAX)
}
