//! The engine: what users call. Built once from the objects (meshes + models_info) and a member source — trained
//! networks ([`nets::Ensemble`]) or a simulated ensemble ([`SimulatedEnsemble`]) — it takes an RGB image, K,
//! detections and optionally depth, and gives per detection the N member poses and scores, the symmetry-aligned
//! ensemble mean with standard deviations in every representation, and timings per stage.
//!
//! Data flows one way: crops ([`SquareCrop`]) → member outputs (networks on the GPU, or the simulated source) →
//! [`hypotheses::estimate`] per object (all detections and members of that object in one GPU batch) →
//! [`ensemble_stats`] per detection. Surface samples, their keys and the meshes are prepared once in
//! [`Engine::new`], so streaming over a dataset reloads nothing.

pub mod limits;
pub mod runner;

use crate::correspondence::simulated::{simulate_net_output, FourierKeys, SimulatedConfig};
use crate::correspondence::{NetOutput, EMB_DIM};
use crate::ensemble::{ensemble_stats, EnsembleStats, MemberPose, StatsConfig};
use crate::geometry::crop::{CropConfig, SquareCrop};
use crate::geometry::Symmetries;
use crate::gpu::GpuContext;
use crate::hypotheses::{self, DetectionInput, EstimatorConfig, KeyFn, MemberEstimate, MemberModel, ObjectModel};
use crate::io::bop::DepthImage;
use crate::io::models::ModelSet;
use crate::nets::{self, key_net::normalize_points};
use crate::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use crate::{Error, Intrinsics, Pose, Result};
use std::collections::BTreeMap;
use std::time::Instant;

/// Settings of the engine; the defaults are SurfEmb's inference settings with all 10 000 hypotheses scored.
#[derive(Clone, Copy, Debug)]
pub struct EngineConfig {
    /// Crop construction (side 224 px by default).
    pub crop: CropConfig,
    /// Hypothesis sampling, scoring and refinement.
    pub estimator: EstimatorConfig,
    /// Ensemble statistics.
    pub stats: StatsConfig,
    /// Surface samples per object (m; SurfEmb: 50 000).
    pub surface_samples: usize,
    /// Seed of the surface sampling (the estimator and simulated source have their own seeds).
    pub seed: u64,
    /// Keep per-detection debug data (crop, member outputs, hypothesis scores) in the results.
    pub keep_debug: bool,
}

impl Default for EngineConfig {
    fn default() -> Self {
        EngineConfig {
            crop: CropConfig::default(),
            estimator: EstimatorConfig::default(),
            stats: StatsConfig::default(),
            surface_samples: 50_000,
            seed: 0,
            keep_debug: false,
        }
    }
}

impl EngineConfig {
    /// Checks every size against [`limits`]: crop side 1..=1024 px, surface samples 4..=2¹⁸, hypotheses
    /// 1..=65 535, and the crop's pad factor.
    pub fn validate(&self) -> Result<()> {
        self.crop.validate()?;
        limits::check_res_px("crop resolution (res_px)", self.crop.res_px, false)?;
        limits::check_surface_samples("surface_samples", self.surface_samples)?;
        limits::check_hypotheses("hypotheses (n_hyp)", self.estimator.n_hyp)
    }

    /// A small, fast configuration (crop 96 px, m = 3 000, 600 hypotheses): what the demo and the tests use on
    /// a CPU Vulkan driver.
    pub fn quick() -> Self {
        let mut c = EngineConfig::default();
        c.crop.res_px = 96;
        c.surface_samples = 3000;
        c.estimator.n_hyp = 600;
        c.estimator.refine_logz_samples = 1024;
        c
    }
}

/// A stand-in for trained networks (there are no trained weights in the repository): each member's query image is
/// its own random smooth key function ([`FourierKeys`]) evaluated at the true surface point under each pixel,
/// plus Gaussian noise σ and a fraction of wrong correspondences; mask logits come from the true visible mask.
/// It therefore needs each detection's true pose ([`Detection::gt_pose`]). Results are labelled SIMULATED.
#[derive(Clone, Copy, Debug)]
pub struct SimulatedEnsemble {
    /// Number of members.
    pub members: usize,
    /// Query noise σ (keys have amplitude ~`key_amplitude`).
    pub sigma: f64,
    /// Fraction of object pixels whose query is another surface point's key.
    pub outlier_fraction: f64,
    /// Amplitude of the random keys.
    pub key_amplitude: f64,
    /// Spatial frequency scale of the random keys (per bounding-sphere radius).
    pub key_freq_scale: f64,
    /// Seed of keys and noise.
    pub seed: u64,
}

