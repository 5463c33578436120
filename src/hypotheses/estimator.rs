//! The pose estimator: N members' network outputs for B detections of one object → per member and detection the
//! best hypothesis (pose, score), its refined pose, counts (sampled, solved, pruned, scored), a reason when there
//! is no pose, and stage timings. All items go through the GPU kernels as one batch: log Z, sampling, P3P +
//! pruning, scoring. Refinement (§4.10) sets up each item (visible surface, log Z image), then runs every item's
//! BFGS together, one GPU dispatch per step evaluating all items (or in f64 on the host, [`RefineBackend::Cpu`]).
//! Depth refinement (§4.11) is optional: [`estimate_with_depth`] takes the sensor depth warped into each crop.

use super::cpu::CpuHyp;
use super::generate::{generate_gpu, status};
pub use super::refine::RefineBackend;
use super::refine::{refine_depth, refine_poses, BfgsReport, RefineImages, RefineProblem, RefineSurface};
use super::score::score_gpu;
use crate::correspondence::logz::logz_gpu;
use crate::correspondence::sample::sample_gpu;
use crate::correspondence::simulated::FourierKeys;
use crate::correspondence::{downsample, BatchItem, GpuBatch, Grid, NetOutput, SelectMode, EMB_DIM, SAMPLE_STREAM};
use crate::gpu::GpuContext;
use crate::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Pose, Result};
use nalgebra::Vector3;
use std::time::Instant;

/// Keys of arbitrary surface points (refinement needs keys of the rendered visible surface): SIREN for trained
/// members, [`FourierKeys`] for the simulated source.
pub trait KeyFn: Sync {
    /// m × 12 keys of `points_mm` (model frame).
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32>;
}

impl KeyFn for FourierKeys {
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        FourierKeys::keys(self, points_mm)
    }
}

/// The object every detection of a call shows.
pub struct ObjectModel<'a> {
    /// The m surface samples (model frame, mm).
    pub points_mm: &'a [[f32; 3]],
    /// Their unit normals.
    pub normals: &'a [[f32; 3]],
    /// Diameter, mm.
    pub diameter_mm: f64,
    /// The mesh, for rendering the visible surface in refinement.
    pub mesh: &'a GpuMesh,
}

/// One member's keys of the object's surface samples and its key function.
pub struct MemberModel<'a> {
    /// m × 12 keys of `ObjectModel::points_mm`.
    pub keys: &'a [f32],
    /// Keys of arbitrary points (refinement).
    pub key_fn: &'a dyn KeyFn,
}

/// One detection: crop intrinsics and one network output per member.
pub struct DetectionInput<'a> {
    /// Id used in the RNG stream (and reported back).
    pub detection_id: u32,
    /// Crop intrinsics (K_crop = M·K).
    pub k_crop: Intrinsics,
    /// Per member, in member order.
    pub outputs: Vec<NetOutput<'a>>,
}

/// A detection's sensor depth warped into its crop (§4.11 step 2: M = (K_crop·K⁻¹)\[:2\], INTER_LINEAR), both res².
pub struct DepthCrop<'a> {
    /// Sensor depth, mm (depth_scale applied).
    pub sensor_mm: &'a [f32],
    /// The warped validity mask (depth > 0); a pixel counts only where it is exactly 1.
    pub valid: &'a [f32],
}

/// Settings (SurfEmb's defaults except `n_hyp`, which SurfEmb samples but only scores 1 000 of).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct EstimatorConfig {
    /// Hypotheses sampled (and all scored) per member and detection.
    pub n_hyp: usize,
    /// Weight exponent α.
    pub alpha: f64,
    /// Minimum 2D spread of the first three cells (fraction of the grid side).
    pub dist_2d_min: f64,
    /// Down-sampling of the crop to the hypothesis grid.
    pub down_sample: usize,
    /// How the 4th correspondence is used.
    pub mode: SelectMode,
    /// Run the local refinement of §4.10.
    pub refine: bool,
    /// Random keys in the refinement's log-partition image (SurfEmb: 4 096).
    pub refine_logz_samples: usize,
    /// Where refinement evaluates its objective and gradient.
    pub refine_backend: RefineBackend,
    /// Run the depth refinement of §4.11 on detections given a [`DepthCrop`] (on the refined pose, else the
    /// hypothesis).
    pub depth_refine: bool,
    /// Seed of every random choice.
    pub seed: u64,
    /// Return every scored hypothesis with its score ([`MemberEstimate::hypotheses`]), for debug views.
    pub keep_hypotheses: bool,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            n_hyp: 10_000,
            alpha: 1.5,
            dist_2d_min: 0.1,
            down_sample: 3,
            mode: SelectMode::FourthPoint,
            refine: true,
            refine_logz_samples: 4096,
            refine_backend: RefineBackend::Gpu,
            depth_refine: false,
            seed: 0,
            keep_hypotheses: false,
        }
    }
}

