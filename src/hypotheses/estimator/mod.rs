//! The pose estimator: N members' network outputs for B detections of one image → per member and detection the
//! best hypothesis (pose, score), its refined pose, counts (sampled, solved, pruned, scored), a reason when there
//! is no pose, and stage timings. [`estimate_image`] takes the outputs as one device buffer and the surfaces as a
//! [`SurfaceSet`] uploaded once per engine; every item of every object goes through the kernels as one batch —
//! pooling, log Z, sampling, P3P + pruning, scoring — recorded into one encoder, submitted once, with one readback
//! (hypotheses and scores; the host picks the best, in f64, with the rotation check the kernels cannot make).
//! Refinement (§4.10, `refine_stage.rs`) sets up all items in a few batched calls, then runs every item's BFGS
//! together, one GPU dispatch per step (or in f64 on the host, [`RefineBackend::Cpu`]). Depth refinement (§4.11)
//! is optional. [`estimate`] / [`estimate_with_depth`] are the same for one object with host outputs.

mod outcome;
mod refine_stage;
mod select;

use super::generate::{record_generate, status};
use super::refine::BfgsReport;
pub use super::refine::RefineBackend;
use super::score::record_score;
use crate::correspondence::logz::record_logz;
use crate::correspondence::pool::pack_outputs;
use crate::correspondence::sample::record_sample;
use crate::correspondence::{GpuBatch, NetOutput, PooledItem, SelectMode, SurfaceInput, SurfaceSet, SAMPLE_STREAM};
use crate::gpu::buffer::read_buffers;
use crate::gpu::launch;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::render::{GpuMesh, Renderer};
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Pose, Result};
use std::time::Instant;

pub use outcome::{DepthNote, NoPose, RefineNote};
pub use refine_stage::{logz_image, refine_depth_rendered};
pub use select::{
    local_step_problem, select_best, HYPOTHESIS_ROTATION_TOL, REFINE_MAX_ROTATION_RAD,
    REFINE_MAX_TRANSLATION_OF_DISTANCE,
};

/// Keys of arbitrary surface points (refinement needs keys of the rendered visible surface): SIREN for trained
/// members, `nets::simulated::FourierKeys` for the simulated source.
pub trait KeyFn: Sync {
    /// m × 12 keys of `points_mm` (model frame).
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32>;
}

/// The object every detection of a call shows.
#[derive(Clone, Copy)]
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
#[derive(Clone, Copy)]
pub struct MemberModel<'a> {
    /// m × 12 keys of `ObjectModel::points_mm`.
    pub keys: &'a [f32],
    /// Keys of arbitrary points (refinement).
    pub key_fn: &'a dyn KeyFn,
}

/// One detection: crop intrinsics and one network output per member.
#[derive(Clone)]
pub struct DetectionInput<'a> {
    /// Id used in the RNG stream (and reported back).
    pub detection_id: u32,
    /// Crop intrinsics (K_crop = M·K).
    pub k_crop: Intrinsics,
    /// Per member, in member order.
    pub outputs: Vec<NetOutput<'a>>,
}

/// A detection's sensor depth warped into its crop (§4.11 step 2: M = (K_crop·K⁻¹)\[:2\], INTER_LINEAR), both res².
#[derive(Clone, Copy)]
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
    /// Submit and wait after each GPU stage so [`Timings`] has each stage's wall time (more submissions; the
    /// bench's stage rows). Off: the whole batch is one submission and `Timings::batch_s` its time.
    pub profile_stages: bool,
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
            profile_stages: false,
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
    pub reason: Option<NoPose>,
    /// Why there is no refined pose (None when refinement is off or it succeeded).
    pub refine_note: Option<RefineNote>,
    /// BFGS report of the refinement.
    pub refine_report: Option<BfgsReport>,
    /// Every scored hypothesis (pose, score), when [`EstimatorConfig::keep_hypotheses`]; else empty.
    #[serde(skip)]
    pub hypotheses: Vec<(Pose, f64)>,
    /// The depth-refined pose (None when off, without depth, or failed; `depth_note` says why).
    pub depth_refined: Option<Pose>,
    /// Why depth refinement did not run or failed.
    pub depth_note: Option<DepthNote>,
}

