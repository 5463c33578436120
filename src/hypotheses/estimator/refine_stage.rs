//! Refinement (§4.10) and depth refinement (§4.11) of every item of an image, set up in batched calls. The
//! members' outputs stay in the estimator's outputs buffer throughout; nothing of them is read back on the GPU path.
//! - visible surfaces: one depth batch per object (every layer its detection's K), read back and unprojected to
//!   the model frame on the host (the key functions and the f64 objective take host points);
//! - keys of the visible points: one [`super::BatchKeyFn`] call for all items (a network source runs every
//!   (object, member) pass as one dispatch sequence and one readback), else one key-function call per
//!   (object, member);
//! - log-partition images: one pooled batch over all items (one cell per pixel, each item's S random keys), one
//!   submission; the GPU objective binds its cells and the outputs buffer where they are ([`refine_poses_on_device`]);
//!   the f64 backend reads both back, since it runs on the host;
//! - BFGS: all items in lockstep, one evaluation dispatch per step;
//! - depth refinement: the pixel weights of every item in one dispatch (only res² weights come back, for the
//!   host median), the renders one depth batch per detection.

use super::{DepthNote, EstimatorConfig, ImageInputs, MemberEstimate, ObjectModel, RefineNote, Timings, VisibleKeyJob};
use crate::correspondence::logz::record_logz;
use crate::correspondence::{pool::pack_outputs, SAMPLE_STREAM};
use crate::correspondence::{GpuBatch, NetOutput, PooledItem, SelectMode, SurfaceInput, SurfaceSet, EMB_DIM};
use crate::gpu::buffer::{read_buffers, read_ranges};
use crate::gpu::launch;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::hypotheses::refine::depth_weights::depth_weights;
use crate::hypotheses::refine::{
    refine_depth, refine_poses, refine_poses_on_device, DeviceRefineProblem, RefineBackend, RefineImages,
    RefineProblem, RefineSurface,
};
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

/// Records the log-partition batch of `jobs` (scale 1: a cell per pixel, the query copied exactly) into `enc`.
/// Job i's logZ(p) are the x of `batch.logz` over `batch.cell_range(i)`. The surface set must live until `enc`
/// is submitted.
fn record_logz_batch(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    outputs: &GpuBuffer<f32>,
    jobs: &[LogzJob],
) -> Result<(GpuBatch, SurfaceSet)> {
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
    let batch = GpuBatch::pooled(ctx, enc, &surfaces, outputs, &items)?;
    record_logz(ctx, enc, &batch)?;
    Ok((batch, surfaces))
}

