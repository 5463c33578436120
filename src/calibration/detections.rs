//! Per-detection uncertainty records for failure detection, SO(3)-aware calibration and recalibration. Takes the
//! GT instances matched to the members' estimates ([`super::evaluation::match_members`]), the dataset (cameras),
//! the objects' symmetries and their BOP error models (vertices, diameter); gives per instance the ensemble's
//! uncertainty scores, the errors of its mean pose, the so(3) and translation Gaussians with the GT in them, and
//! the per-component (μ, σ, y) triples of every representation.
//!
//! Scores (all computed from the aligned members only, never from the GT):
//! - rotation spread, rad: √(mean_i ∠(R̄, R_i)²), the RMS geodesic angle of the aligned members to the mean
//!   rotation R̄;
//! - translation spread, mm²: tr Σ_t, the trace of the members' translation covariance (same ddof as σ);
//! - member agreement, a share in [0, 1]: the members whose MSSD to the mean pose is < 0.1·d (BOP's correctness
//!   test with the mean in place of the GT; d the models_info diameter).
//!
//! Errors of the mean pose, as bop_toolkit scores them: MSSD with the eval script's gating (+∞ when the centres
//! are a diameter or more apart) over `Symmetries::expand(0.01)`, MSPD in px; "wrong" = not MSSD/d < 0.1. The
//! per-detection average recalls are the shares of BOP19's 10 thresholds passed: MSSD/d < θ for θ = 0.05…0.5,
//! (640/w)·MSPD < θ for θ = 5…50 px, w the toolkit's image width of the dataset (the image's own for datasets
//! the toolkit does not list). VSD needs depth renders on the GPU and is not part of these records.

use super::evaluation::InstanceEnsemble;
use super::so3::{tangent_at, Gaussian3, ROTATION_VARIANCE_FLOOR_RAD2, TRANSLATION_VARIANCE_FLOOR_MM2};
use crate::bop::pose_error::ErrorModel;
use crate::bop::{toolkit_image_width_px, MSPD_THRESHOLDS_PX, MSSD_THRESHOLDS};
use crate::ensemble::{ensemble_stats, Representation, StatsConfig};
use crate::geometry::rotation::geodesic_angle_rad;
use crate::io::bop::{BopDataset, Domain, GtInstance};
use crate::io::models::ModelSet;
use crate::io::models_info::ModelInfo;
use crate::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The MSSD threshold of "correct", as a fraction of the diameter (BOP's second θ, 0.1).
pub const CORRECT_MSSD_FRACTION: f64 = MSSD_THRESHOLDS[1];

/// (μ, σ, y) of one component; σ > 0.
pub type Triple = [f64; 3];

/// One GT instance's ensemble, scored.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectionRecord {
    /// Which GT instance.
    pub instance: GtInstance,
    /// The paper's domain of the instance.
    pub domain: Domain,
    /// Matched members N.
    pub members: usize,
    /// The object's diameter, mm.
    pub diameter_mm: f64,
    /// RMS geodesic angle of the aligned members to the mean rotation, rad.
    pub rotation_spread_rad: f64,
    /// Trace of the members' translation covariance, mm².
    pub translation_spread_mm2: f64,
    /// Share of members with MSSD to the mean pose < 0.1·d.
    pub member_agreement: f64,
    /// MSSD of the mean pose, mm; `None` where the eval script gates it to +∞ (centres ≥ d apart).
    pub mean_mssd_mm: Option<f64>,
    /// MSPD of the mean pose, px.
    pub mean_mspd_px: f64,
    /// 640 / w, the toolkit's MSPD normalisation.
    pub mspd_factor: f64,
    /// The mean pose is not correct at MSSD 0.1·d.
    pub mean_wrong: bool,
    /// Share of the 10 MSSD thresholds the mean pose passes.
    pub ar_mssd: f64,
    /// Share of the 10 MSPD thresholds the mean pose passes.
    pub ar_mspd: f64,
    /// Gaussian of the members' log-map coordinates at the mean rotation, rad (over the directions ⊥ a
    /// continuous symmetry's axis, if the object has one).
    pub rotation: Gaussian3,
    /// The aligned GT's log-map coordinates at the mean rotation, rad.
    pub rotation_gt: Vector3<f64>,
    /// Gaussian of the members' translations, mm.
    pub translation: Gaussian3,
    /// The aligned GT's translation, mm.
    pub translation_gt: Vector3<f64>,
    /// Per representation (in [`Representation::ALL`] order) the components' triples with σ > 0.
    pub components: Vec<Vec<Triple>>,
    /// Components whose σ was 0 (left out of `components`).
    pub zero_sigma: usize,
}