/// Stage timings of one call, seconds (GPU stages include waiting for the queue). The per-kernel times are
/// measured only with [`EstimatorConfig::profile_stages`] (else 0: the kernels run as one submission).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Timings {
    /// Building the item table and recording the batch.
    pub prepare_s: f64,
    /// The whole GPU batch (pooling to scoring) from submission to the end of its one readback.
    pub batch_s: f64,
    /// Pooling kernel.
    pub pool_s: f64,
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
    /// Of which the batched set-up (visible-surface renders, keys, log-partition images).
    pub refine_setup_s: f64,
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

/// One object of an image batch: its model and its members, in the order of the [`SurfaceSet`].
pub struct ImageObject<'a> {
    /// Surface samples, normals, diameter and mesh (host side).
    pub model: ObjectModel<'a>,
    /// Per member: host keys (for refinement's log-partition subsets) and key function.
    pub members: Vec<MemberModel<'a>>,
}

/// One detection of an image batch. Its outputs are only on the device.
pub struct ImageDetection<'a> {
    /// Index into [`ImageInputs::objects`].
    pub object: usize,
    /// Id used in the RNG stream (and reported back).
    pub detection_id: u32,
    /// Crop intrinsics (K_crop = M·K).
    pub k_crop: Intrinsics,
    /// Crop side of every member's output, px.
    pub res_px: usize,
    /// Per member, the first f32 of its output block (res² mask logits, then res²×12 queries) in
    /// [`ImageInputs::outputs`].
    pub out_offsets: Vec<usize>,
    /// Sensor depth in the crop, for depth refinement.
    pub depth: Option<DepthCrop<'a>>,
}

/// One key-function pass of a batch: the keys of `points_mm` (model frame) for (object, member).
#[derive(Clone, Copy)]
pub struct VisibleKeyJob<'a> {
    /// Index into [`ImageInputs::objects`].
    pub object: usize,
    /// Member.
    pub member: usize,
    /// Model-frame points, mm.
    pub points_mm: &'a [[f32; 3]],
}

/// Keys for many (object, member) passes at once, so a network source runs them as one dispatch sequence.
pub trait BatchKeyFn: Sync {
    /// n × 12 keys per job, in job order (NaN keys where a pass failed: refinement then skips that item).
    fn keys_many(&self, jobs: &[VisibleKeyJob]) -> Vec<Vec<f32>>;
}

/// Everything one image's estimate reads.
pub struct ImageInputs<'a> {
    /// All objects' surfaces and keys, on the device.
    pub surfaces: &'a SurfaceSet,
    /// The objects, in surface-set order.
    pub objects: &'a [ImageObject<'a>],
    /// Every detection × member output block (mask plane, then queries), on the device.
    pub outputs: &'a GpuBuffer<f32>,
    /// The detections.
    pub detections: &'a [ImageDetection<'a>],
    /// Refinement's keys of visible points for all items at once; None: each member's [`KeyFn`], one call per
    /// (object, member).
    pub batch_keys: Option<&'a dyn BatchKeyFn>,
}

/// Runs the estimator on one object's detections, with host outputs.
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

