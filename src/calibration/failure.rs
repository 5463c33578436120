//! Failure and out-of-domain detection from the ensemble's spread: does the spread tell when not to trust a
//! pose? Takes the per-detection records ([`super::detections`]); gives, per uncertainty score, the AUROC for "the
//! ensemble-mean pose is wrong" (not correct at MSSD 0.1·d) and for "the detection is out of domain", the
//! risk–coverage curve and its area (AURC), and the average recall of the detections kept at 50 %, 80 % and 100 %
//! coverage when the least certain are withheld ([`super::ranking`] has the formulas).
//!
//! Every score is ranked as an *uncertainty* (higher = withhold first): the rotation spread (rad), the translation
//! spread (mm²), and 1 − the member agreement. The average recall is AR_MSSD+MSPD = (AR_MSSD + AR_MSPD)/2 of the
//! mean pose per matched GT instance (BOP's VSD needs depth renders on the GPU and is not included): BOP19's
//! thresholds, but over the GT instances the members were matched to rather than bop_toolkit's own matching.

use super::detections::{by_domain, DetectionRecord};
use super::ranking::{aurc, auroc, kept_at_coverage, oracle_aurc, roc_curve, selective_means};
use crate::io::bop::Domain;
use crate::Result;
use serde::Serialize;

/// The coverages at which the average recall is reported.
pub const REPORT_COVERAGES: [f64; 3] = [0.5, 0.8, 1.0];

/// The uncertainty scores of a detection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Score {
    /// RMS geodesic angle of the aligned members to the mean rotation, rad.
    RotationSpread,
    /// Trace of the members' translation covariance, mm².
    TranslationSpread,
    /// Share of members within MSSD 0.1·d of the mean (ranked as 1 − agreement).
    MemberAgreement,
}

impl Score {
    /// Every score, in report order.
    pub const ALL: [Score; 3] = [Score::RotationSpread, Score::TranslationSpread, Score::MemberAgreement];

    /// JSON name, with its unit.
    pub fn name(self) -> &'static str {
        match self {
            Score::RotationSpread => "rotation_spread_rad",
            Score::TranslationSpread => "translation_spread_mm2",
            Score::MemberAgreement => "member_agreement",
        }
    }

    /// Its value as an uncertainty (higher = less certain).
    pub fn uncertainty(self, r: &DetectionRecord) -> f64 {
        match self {
            Score::RotationSpread => r.rotation_spread_rad,
            Score::TranslationSpread => r.translation_spread_mm2,
            Score::MemberAgreement => 1.0 - r.member_agreement,
        }
    }
}

/// The selective average recall at one coverage.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CoverageAr {
    /// Requested coverage.
    pub coverage: f64,
    /// Detections kept, ⌈coverage·n⌉.
    pub kept: usize,
    /// Mean AR_MSSD of the kept detections.
    pub ar_mssd: f64,
    /// Mean AR_MSPD of the kept detections.
    pub ar_mspd: f64,
    /// (AR_MSSD + AR_MSPD) / 2.
    pub ar_mssd_mspd: f64,
    /// Share of the kept detections whose mean pose is wrong.
    pub risk: f64,
}

/// One score's ranking quality.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScoreReport {
    /// Score name (with unit).
    pub score: String,
    /// AUROC for "the mean pose is wrong"; None when every detection is right or every one wrong.
    pub auroc_wrong: Option<f64>,
    /// AUROC for "out of domain" (only in the "all" report); None when one domain is empty.
    pub auroc_out_of_domain: Option<f64>,
    /// Area under the risk–coverage curve.
    pub aurc: f64,
    /// The average recall kept at [`REPORT_COVERAGES`].
    pub ar_at_coverage: Vec<CoverageAr>,
    /// Risk at coverage k/n, k = 1..=n.
    pub risk_coverage: Vec<f64>,
    /// AR_MSSD+MSPD of the kept detections at coverage k/n.
    pub ar_coverage: Vec<f64>,
    /// ROC points (FPR, TPR) for "wrong"; empty when AUROC is None.
    pub roc_wrong: Vec<[f64; 2]>,
    /// ROC points for "out of domain" (only in "all").
    pub roc_out_of_domain: Vec<[f64; 2]>,
}

