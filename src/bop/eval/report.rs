//! What the BOP19 evaluation takes and gives: [`EvalConfig`], the per-estimate and per-GT errors, recalls, per-object
//! scores, counts and the [`EvalReport`] with its JSON form.

use super::super::json::Json;
use super::super::score::AverageRecalls;
use super::super::vsd::VsdParams;
use super::super::{MSPD_THRESHOLDS_PX, MSSD_THRESHOLDS, VSD_TAUS, VSD_THRESHOLDS};
use crate::{Error, Result};
use std::path::PathBuf;

/// Which GT instances count (the paper's split; see [`crate::io::bop::Domain`]): an instance outside the chosen domain is not
/// valid (neither a target nor matchable); needs scene_gt_info.json.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DomainFilter {
    /// Every valid GT (BOP's own evaluation).
    All,
    /// Only in-domain GTs (visib_fract ≥ 0.1 and ≥ 1024 visible px).
    InDomain,
    /// Only out-of-domain GTs.
    OutOfDomain,
}

impl std::str::FromStr for DomainFilter {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "all" => Ok(DomainFilter::All),
            "in-domain" => Ok(DomainFilter::InDomain),
            "out-of-domain" => Ok(DomainFilter::OutOfDomain),
            _ => Err(Error::invalid("split", format!("\"{s}\": expected in-domain, out-of-domain or all"))),
        }
    }
}

/// How to evaluate.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// Split folder name (`test`, or `test_primesense` …; see [`crate::io::bop::BopDataset::open`]).
    pub split: String,
    /// Which GT instances count.
    pub domain: DomainFilter,
    /// Compute VSD (needs the GPU and depth images); without it AR_VSD and AR are None.
    pub compute_vsd: bool,
    /// VSD settings (δ, τ).
    pub vsd: VsdParams,
    /// Targets file; default: the dataset's `test_targets_bop19.json`.
    pub targets_path: Option<PathBuf>,
    /// Models folder; default: `models_eval/` if it exists, else `models/`.
    pub models_dir: Option<PathBuf>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            split: "test".into(),
            domain: DomainFilter::All,
            compute_vsd: true,
            vsd: VsdParams::default(),
            targets_path: None,
            models_dir: None,
        }
    }
}

/// Errors of one estimate w.r.t. one GT instance (eval-script gating applied: MSSD/ADD/ADI = +∞ when the centres
/// are ≥ one diameter apart, VSD = 1 when the sphere projections do not overlap).
#[derive(Clone, Debug, PartialEq)]
pub struct GtErrors {
    /// Position of the GT in scene_gt.json.
    pub gt_id: usize,
    /// MSSD, mm.
    pub mssd_mm: f64,
    /// MSPD, px.
    pub mspd_px: f64,
    /// VSD per τ (None without VSD).
    pub vsd: Option<Vec<f64>>,
    /// ADD, mm.
    pub add_mm: f64,
    /// ADI, mm.
    pub adi_mm: f64,
    /// Rotation error, degrees.
    pub re_deg: f64,
    /// Translation error, mm.
    pub te_mm: f64,
}

/// One evaluated estimate (an entry of the toolkit's errors_SCENE.json, all error types together).
#[derive(Clone, Debug, PartialEq)]
pub struct EstimateRecord {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Position among the results of this (scene, image, object) in file order (the toolkit's est_id).
    pub est_id: usize,
    /// Score.
    pub score: f64,
    /// Errors w.r.t. every GT of the object in the image, gt_id ascending.
    pub errors: Vec<GtErrors>,
    /// visib_fract of those GTs (None without scene_gt_info.json).
    pub gt_visib_fracts: Vec<(usize, Option<f64>)>,
}

/// Recall per threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct Recalls {
    /// VSD recalls, indexed `[τ][θ]` (None without VSD).
    pub vsd: Option<Vec<[f64; 10]>>,
    /// MSSD recalls per θ.
    pub mssd: [f64; 10],
    /// MSPD recalls per θ.
    pub mspd: [f64; 10],
}

impl Recalls {
    pub(super) fn average(&self) -> AverageRecalls {
        let vsd_flat: Option<Vec<f64>> = self.vsd.as_ref().map(|v| v.iter().flatten().copied().collect());
        AverageRecalls::from_recalls(vsd_flat.as_deref(), &self.mssd, &self.mspd)
    }

    fn to_json(&self) -> Json {
        Json::obj([
            ("vsd", self.vsd.as_ref().map_or(Json::Null, |v| Json::Arr(v.iter().map(|r| Json::nums(r)).collect()))),
            ("mssd", Json::nums(&self.mssd)),
            ("mspd", Json::nums(&self.mspd)),
        ])
    }
}

/// Scores of one object.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectScores {
    /// Object id.
    pub obj_id: u32,
    /// Valid GT instances (targets) of this object.
    pub targets: usize,
    /// Recalls per threshold.
    pub recalls: Recalls,
    /// Average recalls.
    pub ar: AverageRecalls,
}