impl Default for SimulatedEnsemble {
    fn default() -> Self {
        SimulatedEnsemble {
            members: 10,
            sigma: 0.3,
            outlier_fraction: 0.1,
            key_amplitude: 2.5,
            key_freq_scale: 0.8,
            seed: 0,
        }
    }
}

/// Where the members' query images and keys come from.
// The source is built once per engine; boxing the ensemble would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum MemberSource {
    /// Trained (or freshly initialised) SurfEmb networks; `object_index` maps obj_id → decoder / key-net index.
    Networks {
        /// The members, resident on the device.
        ensemble: nets::Ensemble,
        /// obj_id → object index in the checkpoints.
        object_index: BTreeMap<u32, usize>,
        /// Run SurfEmb's 4-rotation test-time ensemble.
        rotation_ensemble: bool,
    },
    /// The simulated source.
    Simulated(SimulatedEnsemble),
}

impl MemberSource {
    /// Members in the ensemble.
    pub fn len(&self) -> usize {
        match self {
            MemberSource::Networks { ensemble, .. } => ensemble.len(),
            MemberSource::Simulated(s) => s.members,
        }
    }

    /// True without members.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// "networks" or "SIMULATED".
    pub fn label(&self) -> &'static str {
        match self {
            MemberSource::Networks { .. } => "networks",
            MemberSource::Simulated(_) => "SIMULATED",
        }
    }
}

/// One object, prepared once: surface samples, mesh on the device, symmetries, per-member keys.
struct EngineObject {
    points_mm: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    diameter_mm: f64,
    center_mm: [f64; 3],
    radius_mm: f64,
    symmetries: Symmetries,
    mesh: GpuMesh,
    /// Per member: m × 12 keys of `points_mm`.
    keys: Vec<Vec<f32>>,
    /// Per member (simulated source): the key function.
    fourier: Vec<FourierKeys>,
}

/// One 2D detection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// BOP object id.
    pub obj_id: u32,
    /// Box (x, y, w, h) in image pixels, as BOP writes boxes.
    pub bbox_xywh_px: [f64; 4],
    /// Detector confidence.
    pub score: f64,
    /// The true pose, when known: only the simulated source uses it (it fakes network outputs from a render at
    /// that pose); trained networks ignore it.
    pub gt_pose: Option<Pose>,
}

/// What the ensemble saw for one detection (kept when [`EngineConfig::keep_debug`]).
#[derive(Clone, Debug)]
pub struct DetectionDebug {
    /// The crop, res×res×3 RGB.
    pub crop_rgb: Vec<u8>,
    /// Crop side, px.
    pub res_px: usize,
    /// Per member: res² mask logits.
    pub mask_logits: Vec<Vec<f32>>,
    /// Per member: res²×12 queries.
    pub queries: Vec<Vec<f32>>,
    /// Per member: every scored hypothesis (pose, score).
    pub hypotheses: Vec<Vec<(Pose, f64)>>,
}

/// The result for one detection.
#[derive(Clone, Debug)]
pub struct DetectionResult {
    /// The input detection.
    pub detection: Detection,
    /// The crop it was run on (K_crop = M·K).
    pub crop: Option<SquareCrop>,
    /// Per member, in member order (empty when the detection could not be cropped).
    pub members: Vec<MemberEstimate>,
    /// The members' final poses (refined where refinement succeeded), with scores; members without a pose are
    /// left out.
    pub member_poses: Vec<(usize, MemberPose)>,
    /// Symmetry-aligned mean and standard deviations (None with fewer poses than the statistics need).
    pub ensemble: Option<EnsembleStats>,
    /// Why something is missing (no crop, too few member poses…).
    pub reason: Option<String>,
    /// Debug data, when asked for.
    pub debug: Option<DetectionDebug>,
}

impl DetectionResult {
    /// The pose to report: the ensemble mean, else the best member's pose.
    pub fn pose(&self) -> Option<Pose> {
        self.ensemble
            .as_ref()
            .map(|e| e.mean_pose)
            .or_else(|| self.member_poses.iter().max_by(|a, b| a.1.score.total_cmp(&b.1.score)).map(|(_, m)| m.pose))
    }

