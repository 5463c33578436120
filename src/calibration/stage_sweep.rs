//! Where calibration is lost (issue 17, part 4), measured: the simulated source, which knows the truth, run
//! through the whole pipeline over a sweep of query noise σ_q × wrong-correspondence fraction, and every stage
//! scored by [`super::stages`]. Takes a BOP dataset with GT, its models and the engine's settings; gives a
//! [`StageSweepReport`]. [`StageSweepReport::add_networks`] scores trained members on the same crops: there the
//! truth is the GT pose and the members' own keys of the GT point, so what the simulated settings isolate (query
//! noise, wrong matches) shows up mixed.
//!
//! Per setting the same GT crops (every stride-th crop with a visible box, at most `max_detections`) go through
//! one engine with its debug data kept, and per crop:
//! - **queries**: the paper's query-ensemble statistic ([`crate::ensemble::query_calibration`]: min–max
//!   normalised queries against the mean of the members' normalised keys of the GT point);
//! - **correspondences**: at up to `pixels_per_crop` visible pixels (a stride over them), each member's
//!   p(x_j | u) = softmax_j(q_u·k_j) over the engine's m surface samples (f64 on the host, the distribution the
//!   estimator samples), scored against the sample nearest to the GT point under the pixel: per member, and for
//!   the ensemble's mixture (1/N)·Σ p_m;
//! - **hypotheses / refined / ensemble_mean**: the members' best P3P poses, their refined poses, and the
//!   engine's final member poses, each turned into symmetry-aligned statistics as `uncertainty` does
//!   ([`super::detections::collect_detections`]): pooled rotation-matrix and translation components, and the
//!   so(3) and 3-D translation χ² calibration.

use super::detections::{collect_detections, DetectionRecord, Triple};
use super::evaluation::InstanceEnsemble;
use super::so3_report::{gaussian_calibration, Pick};
use super::stages::{
    categorical_pit, score_categorical, score_scalar, CorrespondenceScore, EnsembleTriple, PoseStageScore,
    StageSetting, StageSweepConfig, StageSweepReport,
};
use crate::bop::pose_error::ErrorModel;
use crate::engine::runner::{image_detections, run_images, DetectionSource};
use crate::engine::{frame_id, Detection, DetectionResult, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use crate::ensemble::query_calibration::{GtKeySource, QueryCalibration, QueryCalibrationConfig};
use crate::ensemble::{MemberPose, Representation};
use crate::geometry::rotation::nearest_rotation;
use crate::gpu::GpuContext;
use crate::io::bop::{BopDataset, Domain, GtInstance};
use crate::io::models::ModelSet;
use crate::rng::CounterRng;
use crate::{Error, Pose, Result};
use std::collections::BTreeMap;

/// Stream word of the PIT draws: [STREAM, crop, pixel · 65 536 + member].
const PIT_STREAM: u32 = 0x57a6_0001;

/// Most settings (|σ_q| × |wrong fractions|) of one sweep: each is a full engine run over the chosen crops.
pub const MAX_SETTINGS: usize = 64;

/// Runs the sweep (see the module docs). `progress` gets one line per setting. Errors: bad settings (naming the
/// field), a dataset without GT crops, and what the engine refuses.
pub fn stage_sweep(
    ctx: &GpuContext,
    models: &ModelSet,
    ds: &BopDataset,
    engine_config: &EngineConfig,
    cfg: &StageSweepConfig,
    progress: &mut dyn FnMut(&str),
) -> Result<StageSweepReport> {
    validate(cfg)?;
    let crops = choose_crops(ds, cfg)?;
    let scorer = Scorer::new(models, ds, crops, engine_config, cfg)?;
    let mut settings = Vec::new();
    for &sigma_q in &cfg.sigma_q {
        for &wrong in &cfg.wrong_fraction {
            let source = MemberSource::Simulated(SimulatedEnsemble {
                members: cfg.members,
                sigma: sigma_q,
                outlier_fraction: wrong,
                seed: cfg.seed,
                ..SimulatedEnsemble::default()
            });
            let label = format!("σ_q = {sigma_q}, wrong = {wrong}");
            let s = scorer.score(ctx, source, label, Some((sigma_q, wrong)))?;
            progress(&progress_line(&s));
            settings.push(s);
        }
    }
    Ok(StageSweepReport {
        source: "SIMULATED".into(),
        members: cfg.members,
        ddof: engine_config.stats.ddof,
        ucs_step: cfg.ucs_step,
        pixels_per_crop: cfg.pixels_per_crop,
        seed: cfg.seed,
        settings,
    })
}

impl StageSweepReport {
    /// Scores an ensemble of networks (`MemberSource::Networks`) on the same crops and appends it as a setting
    /// labelled "networks (N members)" (the caller may name them further through the returned setting). Its queries and correspondences are scored against the members' own keys of the GT point,
    /// as `infer --gt-crops` does; the simulated settings say what each stage loses when the truth is known.
    /// Errors: as [`stage_sweep`], and a source that is not networks.
    pub fn add_networks(
        &mut self,
        ctx: &GpuContext,
        models: &ModelSet,
        ds: &BopDataset,
        engine_config: &EngineConfig,
        cfg: &StageSweepConfig,
        source: MemberSource,
    ) -> Result<&mut StageSetting> {
        if !matches!(source, MemberSource::Networks { .. }) {
            return Err(Error::invalid("source", "add_networks takes trained networks; the sweep has the simulated"));
        }
        validate(cfg)?;
        let crops = choose_crops(ds, cfg)?;
        let label = format!("networks ({} members)", source.len());
        let s = Scorer::new(models, ds, crops, engine_config, cfg)?.score(ctx, source, label, None)?;
        self.source = "SIMULATED + networks".into();
        self.settings.push(s);
        let last = self.settings.len() - 1;
        Ok(&mut self.settings[last])
    }
}

/// The progress line of one setting.
pub fn progress_line(s: &StageSetting) -> String {
    format!(
        "{}: {} crops, UCS queries {} → mean R {}",
        s.label,
        s.detections,
        fmt_opt(s.queries.as_ref().map(|q| q.ucs)),
        fmt_opt(s.ensemble_mean.as_ref().map(|m| m.rotation_matrix.ucs))
    )
}

/// What every setting shares: the crops, the error models and the engine settings.
struct Scorer<'a> {
    models: &'a ModelSet,
    ds: &'a BopDataset,
    crops: Vec<ImageCrops>,
    error_models: BTreeMap<u32, ErrorModel>,
    infos: BTreeMap<u32, crate::io::models_info::ModelInfo>,
    engine_config: EngineConfig,
    cfg: &'a StageSweepConfig,
}

