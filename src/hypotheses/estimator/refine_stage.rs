//! Refinement (§4.10) and depth refinement (§4.11) of every item of an image, set up in batched calls:
//! - visible surfaces: one depth batch per object (every layer its detection's K), unprojected to the model frame
//!   on the host (the renders are read back: the key functions and the f64 objective take host points);
//! - keys of the visible points: one key-function call per (object, member), over all its items' points;
//! - log-partition images: one pooled batch over all items (one cell per pixel, each item's S random keys), one
//!   submission, one readback;
//! - BFGS: all items in lockstep ([`refine_poses`]), one evaluation dispatch per step.

use super::{DepthNote, EstimatorConfig, ImageInputs, MemberEstimate, ObjectModel, RefineNote, Timings};
use crate::correspondence::logz::record_logz;
use crate::correspondence::{pool::pack_outputs, SAMPLE_STREAM};
use crate::correspondence::{GpuBatch, NetOutput, PooledItem, SelectMode, SurfaceInput, SurfaceSet, EMB_DIM};
use crate::gpu::buffer::read_buffers;
use crate::gpu::launch;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::hypotheses::refine::{refine_depth, refine_poses, RefineImages, RefineProblem, RefineSurface};
use crate::hypotheses::DepthCrop;
use crate::render::{GpuMesh, Renderer};
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Pose, Result};
use nalgebra::Vector3;
use std::time::Instant;

/// The model-frame points of the pixels a depth render covers, row-major: x_cam = z·K⁻¹(u, v, 1) at each
/// pixel centre (OpenCV convention, as the renderer), x_model = Rᵀ(x_cam − t), in f64.
fn unproject_visible(depth_mm: &[f32], res: usize, k: &Intrinsics, pose: &Pose) -> Vec<[f32; 3]> {
    let rt = pose.r.transpose();
    let mut out = Vec::new();
    for (p, &z) in depth_mm.iter().enumerate() {
        if z <= 0.0 {
            continue;
        }
        let (u, v, z) = ((p % res) as f64, (p / res) as f64, z as f64);
        let yn = (v - k.cy) / k.fy;
        let xn = (u - k.cx - k.skew * yn) / k.fx;
        let m = rt * (Vector3::new(xn * z, yn * z, z) - pose.t_mm);
        out.push([m.x as f32, m.y as f32, m.z as f32]);
    }
    out
}

/// The S keys (drawn without replacement by a partial Fisher–Yates shuffle, like SurfEmb's randperm) of one item's
/// log-partition image, with their points and normals.
fn logz_subset(
    keys: &[f32],
    object: &ObjectModel,
    cfg: &EstimatorConfig,
    mi: usize,
    detection_id: u32,
) -> (Vec<f32>, Vec<[f32; 3]>, Vec<[f32; 3]>) {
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
    (sub_keys, sel.iter().map(|&j| object.points_mm[j]).collect(), sel.iter().map(|&j| object.normals[j]).collect())
}

/// One log-partition image to compute: the item's output block, crop and key subset.
struct LogzJob {
    out_off: usize,
    res_px: usize,
    k_crop: Intrinsics,
    diameter_mm: f64,
    subset: (Vec<f32>, Vec<[f32; 3]>, Vec<[f32; 3]>),
}

/// logZ(p) per pixel of every job's crop over its key subset: one pooled batch (scale 1: a cell per pixel, the
/// query copied exactly), one submission, one readback.
fn logz_images(ctx: &GpuContext, outputs: &GpuBuffer<f32>, jobs: &[LogzJob]) -> Result<Vec<Vec<f32>>> {
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let surfaces = SurfaceSet::new(
        ctx,
        &jobs
            .iter()
            .map(|j| SurfaceInput { points_mm: &j.subset.1, normals: &j.subset.2, keys: vec![&j.subset.0] })
            .collect::<Vec<_>>(),
    )?;
    let items: Vec<PooledItem> = jobs
        .iter()
        .enumerate()
        .map(|(i, j)| PooledItem {
            object: i,
            member: 0,
            out_off: j.out_off,
            res_px: j.res_px,
            scale: 1,
            k_crop: j.k_crop,
            diameter_mm: j.diameter_mm,
            n_hyp: 0,
            rng_key: [0; 4],
            mode: SelectMode::FourthPoint,
            alpha: 1.0,
            dist_2d_min: 0.0,
        })
        .collect();
    let mut enc = launch::encoder(ctx, "refinement log Z images");
    let batch = GpuBatch::pooled(ctx, &mut enc, &surfaces, outputs, &items)?;
    record_logz(ctx, &mut enc, &batch)?;
    let got = read_buffers(ctx, enc, &[(&batch.logz.buffer, batch.logz.bytes())], "refinement log Z images")?;
    let logz: Vec<[f32; 2]> = bytemuck::pod_collect_to_vec(&got[0]);
    Ok((0..jobs.len()).map(|i| logz[batch.cell_range(i)].iter().map(|v| v[0]).collect()).collect())
}