/// Hypothesis counts of one item.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    /// Sampled 4-point sets.
    pub sampled: usize,
    /// With at least one P3P solution.
    pub solved: usize,
    /// Solved but removed by the spread, depth or facing test (or an f32 solution that is not a rotation).
    pub pruned: usize,
    /// Scored (all survivors).
    pub scored: usize,
}

/// The result for one member and detection.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MemberEstimate {
    /// Member index.
    pub member: usize,
    /// Detection id.
    pub detection_id: u32,
    /// The best hypothesis; None when nothing survived (then `score` is −∞ and `reason` says why).
    pub pose: Option<Pose>,
    /// Its score (higher is better; −∞ without a pose).
    pub score: f64,
    /// The refined pose (None when refinement is off or failed; `refine_note` says why).
    pub refined: Option<Pose>,
    /// Counts.
    pub counts: Counts,
    /// Why there is no pose.
    pub reason: Option<String>,
    /// What refinement did, or why it did not run.
    pub refine_note: Option<String>,
    /// BFGS report of the refinement.
    pub refine_report: Option<BfgsReport>,
    /// Every scored hypothesis (pose, score), when [`EstimatorConfig::keep_hypotheses`]; else empty.
    #[serde(skip)]
    pub hypotheses: Vec<(Pose, f64)>,
    /// The depth-refined pose (None when off, without depth, or failed; `depth_note` says why).
    pub depth_refined: Option<Pose>,
    /// Why depth refinement did not run or failed.
    pub depth_note: Option<String>,
}

/// Stage timings of one call, seconds (GPU stages include waiting for the queue).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Timings {
    /// Pooling grids on the host and uploading the batch.
    pub prepare_s: f64,
    /// log Z kernel.
    pub logz_s: f64,
    /// Sampling kernels.
    pub sample_s: f64,
    /// P3P + pruning kernel.
    pub generate_s: f64,
    /// Scoring kernel.
    pub score_s: f64,
    /// Reading back and picking the best.
    pub select_s: f64,
    /// Refinement of every item (set-up and BFGS).
    pub refine_s: f64,
    /// Of which the BFGS runs.
    pub refine_bfgs_s: f64,
    /// Depth refinement of every item.
    pub depth_refine_s: f64,
}

/// Everything one call returns: `[detection][member]`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Estimates {
    /// Per detection, per member.
    pub items: Vec<Vec<MemberEstimate>>,
    /// Stage timings.
    pub timings: Timings,
}

/// serde for Pose as {R: row-major 9, t: 3}.
impl serde::Serialize for Pose {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("Pose", 2)?;
        st.serialize_field("R", &self.r_row_major())?;
        st.serialize_field("t", &[self.t_mm.x, self.t_mm.y, self.t_mm.z])?;
        st.end()
    }
}

/// max |RᵀR − I| a kept hypothesis may have (f32 solutions of good sets reach ~1e-6).
pub const HYPOTHESIS_ROTATION_TOL: f64 = 1e-3;

fn is_rotation(p: &Pose) -> bool {
    let e = p.r.transpose() * p.r - nalgebra::Matrix3::identity();
    e.iter().all(|x| x.abs() <= HYPOTHESIS_ROTATION_TOL)
        && p.r.determinant() > 0.0
        && p.t_mm.iter().all(|x| x.is_finite())
}

