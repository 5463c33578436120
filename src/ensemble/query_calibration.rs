//! The calibration of the ensemble's query images over a data set (the paper's Fig. "reliability diagram of the
//! query model ensemble", UCS = 96.0 % on T-LESS). Takes, per ground-truth crop, every member's 12-D query image,
//! the pixels where the object is visible under the GT pose and every member's keys of the GT surface point under
//! those pixels; gives one reliability diagram and the UCS ([`crate::calibration::ucs()`]) over all pixels and
//! dimensions of all crops.
//!
//! Definitions, as implemented (the paper: "estimated based on the pixel-wise mean and the standard deviation of
//! each embedding dimension. As the targets produced by the key models and the predicted queries are not in the
//! same range, they were normalized with their minimum and maximum values, respectively"):
//! - Pixels: those where the detection's own instance is the nearest surface when every GT instance of the image
//!   is rendered at its GT pose into the crop (K_crop, res × res), so occluded pixels are left out.
//! - Normalisation (per dimension d, data-set level): queries by min_q,d and max_q,d over every member's query at
//!   every such pixel of every crop; keys by min_k,d and max_k,d over every member's key at those pixels.
//!   q̃ = (q − min_q)/(max_q − min_q), k̃ = (k − min_k)/(max_k − min_k).
//! - Prediction per pixel and dimension: μ = mean over members of q̃, σ = std over members of q̃ with `ddof`
//!   (0 = numpy's `np.std`, the engine's default).
//! - Target per pixel and dimension: y = mean over members of k̃, each member's key of the GT point normalised by
//!   the keys' range (each member's query is trained to match its own key net, so no single member's key is the
//!   ensemble's target; the mean of the normalised keys treats queries and keys alike).
//! - Reliability: the paper's quantile diagram F(y) ≤ p at p = j·Δp (Δp = 0.1) and UCS = 1 − A/0.25. Values with
//!   σ = 0 (members identical in that dimension) are dropped and counted, as the pose calibration does.
//!
//! Memory: the min–max runs over every visible pixel, but μ, σ and the mean key are kept for at most
//! `max_pixels` pixels: a deterministic stride over the stream of visible pixels (in crop order, row-major),
//! doubled whenever the kept set would exceed the cap. About 3 · 12 · 8 = 288 bytes per kept pixel (29 MB at
//! the default 100 000), whatever the number of members.
//!
//! [`QueryCalibration`] is the accumulator (plain arrays, CPU, f64); [`GtKeySource`] and
//! [`QueryCalibration::add_engine_result`] feed it from the engine's debug data; [`query_calibration_run`] runs
//! it over the GT crops of a BOP split.

use crate::calibration::ucs::{ucs, Ucs, DEFAULT_UCS_STEP};
use crate::correspondence::EMB_DIM;
use crate::engine::runner::{image_detections, run_images, DetectionSource};
use crate::engine::{frame_id, Detection, DetectionResult, Engine, MemberSource};
use crate::geometry::mesh::Sphere;
use crate::io::bop::BopDataset;
use crate::io::models::ModelSet;
use crate::nets::key_net::normalize_points;
use crate::nets::simulated::FourierKeys;
use crate::render::{RenderItem, RenderOptions};
use crate::{Error, Pose, Result};
use serde::Serialize;
use std::collections::BTreeMap;

/// Pixels kept for μ, σ and y by default (see the module docs).
pub const DEFAULT_MAX_PIXELS: usize = 100_000;

/// The target definition, written into every report.
pub const TARGET_DEFINITION: &str = "per visible pixel (GT render, occlusion by the other GT instances) and \
    embedding dimension: the mean over members of each member's key of the GT surface point, min-max normalised by \
    the keys' per-dimension range over all members, pixels and crops; predictions: mean and std over members of the \
    queries, min-max normalised by the queries' per-dimension range over all members, pixels and crops";

/// Settings of the accumulator.
#[derive(Clone, Copy, Debug)]
pub struct QueryCalibrationConfig {
    /// Embedding dimensions D (12 for SurfEmb).
    pub dims: usize,
    /// Members N (≥ 2 and > `ddof`).
    pub members: usize,
    /// Degrees of freedom of the std over members (0 = `np.std`).
    pub ddof: usize,
    /// Most pixels kept for μ, σ, y.
    pub max_pixels: usize,
    /// The UCS increment Δp (the paper's 0.1).
    pub ucs_step: f64,
}