/// What was read, evaluated and skipped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct EvalCounts {
    /// Lines of the results CSV.
    pub results: usize,
    /// Estimates evaluated (top `inst_count` of each target).
    pub evaluated: usize,
    /// Estimates for an (image, object) that is not a target: ignored, as the toolkit does.
    pub skipped_not_target: usize,
    /// Estimates of a target beyond its `inst_count` highest scores: ignored, as the toolkit does.
    pub skipped_beyond_inst_count: usize,
    /// Targets (image, object) evaluated.
    pub targets: usize,
    /// Targets without any estimate.
    pub targets_without_estimates: usize,
    /// Images with targets.
    pub images: usize,
    /// Valid GT instances (the recall's denominator).
    pub valid_gts: usize,
}

/// The evaluation result.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    /// AR, AR_VSD, AR_MSSD, AR_MSPD over the dataset.
    pub ar: AverageRecalls,
    /// Dataset recalls per threshold.
    pub recalls: Recalls,
    /// Per object (objects with targets), id ascending.
    pub per_object: Vec<ObjectScores>,
    /// Every evaluated estimate's errors.
    pub estimates: Vec<EstimateRecord>,
    /// Counts.
    pub counts: EvalCounts,
    /// `bop19_average_time_per_image`: mean per-image time, −1 when any time is negative.
    pub average_time_per_image_s: f64,
}

impl EvalReport {
    /// The short JSON summary (finite numbers only, so standard JSON): AR values, counts, per-object AR.
    pub fn summary(&self) -> serde_json::Value {
        let per_object: serde_json::Map<String, serde_json::Value> = self
            .per_object
            .iter()
            .map(|o| {
                let mut v = serde_json::to_value(o.ar).unwrap_or_default();
                v["targets"] = o.targets.into();
                (o.obj_id.to_string(), v)
            })
            .collect();
        serde_json::json!({
            "AR": self.ar.ar, "AR_VSD": self.ar.ar_vsd, "AR_MSSD": self.ar.ar_mssd, "AR_MSPD": self.ar.ar_mspd,
            "bop19_average_time_per_image": self.average_time_per_image_s,
            "counts": self.counts,
            "per_object": per_object,
        })
    }

    /// The full report as JSON text with `Infinity` for gated errors (Python's json convention).
    pub fn to_json(&self) -> Json {
        let ar = |a: &AverageRecalls| {
            Json::obj([
                ("AR", Json::opt(a.ar)),
                ("AR_VSD", Json::opt(a.ar_vsd)),
                ("AR_MSSD", Json::Num(a.ar_mssd)),
                ("AR_MSPD", Json::Num(a.ar_mspd)),
            ])
        };
        let thresholds = Json::obj([
            ("vsd_taus", Json::nums(&VSD_TAUS)),
            ("vsd_theta", Json::nums(&VSD_THRESHOLDS)),
            ("mssd_theta", Json::nums(&MSSD_THRESHOLDS)),
            ("mspd_theta_px", Json::nums(&MSPD_THRESHOLDS_PX)),
        ]);
        let per_object = Json::Obj(
            self.per_object
                .iter()
                .map(|o| {
                    let mut a = ar(&o.ar);
                    if let Json::Obj(kv) = &mut a {
                        kv.push(("targets".into(), Json::Int(o.targets as i64)));
                        kv.push(("recalls".into(), o.recalls.to_json()));
                    }
                    (o.obj_id.to_string(), a)
                })
                .collect(),
        );
        let estimates = Json::Arr(
            self.estimates
                .iter()
                .map(|e| {
                    let errs = Json::Obj(
                        e.errors
                            .iter()
                            .map(|g| {
                                (
                                    g.gt_id.to_string(),
                                    Json::obj([
                                        ("mssd", Json::Num(g.mssd_mm)),
                                        ("mspd", Json::Num(g.mspd_px)),
                                        ("vsd", g.vsd.as_ref().map_or(Json::Null, |v| Json::nums(v))),
                                        ("add", Json::Num(g.add_mm)),
                                        ("adi", Json::Num(g.adi_mm)),
                                        ("re_deg", Json::Num(g.re_deg)),
                                        ("te", Json::Num(g.te_mm)),
                                    ]),
                                )
                            })
                            .collect(),
                    );
                    let vis =
                        Json::Obj(e.gt_visib_fracts.iter().map(|(g, v)| (g.to_string(), Json::opt(*v))).collect());
                    Json::obj([
                        ("scene_id", Json::Int(e.scene_id as i64)),
                        ("im_id", Json::Int(e.im_id as i64)),
                        ("obj_id", Json::Int(e.obj_id as i64)),
                        ("est_id", Json::Int(e.est_id as i64)),
                        ("score", Json::Num(e.score)),
                        ("errors", errs),
                        ("gt_visib_fracts", vis),
                    ])
                })
                .collect(),
        );
        let counts = serde_json::to_value(self.counts).unwrap_or_default();
        let counts = Json::Obj(
            counts
                .as_object()
                .map(|m| m.iter().map(|(k, v)| (k.clone(), Json::Int(v.as_i64().unwrap_or(-1)))).collect())
                .unwrap_or_default(),
        );
        let mut top = match ar(&self.ar) {
            Json::Obj(kv) => kv,
            _ => Vec::new(),
        };
        top.extend([
            ("bop19_average_time_per_image".to_string(), Json::Num(self.average_time_per_image_s)),
            ("counts".to_string(), counts),
            ("thresholds".to_string(), thresholds),
            ("recalls".to_string(), self.recalls.to_json()),
            ("per_object".to_string(), per_object),
            ("estimates".to_string(), estimates),
        ]);
        Json::Obj(top)
    }
}