/// The BOP error models of every object in `models_info`: vertices from `models_dir` if given, else
/// `DATASET/models_eval/` when it exists, else `DATASET/models/` (as the toolkit chooses).
pub fn load_error_models(dataset_root: &Path, models_dir: Option<&Path>) -> Result<BTreeMap<u32, ErrorModel>> {
    let dir = match models_dir {
        Some(d) => d.to_path_buf(),
        None => {
            let e = dataset_root.join("models_eval");
            if e.is_dir() {
                e
            } else {
                dataset_root.join("models")
            }
        }
    };
    let set = ModelSet::load(&dir)?;
    let mut out = BTreeMap::new();
    for m in &set.models {
        let em = ErrorModel::new(&m.mesh, &m.info).map_err(|e| e.context(format!("{} obj {}", dir.display(), m.id)))?;
        out.insert(m.id, em);
    }
    Ok(out)
}

/// The toolkit's MSPD image width for `ds` (its table from the folder names), else the dataset's image size.
fn mspd_width_px(ds: &BopDataset) -> Option<u32> {
    let root = std::fs::canonicalize(&ds.root).unwrap_or_else(|_| ds.root.clone());
    let name = root.file_name().and_then(|s| s.to_str()).unwrap_or("").to_string();
    let split = ds.split_dir.file_name().and_then(|s| s.to_str()).unwrap_or("");
    toolkit_image_width_px(&name, split.split_once('_').map(|(_, t)| t)).or(ds.image_size.as_ref().map(|s| s.width_px))
}

