//! Where calibration is lost (issue 17, part 4): the scores one pipeline stage gets, by the same UCS / NLL
//! machinery at every stage. Takes an ensemble's predictions at one stage (per-component (μ, σ, y) with the member
//! count, or a categorical distribution over surface samples with the true sample); gives [`ScalarScore`] and
//! [`CategoricalScore`], and the stage sweep's configuration and report types (the sweep, which runs the simulated
//! source and networks through the pipeline, fills them).
//!
//! Scalar stages (queries, pose components): the paper's Gaussian N(μ, σ²), σ the members' std with the
//! statistics' ddof, scored by its quantile reliability diagram, UCS and mean NLL. Beside it two finite-N
//! references, since an ensemble of N members is not calibrated in the paper's sense even when it is perfect:
//! - **finite-N UCS**: if the truth were one more draw from the members' own distribution (exchangeable with
//!   them, the deep-ensemble ideal), t = z·√((N − 1)/(N − ddof))·√(N/(N + 1)), z = (y − μ)/σ, follows Student's
//!   t with N − 1 degrees of freedom, so u = T_{N−1}(t) is uniform: its UCS is 1 in expectation.
//! - **spread ratio**: √(Σ z² / Σ E(z²)) with E(z²) = (N − ddof)(N + 1)/(N(N − 3)) under that same
//!   exchangeability (N > 3). 1: the members scatter as much as they err; > 1: they agree more than their
//!   error warrants (overconfident, e.g. an error they share); < 1: they scatter more (underconfident, e.g.
//!   independent errors that the mean averages away).
//!
//! Categorical stage (correspondences): each pixel's p(surface sample | pixel). Calibrated means the true
//! sample is distributed as p; the randomised probability integral transform along the samples in decreasing
//! probability, u = Σ_{p_j > p_true} p_j + U·Σ_{p_j = p_true} p_j with U ~ U[0, 1), is then uniform (u is the
//! smallest highest-probability set's mass that holds the truth): its quantile diagram and UCS are the paper's
//! formula on that PIT, p̂(p) = the share of truths inside the p-mass set. NLL = −ln p_true (nats).

use super::metrics::nll_gaussian;
use super::reliability::ReliabilityDiagram;
use super::so3::{ks_uniform, pit_ucs};
use super::so3_report::GaussianCalibration;
use super::ucs::ucs;
use crate::{Error, Result};
use serde::Serialize;
use statrs::distribution::{ContinuousCDF, StudentsT};
use std::collections::BTreeMap;

/// The pipeline stages, in data-flow order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Per-pixel queries against the true key (the paper's query-ensemble statistic).
    Queries,
    /// p(surface sample | pixel), scored by the rank of the true sample.
    Correspondences,
    /// The members' best P3P hypotheses, before refinement.
    Hypotheses,
    /// The members' refined poses (members whose refinement failed left out).
    Refined,
    /// What the engine reports: the symmetry-aligned ensemble of the members' final poses.
    EnsembleMean,
}

impl Stage {
    /// All stages, in data-flow order.
    pub const ALL: [Stage; 5] =
        [Stage::Queries, Stage::Correspondences, Stage::Hypotheses, Stage::Refined, Stage::EnsembleMean];

    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Queries => "queries",
            Stage::Correspondences => "correspondences",
            Stage::Hypotheses => "hypotheses",
            Stage::Refined => "refined",
            Stage::EnsembleMean => "ensemble_mean",
        }
    }
}

/// One scalar prediction of an N-member ensemble: mean, std (> 0) and target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnsembleTriple {
    /// μ, the members' mean.
    pub mean: f64,
    /// σ, the members' std (with the statistics' ddof), > 0.
    pub std: f64,
    /// y, the truth.
    pub truth: f64,
    /// N, the members behind μ and σ.
    pub members: usize,
}

/// The calibration of scalar Gaussian predictions (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScalarScore {
    /// Triples scored.
    pub values: usize,
    /// The paper's UCS of N(μ, σ²).
    pub ucs: f64,
    /// Mean Gaussian NLL, nats per value.
    pub nll: f64,
    /// UCS of the exchangeable-truth Student-t values (None when no triple has N ≥ 2 and N > ddof).
    pub ucs_finite_n: Option<f64>,
    /// √(Σ z² / Σ E(z²)) over the triples with N > 3 (None without any).
    pub spread_ratio: Option<f64>,
    /// Mean z = (y − μ)/σ: ≈ 0 without a bias the members share (its standard error is about RMS z / √values).
    pub mean_z: f64,
    /// The paper's quantile diagram of N(μ, σ²).
    pub reliability: ReliabilityDiagram,
}

/// Student's t CDF with ν > 0 degrees of freedom (statrs).
pub fn student_t_cdf(t: f64, nu: f64) -> Result<f64> {
    let d = StudentsT::new(0.0, 1.0, nu).map_err(|e| Error::invalid("degrees of freedom", format!("{nu}: {e}")))?;
    Ok(d.cdf(t).clamp(0.0, 1.0))
}