impl QueryCalibrationConfig {
    /// SurfEmb's 12 dimensions, ddof 0, [`DEFAULT_MAX_PIXELS`], Δp = 0.1.
    pub fn new(members: usize) -> Self {
        QueryCalibrationConfig {
            dims: EMB_DIM,
            members,
            ddof: 0,
            max_pixels: DEFAULT_MAX_PIXELS,
            ucs_step: DEFAULT_UCS_STEP,
        }
    }
}

/// The data-set level result.
#[derive(Clone, Debug, Serialize)]
pub struct QueryCalibrationReport {
    /// 1 − A / 0.25.
    pub ucs: f64,
    /// A, the area between the curve and the diagonal.
    pub area: f64,
    /// The quantile reliability diagram at p = j·Δp.
    pub reliability: crate::calibration::ReliabilityDiagram,
    /// Δp.
    pub ucs_step: f64,
    /// Members N.
    pub members: usize,
    /// Dimensions D.
    pub dims: usize,
    /// ddof of σ.
    pub ddof: usize,
    /// Crops that gave pixels.
    pub detections: usize,
    /// Crops left out, and a few of their reasons.
    pub detections_skipped: usize,
    /// Up to 8 reasons of skipped crops.
    pub skip_examples: Vec<String>,
    /// Visible pixels of all crops (the min–max runs over all of them).
    pub pixels_seen: u64,
    /// Pixels kept (≤ `max_pixels`).
    pub pixels_used: usize,
    /// The final stride of the subsample (every `pixel_stride`-th visible pixel).
    pub pixel_stride: u64,
    /// The cap.
    pub max_pixels: usize,
    /// (μ, σ, y) triples in the diagram: pixels_used · D − values_zero_std.
    pub values: usize,
    /// Triples dropped because σ = 0.
    pub values_zero_std: usize,
    /// Per-dimension range of the queries (raw network units).
    pub query_min: Vec<f64>,
    /// See `query_min`.
    pub query_max: Vec<f64>,
    /// Per-dimension range of the keys.
    pub key_min: Vec<f64>,
    /// See `key_min`.
    pub key_max: Vec<f64>,
    /// [`TARGET_DEFINITION`].
    pub target: String,
}

/// The accumulator (see the module docs).
#[derive(Clone, Debug)]
pub struct QueryCalibration {
    cfg: QueryCalibrationConfig,
    q_min: Vec<f64>,
    q_max: Vec<f64>,
    k_min: Vec<f64>,
    k_max: Vec<f64>,
    /// Global index of each kept pixel, and per kept pixel D raw means, stds of the queries and mean keys.
    idx: Vec<u64>,
    mu_q: Vec<f64>,
    sd_q: Vec<f64>,
    mean_k: Vec<f64>,
    seen: u64,
    stride: u64,
    detections: usize,
    skipped: usize,
    skip_examples: Vec<String>,
}