/// One domain's failure-detection report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FailureReport {
    /// "in_domain", "out_of_domain" or "all".
    pub domain: String,
    /// Detections.
    pub detections: usize,
    /// Detections whose mean pose is wrong.
    pub wrong: usize,
    /// AURC of a perfect ranking (the floor).
    pub oracle_aurc: f64,
    /// AURC of a random ranking (= the error rate).
    pub random_aurc: f64,
    /// AR_MSSD+MSPD over every detection.
    pub ar_mssd_mspd: f64,
    /// Per score.
    pub scores: Vec<ScoreReport>,
}

fn report(domain: &str, recs: &[&DetectionRecord], with_ood: bool) -> Result<Option<FailureReport>> {
    if recs.is_empty() {
        return Ok(None);
    }
    let wrong: Vec<bool> = recs.iter().map(|r| r.mean_wrong).collect();
    let out: Vec<bool> = recs.iter().map(|r| r.domain == Domain::Out).collect();
    let ar: Vec<f64> = recs.iter().map(|r| 0.5 * (r.ar_mssd + r.ar_mspd)).collect();
    let ar_mssd: Vec<f64> = recs.iter().map(|r| r.ar_mssd).collect();
    let ar_mspd: Vec<f64> = recs.iter().map(|r| r.ar_mspd).collect();
    let loss: Vec<f64> = wrong.iter().map(|&w| if w { 1.0 } else { 0.0 }).collect();
    let n = recs.len();
    let mut scores = Vec::new();
    for s in Score::ALL {
        let u: Vec<f64> = recs.iter().map(|r| s.uncertainty(r)).collect();
        let risk_coverage = selective_means(&u, &loss)?;
        let ar_coverage = selective_means(&u, &ar)?;
        let (sm, sp) = (selective_means(&u, &ar_mssd)?, selective_means(&u, &ar_mspd)?);
        let mut at = Vec::new();
        for c in REPORT_COVERAGES {
            let k = kept_at_coverage(c, n)?;
            at.push(CoverageAr {
                coverage: c,
                kept: k,
                ar_mssd: sm[k - 1],
                ar_mspd: sp[k - 1],
                ar_mssd_mspd: ar_coverage[k - 1],
                risk: risk_coverage[k - 1],
            });
        }
        let (auroc_ood, roc_ood) =
            if with_ood { (auroc(&u, &out)?, roc_curve(&u, &out)?.unwrap_or_default()) } else { (None, Vec::new()) };
        scores.push(ScoreReport {
            score: s.name().to_string(),
            auroc_wrong: auroc(&u, &wrong)?,
            auroc_out_of_domain: auroc_ood,
            aurc: aurc(&u, &wrong)?,
            ar_at_coverage: at,
            risk_coverage,
            ar_coverage,
            roc_wrong: roc_curve(&u, &wrong)?.unwrap_or_default(),
            roc_out_of_domain: roc_ood,
        });
    }
    let w = wrong.iter().filter(|&&x| x).count();
    Ok(Some(FailureReport {
        domain: domain.to_string(),
        detections: n,
        wrong: w,
        oracle_aurc: oracle_aurc(&wrong),
        random_aurc: w as f64 / n as f64,
        ar_mssd_mspd: ar.iter().sum::<f64>() / n as f64,
        scores,
    }))
}

/// The reports of the domains in_domain, out_of_domain and all (a domain without detections is left out); the
/// out-of-domain AUROC only in "all".
pub fn failure_reports(records: &[DetectionRecord]) -> Result<Vec<FailureReport>> {
    let mut out = Vec::new();
    for (name, recs) in by_domain(records) {
        if let Some(r) = report(name, &recs, name == "all")? {
            out.push(r);
        }
    }
    Ok(out)
}