    /// Mean of the member scores (−∞ without poses).
    pub fn score(&self) -> f64 {
        if self.member_poses.is_empty() {
            return f64::NEG_INFINITY;
        }
        self.member_poses.iter().map(|(_, m)| m.score).sum::<f64>() / self.member_poses.len() as f64
    }
}

/// Wall-clock time per stage of one call, seconds.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTimings {
    /// Crops (image resampling and K_crop).
    pub crop_s: f64,
    /// Member outputs: network forward passes, or the simulated source's renders.
    pub members_s: f64,
    /// log Z (correspondence distribution).
    pub logz_s: f64,
    /// Sampling of 4-point sets.
    pub sample_s: f64,
    /// P3P + pruning.
    pub p3p_s: f64,
    /// Scoring of every hypothesis.
    pub score_s: f64,
    /// Batch preparation, read-back and selection.
    pub select_s: f64,
    /// Refinement (and depth refinement, when on).
    pub refine_s: f64,
    /// Ensemble statistics.
    pub stats_s: f64,
    /// The whole call.
    pub total_s: f64,
}

impl StageTimings {
    fn add_estimator(&mut self, t: &hypotheses::estimator::Timings) {
        self.logz_s += t.logz_s;
        self.sample_s += t.sample_s;
        self.p3p_s += t.generate_s;
        self.score_s += t.score_s;
        self.select_s += t.select_s + t.prepare_s;
        self.refine_s += t.refine_s + t.depth_refine_s;
    }

    /// Sums another call's timings into this one.
    pub fn accumulate(&mut self, o: &StageTimings) {
        self.crop_s += o.crop_s;
        self.members_s += o.members_s;
        self.logz_s += o.logz_s;
        self.sample_s += o.sample_s;
        self.p3p_s += o.p3p_s;
        self.score_s += o.score_s;
        self.select_s += o.select_s;
        self.refine_s += o.refine_s;
        self.stats_s += o.stats_s;
        self.total_s += o.total_s;
    }
}

/// Everything one image gives.
#[derive(Clone, Debug)]
pub struct ImageResult {
    /// One per input detection, in input order.
    pub detections: Vec<DetectionResult>,
    /// Stage timings.
    pub timings: StageTimings,
}

/// The engine (see the module docs).
pub struct Engine<'g> {
    ctx: &'g GpuContext,
    renderer: Renderer,
    source: MemberSource,
    objects: BTreeMap<u32, EngineObject>,
    /// The settings.
    pub config: EngineConfig,
}

/// Keys of arbitrary points from a member's key net (refinement needs keys of the rendered visible surface).
struct NetKeyFn<'a> {
    ctx: &'a GpuContext,
    ensemble: &'a nets::Ensemble,
    member: usize,
    object: usize,
    center_mm: [f64; 3],
    radius_mm: f64,
}

impl KeyFn for NetKeyFn<'_> {
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        let pts = normalised_points(points_mm, self.center_mm, self.radius_mm);
        let k = &self.ensemble.keys[self.member][self.object];
        match k.keys(self.ctx, self.ensemble.kernel, &pts).and_then(|b| b.read(self.ctx)) {
            Ok(v) => v,
            Err(e) => {
                // NaN keys make the refinement objective non-finite: refinement then reports itself skipped.
                log::warn!("key net of member {} failed: {e}", self.member);
                vec![f32::NAN; points_mm.len() * EMB_DIM]
            }
        }
    }
}

/// Model points (mm, f32) normalised by the bounding sphere, as the key net takes them.
fn normalised_points(points_mm: &[[f32; 3]], center_mm: [f64; 3], radius_mm: f64) -> Vec<f32> {
    let p64: Vec<[f64; 3]> = points_mm.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
    normalize_points(&p64, center_mm, radius_mm)
}

fn hash_u32(parts: &[u64]) -> u32 {
    // SplitMix64 over the parts: decorrelated per-frame, per-detection RNG ids.
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
    for &p in parts {
        h ^= p.wrapping_add(0x9E37_79B9_7F4A_7C15).wrapping_add(h << 6).wrapping_add(h >> 2);
        h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 31;
    }
    (h >> 32) as u32
}