/// logZ(p) over S keys drawn without replacement for every pixel of one crop (the batched path with one item).
pub fn logz_image(
    ctx: &GpuContext,
    net: &NetOutput,
    keys: &[f32],
    object: &ObjectModel,
    cfg: &EstimatorConfig,
    mi: usize,
    detection_id: u32,
) -> Result<Vec<f32>> {
    let (data, _) = pack_outputs(std::slice::from_ref(net), |_| "log Z image network output".into())?;
    let outputs = GpuBuffer::from_slice(ctx, "log Z image output", &data)?;
    let job = LogzJob {
        out_off: 0,
        res_px: net.res_px,
        k_crop: Intrinsics::new(1.0, 1.0, 0.0, 0.0)?,
        diameter_mm: object.diameter_mm,
        subset: logz_subset(keys, object, cfg, mi, detection_id),
    };
    Ok(logz_images(ctx, &outputs, std::slice::from_ref(&job))?.remove(0))
}

/// Refines every item with a pose; items whose set-up fails get a note and stay out of the BFGS batch.
pub(super) fn refine_all(
    ctx: &GpuContext,
    renderer: &Renderer,
    inputs: &ImageInputs,
    out: &mut [Vec<MemberEstimate>],
    cfg: &EstimatorConfig,
    timings: &mut Timings,
) -> Result<()> {
    let t = Instant::now();
    // Visible surfaces: one depth batch per (object, crop side), each layer with its detection's K.
    // (object, crop side) → (detection, member slot, pose) of every item with a pose.
    type Wanted = std::collections::BTreeMap<(usize, usize), Vec<(usize, usize, Pose)>>;
    let mut wanted = Wanted::new();
    for (di, d) in inputs.detections.iter().enumerate() {
        for (slot, est) in out[di].iter_mut().enumerate() {
            match est.pose {
                Some(p) => wanted.entry((d.object, d.input.outputs[0].res_px)).or_default().push((di, slot, p)),
                None => est.refine_note = Some(RefineNote::NoPose),
            }
        }
    }
    let mut visible: Vec<(usize, usize, Pose, Vec<[f32; 3]>)> = Vec::new();
    for ((object, res), items) in wanted {
        let poses: Vec<Pose> = items.iter().map(|i| i.2).collect();
        let ks: Vec<Intrinsics> = items.iter().map(|i| inputs.detections[i.0].input.k_crop).collect();
        let mesh = inputs.objects[object].model.mesh;
        match renderer.render_depth_batch_per_pose(ctx, mesh, &poses, &ks, res as u32, res as u32) {
            Ok(depths) => {
                for ((di, slot, pose), depth) in items.into_iter().zip(depths) {
                    let v = unproject_visible(&depth, res, &inputs.detections[di].input.k_crop, &pose);
                    if v.is_empty() {
                        out[di][slot].refine_note =
                            Some(RefineNote::Skipped("the initial pose shows no surface in the crop".into()));
                    } else {
                        visible.push((di, slot, pose, v));
                    }
                }
            }
            Err(e) => {
                for (di, slot, _) in items {
                    out[di][slot].refine_note = Some(RefineNote::Skipped(format!("visible surface render: {e}")));
                }
            }
        }
    }
    // Back in (detection, member) order, as the log-partition batch and BFGS take them.
    visible.sort_by_key(|v| (v.0, v.1));
    // Keys: one call per (object, member) over all its items' points.
    let mut groups: std::collections::BTreeMap<(usize, usize), Vec<usize>> = Default::default();
    for (k, (di, slot, _, _)) in visible.iter().enumerate() {
        groups.entry((inputs.detections[*di].object, out[*di][*slot].member)).or_default().push(k);
    }
    let mut keys: Vec<Vec<f32>> = vec![Vec::new(); visible.len()];
    for ((o, mi), ks) in &groups {
        let all: Vec<[f32; 3]> = ks.iter().flat_map(|&k| visible[k].3.iter().copied()).collect();
        let got = inputs.objects[*o].members[*mi].key_fn.keys(&all);
        let mut at = 0;
        for &k in ks {
            let n = visible[k].3.len() * EMB_DIM;
            keys[k] = got.get(at..at + n).map_or_else(|| vec![f32::NAN; n], |s| s.to_vec());
            at += n;
        }
    }
    // Log-partition images: one batch.
    let jobs: Vec<LogzJob> = visible
        .iter()
        .map(|(di, slot, _, _)| {
            let d = &inputs.detections[*di];
            let obj = &inputs.objects[d.object];
            let mi = out[*di][*slot].member;
            LogzJob {
                out_off: d.out_offsets[mi],
                res_px: d.input.outputs[mi].res_px,
                k_crop: d.input.k_crop,
                diameter_mm: obj.model.diameter_mm,
                subset: logz_subset(obj.members[mi].keys, &obj.model, cfg, mi, d.input.detection_id),
            }
        })
        .collect();
    let logz = match logz_images(ctx, inputs.outputs, &jobs) {
        Ok(l) => l,
        Err(e) => {
            for (di, slot, _, _) in &visible {
                out[*di][*slot].refine_note = Some(RefineNote::Skipped(format!("log-partition images: {e}")));
            }
            timings.refine_s = t.elapsed().as_secs_f64();
            return Ok(());
        }
    };
    let surfaces: Vec<RefineSurface> = visible
        .iter()
        .zip(keys)
        .map(|((_, _, _, v), k)| RefineSurface {
            points_mm: v.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect(),
            keys: k,
        })
        .collect();
    let problems: Vec<RefineProblem> = visible
        .iter()
        .zip(&surfaces)
        .zip(&logz)
        .map(|(((di, slot, pose, _), surface), logz)| {
            let d = &inputs.detections[*di];
            let net = &d.input.outputs[out[*di][*slot].member];
            RefineProblem {
                images: RefineImages { res_px: net.res_px, queries: net.queries, logz },
                surface,
                k: d.input.k_crop,
                pose: *pose,
            }
        })
        .collect();
    timings.refine_setup_s = t.elapsed().as_secs_f64();
    let tb = Instant::now();
    // A failed GPU evaluation leaves every item unrefined with the error as its note (the hypotheses stand).
    let results = refine_poses(ctx, &problems, cfg.refine_backend)
        .unwrap_or_else(|e| problems.iter().map(|_| Err(Error::gpu("refinement", e.to_string()))).collect());
    timings.refine_bfgs_s = tb.elapsed().as_secs_f64();
    for ((di, slot, initial, _), r) in visible.iter().zip(results) {
        let est = &mut out[*di][*slot];
        let diameter = inputs.objects[inputs.detections[*di].object].model.diameter_mm;
        match r {
            Ok((p, rep)) => {
                match super::local_step_problem(initial, &p, diameter) {
                    None => est.refined = Some(p),
                    Some(why) => est.refine_note = Some(RefineNote::Rejected(why)),
                }
                est.refine_report = Some(rep);
            }
            Err(e) => est.refine_note = Some(RefineNote::Skipped(e.to_string())),
        }
    }
    timings.refine_s = t.elapsed().as_secs_f64();
    Ok(())
}

