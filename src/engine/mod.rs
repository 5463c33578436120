//! The engine: what users call. Built once from the objects (meshes + models_info) and a member source — trained
//! networks ([`nets::Ensemble`]) or a simulated ensemble ([`SimulatedEnsemble`]) — it takes an RGB image, K,
//! detections and optionally depth, and gives per detection the N member poses and scores, the symmetry-aligned
//! ensemble mean with standard deviations in every representation, and timings per stage.
//!
//! Data flows one way: crops ([`SquareCrop`](crate::geometry::crop::SquareCrop)) → member outputs (networks on
//! the GPU, or the simulated source) → [`hypotheses::estimate`](crate::hypotheses::estimate) per object (all
//! detections and members of that object in one GPU batch) → [`ensemble_stats`](crate::ensemble::ensemble_stats)
//! per detection. Surface samples, their keys and the meshes are prepared once in [`Engine::new`], so streaming
//! over a dataset reloads nothing. Files: `simulated` (the simulated source), `result` (per-detection and
//! per-image outputs), `frame` (per-image estimation), [`runner`] (data sets), [`limits`] (size bounds).

mod frame;
pub mod limits;
mod outcome;
mod result;
pub mod runner;
mod simulated;
mod surface;

pub use outcome::DetectionSkip;
pub use result::{Detection, DetectionDebug, DetectionResult, ImageResult, StageTimings};
pub use simulated::SimulatedEnsemble;
pub use surface::ObjectSurface;

use crate::correspondence::{SurfaceInput, SurfaceSet};
use crate::ensemble::StatsConfig;
use crate::geometry::crop::CropConfig;
use crate::geometry::Symmetries;
use crate::gpu::GpuContext;
use crate::hypotheses::EstimatorConfig;
use crate::io::models::ModelSet;
use crate::nets::simulated::FourierKeys;
use crate::nets::{self, key_net::normalize_points};
use crate::render::{GpuMesh, Renderer};
use crate::{Error, Result};
use std::collections::BTreeMap;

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

/// Where the members' query images and keys come from.
// The source is built once per engine; boxing the ensemble would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum MemberSource {
    /// Trained (or freshly initialised) SurfEmb networks; `object_index` maps obj_id → decoder / key-net index.
    Networks {
        /// The members, on the WGSL or the CPU backend ([`nets::Networks`]; `nets::Ensemble` converts with
        /// `.into()`).
        ensemble: nets::Networks,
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

/// The engine (see the module docs).
pub struct Engine<'g> {
    ctx: &'g GpuContext,
    renderer: Renderer,
    source: MemberSource,
    objects: BTreeMap<u32, EngineObject>,
    /// Every object's surface samples, normals and member keys on the device (object order: `objects`' keys),
    /// uploaded once here and bound by every image's batch.
    surfaces: SurfaceSet,
    /// The settings; only the per-call ones can change after `new` ([`Engine::estimator_config_mut`],
    /// [`Engine::stats_config_mut`], [`Engine::set_keep_debug`]): crops, surface samples and their seed shaped
    /// what `new` prepared.
    config: EngineConfig,
}

/// Model points (mm, f32) normalised by the bounding sphere, as the key net takes them.
fn normalised_points(points_mm: &[[f32; 3]], center_mm: [f64; 3], radius_mm: f64) -> Vec<f32> {
    let p64: Vec<[f64; 3]> = points_mm.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect();
    normalize_points(&p64, center_mm, radius_mm)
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
                        // Computed once per member (kept on the device by the WGSL backend's key cache); the
                        // correspondence stage takes host copies.
                        let keys = ensemble.object_keys(ctx, oi, &pts)?;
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
        let inputs: Vec<SurfaceInput> = objects
            .values()
            .map(|o: &EngineObject| SurfaceInput {
                points_mm: &o.points_mm,
                normals: &o.normals,
                keys: o.keys.iter().map(|k| k.as_slice()).collect(),
            })
            .collect();
        let surfaces = SurfaceSet::new(ctx, &inputs)?;
        Ok(Engine { ctx, renderer, source, objects, surfaces, config })
    }

    /// The settings the engine was built with (and the per-call ones as changed since).
    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    /// The estimator settings, read on every call (hypotheses, refinement, seed, profiling).
    pub fn estimator_config_mut(&mut self) -> &mut EstimatorConfig {
        &mut self.config.estimator
    }

    /// The ensemble-statistics settings, read on every call.
    pub fn stats_config_mut(&mut self) -> &mut StatsConfig {
        &mut self.config.stats
    }

    /// Keep per-detection debug data (crop, member outputs, hypothesis scores) from the next call on.
    pub fn set_keep_debug(&mut self, keep: bool) {
        self.config.keep_debug = keep;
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
}

/// The frame id [`Engine::estimate_frame`] is given for a BOP image (scene and image ids packed).
pub fn frame_id(scene_id: u32, im_id: u32) -> u64 {
    ((scene_id as u64) << 32) | im_id as u64
}