/// The exchangeable-truth CDF value of z = (y − μ)/σ for N members and σ with `ddof`: T_{N−1}(t),
/// t = z·√((N − 1)/(N − ddof))·√(N/(N + 1)). None for N < 2 or N ≤ ddof.
pub fn exchangeable_scalar_cdf(z: f64, n: usize, ddof: usize) -> Option<f64> {
    if n < 2 || n <= ddof || !z.is_finite() {
        return None;
    }
    let nf = n as f64;
    let t = z * ((nf - 1.0) / (nf - ddof as f64)).sqrt() * (nf / (nf + 1.0)).sqrt();
    student_t_cdf(t, nf - 1.0).ok()
}

/// E(z²) under the exchangeable truth: (N − ddof)(N + 1)/(N(N − 3)); None for N ≤ 3 (t_{N−1} has no variance)
/// or N ≤ ddof.
pub fn exchangeable_z2_mean(n: usize, ddof: usize) -> Option<f64> {
    if n <= 3 || n <= ddof {
        return None;
    }
    let nf = n as f64;
    Some((nf - ddof as f64) * (nf + 1.0) / (nf * (nf - 3.0)))
}

/// Scores scalar triples: UCS and NLL of N(μ, σ²), the finite-N UCS and the spread ratio. Errors: an empty set,
/// a non-finite value or σ ≤ 0 (naming `what` and the index).
pub fn score_scalar(what: &str, triples: &[EnsembleTriple], ddof: usize, step_p: f64) -> Result<ScalarScore> {
    let mu: Vec<f64> = triples.iter().map(|t| t.mean).collect();
    let sd: Vec<f64> = triples.iter().map(|t| t.std).collect();
    let y: Vec<f64> = triples.iter().map(|t| t.truth).collect();
    let u = ucs(&mu, &sd, &y, step_p).map_err(|e| e.context(what))?;
    let nll = nll_gaussian(&mu, &sd, &y).map_err(|e| e.context(what))?;
    let mut pit = Vec::new();
    let (mut z2, mut ez2, mut z_sum) = (0.0, 0.0, 0.0);
    for t in triples {
        let z = (t.truth - t.mean) / t.std;
        z_sum += z;
        if let Some(v) = exchangeable_scalar_cdf(z, t.members, ddof) {
            pit.push(v);
        }
        if let Some(e) = exchangeable_z2_mean(t.members, ddof) {
            z2 += z * z;
            ez2 += e;
        }
    }
    let ucs_finite_n = if pit.is_empty() { None } else { Some(pit_ucs(&pit, step_p)?.ucs) };
    let spread_ratio = (ez2 > 0.0 && z2.is_finite()).then(|| (z2 / ez2).sqrt());
    Ok(ScalarScore {
        values: triples.len(),
        ucs: u.ucs,
        nll,
        ucs_finite_n,
        spread_ratio,
        mean_z: z_sum / triples.len() as f64,
        reliability: u.diagram,
    })
}

/// The randomised PIT of the true category `truth` under `probs` (see the module docs), with `u01` ∈ [0, 1) the
/// uniform draw. Errors: `truth` out of range, an empty or non-finite or negative distribution.
pub fn categorical_pit(probs: &[f64], truth: usize, u01: f64) -> Result<f64> {
    let Some(&pt) = probs.get(truth) else {
        return Err(Error::invalid("true category", format!("{truth} ≥ {} categories", probs.len())));
    };
    if let Some(i) = probs.iter().position(|p| !(p.is_finite() && *p >= 0.0)) {
        return Err(Error::invalid(format!("probabilities[{i}]"), format!("must be finite and ≥ 0, got {}", probs[i])));
    }
    let total: f64 = probs.iter().sum();
    if total <= 0.0 {
        return Err(Error::invalid("probabilities", "they sum to 0"));
    }
    let (mut above, mut tied) = (0.0, 0.0);
    for &p in probs {
        if p > pt {
            above += p;
        } else if p == pt {
            tied += p;
        }
    }
    Ok(((above + u01 * tied) / total).clamp(0.0, 1.0))
}

/// The calibration of categorical predictions (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CategoricalScore {
    /// Predictions scored.
    pub values: usize,
    /// UCS of the randomised PIT values.
    pub ucs: f64,
    /// Mean −ln p_true, nats.
    pub nll: f64,
    /// Kolmogorov–Smirnov distance of the PIT values from uniform.
    pub ks: f64,
    /// Mean p_true (how sharp and right the distributions are; 1/m for a uniform one over m categories).
    pub mean_p_true: f64,
    /// p̂(p): the share of truths inside the p-mass highest-probability set.
    pub reliability: ReliabilityDiagram,
}