/// Scores every instance with at least `min_members` members (≥ 2). Returns the records in the instances' order
/// and the number of instances skipped for too few members. Errors: an object missing from `models` or
/// `error_models`, an image without a camera, and what [`ensemble_stats`] refuses.
pub fn collect_detections(
    dataset: &BopDataset,
    instances: &[InstanceEnsemble],
    models: &BTreeMap<u32, ModelInfo>,
    error_models: &BTreeMap<u32, ErrorModel>,
    stats: &StatsConfig,
    min_members: usize,
) -> Result<(Vec<DetectionRecord>, usize)> {
    let table_width = mspd_width_px(dataset);
    let mut scenes = BTreeMap::new();
    let mut out = Vec::with_capacity(instances.len());
    let mut skipped = 0usize;
    for inst in instances {
        if inst.members.len() < min_members.max(2) {
            skipped += 1;
            continue;
        }
        let id = inst.instance;
        let info = models
            .get(&id.obj_id)
            .ok_or_else(|| Error::invalid(format!("obj_id {}", id.obj_id), "not in models_info.json"))?;
        let em = error_models
            .get(&id.obj_id)
            .ok_or_else(|| Error::invalid(format!("obj_id {}", id.obj_id), "no model for the BOP errors"))?;
        if let std::collections::btree_map::Entry::Vacant(e) = scenes.entry(id.scene_id) {
            e.insert(dataset.scene(id.scene_id)?);
        }
        let scene = &scenes[&id.scene_id];
        let k = scene.camera(id.im_id)?.k;
        let width = match table_width {
            Some(w) => w,
            None => scene.image_size_px(id.im_id)?.0,
        };
        let what = format!("scene {} image {} gt {} (obj {})", id.scene_id, id.im_id, id.gt_id, id.obj_id);
        let s = ensemble_stats(&inst.members, &info.symmetries, stats).map_err(|e| e.context(what.clone()))?;
        let (gt, target) = s.target_components(&inst.gt).map_err(|e| e.context(what.clone()))?;
        let mean = s.mean_pose;
        let n = s.aligned.members.len();
        let d = em.diameter_mm;

        let rots: Vec<Matrix3<f64>> = s.aligned.members.iter().map(|m| m.pose.r).collect();
        let rotation_spread_rad =
            (rots.iter().map(|r| geodesic_angle_rad(&mean.r, r).powi(2)).sum::<f64>() / n as f64).sqrt();
        let ts: Vec<Vector3<f64>> = s.aligned.members.iter().map(|m| m.pose.t_mm).collect();
        let translation =
            Gaussian3::from_samples("member translations", &ts, stats.ddof, TRANSLATION_VARIANCE_FLOOR_MM2, &[])
                .map_err(|e| e.context(what.clone()))?;
        let translation_spread_mm2 = (translation.cov.trace() - 3.0 * translation.regulariser).max(0.0);
        let agree = s.aligned.members.iter().filter(|m| em.mssd(&m.pose, &mean) < CORRECT_MSSD_FRACTION * d).count();
        let xi = tangent_at(&mean.r, &rots);
        // About a continuous symmetry's axis the alignment left nothing to measure (see so3's module docs).
        let axes: Vec<Vector3<f64>> = info.symmetries.continuous.iter().map(|c| c.axis).collect();
        let rotation =
            Gaussian3::from_samples("member rotations (log map)", &xi, stats.ddof, ROTATION_VARIANCE_FLOOR_RAD2, &axes)
                .map_err(|e| e.context(what.clone()))?;
        let rotation_gt = tangent_at(&mean.r, &[gt.r])[0];

        let mssd = em.mssd_gated(&mean, &inst.gt);
        let mspd = em.mspd(&mean, &inst.gt, &k);
        let factor = 640.0 / width as f64;
        let share = |pass: &dyn Fn(f64) -> bool, ths: &[f64]| ths.iter().filter(|&&t| pass(t)).count() as f64 / 10.0;
        let ar_mssd = share(&|t| mssd / d < t, &MSSD_THRESHOLDS);
        let ar_mspd = share(&|t| factor * mspd < t, &MSPD_THRESHOLDS_PX);

        let mut components = Vec::with_capacity(Representation::ALL.len());
        let mut zero_sigma = 0;
        for rep in Representation::ALL {
            let (mu, sd, y) = (s.mean.get(rep), s.std.get(rep), target.get(rep));
            let mut list = Vec::with_capacity(mu.len());
            for c in 0..mu.len() {
                if sd[c] > 0.0 && sd[c].is_finite() {
                    list.push([mu[c], sd[c], y[c]]);
                } else {
                    zero_sigma += 1;
                }
            }
            components.push(list);
        }
        out.push(DetectionRecord {
            instance: id,
            domain: inst.domain,
            members: n,
            diameter_mm: d,
            rotation_spread_rad,
            translation_spread_mm2,
            member_agreement: agree as f64 / n as f64,
            mean_mssd_mm: mssd.is_finite().then_some(mssd),
            mean_mspd_px: mspd,
            mspd_factor: factor,
            mean_wrong: (mssd / d).is_nan() || mssd / d >= CORRECT_MSSD_FRACTION,
            ar_mssd,
            ar_mspd,
            rotation,
            rotation_gt,
            translation,
            translation_gt: gt.t_mm,
            components,
            zero_sigma,
        });
    }
    Ok((out, skipped))
}