/// Picks the best kept hypothesis of one item: counts, pose, score, reason.
pub fn select_best(hyps: &[CpuHyp], scores: &[f64]) -> (Counts, Option<(usize, f64)>, Option<String>) {
    let mut c = Counts { sampled: hyps.len(), ..Default::default() };
    let mut best: Option<(usize, f64)> = None;
    let mut invalid = 0;
    for (i, (h, &s)) in hyps.iter().zip(scores).enumerate() {
        match h.status {
            status::INVALID_DRAW => invalid += 1,
            status::NO_SOLUTION => {}
            status::KEPT if !is_rotation(&h.pose) => {
                // f32 P3P can return a non-rotation on an ill-conditioned set: never let it win.
                c.solved += 1;
                c.pruned += 1;
            }
            status::KEPT => {
                c.solved += 1;
                c.scored += 1;
                if s.is_finite() && best.is_none_or(|(_, b)| s > b) {
                    best = Some((i, s));
                }
            }
            _ => {
                c.solved += 1;
                c.pruned += 1;
            }
        }
    }
    let reason = if best.is_some() {
        None
    } else if hyps.is_empty() {
        Some("no hypotheses requested".to_string())
    } else if invalid == hyps.len() {
        Some("no cell has sampling weight (empty mask or all-zero correspondence weights)".to_string())
    } else if c.solved == 0 {
        Some("P3P found no pose for any sampled set".to_string())
    } else if c.scored == 0 {
        Some(format!("all {} solved hypotheses were pruned (spread, depth range or facing)", c.solved))
    } else {
        Some("no kept hypothesis projects any surface sample into the grid (score −∞)".to_string())
    };
    (c, best, reason)
}

fn to_cpu_hyp(h: &crate::correspondence::batch::GpuHyp) -> CpuHyp {
    let sol = super::p3p::GpuSolution { rt: h.rt };
    CpuHyp { pose: sol.pose(), status: h.status, n_solutions: h.n_solutions }
}

/// Runs the estimator. `members[i]` pairs with `detection.outputs[i]`.
pub fn estimate(
    ctx: &GpuContext,
    renderer: &Renderer,
    object: &ObjectModel,
    members: &[MemberModel],
    detections: &[DetectionInput],
    cfg: &EstimatorConfig,
) -> Result<Estimates> {
    estimate_with_depth(ctx, renderer, object, members, detections, &[], cfg)
}