/// Scores PIT values with their −ln p_true. Errors: empty or mismatched inputs, PIT values outside [0, 1].
pub fn score_categorical(what: &str, pit: &[f64], neg_log_p_true: &[f64], step_p: f64) -> Result<CategoricalScore> {
    if pit.len() != neg_log_p_true.len() {
        return Err(Error::shape(format!("{what} −ln p_true"), &[pit.len()], &[neg_log_p_true.len()]));
    }
    let u = pit_ucs(pit, step_p).map_err(|e| e.context(what))?;
    let n = pit.len() as f64;
    Ok(CategoricalScore {
        values: pit.len(),
        ucs: u.ucs,
        nll: neg_log_p_true.iter().sum::<f64>() / n,
        ks: ks_uniform(pit),
        mean_p_true: neg_log_p_true.iter().map(|v| (-v).exp()).sum::<f64>() / n,
        reliability: u.diagram,
    })
}

// The stage sweep's configuration and report.

/// What to sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct StageSweepConfig {
    /// Query noise σ_q of every member (keys have amplitude `key_amplitude`).
    pub sigma_q: Vec<f64>,
    /// Fractions of object pixels whose query is another surface point's key.
    pub wrong_fraction: Vec<f64>,
    /// Members N (≥ 2).
    pub members: usize,
    /// Most GT crops per setting (≥ 1).
    pub max_detections: usize,
    /// Stop after this many images.
    pub max_images: Option<usize>,
    /// Most pixels per crop of the correspondence stage (≥ 1).
    pub pixels_per_crop: usize,
    /// Δp of UCS.
    pub ucs_step: f64,
    /// Seed of the simulated source and the PIT draws.
    pub seed: u64,
}

impl Default for StageSweepConfig {
    fn default() -> Self {
        StageSweepConfig {
            sigma_q: vec![0.3, 1.0],
            wrong_fraction: vec![0.0, 0.2],
            members: 10,
            max_detections: 24,
            max_images: None,
            pixels_per_crop: 64,
            ucs_step: 0.1,
            seed: 0,
        }
    }
}

/// The correspondence stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CorrespondenceScore {
    /// The ensemble's mixture distribution.
    pub ensemble: CategoricalScore,
    /// Every member's own distribution, pooled.
    pub member: CategoricalScore,
    /// m, the surface samples of the distribution.
    pub surface_samples: usize,
    /// Mean distance of the GT point to its nearest sample, mm (the label's own resolution).
    pub mean_label_distance_mm: f64,
}

/// A pose stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PoseStageScore {
    /// Detections with at least two poses at this stage.
    pub detections: usize,
    /// Detections left out for fewer than two poses.
    pub skipped: usize,
    /// Member poses over those detections (at `refined`, the members whose refinement succeeded).
    pub member_poses: usize,
    /// The rotation matrix's 9 components, pooled (σ = 0 entries left out).
    pub rotation_matrix: ScalarScore,
    /// The translation's 3 components, pooled, mm.
    pub translation: ScalarScore,
    /// The so(3) χ² calibration.
    pub so3_rotation: GaussianCalibration,
    /// The 3-D translation χ² calibration.
    pub translation_3d: GaussianCalibration,
    /// Share of detections whose stage mean is not correct at MSSD 0.1·d.
    pub mean_wrong_share: f64,
    /// Median over detections of the stage mean's MSSD / d (gated MSSD counts as +∞; null if that is the median).
    pub median_mssd_over_diameter: Option<f64>,
    /// Median over detections of (t̄_z − t_z,gt)/t_z,gt, the relative depth error of the stage mean: a shared
    /// depth bias shows here and in the translation's `mean_z`.
    pub median_depth_error_rel: f64,
}

/// One setting: a (σ_q, wrong fraction) of the simulated source, or an ensemble of networks.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageSetting {
    /// What ran, for tables and legends ("σ_q = 0.3, wrong = 0", or the caller's label for networks).
    pub label: String,
    /// Query noise σ_q of the simulated source; None for networks.
    pub sigma_q: Option<f64>,
    /// Wrong-correspondence fraction of the simulated source; None for networks.
    pub wrong_fraction: Option<f64>,
    /// GT crops run.
    pub detections: usize,
    /// Per stage (by name), the score; absent where the stage had nothing to score (`absent` says why).
    pub queries: Option<ScalarScore>,
    /// See `queries`.
    pub correspondences: Option<CorrespondenceScore>,
    /// See `queries`.
    pub hypotheses: Option<PoseStageScore>,
    /// See `queries`.
    pub refined: Option<PoseStageScore>,
    /// See `queries`.
    pub ensemble_mean: Option<PoseStageScore>,
    /// Stage name → why it has no score.
    pub absent: BTreeMap<String, String>,
}

/// The whole sweep.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageSweepReport {
    /// "SIMULATED", or "SIMULATED + networks" once [`StageSweepReport::add_networks`] added a setting.
    pub source: String,
    /// Members N of the simulated settings.
    pub members: usize,
    /// ddof of every σ.
    pub ddof: usize,
    /// Δp of UCS.
    pub ucs_step: f64,
    /// Pixels per crop of the correspondence stage.
    pub pixels_per_crop: usize,
    /// Seed.
    pub seed: u64,
    /// The settings, σ_q-major.
    pub settings: Vec<StageSetting>,
}