/// [`estimate`] with sensor depth: `depth` is empty (no depth) or holds one entry per detection. Uploads the
/// object's surface and the outputs, then runs [`estimate_image`].
pub fn estimate_with_depth(
    ctx: &GpuContext,
    renderer: &Renderer,
    object: &ObjectModel,
    members: &[MemberModel],
    detections: &[DetectionInput],
    depth: &[Option<DepthCrop>],
    cfg: &EstimatorConfig,
) -> Result<Estimates> {
    if members.is_empty() {
        return Err(Error::invalid("estimator members", "no members"));
    }
    if !depth.is_empty() && depth.len() != detections.len() {
        return Err(Error::shape("estimator depth crops", &[detections.len()], &[depth.len()]));
    }
    for (di, det) in detections.iter().enumerate() {
        if det.outputs.len() != members.len() {
            return Err(Error::shape(format!("detection {di} outputs"), &[members.len()], &[det.outputs.len()]));
        }
        if let Some(mi) = det.outputs.iter().position(|o| o.res_px != det.outputs[0].res_px) {
            return Err(Error::invalid(
                format!("detection {di} member {mi} output"),
                format!(
                    "{} px, but member 0's is {} px: one crop has one side",
                    det.outputs[mi].res_px, det.outputs[0].res_px
                ),
            ));
        }
    }
    if detections.is_empty() {
        return Ok(Estimates { items: Vec::new(), timings: Timings::default() });
    }
    let surfaces = SurfaceSet::new(
        ctx,
        &[SurfaceInput {
            points_mm: object.points_mm,
            normals: object.normals,
            keys: members.iter().map(|m| m.keys).collect(),
        }],
    )?;
    let blocks: Vec<NetOutput> = detections.iter().flat_map(|d| d.outputs.iter().copied()).collect();
    let n = members.len();
    // One pass checks and packs every block; an error names its detection and member.
    let (data, offsets) = pack_outputs(&blocks, |i| format!("detection {} member {}", i / n, i % n))?;
    let outputs = GpuBuffer::from_slice(ctx, "estimator outputs", &data)?;
    let objects = [ImageObject { model: *object, members: members.to_vec() }];
    let dets: Vec<ImageDetection> = detections
        .iter()
        .enumerate()
        .map(|(di, d)| ImageDetection {
            object: 0,
            detection_id: d.detection_id,
            k_crop: d.k_crop,
            res_px: d.outputs[0].res_px,
            out_offsets: offsets[di * n..(di + 1) * n].to_vec(),
            depth: depth.get(di).and_then(|d| d.as_ref()).copied(),
        })
        .collect();
    let inputs =
        ImageInputs { surfaces: &surfaces, objects: &objects, outputs: &outputs, detections: &dets, batch_keys: None };
    estimate_image(ctx, renderer, &inputs, cfg)
}