impl<'a> Scorer<'a> {
    fn new(
        models: &'a ModelSet,
        ds: &'a BopDataset,
        crops: Vec<ImageCrops>,
        engine_config: &EngineConfig,
        cfg: &'a StageSweepConfig,
    ) -> Result<Self> {
        if crops.is_empty() {
            return Err(Error::invalid("dataset", "no GT crop with a visible box and GT"));
        }
        let error_models =
            models.models.iter().map(|m| Ok((m.id, ErrorModel::new(&m.mesh, &m.info)?))).collect::<Result<_>>()?;
        let infos = models.models.iter().map(|m| (m.id, m.info.clone())).collect();
        let mut engine_config = *engine_config;
        engine_config.keep_debug = true;
        Ok(Scorer { models, ds, crops, error_models, infos, engine_config, cfg })
    }

    /// One engine over every chosen crop, every stage scored.
    fn score(
        &self,
        ctx: &GpuContext,
        source: MemberSource,
        label: String,
        simulated: Option<(f64, f64)>,
    ) -> Result<StageSetting> {
        let engine = Engine::new(ctx, self.models, source, self.engine_config)?;
        let mut acc = SettingAccumulator::new(&engine, self.models, self.cfg)?;
        for img in &self.crops {
            acc.add_image(&engine, self.ds, img)?;
        }
        acc.finish(self.ds, &self.infos, &self.error_models, &engine, label, simulated)
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".into(), |v| format!("{v:.3}"))
}

fn validate(cfg: &StageSweepConfig) -> Result<()> {
    if cfg.sigma_q.is_empty() || cfg.wrong_fraction.is_empty() {
        return Err(Error::invalid("sigma_q / wrong_fraction", "the sweep needs at least one value of each"));
    }
    let settings = cfg.sigma_q.len() * cfg.wrong_fraction.len();
    if settings > MAX_SETTINGS {
        return Err(Error::invalid(
            "sigma_q × wrong_fraction",
            format!("{settings} settings, at most {MAX_SETTINGS} (each is a full run)"),
        ));
    }
    if let Some(s) = cfg.sigma_q.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        return Err(Error::invalid("sigma_q", format!("must be finite and ≥ 0, got {s}")));
    }
    if let Some(w) = cfg.wrong_fraction.iter().find(|w| !(0.0..=1.0).contains(*w)) {
        return Err(Error::invalid("wrong_fraction", format!("must be in [0, 1], got {w}")));
    }
    if !(2..=64).contains(&cfg.members) {
        return Err(Error::invalid("members", format!("2..=64 members, got {}", cfg.members)));
    }
    if cfg.max_detections == 0 || cfg.pixels_per_crop == 0 {
        return Err(Error::invalid("max_detections / pixels_per_crop", "must be ≥ 1"));
    }
    Ok(())
}

