//! The SO(3)-aware calibration of a data set ([`super::so3`] has the formulas): per domain, the reliability
//! diagram and UCS of the χ²(k) CDF values (k = 3; 2 for the rotation of an object with a continuous symmetry) of the GT's Mahalanobis distance under the so(3) rotation Gaussian and
//! the 3-D translation Gaussian, reported beside the paper's pooled per-component UCS of every representation.
//! Takes the per-detection records; gives [`So3Report`]s.

use super::detections::{by_domain, DetectionRecord};
use super::metrics::nll_gaussian;
use super::reliability::ReliabilityDiagram;
use super::so3::{ks_uniform, pit_ucs, Gaussian3};
use super::ucs::ucs;
use crate::ensemble::Representation;
use crate::Result;
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::BTreeMap;

/// The Kolmogorov–Smirnov critical value at α = 0.01 is about this / √n (large n).
pub const KS_CRITICAL_1PCT: f64 = 1.628;

/// The GT-in-ensemble finite-N reference of one Gaussian (see [`super::so3::exchangeable_cdf`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Exchangeable {
    /// Detections with N > k and no regulariser.
    pub count: usize,
    /// UCS of the F(k, N − k) CDF values.
    pub ucs: f64,
    /// Their reliability diagram.
    pub reliability: ReliabilityDiagram,
}

/// The calibration of one 3-D Gaussian over a set of detections.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GaussianCalibration {
    /// Detections.
    pub count: usize,
    /// Of those, covariances that were regularised (fewer than 4 members or degenerate).
    pub regularised: usize,
    /// UCS of the χ²(k) CDF values (1 = calibrated; −1 = every GT outside every ellipsoid, or inside all).
    pub ucs: f64,
    /// The area A of UCS.
    pub area: f64,
    /// p̂(p) = share of GT poses inside their ensemble's p-probability ellipsoid.
    pub reliability: ReliabilityDiagram,
    /// Kolmogorov–Smirnov distance of the CDF values from uniform.
    pub ks: f64,
    /// Its 1 % critical value, [`KS_CRITICAL_1PCT`]/√n.
    pub ks_critical_1pct: f64,
    /// Mean d² (k when calibrated: 3, or 2 for objects with a continuous symmetry).
    pub mean_d2: f64,
    /// Detections whose rotation Gaussian has 2 dimensions (continuous symmetry); 0 for the translation.
    pub symmetry_reduced: usize,
    /// Mean negative log density of the GT, per detection (nats).
    pub nll: f64,
    /// The finite-ensemble reference; None when no detection qualifies.
    pub exchangeable: Option<Exchangeable>,
}

/// One domain.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct So3Report {
    /// "in_domain", "out_of_domain" or "all".
    pub domain: String,
    /// Detections.
    pub detections: usize,
    /// The so(3) rotation Gaussian.
    pub so3_rotation: GaussianCalibration,
    /// The 3-D translation Gaussian.
    pub translation_3d: GaussianCalibration,
    /// The paper's UCS of every representation's components pooled (σ = 0 entries left out), for comparison.
    pub per_component_pooled_ucs: BTreeMap<String, f64>,
    /// Mean per-component Gaussian NLL of every representation, pooled.
    pub per_component_pooled_nll: BTreeMap<String, f64>,
}

/// The χ²(k) CDF values and d² of the GT under each record's Gaussian (picked by `pick`).
pub fn cdf_values(recs: &[&DetectionRecord], pick: Pick) -> Result<(Vec<f64>, Vec<f64>)> {
    let mut u = Vec::with_capacity(recs.len());
    let mut d2s = Vec::with_capacity(recs.len());
    for r in recs {
        let (g, x) = pick.of(r);
        let d2 = g.mahalanobis2(x)?;
        u.push(g.cdf(d2));
        d2s.push(d2);
    }
    Ok((u, d2s))
}

/// Which Gaussian of a record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    /// The so(3) rotation Gaussian and the GT's log-map coordinates.
    Rotation,
    /// The translation Gaussian and the GT translation.
    Translation,
}

impl Pick {
    /// The Gaussian and the GT point.
    pub fn of(self, r: &DetectionRecord) -> (&Gaussian3, &Vector3<f64>) {
        match self {
            Pick::Rotation => (&r.rotation, &r.rotation_gt),
            Pick::Translation => (&r.translation, &r.translation_gt),
        }
    }
}

/// The χ² calibration of one Gaussian (rotation or translation) over `recs`.
pub fn gaussian_calibration(recs: &[&DetectionRecord], pick: Pick, step_p: f64) -> Result<GaussianCalibration> {
    let (u, d2) = cdf_values(recs, pick)?;
    let n = u.len();
    let u_cal = pit_ucs(&u, step_p)?;
    let mut nll = 0.0;
    let mut regularised = 0;
    let mut ex = Vec::new();
    let mut reduced = 0;
    for (r, &d) in recs.iter().zip(&d2) {
        let (g, x) = pick.of(r);
        reduced += usize::from(g.dims() < 3);
        nll += g.nll(x)?;
        if g.regularised() {
            regularised += 1;
        } else if let Some(v) = g.exchangeable(d) {
            ex.push(v);
        }
    }
    let exchangeable = if ex.is_empty() {
        None
    } else {
        let e = pit_ucs(&ex, step_p)?;
        Some(Exchangeable { count: ex.len(), ucs: e.ucs, reliability: e.diagram })
    };
    Ok(GaussianCalibration {
        count: n,
        regularised,
        ucs: u_cal.ucs,
        area: u_cal.area,
        reliability: u_cal.diagram,
        ks: ks_uniform(&u),
        ks_critical_1pct: KS_CRITICAL_1PCT / (n as f64).sqrt(),
        mean_d2: d2.iter().sum::<f64>() / n as f64,
        symmetry_reduced: reduced,
        nll: nll / n as f64,
        exchangeable,
    })
}

/// The (μ, σ, y) columns of one representation's components pooled over `recs`.
pub fn pooled_triples(recs: &[&DetectionRecord], rep_index: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut p, mut s, mut y) = (Vec::new(), Vec::new(), Vec::new());
    for r in recs {
        for t in &r.components[rep_index] {
            p.push(t[0]);
            s.push(t[1]);
            y.push(t[2]);
        }
    }
    (p, s, y)
}

/// Per domain (in_domain, out_of_domain, all; empty domains left out) the SO(3)-aware calibration.
pub fn so3_reports(records: &[DetectionRecord], step_p: f64) -> Result<Vec<So3Report>> {
    let mut out = Vec::new();
    for (name, recs) in by_domain(records) {
        if recs.is_empty() {
            continue;
        }
        let mut ucs_map = BTreeMap::new();
        let mut nll_map = BTreeMap::new();
        for (i, rep) in Representation::ALL.iter().enumerate() {
            let (p, s, y) = pooled_triples(&recs, i);
            if p.is_empty() {
                continue;
            }
            ucs_map.insert(rep.name().to_string(), ucs(&p, &s, &y, step_p)?.ucs);
            nll_map.insert(rep.name().to_string(), nll_gaussian(&p, &s, &y)?);
        }
        out.push(So3Report {
            domain: name.to_string(),
            detections: recs.len(),
            so3_rotation: gaussian_calibration(&recs, Pick::Rotation, step_p)?,
            translation_3d: gaussian_calibration(&recs, Pick::Translation, step_p)?,
            per_component_pooled_ucs: ucs_map,
            per_component_pooled_nll: nll_map,
        });
    }
    Ok(out)
}