/// Runs the estimator on every detection × member of one image: one GPU batch, one submission, one readback,
/// then the batched refinement stages. Results are `[detection][member]`.
pub fn estimate_image(
    ctx: &GpuContext,
    renderer: &Renderer,
    inputs: &ImageInputs,
    cfg: &EstimatorConfig,
) -> Result<Estimates> {
    let mut timings = Timings::default();
    let t0 = Instant::now();
    let mut items = Vec::new();
    let mut index = Vec::new();
    for (di, d) in inputs.detections.iter().enumerate() {
        let obj = inputs
            .objects
            .get(d.object)
            .ok_or_else(|| Error::invalid(format!("detection {di} object"), format!("{} unknown", d.object)))?;
        if obj.members.is_empty() {
            return Err(Error::invalid("estimator members", "no members"));
        }
        if d.out_offsets.len() != obj.members.len() {
            return Err(Error::shape(format!("detection {di} outputs"), &[obj.members.len()], &[d.out_offsets.len()]));
        }
        if d.res_px < cfg.down_sample || cfg.down_sample == 0 {
            return Err(Error::invalid(
                format!("detection {di}"),
                format!("down-sample scale {} for a crop of {} px", cfg.down_sample, d.res_px),
            ));
        }
        for (mi, &out_off) in d.out_offsets.iter().enumerate() {
            items.push(PooledItem {
                object: d.object,
                member: mi,
                out_off,
                res_px: d.res_px,
                scale: cfg.down_sample,
                k_crop: d.k_crop,
                diameter_mm: obj.model.diameter_mm,
                n_hyp: cfg.n_hyp,
                rng_key: CounterRng::new(cfg.seed, [mi as u32, d.detection_id, SAMPLE_STREAM]).key(),
                mode: cfg.mode,
                alpha: cfg.alpha,
                dist_2d_min: cfg.dist_2d_min,
            });
            index.push((di, mi));
        }
    }
    if items.is_empty() {
        return Ok(Estimates { items: Vec::new(), timings });
    }
    let (hyps, scores) = run_batch(ctx, inputs, &items, cfg, &mut timings, t0)?;
    let t = Instant::now();
    let mut out: Vec<Vec<MemberEstimate>> = inputs.detections.iter().map(|_| Vec::new()).collect();
    let mut offset = 0;
    for (&(di, mi), it) in index.iter().zip(&items) {
        let r = offset..offset + it.n_hyp;
        offset += it.n_hyp;
        let h: Vec<_> = hyps[r.clone()].iter().map(select::to_cpu_hyp).collect();
        let s: Vec<f64> = scores[r].iter().map(|s| s[0] as f64).collect();
        let (counts, best, reason) = select_best(&h, &s);
        let kept = if cfg.keep_hypotheses {
            h.iter()
                .zip(&s)
                .filter(|(hh, sc)| hh.status == status::KEPT && sc.is_finite() && select::is_rotation(&hh.pose))
                .map(|(hh, &sc)| (hh.pose, sc))
                .collect()
        } else {
            Vec::new()
        };
        out[di].push(MemberEstimate {
            member: mi,
            detection_id: inputs.detections[di].detection_id,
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
        refine_stage::refine_all(ctx, renderer, inputs, &mut out, cfg, &mut timings)?;
    }
    if cfg.depth_refine {
        refine_stage::depth_refine_all(ctx, renderer, inputs, &mut out, &mut timings)?;
    }
    Ok(Estimates { items: out, timings })
}

/// Pooling → log Z → sampling → P3P → scoring for all items, then one readback of hypotheses and scores. With
/// `profile_stages`, each stage is submitted and waited for on its own, for its wall time.
fn run_batch(
    ctx: &GpuContext,
    inputs: &ImageInputs,
    items: &[PooledItem],
    cfg: &EstimatorConfig,
    timings: &mut Timings,
    t0: Instant,
) -> Result<(Vec<crate::correspondence::batch::GpuHyp>, Vec<[f32; 4]>)> {
    type Rec = fn(&GpuContext, &mut wgpu::CommandEncoder, &GpuBatch) -> Result<()>;
    let stages: [(Rec, &str); 4] = [
        (record_logz, "estimator log Z"),
        (record_sample, "estimator sampling"),
        (record_generate, "estimator P3P"),
        (record_score, "estimator scoring"),
    ];
    let mut enc = launch::encoder(ctx, "estimator batch");
    let batch = GpuBatch::pooled(ctx, &mut enc, inputs.surfaces, inputs.outputs, items)?;
    timings.prepare_s = t0.elapsed().as_secs_f64();
    let t_batch = Instant::now();
    if cfg.profile_stages {
        let mut slots = [0.0f64; 5];
        let t = Instant::now();
        launch::submit(ctx, "estimator pooling", enc)?;
        ctx.wait()?;
        slots[0] = t.elapsed().as_secs_f64();
        for (k, (rec, op)) in stages.iter().enumerate() {
            let t = Instant::now();
            launch::submit_recorded(ctx, op, |e| rec(ctx, e, &batch))?;
            ctx.wait()?;
            slots[k + 1] = t.elapsed().as_secs_f64();
        }
        [timings.pool_s, timings.logz_s, timings.sample_s, timings.generate_s, timings.score_s] = slots;
        enc = launch::encoder(ctx, "estimator readback");
    } else {
        for (rec, _) in &stages {
            rec(ctx, &mut enc, &batch)?;
        }
    }
    let got = read_buffers(
        ctx,
        enc,
        &[(&batch.hyps.buffer, batch.hyps.bytes()), (&batch.scores.buffer, batch.scores.bytes())],
        "estimator hypotheses and scores",
    )?;
    timings.batch_s = t_batch.elapsed().as_secs_f64();
    let n_hyp: usize = items.iter().map(|i| i.n_hyp).sum();
    // An empty buffer is 4 bytes (wgpu's minimum), which would collect into one padded element.
    let mut hyps: Vec<crate::correspondence::batch::GpuHyp> = bytemuck::pod_collect_to_vec(&got[0]);
    let mut scores: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&got[1]);
    hyps.truncate(n_hyp);
    scores.truncate(n_hyp);
    Ok((hyps, scores))
}