/// One image's chosen GT crops.
struct ImageCrops {
    scene_id: u32,
    im_id: u32,
    /// (detection, gt_id, domain).
    chosen: Vec<(Detection, usize, Domain)>,
    /// Every GT instance of the image (for occlusion in the GT render).
    image_gt: Vec<(u32, Pose)>,
}

/// Every stride-th GT crop with a visible box, stride = ⌈crops / max_detections⌉.
fn choose_crops(ds: &BopDataset, cfg: &StageSweepConfig) -> Result<Vec<ImageCrops>> {
    let mut images = run_images(ds)?;
    if let Some(n) = cfg.max_images {
        images.truncate(n);
    }
    let none = BTreeMap::new();
    let mut per_image = Vec::new();
    let mut total = 0usize;
    for &(s, im) in &images {
        let scene = ds.scene(s)?;
        let (dets, gt_ids) = image_detections(ds, &scene, im, &DetectionSource::GtCrops, &none)?;
        let Some((gt, info)) = scene.gt_with_info(im)? else { continue };
        let image_gt: Vec<(u32, Pose)> = gt.iter().map(|e| (e.obj_id, e.pose)).collect();
        let usable: Vec<(Detection, usize, Domain)> = dets
            .iter()
            .zip(&gt_ids)
            .filter(|(d, _)| d.degenerate_box_reason().is_none())
            .filter_map(|(d, g)| g.and_then(|g| info.get(g).map(|i| (*d, g, Domain::of(i)))))
            .collect();
        total += usable.len();
        per_image.push((s, im, usable, image_gt));
    }
    let stride = total.div_ceil(cfg.max_detections).max(1);
    let mut g = 0usize;
    let mut out = Vec::new();
    for (scene_id, im_id, usable, image_gt) in per_image {
        let mut chosen = Vec::new();
        for c in usable {
            if g % stride == 0 {
                chosen.push(c);
            }
            g += 1;
        }
        if !chosen.is_empty() {
            out.push(ImageCrops { scene_id, im_id, chosen, image_gt });
        }
    }
    Ok(out)
}

/// What one setting collects.
struct SettingAccumulator<'a> {
    cfg: &'a StageSweepConfig,
    queries: QueryCalibration,
    keys: GtKeySource,
    ensemble_pit: Vec<f64>,
    ensemble_nll: Vec<f64>,
    member_pit: Vec<f64>,
    member_nll: Vec<f64>,
    label_distance_mm: Vec<f64>,
    surface_samples: usize,
    /// Per pose stage: the instances.
    poses: [Vec<InstanceEnsemble>; 3],
    crops: u32,
}

impl<'a> SettingAccumulator<'a> {
    fn new(engine: &Engine, models: &ModelSet, cfg: &'a StageSweepConfig) -> Result<Self> {
        let qc = QueryCalibrationConfig {
            ddof: engine.config().stats.ddof,
            ..QueryCalibrationConfig::new(engine.members())
        };
        Ok(SettingAccumulator {
            cfg,
            queries: QueryCalibration::new(qc)?,
            keys: GtKeySource::new(engine, models)?,
            ensemble_pit: Vec::new(),
            ensemble_nll: Vec::new(),
            member_pit: Vec::new(),
            member_nll: Vec::new(),
            label_distance_mm: Vec::new(),
            surface_samples: 0,
            poses: [Vec::new(), Vec::new(), Vec::new()],
            crops: 0,
        })
    }