/// [`estimate`] with sensor depth: `depth` is empty (no depth) or holds one entry per detection.
pub fn estimate_with_depth(
    ctx: &GpuContext,
    renderer: &Renderer,
    object: &ObjectModel,
    members: &[MemberModel],
    detections: &[DetectionInput],
    depth: &[Option<DepthCrop>],
    cfg: &EstimatorConfig,
) -> Result<Estimates> {
    let mut timings = Timings::default();
    if members.is_empty() {
        return Err(Error::invalid("estimator members", "no members"));
    }
    if !depth.is_empty() && depth.len() != detections.len() {
        return Err(Error::shape("estimator depth crops", &[detections.len()], &[depth.len()]));
    }
    let t0 = Instant::now();
    let mut grids: Vec<Grid> = Vec::new();
    let mut index = Vec::new();
    for (di, det) in detections.iter().enumerate() {
        if det.outputs.len() != members.len() {
            return Err(Error::shape(format!("detection {di} outputs"), &[members.len()], &[det.outputs.len()]));
        }
        for (mi, out) in det.outputs.iter().enumerate() {
            grids.push(
                downsample(out, &det.k_crop, cfg.down_sample)
                    .map_err(|e| Error::invalid(format!("detection {di} member {mi}"), e.to_string()))?,
            );
            index.push((di, mi));
        }
    }
    if grids.is_empty() {
        return Ok(Estimates { items: Vec::new(), timings });
    }
    let items: Vec<BatchItem> = index
        .iter()
        .zip(&grids)
        .map(|(&(di, mi), g)| BatchItem {
            grid: g,
            keys: members[mi].keys,
            points_mm: object.points_mm,
            normals: object.normals,
            diameter_mm: object.diameter_mm,
            n_hyp: cfg.n_hyp,
            rng_key: CounterRng::new(cfg.seed, [mi as u32, detections[di].detection_id, SAMPLE_STREAM]).key(),
            mode: cfg.mode,
            alpha: cfg.alpha,
            dist_2d_min: cfg.dist_2d_min,
        })
        .collect();
    let batch = GpuBatch::new(ctx, &items)?;
    timings.prepare_s = t0.elapsed().as_secs_f64();
    let stage = |f: &dyn Fn() -> Result<()>, slot: &mut f64| -> Result<()> {
        let t = Instant::now();
        f()?;
        ctx.wait()?;
        *slot = t.elapsed().as_secs_f64();
        Ok(())
    };
    stage(&|| logz_gpu(ctx, &batch), &mut timings.logz_s)?;
    stage(&|| sample_gpu(ctx, &batch), &mut timings.sample_s)?;
    stage(&|| generate_gpu(ctx, &batch), &mut timings.generate_s)?;
    stage(&|| score_gpu(ctx, &batch), &mut timings.score_s)?;
    let t = Instant::now();
    let hyps = batch.hyps.read(ctx)?;
    let scores = batch.scores.read(ctx)?;
    let mut out: Vec<Vec<MemberEstimate>> = detections.iter().map(|_| Vec::new()).collect();
    for (ii, &(di, mi)) in index.iter().enumerate() {
        let r = batch.hyp_range(ii);
        let h: Vec<CpuHyp> = hyps[r.clone()].iter().map(to_cpu_hyp).collect();
        let s: Vec<f64> = scores[r].iter().map(|s| s[0] as f64).collect();
        let (counts, best, reason) = select_best(&h, &s);
        let kept = if cfg.keep_hypotheses {
            h.iter()
                .zip(&s)
                .filter(|(hh, sc)| hh.status == status::KEPT && sc.is_finite() && is_rotation(&hh.pose))
                .map(|(hh, &sc)| (hh.pose, sc))
                .collect()
        } else {
            Vec::new()
        };
        out[di].push(MemberEstimate {
            member: mi,
            detection_id: detections[di].detection_id,
            pose: best.map(|(i, _)| h[i].pose),
            score: best.map_or(f64::NEG_INFINITY, |b| b.1),
            refined: None,
            counts,
            reason,
            refine_note: None,
            refine_report: None,
            hypotheses: kept,
            depth_refined: None,
            depth_note: None,
        });
    }
    timings.select_s = t.elapsed().as_secs_f64();
    if cfg.refine {
        let t = Instant::now();
        // Set-up per item; items whose set-up fails get a note and stay out of the BFGS batch.
        let mut ready: Vec<(usize, usize, Pose, RefineSurface, Vec<f32>)> = Vec::new();
        for (di, det) in detections.iter().enumerate() {
            for (slot, est) in out[di].iter_mut().enumerate() {
                let Some(pose) = est.pose else {
                    est.refine_note = Some("no pose to refine".into());
                    continue;
                };
                let mi = est.member;
                let net = &det.outputs[mi];
                match refine_setup(
                    ctx,
                    renderer,
                    object,
                    &members[mi],
                    net,
                    &det.k_crop,
                    &pose,
                    cfg,
                    mi,
                    det.detection_id,
                ) {
                    Ok((surface, logz)) => ready.push((di, slot, pose, surface, logz)),
                    Err(e) => est.refine_note = Some(format!("refinement skipped: {e}")),
                }
            }
        }
        let problems: Vec<RefineProblem> = ready
            .iter()
            .map(|(di, slot, pose, surface, logz)| {
                let det = &detections[*di];
                let net = &det.outputs[out[*di][*slot].member];
                RefineProblem {
                    images: RefineImages { res_px: net.res_px, queries: net.queries, logz },
                    surface,
                    k: det.k_crop,
                    pose: *pose,
                }
            })
            .collect();
        let tb = Instant::now();
        // A failed GPU evaluation leaves every item unrefined with the error as its note (the hypotheses stand).
        let results = refine_poses(ctx, &problems, cfg.refine_backend)
            .unwrap_or_else(|e| problems.iter().map(|_| Err(Error::gpu("refinement", e.to_string()))).collect());
        timings.refine_bfgs_s = tb.elapsed().as_secs_f64();
        for ((di, slot, initial, _, _), r) in ready.iter().zip(results) {
            let est = &mut out[*di][*slot];
            match r {
                Ok((p, rep)) => {
                    match local_step_problem(initial, &p, object.diameter_mm) {
                        None => est.refined = Some(p),
                        Some(why) => est.refine_note = Some(format!("refinement rejected: {why}")),
                    }
                    est.refine_report = Some(rep);
                }
                Err(e) => est.refine_note = Some(format!("refinement skipped: {e}")),
            }
        }
        timings.refine_s = t.elapsed().as_secs_f64();
    }
    if cfg.depth_refine {
        let t = Instant::now();
        for (di, det) in detections.iter().enumerate() {
            let Some(d) = depth.get(di).and_then(|d| d.as_ref()) else {
                for est in out[di].iter_mut() {
                    est.depth_note = Some("no depth for this detection".into());
                }
                continue;
            };
            // Every member of the detection shares its crop: one depth batch renders all their poses.
            let mut slots = Vec::new();
            for (slot, est) in out[di].iter_mut().enumerate() {
                match est.refined.or(est.pose) {
                    Some(base) => slots.push((slot, base)),
                    None => est.depth_note = Some("no pose to refine".into()),
                }
            }
            let bases: Vec<Pose> = slots.iter().map(|(_, b)| *b).collect();
            let res = det.outputs.first().map_or(0, |o| o.res_px) as u32;
            let rendered = if bases.is_empty() {
                Ok(Vec::new())
            } else {
                renderer.render_depth_batch(ctx, object.mesh, &bases, &det.k_crop, res, res)
            };
            for (j, (slot, base)) in slots.iter().enumerate() {
                let est = &mut out[di][*slot];
                let r = rendered
                    .as_ref()
                    .map_err(|e| Error::gpu("depth render", e.to_string()))
                    .and_then(|r| refine_depth_from_render(&det.outputs[est.member], &det.k_crop, base, d, &r[j]));
                match r {
                    Ok(Some(p)) => est.depth_refined = Some(p),
                    Ok(None) => est.depth_note = Some("no pixel with weight (pose kept, counted as failed)".into()),
                    Err(e) => est.depth_note = Some(format!("depth refinement skipped: {e}")),
                }
            }
        }
        timings.depth_refine_s = t.elapsed().as_secs_f64();
    }
    Ok(Estimates { items: out, timings })
}