impl<'g> Engine<'g> {
    /// Prepares every object of `models` for `source`: surface samples (area-uniform, seeded), meshes on the
    /// device, symmetries, and each member's keys of the samples (computed once here).
    pub fn new(ctx: &'g GpuContext, models: &ModelSet, mut source: MemberSource, config: EngineConfig) -> Result<Self> {
        if source.is_empty() {
            return Err(Error::invalid("engine", "the ensemble has no members"));
        }
        config.validate()?;
        limits::check_members("ensemble members", source.len())?;
        if let MemberSource::Networks { .. } = &source {
            limits::check_res_px("crop resolution (res_px)", config.crop.res_px, true)?;
        }
        if let MemberSource::Simulated(s) = &source {
            if !(s.sigma >= 0.0 && s.sigma.is_finite()) {
                return Err(Error::invalid("simulated sigma", format!("must be ≥ 0 and finite, got {}", s.sigma)));
            }
            if !(0.0..=1.0).contains(&s.outlier_fraction) {
                return Err(Error::invalid(
                    "simulated outlier fraction",
                    format!("{} not in [0, 1]", s.outlier_fraction),
                ));
            }
        }
        if let MemberSource::Networks { ensemble, object_index, .. } = &source {
            for (&id, &i) in object_index {
                if i >= ensemble.n_objects() {
                    return Err(Error::invalid(
                        format!("object index of obj_id {id}"),
                        format!("{i} ≥ {} objects in the checkpoints", ensemble.n_objects()),
                    ));
                }
            }
        }
        let renderer = Renderer::new(ctx)?;
        let mut objects = BTreeMap::new();
        for model in &models.models {
            // Hypothesis pruning, refinement steps and every threshold scale with the diameter.
            let d = model.info.diameter_mm;
            if !(d.is_finite() && d > 0.0) {
                return Err(Error::parse(
                    models.dir.join("models_info.json"),
                    format!("{}.diameter", model.id),
                    format!("{d} is not a length > 0 (obj_id {})", model.id),
                ));
            }
            let (points_mm, normals) =
                model.mesh.sample_surface(config.surface_samples, config.seed ^ model.id as u64)?;
            let sphere = model.mesh.bounding_sphere()?;
            let center_mm = [sphere.center_mm.x, sphere.center_mm.y, sphere.center_mm.z];
            let mesh = GpuMesh::new(ctx, &model.mesh, &format!("obj {}", model.id))?;
            let (keys, fourier) = match &mut source {
                MemberSource::Simulated(s) => {
                    let fk: Vec<FourierKeys> = (0..s.members)
                        .map(|m| {
                            FourierKeys::new(
                                s.seed ^ ((model.id as u64) << 32) ^ (m as u64).wrapping_mul(0x9E37_79B9),
                                sphere.center_mm,
                                sphere.radius_mm,
                                s.key_amplitude,
                                s.key_freq_scale,
                            )
                        })
                        .collect::<Result<_>>()?;
                    (fk.iter().map(|f| f.keys(&points_mm)).collect(), fk)
                }
                MemberSource::Networks { ensemble, object_index, .. } => match object_index.get(&model.id) {
                    Some(&oi) => {
                        let pts = normalised_points(&points_mm, center_mm, sphere.radius_mm);
                        // Computed once per member and kept on the device by the ensemble's key cache; the
                        // correspondence stage takes host copies.
                        ensemble.cache_keys(ctx, oi, &pts)?;
                        let keys = (0..ensemble.len())
                            .map(|m| ensemble.read_cached_keys(ctx, m, oi))
                            .collect::<Result<Vec<_>>>()?;
                        (keys, Vec::new())
                    }
                    None => continue,
                },
            };
            objects.insert(
                model.id,
                EngineObject {
                    points_mm,
                    normals,
                    diameter_mm: model.info.diameter_mm,
                    center_mm,
                    radius_mm: sphere.radius_mm,
                    symmetries: model.info.symmetries.clone(),
                    mesh,
                    keys,
                    fourier,
                },
            );
        }
        if objects.is_empty() {
            return Err(Error::invalid("engine", "no object of the model set has weights (object_index)"));
        }
        Ok(Engine { ctx, renderer, source, objects, config })
    }