impl QueryCalibration {
    /// An empty accumulator. Errors (field `members`, `dims`, `max_pixels`, `ucs_step`) on fewer than 2 members
    /// or members ≤ ddof (σ is then 0 or undefined), D = 0, a cap of 0, a Δp the UCS grid refuses.
    pub fn new(cfg: QueryCalibrationConfig) -> Result<Self> {
        if cfg.members < 2 || cfg.members <= cfg.ddof {
            return Err(Error::invalid(
                "members",
                format!(
                    "{} member(s) with ddof = {}: the spread over members needs at least max(2, ddof + 1)",
                    cfg.members, cfg.ddof
                ),
            ));
        }
        if cfg.dims == 0 {
            return Err(Error::invalid("dims", "must be ≥ 1"));
        }
        if cfg.max_pixels == 0 {
            return Err(Error::invalid("max_pixels", "must be ≥ 1"));
        }
        crate::calibration::ucs_levels(cfg.ucs_step)?;
        let d = cfg.dims;
        Ok(QueryCalibration {
            cfg,
            q_min: vec![f64::INFINITY; d],
            q_max: vec![f64::NEG_INFINITY; d],
            k_min: vec![f64::INFINITY; d],
            k_max: vec![f64::NEG_INFINITY; d],
            idx: Vec::new(),
            mu_q: Vec::new(),
            sd_q: Vec::new(),
            mean_k: Vec::new(),
            seen: 0,
            stride: 1,
            detections: 0,
            skipped: 0,
            skip_examples: Vec::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &QueryCalibrationConfig {
        &self.cfg
    }

    /// Records a crop that gave nothing (shown in the report).
    pub fn skip(&mut self, reason: impl Into<String>) {
        self.skipped += 1;
        if self.skip_examples.len() < 8 {
            self.skip_examples.push(reason.into());
        }
    }

    /// Adds one crop: `queries[m]` is member m's P × D query image (row-major, P = `mask.len()`), `mask` the
    /// visible pixels, `keys[m]` member m's keys of the GT points at the visible pixels (V × D, in pixel order,
    /// V = number of true entries of `mask`). Everything is checked before anything is added; errors name the
    /// field (`queries`, `queries[m]`, `keys[m]`, and the pixel and dimension of a non-finite value). Returns V.
    pub fn add_crop<Q: AsRef<[f32]>, K: AsRef<[f32]>>(
        &mut self,
        queries: &[Q],
        mask: &[bool],
        keys: &[K],
    ) -> Result<usize> {
        let (n, d) = (self.cfg.members, self.cfg.dims);
        if queries.len() != n {
            return Err(Error::shape("queries (members)", &[n], &[queries.len()]));
        }
        if keys.len() != n {
            return Err(Error::shape("keys (members)", &[n], &[keys.len()]));
        }
        let vis: Vec<usize> = mask.iter().enumerate().filter(|(_, &v)| v).map(|(p, _)| p).collect();
        for m in 0..n {
            let q = queries[m].as_ref();
            if q.len() != mask.len() * d {
                return Err(Error::shape(format!("queries[{m}]"), &[mask.len(), d], &[q.len()]));
            }
            let k = keys[m].as_ref();
            if k.len() != vis.len() * d {
                return Err(Error::shape(format!("keys[{m}]"), &[vis.len(), d], &[k.len()]));
            }
            for (v, &p) in vis.iter().enumerate() {
                for j in 0..d {
                    let x = q[p * d + j];
                    if !x.is_finite() {
                        return Err(Error::invalid(format!("queries[{m}][pixel {p}, dim {j}]"), format!("{x}")));
                    }
                    let x = k[v * d + j];
                    if !x.is_finite() {
                        return Err(Error::invalid(format!("keys[{m}][visible pixel {v}, dim {j}]"), format!("{x}")));
                    }
                }
            }
        }
        let denom = (n - self.cfg.ddof) as f64;
        for (v, &p) in vis.iter().enumerate() {
            for m in 0..n {
                let (q, k) = (queries[m].as_ref(), keys[m].as_ref());
                for j in 0..d {
                    let (a, b) = (q[p * d + j] as f64, k[v * d + j] as f64);
                    self.q_min[j] = self.q_min[j].min(a);
                    self.q_max[j] = self.q_max[j].max(a);
                    self.k_min[j] = self.k_min[j].min(b);
                    self.k_max[j] = self.k_max[j].max(b);
                }
            }
            let g = self.seen;
            self.seen += 1;
            if g % self.stride != 0 {
                continue;
            }
            self.idx.push(g);
            for j in 0..d {
                let mu = (0..n).map(|m| queries[m].as_ref()[p * d + j] as f64).sum::<f64>() / n as f64;
                let ss = (0..n).map(|m| (queries[m].as_ref()[p * d + j] as f64 - mu).powi(2)).sum::<f64>();
                self.mu_q.push(mu);
                self.sd_q.push((ss / denom).sqrt());
                self.mean_k.push((0..n).map(|m| keys[m].as_ref()[v * d + j] as f64).sum::<f64>() / n as f64);
            }
            if self.idx.len() > self.cfg.max_pixels {
                self.decimate();
            }
        }
        if !vis.is_empty() {
            self.detections += 1;
        }
        Ok(vis.len())
    }

    /// Doubles the stride and keeps the pixels whose global index is a multiple of it.
    fn decimate(&mut self) {
        let d = self.cfg.dims;
        self.stride *= 2;
        let mut w = 0;
        for r in 0..self.idx.len() {
            if self.idx[r] % self.stride == 0 {
                self.idx[w] = self.idx[r];
                for j in 0..d {
                    self.mu_q[w * d + j] = self.mu_q[r * d + j];
                    self.sd_q[w * d + j] = self.sd_q[r * d + j];
                    self.mean_k[w * d + j] = self.mean_k[r * d + j];
                }
                w += 1;
            }
        }
        self.idx.truncate(w);
        self.mu_q.truncate(w * d);
        self.sd_q.truncate(w * d);
        self.mean_k.truncate(w * d);
    }

    /// Pixels kept so far.
    pub fn pixels_used(&self) -> usize {
        self.idx.len()
    }

    /// The normalised triples (μ, σ, y), each `pixels_used · D` long in pixel-major order, σ = 0 included.
    /// Errors when nothing was added or a dimension is constant (min = max: nothing to normalise by).
    pub fn triples(&self) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        if self.idx.is_empty() {
            return Err(Error::invalid("query calibration", "no visible pixel was added"));
        }
        let d = self.cfg.dims;
        for j in 0..d {
            if self.q_max[j] <= self.q_min[j] {
                return Err(Error::invalid(format!("queries dimension {j}"), "constant: cannot min-max normalise"));
            }
            if self.k_max[j] <= self.k_min[j] {
                return Err(Error::invalid(format!("keys dimension {j}"), "constant: cannot min-max normalise"));
            }
        }
        let t = self.mu_q.len();
        let (mut mu, mut sd, mut y) = (Vec::with_capacity(t), Vec::with_capacity(t), Vec::with_capacity(t));
        for i in 0..t {
            let j = i % d;
            let (rq, rk) = (self.q_max[j] - self.q_min[j], self.k_max[j] - self.k_min[j]);
            mu.push((self.mu_q[i] - self.q_min[j]) / rq);
            sd.push(self.sd_q[i] / rq);
            y.push((self.mean_k[i] - self.k_min[j]) / rk);
        }
        Ok((mu, sd, y))
    }

    /// The data-set level diagram and UCS (σ = 0 triples dropped and counted).
    pub fn finish(&self) -> Result<QueryCalibrationReport> {
        let (mu, sd, y) = self.triples()?;
        let keep: Vec<usize> = (0..sd.len()).filter(|&i| sd[i] > 0.0).collect();
        let zero = sd.len() - keep.len();
        if keep.is_empty() {
            return Err(Error::invalid("query calibration", "every σ is 0: the members' queries are identical"));
        }
        let pick = |v: &[f64]| keep.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        let Ucs { ucs: u, area, diagram } = ucs(&pick(&mu), &pick(&sd), &pick(&y), self.cfg.ucs_step)?;
        Ok(QueryCalibrationReport {
            ucs: u,
            area,
            reliability: diagram,
            ucs_step: self.cfg.ucs_step,
            members: self.cfg.members,
            dims: self.cfg.dims,
            ddof: self.cfg.ddof,
            detections: self.detections,
            detections_skipped: self.skipped,
            skip_examples: self.skip_examples.clone(),
            pixels_seen: self.seen,
            pixels_used: self.idx.len(),
            pixel_stride: self.stride,
            max_pixels: self.cfg.max_pixels,
            values: keep.len(),
            values_zero_std: zero,
            query_min: self.q_min.clone(),
            query_max: self.q_max.clone(),
            key_min: self.k_min.clone(),
            key_max: self.k_max.clone(),
            target: TARGET_DEFINITION.to_string(),
        })
    }
}

// ---------------------------------------------------------------------------------------------------------------
// From the engine

/// Each member's keys of arbitrary model points, computed as the engine computes them for its surface samples:
/// the key nets on bounding-sphere-normalised points (networks), or the simulated source's key functions
/// (rebuilt here from its seed with the engine's formula; a test holds the two equal through queries at σ = 0).
pub struct GtKeySource {
    spheres: BTreeMap<u32, Sphere>,
    fourier: BTreeMap<u32, Vec<FourierKeys>>,
}

impl GtKeySource {
    /// Prepares every object of the engine (its mesh's minimal bounding sphere from `models`).
    pub fn new(engine: &Engine, models: &ModelSet) -> Result<Self> {
        let mut spheres = BTreeMap::new();
        let mut fourier = BTreeMap::new();
        for id in engine.object_ids() {
            let model = models
                .get(id)
                .ok_or_else(|| Error::invalid(format!("obj_id {id}"), "an engine object missing from the models"))?;
            let s = model.mesh.bounding_sphere()?;
            if let MemberSource::Simulated(sim) = engine.source() {
                let fk = (0..sim.members)
                    .map(|m| {
                        FourierKeys::new(
                            sim.seed ^ ((id as u64) << 32) ^ (m as u64).wrapping_mul(0x9E37_79B9),
                            s.center_mm,
                            s.radius_mm,
                            sim.key_amplitude,
                            sim.key_freq_scale,
                        )
                    })
                    .collect::<Result<Vec<_>>>()?;
                fourier.insert(id, fk);
            }
            spheres.insert(id, s);
        }
        Ok(GtKeySource { spheres, fourier })
    }

    /// Member `member`'s keys of `points_mm` (model frame) of object `obj_id`, n × 12.
    pub fn keys(&self, engine: &Engine, obj_id: u32, member: usize, points_mm: &[[f32; 3]]) -> Result<Vec<f32>> {
        let unknown = || Error::invalid(format!("obj_id {obj_id}"), "not one of the engine's objects");
        match engine.source() {
            MemberSource::Simulated(_) => {
                let fk = self.fourier.get(&obj_id).ok_or_else(unknown)?;
                let f = fk.get(member).ok_or_else(|| Error::invalid("member", format!("{member} ≥ {}", fk.len())))?;
                Ok(f.keys(points_mm))
            }
            MemberSource::Networks { ensemble, object_index, .. } => {
                let s = self.spheres.get(&obj_id).ok_or_else(unknown)?;
                let oi = *object_index.get(&obj_id).ok_or_else(unknown)?;
                let p64: Vec<[f64; 3]> = points_mm.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
                let pts = normalize_points(&p64, [s.center_mm.x, s.center_mm.y, s.center_mm.z], s.radius_mm);
                ensemble.member_keys(engine.context(), member, oi, &pts)
            }
        }
    }
}

/// A crop's GT render: where the target instance is visible, and the model point under every pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct VisibleGt {
    /// res² flags: the target is the nearest surface.
    pub mask: Vec<bool>,
    /// res² model-frame points, mm (meaningful where the render hit a surface).
    pub xyz_mm: Vec<[f32; 3]>,
}

impl QueryCalibration {
    /// Adds one engine result (run with `EngineConfig::keep_debug`): renders `image_gt` (every GT instance of the
    /// image, (obj_id, pose)) into the crop, takes the pixels of instance `target` and the members' keys of their
    /// GT points. Returns Ok(false) and records the reason when the crop gives nothing (no crop, not visible,
    /// a pose behind the camera); errors on a result without debug data or a render failure.
    pub fn add_engine_result(
        &mut self,
        engine: &Engine,
        keys: &GtKeySource,
        image_gt: &[(u32, Pose)],
        target: usize,
        result: &DetectionResult,
    ) -> Result<bool> {
        Ok(self.add_engine_result_visible(engine, keys, image_gt, target, result)?.is_some())
    }