/// Largest rotation a local refinement may apply (SurfEmb's refinement is a local optimisation).
pub const REFINE_MAX_ROTATION_RAD: f64 = std::f64::consts::FRAC_PI_4;
/// Largest translation a local refinement may apply, as a fraction of the initial distance to the camera (or one
/// object diameter, when that is larger): coarse P3P poses of small objects are often off in depth by more than a
/// diameter, runaway ones by far more than the distance.
pub const REFINE_MAX_TRANSLATION_OF_DISTANCE: f64 = 0.5;

/// Why a refined pose is not a local refinement of `initial` (None when it is): behind the camera, rotated by more
/// than [`REFINE_MAX_ROTATION_RAD`], or moved by more than [`REFINE_MAX_TRANSLATION_OF_DISTANCE`] × the distance
/// (at least one diameter). Border-clamped sampling makes the objective flat far from the crop, where BFGS can run
/// away.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub fn local_step_problem(initial: &Pose, refined: &Pose, diameter_mm: f64) -> Option<String> {
    let dt = (refined.t_mm - initial.t_mm).norm();
    let dr = crate::geometry::rotation::geodesic_angle_rad(&refined.r, &initial.r);
    let max_t = (REFINE_MAX_TRANSLATION_OF_DISTANCE * initial.t_mm.norm()).max(diameter_mm);
    if !(refined.t_mm.z > 0.0) || !refined.t_mm.iter().all(|x| x.is_finite()) {
        Some(format!("the refined pose is not in front of the camera (t_z = {:.1} mm)", refined.t_mm.z))
    } else if !(dt <= max_t) {
        Some(format!("it moved {dt:.1} mm (more than {max_t:.1} mm: half the distance or one diameter)"))
    } else if !(dr <= REFINE_MAX_ROTATION_RAD) {
        Some(format!("it rotated {:.1}°, more than 45°", dr.to_degrees()))
    } else {
        None
    }
}

/// Depth refinement (§4.11) of `pose` for one member's output: renders the pose's depth in the crop and shifts t
/// along the centroid ray by the median depth difference over the most confident pixels (w = ‖q‖·σ(mask logit)
/// · rendered · valid). None when no pixel has weight.
pub fn refine_depth_rendered(
    ctx: &GpuContext,
    renderer: &Renderer,
    mesh: &GpuMesh,
    net: &NetOutput,
    k_crop: &Intrinsics,
    pose: &Pose,
    depth: &DepthCrop,
) -> Result<Option<Pose>> {
    let res = net.res_px as u32;
    let rendered = renderer.render_depth_batch(ctx, mesh, std::slice::from_ref(pose), k_crop, res, res)?;
    refine_depth_from_render(net, k_crop, pose, depth, &rendered[0])
}