    /// Why the simulated source cannot render `obj_id` at its true pose `gt` (a pose the renderer refuses:
    /// its model centre not in front of the camera), as a detection's reason.
    fn simulated_pose_problem(&self, obj_id: u32, gt: &Pose) -> std::result::Result<(), String> {
        let Some(o) = self.objects.get(&obj_id) else { return Ok(()) };
        let z_mm = gt.transform_vec(&o.mesh.center_mm).z;
        if z_mm > 0.0 {
            Ok(())
        } else {
            Err(format!(
                "the true pose puts the model's centre behind the camera (z = {z_mm:.1} mm): the simulated ensemble \
                 cannot render it"
            ))
        }
    }

    /// The GPU context.
    pub fn context(&self) -> &'g GpuContext {
        self.ctx
    }

    /// The renderer (shared with evaluation and the debug view).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The member source.
    pub fn source(&self) -> &MemberSource {
        &self.source
    }

    /// Members in the ensemble.
    pub fn members(&self) -> usize {
        self.source.len()
    }

    /// The objects the engine can estimate.
    pub fn object_ids(&self) -> Vec<u32> {
        self.objects.keys().copied().collect()
    }

    /// The mesh of an object on the device (for overlays).
    pub fn gpu_mesh(&self, obj_id: u32) -> Option<&GpuMesh> {
        self.objects.get(&obj_id).map(|o| &o.mesh)
    }

    /// [`Engine::estimate_frame`] with frame id 0.
    pub fn estimate(
        &self,
        image: &image::RgbImage,
        k: &Intrinsics,
        detections: &[Detection],
        depth: Option<&DepthImage>,
    ) -> Result<ImageResult> {
        self.estimate_frame(0, image, k, detections, depth)
    }

    /// Runs the ensemble on one image. `frame_id` keys the random streams (use a different id per image of a data
    /// set; the same id, seed and input give the same poses). Detections that cannot be run (unknown object, box
    /// outside the image, no true pose for the simulated source) get a result with a `reason`, never an error;
    /// malformed input (NaN K, image/depth size mismatch) is an error.
    pub fn estimate_frame(
        &self,
        frame_id: u64,
        image: &image::RgbImage,
        k: &Intrinsics,
        detections: &[Detection],
        depth: Option<&DepthImage>,
    ) -> Result<ImageResult> {
        let t_all = Instant::now();
        k.validate()?;
        let (w, h) = image.dimensions();
        if let Some(d) = depth {
            if d.size_px() != (w, h) {
                return Err(Error::invalid(
                    "depth image",
                    format!("{}×{} px, but the RGB image is {w}×{h} px: they must match", d.width_px, d.height_px),
                ));
            }
        }
        let mut timings = StageTimings::default();
        let n_members = self.members();
        let res = self.config.crop.res_px as usize;
        let mut results: Vec<DetectionResult> = detections
            .iter()
            .map(|d| DetectionResult {
                detection: *d,
                crop: None,
                members: Vec::new(),
                member_poses: Vec::new(),
                ensemble: None,
                reason: None,
                debug: None,
            })
            .collect();

        // Stage 1: crops.
        let t = Instant::now();
        let mut runnable: Vec<usize> = Vec::new();
        let mut crops_rgb: Vec<Vec<u8>> = vec![Vec::new(); detections.len()];
        for (i, d) in detections.iter().enumerate() {
            if !self.objects.contains_key(&d.obj_id) {
                results[i].reason = Some(format!("obj_id {} is not one of the engine's objects", d.obj_id));
                continue;
            }
            if matches!(self.source, MemberSource::Simulated(_)) {
                let Some(gt) = d.gt_pose else {
                    results[i].reason = Some("the simulated ensemble needs the detection's true pose".into());
                    continue;
                };
                if let Err(why) = self.simulated_pose_problem(d.obj_id, &gt) {
                    results[i].reason = Some(why);
                    continue;
                }
            }
            match SquareCrop::new(d.bbox_xywh_px, (w, h), k, &self.config.crop) {
                Ok(c) => {
                    crops_rgb[i] = c.resample_rgb(image.as_raw(), w, h)?;
                    results[i].crop = Some(c);
                    runnable.push(i);
                }
                Err(e) => results[i].reason = Some(format!("no crop: {e}")),
            }
        }
        timings.crop_s = t.elapsed().as_secs_f64();

        // RNG id of each detection, shared by the simulated source and the estimator.
        let det_ids: Vec<u32> = (0..detections.len()).map(|i| hash_u32(&[frame_id, i as u64])).collect();

        // Stage 2: member outputs, [detection][member] = (queries, mask logits).
        let t = Instant::now();
        let mut outputs: Vec<Vec<(Vec<f32>, Vec<f32>)>> = vec![Vec::new(); detections.len()];
        match &self.source {
            MemberSource::Networks { ensemble, object_index, rotation_ensemble } => {
                let inputs: Vec<Vec<f32>> = runnable
                    .iter()
                    .map(|&i| {
                        let img = image::RgbImage::from_raw(res as u32, res as u32, crops_rgb[i].clone())
                            .ok_or_else(|| Error::invalid("crop", "size mismatch"))?;
                        Ok(nets::normalize_rgb(&img))
                    })
                    .collect::<Result<_>>()?;
                let crops: Vec<nets::Crop> = runnable
                    .iter()
                    .zip(&inputs)
                    .map(|(&i, x)| nets::Crop { object: object_index[&detections[i].obj_id], input: x })
                    .collect();
                if !crops.is_empty() {
                    let per_member = if *rotation_ensemble {
                        ensemble.forward_rotation_ensemble(self.ctx, &crops)?
                    } else {
                        ensemble.forward(self.ctx, &crops)?.read(self.ctx)?
                    };
                    for (ci, &i) in runnable.iter().enumerate() {
                        outputs[i] =
                            per_member.iter().map(|m| (m[ci].query.clone(), m[ci].mask_logits.clone())).collect();
                    }
                }
            }
            MemberSource::Simulated(sim) => {
                // Render every detection with a known pose into each crop, so other objects occlude as they would.
                for &i in &runnable {
                    let crop = results[i].crop.expect("cropped");
                    let items: Vec<RenderItem> = detections
                        .iter()
                        .enumerate()
                        .filter_map(|(j, d)| {
                            let o = self.objects.get(&d.obj_id)?;
                            // A true pose the renderer refuses (behind the camera) cannot occlude anything.
                            self.simulated_pose_problem(d.obj_id, &d.gt_pose?).ok()?;
                            Some(RenderItem {
                                mesh: &o.mesh,
                                pose: d.gt_pose?,
                                instance_id: j as u32 + 1,
                                albedo: [0.5; 3],
                            })
                        })
                        .collect();
                    let out = self.renderer.render(
                        self.ctx,
                        &items,
                        &crop.k_crop,
                        res as u32,
                        res as u32,
                        &RenderOptions::default(),
                    )?;
                    let mask = out.visible_mask(i as u32 + 1);
                    let obj = &self.objects[&detections[i].obj_id];
                    outputs[i] = (0..n_members)
                        .map(|m| {
                            let cfg = SimulatedConfig {
                                sigma: sim.sigma,
                                outlier_fraction: sim.outlier_fraction,
                                seed: sim.seed,
                                ..Default::default()
                            };
                            simulate_net_output(
                                &out.xyz_mm,
                                &mask,
                                &obj.fourier[m],
                                &obj.points_mm,
                                &cfg,
                                m as u32,
                                det_ids[i],
                            )
                        })
                        .collect::<Result<_>>()?;
                }
            }
        }
        timings.members_s = t.elapsed().as_secs_f64();

        // Stage 3: hypotheses per object, all its detections × members in one batch.
        let mut by_object: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for &i in &runnable {
            by_object.entry(detections[i].obj_id).or_default().push(i);
        }
        let mut est_cfg = self.config.estimator;
        est_cfg.keep_hypotheses = self.config.keep_debug;
        // The sensor's validity mask (depth > 0), once per image, when depth refinement will use it.
        let depth_valid: Option<Vec<f32>> = depth
            .filter(|_| est_cfg.depth_refine)
            .map(|d| d.depth_mm.iter().map(|&z| if z > 0.0 { 1.0 } else { 0.0 }).collect());
        for (obj_id, dets) in &by_object {
            let obj = &self.objects[obj_id];
            let object = ObjectModel {
                points_mm: &obj.points_mm,
                normals: &obj.normals,
                diameter_mm: obj.diameter_mm,
                mesh: &obj.mesh,
            };
            let net_key_fns: Vec<NetKeyFn> = match &self.source {
                MemberSource::Networks { ensemble, object_index, .. } => (0..n_members)
                    .map(|m| NetKeyFn {
                        ctx: self.ctx,
                        ensemble,
                        member: m,
                        object: object_index[obj_id],
                        center_mm: obj.center_mm,
                        radius_mm: obj.radius_mm,
                    })
                    .collect(),
                MemberSource::Simulated(_) => Vec::new(),
            };
            let members: Vec<MemberModel> = (0..n_members)
                .map(|m| MemberModel {
                    keys: &obj.keys[m],
                    key_fn: match &self.source {
                        MemberSource::Networks { .. } => &net_key_fns[m] as &dyn KeyFn,
                        MemberSource::Simulated(_) => &obj.fourier[m] as &dyn KeyFn,
                    },
                })
                .collect();
            let inputs: Vec<DetectionInput> = dets
                .iter()
                .map(|&i| DetectionInput {
                    detection_id: det_ids[i],
                    k_crop: results[i].crop.expect("cropped").k_crop,
                    outputs: outputs[i]
                        .iter()
                        .map(|(q, l)| NetOutput { res_px: res, queries: q, mask_logits: l })
                        .collect(),
                })
                .collect();
            // Depth crops (sensor depth and its validity, warped like the image) when depth refinement is on.
            let depth_crops: Vec<(Vec<f32>, Vec<f32>)> = match (depth, &depth_valid) {
                (Some(d), Some(valid)) => dets
                    .iter()
                    .map(|&i| {
                        let c = results[i].crop.expect("cropped");
                        Ok((c.resample_f32(&d.depth_mm, w, h, 1)?, c.resample_f32(valid, w, h, 1)?))
                    })
                    .collect::<Result<_>>()?,
                _ => Vec::new(),
            };
            // Empty without depth: the estimator then runs no depth refinement.
            let depth_in: Vec<Option<hypotheses::DepthCrop>> =
                depth_crops.iter().map(|(s, v)| Some(hypotheses::DepthCrop { sensor_mm: s, valid: v })).collect();
            let est = hypotheses::estimate_with_depth(
                self.ctx,
                &self.renderer,
                &object,
                &members,
                &inputs,
                &depth_in,
                &est_cfg,
            )?;
            timings.add_estimator(&est.timings);
            for (&i, per_member) in dets.iter().zip(est.items) {
                results[i].members = per_member;
            }
        }

        // Stage 4: ensemble statistics.
        let t = Instant::now();
        for &i in &runnable {
            let r = &mut results[i];
            r.member_poses = r
                .members
                .iter()
                .filter_map(|e| {
                    // f32 solutions carry |RᵀR − I| up to ~1e-4: project onto SO(3) so files and statistics get
                    // exact rotations.
                    let p = e.depth_refined.or(e.refined).or(e.pose)?;
                    let r = crate::geometry::rotation::nearest_rotation(&p.r).ok()?;
                    Some((e.member, MemberPose { pose: Pose::new(r, p.t_mm), score: e.score }))
                })
                .collect();
            let obj = &self.objects[&r.detection.obj_id];
            let poses: Vec<MemberPose> = r.member_poses.iter().map(|(_, m)| *m).collect();
            if poses.len() < 2.max(self.config.stats.ddof + 1) {
                r.reason = Some(format!("{} of {n_members} members gave a pose: too few for statistics", poses.len()));
            } else {
                match ensemble_stats(&poses, &obj.symmetries, &self.config.stats) {
                    Ok(s) => r.ensemble = Some(s),
                    Err(e) => r.reason = Some(format!("ensemble statistics: {e}")),
                }
            }
            if self.config.keep_debug {
                r.debug = Some(DetectionDebug {
                    crop_rgb: std::mem::take(&mut crops_rgb[i]),
                    res_px: res,
                    mask_logits: outputs[i].iter().map(|(_, l)| l.clone()).collect(),
                    queries: outputs[i].iter().map(|(q, _)| q.clone()).collect(),
                    hypotheses: r.members.iter().map(|e| e.hypotheses.clone()).collect(),
                });
            }
        }
        timings.stats_s = t.elapsed().as_secs_f64();
        timings.total_s = t_all.elapsed().as_secs_f64();
        Ok(ImageResult { detections: results, timings })
    }
}

/// The frame id [`Engine::estimate_frame`] is given for a BOP image (scene and image ids packed).
pub fn frame_id(scene_id: u32, im_id: u32) -> u64 {
    ((scene_id as u64) << 32) | im_id as u64
}