/// One record's scores and errors as a report row (JSON field names carry the units).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DetectionRow {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// GT id in the image.
    pub gt_id: usize,
    /// Object id.
    pub obj_id: u32,
    /// "in_domain" or "out_of_domain".
    pub domain: &'static str,
    /// Matched members.
    pub members: usize,
    /// See [`DetectionRecord::rotation_spread_rad`].
    pub rotation_spread_rad: f64,
    /// See [`DetectionRecord::translation_spread_mm2`].
    pub translation_spread_mm2: f64,
    /// See [`DetectionRecord::member_agreement`].
    pub member_agreement: f64,
    /// MSSD of the mean pose, mm (null: gated to +∞).
    pub mean_mssd_mm: Option<f64>,
    /// MSPD of the mean pose, px.
    pub mean_mspd_px: f64,
    /// Not correct at MSSD 0.1·d.
    pub mean_wrong: bool,
    /// Share of MSSD thresholds passed.
    pub ar_mssd: f64,
    /// Share of MSPD thresholds passed.
    pub ar_mspd: f64,
    /// The GT's squared Mahalanobis distance under the so(3) Gaussian.
    pub so3_rotation_d2: f64,
    /// Its degrees of freedom (3, or 2 for an object with a continuous symmetry).
    pub so3_rotation_dims: usize,
    /// The GT's squared Mahalanobis distance under the translation Gaussian.
    pub translation_3d_d2: f64,
    /// Either covariance was regularised.
    pub regularised: bool,
}

impl DetectionRecord {
    /// The report row.
    pub fn row(&self) -> Result<DetectionRow> {
        let i = self.instance;
        Ok(DetectionRow {
            scene_id: i.scene_id,
            im_id: i.im_id,
            gt_id: i.gt_id,
            obj_id: i.obj_id,
            domain: domain_name(self.domain),
            members: self.members,
            rotation_spread_rad: self.rotation_spread_rad,
            translation_spread_mm2: self.translation_spread_mm2,
            member_agreement: self.member_agreement,
            mean_mssd_mm: self.mean_mssd_mm,
            mean_mspd_px: self.mean_mspd_px,
            mean_wrong: self.mean_wrong,
            ar_mssd: self.ar_mssd,
            ar_mspd: self.ar_mspd,
            so3_rotation_d2: self.rotation.mahalanobis2(&self.rotation_gt)?,
            so3_rotation_dims: self.rotation.dims(),
            translation_3d_d2: self.translation.mahalanobis2(&self.translation_gt)?,
            regularised: self.rotation.regularised() || self.translation.regularised(),
        })
    }
}

/// Scale factors σ' = s·σ: per representation (in [`Representation::ALL`] order) on every component's σ, and on
/// the standard deviations of the two 3-D Gaussians (Σ' = s²·Σ).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleSet {
    /// Per representation.
    pub components: [f64; 5],
    /// The so(3) Gaussian.
    pub so3_rotation: f64,
    /// The 3-D translation Gaussian.
    pub translation_3d: f64,
}

impl ScaleSet {
    /// No change.
    pub const IDENTITY: ScaleSet = ScaleSet { components: [1.0; 5], so3_rotation: 1.0, translation_3d: 1.0 };

    /// The scale of one representation.
    pub fn of(&self, rep: Representation) -> f64 {
        let i = Representation::ALL.iter().position(|&r| r == rep).unwrap_or(0);
        self.components[i]
    }

    /// A record with its σ and covariances scaled (the scores, which never use σ, are unchanged).
    pub fn apply(&self, r: &DetectionRecord) -> DetectionRecord {
        let mut out = r.clone();
        for (list, s) in out.components.iter_mut().zip(self.components) {
            for t in list.iter_mut() {
                t[1] *= s;
            }
        }
        out.rotation = r.rotation.scaled(self.so3_rotation);
        out.translation = r.translation.scaled(self.translation_3d);
        out
    }
}

/// The name of a domain in the reports: "in_domain" or "out_of_domain".
pub fn domain_name(d: Domain) -> &'static str {
    match d {
        Domain::In => "in_domain",
        Domain::Out => "out_of_domain",
    }
}

/// The records of the report domains in order: in_domain, out_of_domain, all.
pub fn by_domain(records: &[DetectionRecord]) -> Vec<(&'static str, Vec<&DetectionRecord>)> {
    vec![
        ("in_domain", records.iter().filter(|r| r.domain == Domain::In).collect()),
        ("out_of_domain", records.iter().filter(|r| r.domain == Domain::Out).collect()),
        ("all", records.iter().collect()),
    ]
}