    fn add_image(&mut self, engine: &Engine, ds: &BopDataset, img: &ImageCrops) -> Result<()> {
        let scene = ds.scene(img.scene_id)?;
        let rgb = scene.read_rgb(img.im_id)?;
        let k = scene.camera(img.im_id)?.k;
        let dets: Vec<Detection> = img.chosen.iter().map(|c| c.0).collect();
        let r = engine.estimate_frame(frame_id(img.scene_id, img.im_id), &rgb, &k, &dets, None)?;
        for (res, &(det, gt_id, domain)) in r.detections.iter().zip(&img.chosen) {
            let crop = self.crops;
            self.crops += 1;
            let visible = self.queries.add_engine_result_visible(engine, &self.keys, &img.image_gt, gt_id, res)?;
            if let Some(v) = visible {
                self.add_correspondences(engine, det.obj_id, res, &v.mask, &v.xyz_mm, crop)?;
            }
            let instance = GtInstance { scene_id: img.scene_id, im_id: img.im_id, gt_id, obj_id: det.obj_id };
            let gt = img.image_gt[gt_id].1;
            // f32 solutions carry |RᵀR − I| up to ~1e-4: projected onto SO(3) as the engine's statistics do.
            let exact = |p: Option<Pose>, score| {
                let p = p?;
                Some(MemberPose { pose: Pose::new(nearest_rotation(&p.r).ok()?, p.t_mm), score })
            };
            let hyp = res.members.iter().filter_map(|m| exact(m.pose, m.score));
            let refined = res.members.iter().filter_map(|m| exact(m.refined, m.score));
            let lists: [Vec<MemberPose>; 3] =
                [hyp.collect(), refined.collect(), res.member_poses.iter().map(|(_, p)| *p).collect()];
            for (stage, members) in self.poses.iter_mut().zip(lists) {
                stage.push(InstanceEnsemble { instance, domain, gt, members });
            }
        }
        Ok(())
    }

    /// The correspondence stage of one crop (see the module docs).
    fn add_correspondences(
        &mut self,
        engine: &Engine,
        obj_id: u32,
        res: &DetectionResult,
        mask: &[bool],
        xyz: &[[f32; 3]],
        crop: u32,
    ) -> Result<()> {
        let debug = res.debug.as_ref().ok_or_else(|| Error::invalid("detection result debug", "missing"))?;
        let surface = engine
            .object_surface(obj_id)
            .ok_or_else(|| Error::invalid(format!("obj_id {obj_id}"), "not one of the engine's objects"))?;
        let m = surface.points_mm.len();
        self.surface_samples = m;
        let visible: Vec<usize> = (0..mask.len()).filter(|&p| mask[p]).collect();
        let stride = visible.len().div_ceil(self.cfg.pixels_per_crop).max(1);
        let dim = crate::correspondence::EMB_DIM;
        let mut mixture = vec![0.0f64; m];
        let mut p_member = vec![0.0f64; m];
        for (pi, &p) in visible.iter().step_by(stride).enumerate() {
            let x = xyz[p];
            let d2 = |s: &[f32; 3]| (0..3).map(|c| (s[c] as f64 - x[c] as f64).powi(2)).sum::<f64>();
            let (truth, best) =
                surface
                    .points_mm
                    .iter()
                    .enumerate()
                    .fold((0, f64::INFINITY), |b, (j, s)| if d2(s) < b.1 { (j, d2(s)) } else { b });
            self.label_distance_mm.push(best.sqrt());
            mixture.iter_mut().for_each(|v| *v = 0.0);
            let n = debug.queries.len();
            for (mi, q_img) in debug.queries.iter().enumerate() {
                let q = &q_img[p * dim..(p + 1) * dim];
                let keys = &surface.keys[mi];
                for (j, v) in p_member.iter_mut().enumerate() {
                    *v = (0..dim).map(|d| q[d] as f64 * keys[j * dim + d] as f64).sum();
                }
                let max = p_member.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = p_member.iter().map(|v| (v - max).exp()).sum();
                p_member.iter_mut().for_each(|v| *v = (*v - max).exp() / z);
                let mut rng = CounterRng::new(self.cfg.seed, [PIT_STREAM, crop, (pi as u32) << 16 | mi as u32]);
                self.member_pit.push(categorical_pit(&p_member, truth, rng.next_f64())?);
                self.member_nll.push(-p_member[truth].max(f64::MIN_POSITIVE).ln());
                for (a, b) in mixture.iter_mut().zip(&p_member) {
                    *a += b / n as f64;
                }
            }
            let mut rng = CounterRng::new(self.cfg.seed, [PIT_STREAM, crop, (pi as u32) << 16 | 0xffff]);
            self.ensemble_pit.push(categorical_pit(&mixture, truth, rng.next_f64())?);
            self.ensemble_nll.push(-mixture[truth].max(f64::MIN_POSITIVE).ln());
        }
        Ok(())
    }