/// [`refine_depth_rendered`] given the pose's rendered camera depth in the crop (mm, 0 = background).
fn refine_depth_from_render(
    net: &NetOutput,
    k_crop: &Intrinsics,
    pose: &Pose,
    depth: &DepthCrop,
    rendered_mm: &[f32],
) -> Result<Option<Pose>> {
    let res = net.res_px;
    let n = res * res;
    if net.queries.len() != n * EMB_DIM || net.mask_logits.len() != n {
        return Err(Error::shape("depth refinement net output", &[res, res], &[net.mask_logits.len()]));
    }
    let weights: Vec<f32> = (0..n)
        .map(|p| {
            let q = &net.queries[p * EMB_DIM..(p + 1) * EMB_DIM];
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            norm / (1.0 + (-net.mask_logits[p]).exp())
        })
        .collect();
    refine_depth(pose, k_crop, res, depth.sensor_mm, depth.valid, rendered_mm, &weights)
}

/// Refinement set-up of one item: render the visible surface at the initial pose, its keys, and the
/// log-partition image on the GPU.
#[allow(clippy::too_many_arguments)]
fn refine_setup(
    ctx: &GpuContext,
    renderer: &Renderer,
    object: &ObjectModel,
    member: &MemberModel,
    net: &NetOutput,
    k_crop: &Intrinsics,
    pose: &Pose,
    cfg: &EstimatorConfig,
    mi: usize,
    detection_id: u32,
) -> Result<(RefineSurface, Vec<f32>)> {
    let res = net.res_px;
    let item = RenderItem { mesh: object.mesh, pose: *pose, instance_id: 1, albedo: [0.5; 3] };
    let render = renderer.render(ctx, &[item], k_crop, res as u32, res as u32, &RenderOptions::default())?;
    let visible: Vec<[f32; 3]> =
        render.xyz_mm.iter().zip(&render.instance).filter(|(_, &i)| i == 1).map(|(x, _)| *x).collect();
    if visible.is_empty() {
        return Err(Error::invalid("refinement", "the initial pose shows no surface in the crop"));
    }
    let keys = member.key_fn.keys(&visible);
    let surface = RefineSurface {
        points_mm: visible.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect(),
        keys,
    };
    let logz = logz_image(ctx, net, member.keys, object, cfg, mi, detection_id)?;
    Ok((surface, logz))
}

/// logZ(p) over S keys drawn without replacement (a partial Fisher–Yates shuffle, like SurfEmb's randperm) for every
/// pixel of the crop, with the GPU log-sum-exp kernel (each pixel a "cell").
pub fn logz_image(
    ctx: &GpuContext,
    net: &NetOutput,
    keys: &[f32],
    object: &ObjectModel,
    cfg: &EstimatorConfig,
    mi: usize,
    detection_id: u32,
) -> Result<Vec<f32>> {
    let m = object.points_mm.len();
    let s = cfg.refine_logz_samples.clamp(1, m.max(1));
    let mut rng = CounterRng::new(cfg.seed, [mi as u32, detection_id, SAMPLE_STREAM + 1]);
    let mut perm: Vec<usize> = (0..m).collect();
    for i in 0..s {
        let j = i + rng.below((m - i) as u32) as usize;
        perm.swap(i, j);
    }
    let sel = &perm[..s];
    let sub_keys: Vec<f32> = sel.iter().flat_map(|&j| keys[j * EMB_DIM..(j + 1) * EMB_DIM].iter().copied()).collect();
    let sub_pts: Vec<[f32; 3]> = sel.iter().map(|&j| object.points_mm[j]).collect();
    let sub_nrm: Vec<[f32; 3]> = sel.iter().map(|&j| object.normals[j]).collect();
    let res = net.res_px;
    let cells = (0..res * res)
        .map(|p| {
            let mut c = crate::correspondence::CellTerms::default();
            c.q.copy_from_slice(&net.queries[p * EMB_DIM..(p + 1) * EMB_DIM]);
            c
        })
        .collect();
    let grid = Grid { side: res, k_s: Intrinsics::new(1.0, 1.0, 0.0, 0.0)?, cells };
    let item = BatchItem {
        grid: &grid,
        keys: &sub_keys,
        points_mm: &sub_pts,
        normals: &sub_nrm,
        diameter_mm: object.diameter_mm,
        n_hyp: 0,
        rng_key: [0; 4],
        mode: SelectMode::FourthPoint,
        alpha: 1.0,
        dist_2d_min: 0.0,
    };
    let batch = GpuBatch::new(ctx, &[item])?;
    logz_gpu(ctx, &batch)?;
    Ok(batch.logz.read(ctx)?.iter().map(|v| v[0]).collect())
}