/// logZ(p) per pixel of every job's crop over its key subset, on the host: one submission, one readback.
fn logz_images(ctx: &GpuContext, outputs: &GpuBuffer<f32>, jobs: &[LogzJob]) -> Result<Vec<Vec<f32>>> {
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let mut enc = launch::encoder(ctx, "refinement log Z images");
    let (batch, _surfaces) = record_logz_batch(ctx, &mut enc, outputs, jobs)?;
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

/// Keys of every visible surface: one batched call when the source has one, else one key-function call per
/// (object, member) over all its items' points. A missing or short answer gives NaN keys (refinement then skips
/// that item).
fn visible_keys(
    inputs: &ImageInputs,
    out: &[Vec<MemberEstimate>],
    visible: &[(usize, usize, Pose, Vec<[f32; 3]>)],
) -> Vec<Vec<f32>> {
    let mut groups: std::collections::BTreeMap<(usize, usize), Vec<usize>> = Default::default();
    for (k, (di, slot, _, _)) in visible.iter().enumerate() {
        groups.entry((inputs.detections[*di].object, out[*di][*slot].member)).or_default().push(k);
    }
    let points: Vec<Vec<[f32; 3]>> =
        groups.values().map(|ks| ks.iter().flat_map(|&k| visible[k].3.iter().copied()).collect()).collect();
    let answers: Vec<Vec<f32>> = match inputs.batch_keys {
        Some(batch) => {
            let jobs: Vec<VisibleKeyJob> = groups
                .keys()
                .zip(&points)
                .map(|(&(object, member), p)| VisibleKeyJob { object, member, points_mm: p })
                .collect();
            batch.keys_many(&jobs)
        }
        None => groups.keys().zip(&points).map(|(&(o, mi), p)| inputs.objects[o].members[mi].key_fn.keys(p)).collect(),
    };
    let mut keys: Vec<Vec<f32>> = vec![Vec::new(); visible.len()];
    for (ks, got) in groups.values().zip(answers.iter().map(Some).chain(std::iter::repeat(None))) {
        let mut at = 0;
        for &k in ks {
            let n = visible[k].3.len() * EMB_DIM;
            keys[k] = got.and_then(|g| g.get(at..at + n)).map_or_else(|| vec![f32::NAN; n], |s| s.to_vec());
            at += n;
        }
    }
    keys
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
                Some(p) => wanted.entry((d.object, d.res_px)).or_default().push((di, slot, p)),
                None => est.refine_note = Some(RefineNote::NoPose),
            }
        }
    }
    let mut visible: Vec<(usize, usize, Pose, Vec<[f32; 3]>)> = Vec::new();
    for ((object, res), items) in wanted {
        let poses: Vec<Pose> = items.iter().map(|i| i.2).collect();
        let ks: Vec<Intrinsics> = items.iter().map(|i| inputs.detections[i.0].k_crop).collect();
        let mesh = inputs.objects[object].model.mesh;
        match renderer.render_depth_batch_per_pose(ctx, mesh, &poses, &ks, res as u32, res as u32) {
            Ok(depths) => {
                for ((di, slot, pose), depth) in items.into_iter().zip(depths) {
                    let v = unproject_visible(&depth, res, &inputs.detections[di].k_crop, &pose);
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
    let keys = visible_keys(inputs, out, &visible);
    let jobs: Vec<LogzJob> = visible
        .iter()
        .map(|(di, slot, _, _)| {
            let d = &inputs.detections[*di];
            let obj = &inputs.objects[d.object];
            let mi = out[*di][*slot].member;
            LogzJob {
                out_off: d.out_offsets[mi],
                res_px: d.res_px,
                k_crop: d.k_crop,
                diameter_mm: obj.model.diameter_mm,
                subset: logz_subset(obj.members[mi].keys, &obj.model, cfg, mi, d.detection_id),
            }
        })
        .collect();
    let surfaces: Vec<RefineSurface> = visible
        .iter()
        .zip(keys)
        .map(|((_, _, _, v), k)| RefineSurface {
            points_mm: v.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect(),
            keys: k,
        })
        .collect();
    let results = if jobs.is_empty() {
        Ok(Vec::new())
    } else {
        match cfg.refine_backend {
            RefineBackend::Gpu => refine_on_device(ctx, inputs, &visible, &jobs, &surfaces, timings, t),
            RefineBackend::Cpu => refine_on_host(ctx, inputs, &visible, &jobs, &surfaces, timings, t),
        }
    };
    let results = match results {
        Ok(r) => r,
        Err(e) => {
            // A failed GPU stage leaves every item unrefined with the error as its note (the hypotheses stand).
            for (di, slot, _, _) in &visible {
                out[*di][*slot].refine_note = Some(RefineNote::Skipped(format!("refinement: {e}")));
            }
            timings.refine_s = t.elapsed().as_secs_f64();
            return Ok(());
        }
    };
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

type Refined = Vec<Result<(Pose, crate::hypotheses::refine::BfgsReport)>>;

/// The GPU objective over the outputs buffer and the log-partition batch's cells, both left on the device.
fn refine_on_device(
    ctx: &GpuContext,
    inputs: &ImageInputs,
    visible: &[(usize, usize, Pose, Vec<[f32; 3]>)],
    jobs: &[LogzJob],
    surfaces: &[RefineSurface],
    timings: &mut Timings,
    t: Instant,
) -> Result<Refined> {
    let mut enc = launch::encoder(ctx, "refinement log Z images");
    let (batch, _surface_set) = record_logz_batch(ctx, &mut enc, inputs.outputs, jobs)?;
    launch::submit(ctx, "refinement log Z images", enc)?;
    let problems: Vec<DeviceRefineProblem> = visible
        .iter()
        .zip(jobs)
        .zip(surfaces)
        .enumerate()
        .map(|(i, (((di, _, pose, _), job), surface))| DeviceRefineProblem {
            res_px: job.res_px,
            // The queries follow the block's res² mask logits.
            q_off: job.out_off + job.res_px * job.res_px,
            logz_off: batch.cell_range(i).start,
            surface,
            k: inputs.detections[*di].k_crop,
            pose: *pose,
        })
        .collect();
    timings.refine_setup_s = t.elapsed().as_secs_f64();
    let tb = Instant::now();
    let r = refine_poses_on_device(ctx, inputs.outputs, &batch.logz, &problems);
    timings.refine_bfgs_s = tb.elapsed().as_secs_f64();
    r
}

/// The f64 objective on the host: the log-partition images and the items' queries are read back (one readback
/// each), since the reference runs on the CPU.
fn refine_on_host(
    ctx: &GpuContext,
    inputs: &ImageInputs,
    visible: &[(usize, usize, Pose, Vec<[f32; 3]>)],
    jobs: &[LogzJob],
    surfaces: &[RefineSurface],
    timings: &mut Timings,
    t: Instant,
) -> Result<Refined> {
    let logz = logz_images(ctx, inputs.outputs, jobs)?;
    let ranges: Vec<(u64, u64)> = jobs
        .iter()
        .map(|j| {
            let px = (j.res_px * j.res_px) as u64;
            ((j.out_off as u64 + px) * 4, px * EMB_DIM as u64 * 4)
        })
        .collect();
    let queries: Vec<Vec<f32>> = read_ranges(ctx, &inputs.outputs.buffer, &ranges, "refinement queries")?
        .iter()
        .map(|b| bytemuck::pod_collect_to_vec(b))
        .collect();
    let problems: Vec<RefineProblem> = visible
        .iter()
        .zip(jobs)
        .zip(surfaces)
        .zip(logz.iter().zip(&queries))
        .map(|((((di, _, pose, _), job), surface), (logz, queries))| RefineProblem {
            images: RefineImages { res_px: job.res_px, queries, logz },
            surface,
            k: inputs.detections[*di].k_crop,
            pose: *pose,
        })
        .collect();
    timings.refine_setup_s = t.elapsed().as_secs_f64();
    let tb = Instant::now();
    let r = refine_poses(ctx, &problems, RefineBackend::Cpu);
    timings.refine_bfgs_s = tb.elapsed().as_secs_f64();
    r
}

/// Depth refinement of every detection given depth: the pixel weights of all items in one dispatch, then one
/// depth batch per detection renders all its members' poses (the refined pose, else the hypothesis).
pub(super) fn depth_refine_all(
    ctx: &GpuContext,
    renderer: &Renderer,
    inputs: &ImageInputs,
    out: &mut [Vec<MemberEstimate>],
    timings: &mut Timings,
) -> Result<()> {
    let t = Instant::now();
    // (detection, slot, base pose) of every item to depth-refine.
    let mut todo: Vec<(usize, usize, Pose)> = Vec::new();
    for (di, det) in inputs.detections.iter().enumerate() {
        for (slot, est) in out[di].iter_mut().enumerate() {
            match (det.depth.is_some(), est.refined.or(est.pose)) {
                (false, _) => est.depth_note = Some(DepthNote::NoDepth),
                (true, None) => est.depth_note = Some(DepthNote::NoPose),
                (true, Some(base)) => todo.push((di, slot, base)),
            }
        }
    }
    let blocks: Vec<(usize, usize)> = todo
        .iter()
        .map(|&(di, slot, _)| {
            let d = &inputs.detections[di];
            (d.out_offsets[out[di][slot].member], d.res_px)
        })
        .collect();
    let weights = match depth_weights(ctx, inputs.outputs, &blocks) {
        Ok(w) => w,
        Err(e) => {
            for &(di, slot, _) in &todo {
                out[di][slot].depth_note = Some(DepthNote::Skipped(format!("depth weights: {e}")));
            }
            timings.depth_refine_s = t.elapsed().as_secs_f64();
            return Ok(());
        }
    };
    let mut at = 0;
    while at < todo.len() {
        let di = todo[at].0;
        let n = todo[at..].iter().take_while(|x| x.0 == di).count();
        let det = &inputs.detections[di];
        let (d, res) = (det.depth.as_ref().expect("todo holds detections with depth"), det.res_px);
        let bases: Vec<Pose> = todo[at..at + n].iter().map(|x| x.2).collect();
        let mesh = inputs.objects[det.object].model.mesh;
        let rendered = renderer.render_depth_batch(ctx, mesh, &bases, &det.k_crop, res as u32, res as u32);
        for (j, &(_, slot, base)) in todo[at..at + n].iter().enumerate() {
            let r = rendered
                .as_ref()
                .map_err(|e| Error::gpu("depth render", e.to_string()))
                .and_then(|r| refine_depth(&base, &det.k_crop, res, d.sensor_mm, d.valid, &r[j], &weights[at + j]));
            let est = &mut out[di][slot];
            match r {
                Ok(Some(p)) => est.depth_refined = Some(p),
                Ok(None) => est.depth_note = Some(DepthNote::NoWeight),
                Err(e) => est.depth_note = Some(DepthNote::Skipped(e.to_string())),
            }
        }
        at += n;
    }
    timings.depth_refine_s = t.elapsed().as_secs_f64();
    Ok(())
}

/// Depth refinement (§4.11) of `pose` for one member's output: renders the pose's depth in the crop and shifts t
/// along the centroid ray by the median depth difference over the most confident pixels (w = ‖q‖·σ(mask logit)
/// · rendered · valid, the weights from the same kernel as the estimator's). None when no pixel has weight.
pub fn refine_depth_rendered(
    ctx: &GpuContext,
    renderer: &Renderer,
    mesh: &GpuMesh,
    net: &NetOutput,
    k_crop: &Intrinsics,
    pose: &Pose,
    depth: &DepthCrop,
) -> Result<Option<Pose>> {
    let res = net.res_px;
    let (data, _) = pack_outputs(std::slice::from_ref(net), |_| "depth refinement net output".into())?;
    let outputs = GpuBuffer::from_slice(ctx, "depth refinement output", &data)?;
    let weights = depth_weights(ctx, &outputs, &[(0, res)])?;
    let rendered =
        renderer.render_depth_batch(ctx, mesh, std::slice::from_ref(pose), k_crop, res as u32, res as u32)?;
    refine_depth(pose, k_crop, res, depth.sensor_mm, depth.valid, &rendered[0], &weights[0])
}