/// Depth refinement of every detection given depth: one depth batch per detection renders all its members'
/// poses (the refined pose, else the hypothesis).
pub(super) fn depth_refine_all(
    ctx: &GpuContext,
    renderer: &Renderer,
    inputs: &ImageInputs,
    out: &mut [Vec<MemberEstimate>],
    timings: &mut Timings,
) -> Result<()> {
    let t = Instant::now();
    for (di, det) in inputs.detections.iter().enumerate() {
        let Some(d) = det.depth.as_ref() else {
            for est in out[di].iter_mut() {
                est.depth_note = Some(DepthNote::NoDepth);
            }
            continue;
        };
        let mut slots = Vec::new();
        for (slot, est) in out[di].iter_mut().enumerate() {
            match est.refined.or(est.pose) {
                Some(base) => slots.push((slot, base)),
                None => est.depth_note = Some(DepthNote::NoPose),
            }
        }
        let bases: Vec<Pose> = slots.iter().map(|(_, b)| *b).collect();
        let res = det.input.outputs.first().map_or(0, |o| o.res_px) as u32;
        let mesh = inputs.objects[det.object].model.mesh;
        let rendered = if bases.is_empty() {
            Ok(Vec::new())
        } else {
            renderer.render_depth_batch(ctx, mesh, &bases, &det.input.k_crop, res, res)
        };
        for (j, (slot, base)) in slots.iter().enumerate() {
            let est = &mut out[di][*slot];
            let r = rendered.as_ref().map_err(|e| Error::gpu("depth render", e.to_string())).and_then(|r| {
                refine_depth_from_render(&det.input.outputs[est.member], &det.input.k_crop, base, d, &r[j])
            });
            match r {
                Ok(Some(p)) => est.depth_refined = Some(p),
                Ok(None) => est.depth_note = Some(DepthNote::NoWeight),
                Err(e) => est.depth_note = Some(DepthNote::Skipped(e.to_string())),
            }
        }
    }
    timings.depth_refine_s = t.elapsed().as_secs_f64();
    Ok(())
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