    fn finish(
        self,
        ds: &BopDataset,
        infos: &BTreeMap<u32, crate::io::models_info::ModelInfo>,
        error_models: &BTreeMap<u32, ErrorModel>,
        engine: &Engine,
        label: String,
        simulated: Option<(f64, f64)>,
    ) -> Result<StageSetting> {
        let step = self.cfg.ucs_step;
        let stats = engine.config().stats;
        let mut absent = BTreeMap::new();
        let queries = match self.queries.triples() {
            Ok((mu, sd, y)) if !mu.is_empty() => {
                let n = engine.members();
                let t: Vec<EnsembleTriple> = (0..mu.len())
                    .map(|i| EnsembleTriple { mean: mu[i], std: sd[i], truth: y[i], members: n })
                    .collect();
                Some(score_scalar("queries", &t, stats.ddof, step)?)
            }
            Ok(_) => None,
            Err(e) => {
                absent.insert("queries".to_string(), e.to_string());
                None
            }
        };
        let correspondences = if self.ensemble_pit.is_empty() {
            absent.insert("correspondences".into(), "no visible pixel in any crop".into());
            None
        } else {
            let n = self.label_distance_mm.len() as f64;
            Some(CorrespondenceScore {
                ensemble: score_categorical("ensemble correspondences", &self.ensemble_pit, &self.ensemble_nll, step)?,
                member: score_categorical("member correspondences", &self.member_pit, &self.member_nll, step)?,
                surface_samples: self.surface_samples,
                mean_label_distance_mm: self.label_distance_mm.iter().sum::<f64>() / n,
            })
        };
        let mut pose_scores = Vec::new();
        for (name, instances) in ["hypotheses", "refined", "ensemble_mean"].iter().zip(&self.poses) {
            let (records, skipped) = collect_detections(ds, instances, infos, error_models, &stats, 2)?;
            if records.is_empty() {
                absent.insert(name.to_string(), format!("no crop with two poses ({skipped} skipped)"));
                pose_scores.push(None);
                continue;
            }
            pose_scores.push(Some(pose_stage(name, &records, skipped, stats.ddof, step)?));
        }
        let mut it = pose_scores.into_iter();
        let (hypotheses, refined, ensemble_mean) = (it.next().flatten(), it.next().flatten(), it.next().flatten());
        Ok(StageSetting {
            label,
            sigma_q: simulated.map(|s| s.0),
            wrong_fraction: simulated.map(|s| s.1),
            detections: self.crops as usize,
            queries,
            correspondences,
            hypotheses,
            refined,
            ensemble_mean,
            absent,
        })
    }
}

/// The pooled components of `rep` over the records, with each record's member count.
fn component_triples(records: &[DetectionRecord], rep: Representation) -> Vec<EnsembleTriple> {
    let i = Representation::ALL.iter().position(|r| *r == rep).unwrap_or(0);
    records
        .iter()
        .flat_map(|r| {
            r.components[i].iter().map(move |t: &Triple| EnsembleTriple {
                mean: t[0],
                std: t[1],
                truth: t[2],
                members: r.members,
            })
        })
        .collect()
}

fn pose_stage(
    name: &str,
    records: &[DetectionRecord],
    skipped: usize,
    ddof: usize,
    step: f64,
) -> Result<PoseStageScore> {
    let refs: Vec<&DetectionRecord> = records.iter().collect();
    let wrong = records.iter().filter(|r| r.mean_wrong).count();
    Ok(PoseStageScore {
        detections: records.len(),
        skipped,
        member_poses: records.iter().map(|r| r.members).sum(),
        rotation_matrix: score_scalar(
            &format!("{name} rotation matrix"),
            &component_triples(records, Representation::RotationMatrix),
            ddof,
            step,
        )?,
        translation: score_scalar(
            &format!("{name} translation"),
            &component_triples(records, Representation::Translation),
            ddof,
            step,
        )?,
        so3_rotation: gaussian_calibration(&refs, Pick::Rotation, step)?,
        translation_3d: gaussian_calibration(&refs, Pick::Translation, step)?,
        mean_wrong_share: wrong as f64 / records.len() as f64,
        median_mssd_over_diameter: median(
            records.iter().map(|r| r.mean_mssd_mm.map_or(f64::INFINITY, |m| m / r.diameter_mm)).collect(),
        )
        .filter(|m| m.is_finite()),
        median_depth_error_rel: median(
            records.iter().map(|r| (r.translation.mean.z - r.translation_gt.z) / r.translation_gt.z).collect(),
        )
        .unwrap_or(0.0),
    })
}

/// The median (mean of the middle two for an even count); None for an empty set.
fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}