    /// [`Self::add_engine_result`], returning the crop's visible mask of `target` and the GT model point under
    /// every pixel (res², what the render gave), for callers that score more of the crop (`stage_sweep`).
    pub fn add_engine_result_visible(
        &mut self,
        engine: &Engine,
        keys: &GtKeySource,
        image_gt: &[(u32, Pose)],
        target: usize,
        result: &DetectionResult,
    ) -> Result<Option<VisibleGt>> {
        let Some(crop) = result.crop else {
            self.skip(result.reason.as_ref().map_or_else(|| "no crop".into(), |r| r.to_string()));
            return Ok(None);
        };
        let debug = result.debug.as_ref().ok_or_else(|| {
            Error::invalid("detection result debug", "missing: run the engine with EngineConfig::keep_debug")
        })?;
        let Some(&(obj_id, _)) = image_gt.get(target) else {
            return Err(Error::invalid("target", format!("{target} ≥ {} GT instances", image_gt.len())));
        };
        let mut items = Vec::new();
        for (j, (id, pose)) in image_gt.iter().enumerate() {
            // Objects the engine lacks cannot be rendered; a centre behind the camera is refused by the renderer.
            let Some(mesh) = engine.gpu_mesh(*id) else { continue };
            if pose.transform_vec(&mesh.center_mm).z <= 0.0 {
                if j == target {
                    self.skip(format!("obj_id {obj_id}: the GT pose puts the centre behind the camera"));
                    return Ok(None);
                }
                continue;
            }
            items.push(RenderItem { mesh, pose: *pose, instance_id: j as u32 + 1, albedo: [0.5; 3] });
        }
        let res = debug.res_px as u32;
        let out =
            engine.renderer().render(engine.context(), &items, &crop.k_crop, res, res, &RenderOptions::default())?;
        let mask = out.visible_mask(target as u32 + 1);
        let pts: Vec<[f32; 3]> = mask.iter().zip(&out.xyz_mm).filter(|(&v, _)| v).map(|(_, x)| *x).collect();
        if pts.is_empty() {
            self.skip(format!("obj_id {obj_id}: no pixel of the crop shows it under the GT pose"));
            return Ok(None);
        }
        let member_keys: Vec<Vec<f32>> =
            (0..debug.queries.len()).map(|m| keys.keys(engine, obj_id, m, &pts)).collect::<Result<_>>()?;
        self.add_crop(&debug.queries, &mask, &member_keys)?;
        Ok(Some(VisibleGt { mask, xyz_mm: out.xyz_mm }))
    }
}

/// What [`query_calibration_run`] covers.
#[derive(Clone, Copy, Debug)]
pub struct QueryCalibrationRun {
    /// At most this many GT crops (a deterministic stride over the run's crops with a visible box); ≥ 1.
    pub max_detections: usize,
    /// Pixels kept ([`QueryCalibrationConfig::max_pixels`]).
    pub max_pixels: usize,
    /// Stop after this many images (as the runner's `max_images`).
    pub max_images: Option<usize>,
}

/// The query calibration over the GT crops of `ds` (the paper's setting): every `stride`-th crop with a visible
/// box (stride = ⌈crops / max_detections⌉) is run through the engine with its debug data kept and a cheap
/// estimator (1 hypothesis, no refinement: the queries do not depend on it), and added. The engine's settings
/// are restored afterwards. Errors (field `members`) on a one-member ensemble.
pub fn query_calibration_run(
    engine: &mut Engine,
    models: &ModelSet,
    ds: &BopDataset,
    run: &QueryCalibrationRun,
) -> Result<QueryCalibrationReport> {
    if run.max_detections == 0 {
        return Err(Error::invalid("max_detections", "must be ≥ 1"));
    }
    let cfg = QueryCalibrationConfig {
        ddof: engine.config().stats.ddof,
        max_pixels: run.max_pixels,
        ..QueryCalibrationConfig::new(engine.members())
    };
    let mut acc = QueryCalibration::new(cfg)?;
    let (saved_est, saved_debug) = (engine.config().estimator, engine.config().keep_debug);
    engine.set_keep_debug(true);
    let est = engine.estimator_config_mut();
    est.n_hyp = 1;
    est.refine = false;
    est.depth_refine = false;
    let r = run_over(engine, models, ds, run, &mut acc);
    *engine.estimator_config_mut() = saved_est;
    engine.set_keep_debug(saved_debug);
    r?;
    acc.finish()
}

fn run_over(
    engine: &Engine,
    models: &ModelSet,
    ds: &BopDataset,
    run: &QueryCalibrationRun,
    acc: &mut QueryCalibration,
) -> Result<()> {
    let keys = GtKeySource::new(engine, models)?;
    let mut images = run_images(ds)?;
    if let Some(n) = run.max_images {
        images.truncate(n);
    }
    let none = BTreeMap::new();
    let mut scenes = BTreeMap::new();
    // Pass 1: the crops with a visible box, to choose the stride.
    let mut total = 0usize;
    for &(s, im) in &images {
        if let std::collections::btree_map::Entry::Vacant(e) = scenes.entry(s) {
            e.insert(ds.scene(s)?);
        }
        let (dets, _) = image_detections(ds, &scenes[&s], im, &DetectionSource::GtCrops, &none)?;
        total += dets.iter().filter(|d| d.degenerate_box_reason().is_none()).count();
    }
    let stride = total.div_ceil(run.max_detections).max(1);
    let mut g = 0usize;
    for &(s, im) in &images {
        let scene = &scenes[&s];
        let (dets, gt_ids) = image_detections(ds, scene, im, &DetectionSource::GtCrops, &none)?;
        let mut chosen: Vec<(Detection, usize)> = Vec::new();
        for (d, gt_id) in dets.iter().zip(&gt_ids) {
            if d.degenerate_box_reason().is_some() {
                continue;
            }
            if g % stride == 0 {
                if let Some(gid) = gt_id {
                    chosen.push((*d, *gid));
                }
            }
            g += 1;
        }
        if chosen.is_empty() {
            continue;
        }
        let image_gt: Vec<(u32, Pose)> = match scene.gt_with_info(im)? {
            Some((gt, _)) => gt.iter().map(|e| (e.obj_id, e.pose)).collect(),
            None => continue,
        };
        let rgb = scene.read_rgb(im)?;
        let k = scene.camera(im)?.k;
        let batch: Vec<Detection> = chosen.iter().map(|c| c.0).collect();
        let r = engine.estimate_frame(frame_id(s, im), &rgb, &k, &batch, None)?;
        for (res, (_, gid)) in r.detections.iter().zip(&chosen) {
            acc.add_engine_result(engine, &keys, &image_gt, *gid, res)?;
        }
    }
    Ok(())
}
