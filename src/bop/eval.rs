//! The BOP19 evaluation runner (`eval_bop19_pose.py` in one pass; spec: bop.md §4.4–5): takes a BOP dataset folder
//! (scene_camera/gt/gt_info, depth, models_eval or models, targets) and the estimates of a results CSV, and gives an
//! [`EvalReport`]: AR, AR_VSD, AR_MSSD, AR_MSPD for the dataset and per object, the 120 recalls, and every
//! evaluated estimate's errors w.r.t. each GT of its object. VSD renders run on the GPU: per image and object, the
//! estimates and GTs that need one (not settled by the bounding-sphere shortcut) are rendered in one depth batch
//! ([`crate::render::Renderer::render_depth_batch`]), each GT once per image; everything else is CPU f64. MSPD is
//! normalised by the toolkit's per-dataset image width ([`super::toolkit_image_width_px`], from the dataset folder's
//! name and the split type), or by the image's own width for datasets the table does not know.
//!
//! What is skipped, and counted in [`EvalCounts`]: estimates of (image, object) pairs that are not targets, and
//! estimates beyond the `inst_count` best-scoring ones of a target (as the toolkit does). What is an error: a
//! target whose image has no camera or GT, a target object without a model, a missing scene_gt_info.json where
//! the visibility ranking needs it, duplicate targets, results whose times differ within an image.

use super::matching::{match_poses, top_n_by_score, valid_gts, EstimateErrs};
use super::pose_error::{re_deg, te, ErrorModel};
use super::score::{numpy_mean, recall};
use super::vsd::{depth_to_distance_mm, render_distances_mm, vsd_from_distances};
use super::{MSPD_THRESHOLDS_PX, MSSD_THRESHOLDS, VSD_THRESHOLDS};
use crate::gpu::GpuContext;
use crate::io::bop::{BopDataset, Domain, GtInfo};
use crate::io::models::ModelSet;
use crate::io::results_csv::PoseResult;
use crate::render::{GpuMesh, Renderer};
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

mod report;

pub use report::{DomainFilter, EstimateRecord, EvalConfig, EvalCounts, EvalReport, GtErrors, ObjectScores, Recalls};

/// `bop19_average_time_per_image` exactly as eval_bop19_pose.py: walk the results in file order; a negative time
/// stops the walk and gives −1; an image whose times differ by more than 0.001 s is an error; else np.mean of the
/// per-image times in order of first appearance (−1 without results, where NumPy's mean of nothing is NaN).
pub fn average_time_per_image(results: &[PoseResult]) -> Result<f64> {
    let mut times: Vec<f64> = Vec::new();
    let mut seen: BTreeMap<(u32, u32), usize> = BTreeMap::new();
    for (i, r) in results.iter().enumerate() {
        if r.time_s < 0.0 {
            return Ok(-1.0);
        }
        match seen.get(&(r.scene_id, r.im_id)) {
            Some(&j) => {
                if (times[j] - r.time_s).abs() > crate::io::results_csv::TIME_TOLERANCE_S {
                    return Err(Error::invalid(
                        format!("result {i}"),
                        format!(
                            "scene {} image {}: time {} s differs from this image's first time {} s (BOP requires one \
                             time per image)",
                            r.scene_id, r.im_id, r.time_s, times[j]
                        ),
                    ));
                }
            }
            None => {
                seen.insert((r.scene_id, r.im_id), times.len());
                times.push(r.time_s);
            }
        }
    }
    Ok(if times.is_empty() { -1.0 } else { numpy_mean(&times) })
}

/// Estimates of one target whose VSD renders go into one depth batch (with the GTs they need): bounds the
/// distance maps held at once (2.5 MB each at 640×480) on targets with many instances.
const VSD_BATCH_ESTIMATES: usize = 16;

/// Errors and scores of one (image, object) target, kept for the matching passes.
/// Recall lists being filled: VSD `[τ][θ]`, MSSD `[θ]`, MSPD `[θ]`.
type RecallLists = (Vec<[f64; 10]>, [f64; 10], [f64; 10]);

struct TargetEval {
    obj_id: u32,
    valid: Vec<bool>,
    /// The width MSPD is normalised by (640 / width), px.
    mspd_width_px: u32,
    diameter_mm: f64,
    /// (score, errors per GT of this object).
    ests: Vec<(f64, Vec<GtErrors>)>,
}

/// The toolkit's MSPD width for this dataset ([`super::toolkit_image_width_px`]): the dataset is the root folder's
/// name (as BOP lays datasets out: `…/lmo/test/…`), the split type what follows `_` in the split folder's name.
fn dataset_image_width_px(ds: &BopDataset) -> Option<u32> {
    let root = std::fs::canonicalize(&ds.root).unwrap_or_else(|_| ds.root.clone());
    let name = root.file_name()?.to_str()?.to_string();
    let split = ds.split_dir.file_name().and_then(|s| s.to_str()).unwrap_or("");
    super::toolkit_image_width_px(&name, split.split_once('_').map(|(_, t)| t))
}

/// Evaluates `results` on the dataset at `root`. `gpu` is needed when `cfg.compute_vsd`. `progress(done, total)`
/// is called after each evaluated estimate.
pub fn evaluate(
    gpu: Option<(&GpuContext, &Renderer)>,
    root: &Path,
    results: &[PoseResult],
    cfg: &EvalConfig,
    mut progress: impl FnMut(u64, u64),
) -> Result<EvalReport> {
    let gpu = match (cfg.compute_vsd, gpu) {
        (true, None) => return Err(Error::invalid("bop eval", "VSD needs a GPU context and renderer")),
        (true, g) => g,
        (false, _) => None,
    };
    if cfg.vsd.taus.len() != 10 {
        return Err(Error::shape("VSD taus", &[10], &[cfg.vsd.taus.len()]));
    }
    let average_time_per_image_s = average_time_per_image(results)?;
    // The one dataset reader and its checks (duplicate targets, target scenes and images, GT vs GT info, image
    // sizes), with the targets file of the config if given.
    let mut ds = BopDataset::open(root, &cfg.split)?;
    if let Some(p) = &cfg.targets_path {
        ds = ds.with_targets(p)?;
    }
    let targets_path = ds.targets_path.clone();
    let targets = ds
        .targets
        .clone()
        .ok_or_else(|| Error::io(&targets_path, std::io::Error::new(std::io::ErrorKind::NotFound, "file not found")))?;
    let table_width_px = dataset_image_width_px(&ds);

    // Targets by image, in (scene, image) order.
    let mut by_image: BTreeMap<(u32, u32), BTreeMap<u32, u32>> = BTreeMap::new();
    for (i, t) in targets.iter().enumerate() {
        if by_image.entry((t.scene_id, t.im_id)).or_default().insert(t.obj_id, t.inst_count).is_some() {
            return Err(Error::parse(
                &targets_path,
                format!("entry {i}"),
                format!("target scene {} image {} obj {} is listed twice", t.scene_id, t.im_id, t.obj_id),
            ));
        }
    }
    // Results by (scene, image, object), file order.
    let mut by_target: BTreeMap<(u32, u32, u32), Vec<usize>> = BTreeMap::new();
    for (i, r) in results.iter().enumerate() {
        by_target.entry((r.scene_id, r.im_id, r.obj_id)).or_default().push(i);
    }
    let mut counts = EvalCounts { results: results.len(), ..Default::default() };
    for (key, idx) in &by_target {
        match by_image.get(&(key.0, key.1)).and_then(|m| m.get(&key.2)) {
            None => counts.skipped_not_target += idx.len(),
            Some(&n) => counts.skipped_beyond_inst_count += idx.len().saturating_sub(n as usize),
        }
    }
    let total: u64 = by_image
        .iter()
        .flat_map(|(&(s, im), objs)| {
            let by_target = &by_target;
            objs.iter().map(move |(&o, &n)| by_target.get(&(s, im, o)).map_or(0, |v| v.len().min(n as usize)) as u64)
        })
        .sum();

    // Models of the target objects.
    let obj_ids: Vec<u32> = {
        let mut v: Vec<u32> = by_image.values().flat_map(|m| m.keys().copied()).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let models_dir = cfg.models_dir.clone().unwrap_or_else(|| {
        let eval = ds.root.join("models_eval");
        if eval.is_dir() {
            eval
        } else {
            ds.root.join("models")
        }
    });
    let models = ModelSet::load_ids(&models_dir, &obj_ids)?;
    let mut err_models: BTreeMap<u32, ErrorModel> = BTreeMap::new();
    let mut gpu_meshes: BTreeMap<u32, GpuMesh> = BTreeMap::new();
    for m in &models.models {
        let em = ErrorModel::new(&m.mesh, &m.info)
            .map_err(|e| e.context(format!("{} obj {}", models_dir.display(), m.id)))?;
        err_models.insert(m.id, em);
        if let Some((ctx, _)) = gpu {
            gpu_meshes.insert(m.id, GpuMesh::new(ctx, &m.mesh, &format!("obj {}", m.id))?);
        }
    }

    let mut evals: Vec<TargetEval> = Vec::new();
    let mut records: Vec<EstimateRecord> = Vec::new();
    let mut done = 0u64;
    let mut current_scene: Option<crate::io::bop::Scene> = None;
    for (&(scene_id, im_id), objs) in &by_image {
        if current_scene.as_ref().is_none_or(|s| s.scene_id != scene_id) {
            current_scene = Some(ds.scene(scene_id)?);
        }
        let Some(scene) = current_scene.as_ref() else { continue };
        counts.images += 1;
        let cam = *scene.camera(im_id)?;
        let gt_map = scene.gt.as_ref().ok_or_else(|| {
            Error::io(scene.gt_path(), std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"))
        })?;
        let gts = gt_map.get(&im_id).ok_or_else(|| {
            Error::parse(scene.gt_path(), format!("image \"{im_id}\""), "missing (a target names this image)")
        })?;
        let infos: Option<&Vec<GtInfo>> = scene.gt_info.as_ref().and_then(|m| m.get(&im_id));
        let info_name = scene.gt_info_path().display().to_string();
        if let Some(inf) = infos {
            if inf.len() != gts.len() {
                return Err(Error::parse(
                    scene.gt_info_path(),
                    format!("image \"{im_id}\""),
                    format!("has {} GT info entries but scene_gt.json has {} GT", inf.len(), gts.len()),
                ));
            }
        }
        let visib: Option<Vec<f64>> = infos.map(|v| v.iter().map(|i| i.visib_fract).collect());
        let gt_objs: Vec<u32> = gts.iter().map(|g| g.obj_id).collect();
        let mut valid = valid_gts(&gt_objs, visib.as_deref(), objs, &info_name)?;
        if cfg.domain != DomainFilter::All {
            let inf = infos.ok_or_else(|| {
                Error::invalid(&info_name, "missing: the in-/out-of-domain split needs visib_fract and px_count_visib")
            })?;
            let want = if cfg.domain == DomainFilter::InDomain { Domain::In } else { Domain::Out };
            for (v, i) in valid.iter_mut().zip(inf) {
                *v = *v && Domain::of(i) == want;
            }
        }
        // Both paths check the image against the dataset's size (scene_camera, camera.json or the first image).
        let (dist_test, (width, height)) = if gpu.is_some() {
            let d = scene.read_depth_mm(im_id)?;
            (depth_to_distance_mm(&d.depth_mm, d.width_px, &cam.k), d.size_px())
        } else {
            (Vec::new(), scene.image_size_px(im_id)?)
        };
        let mut gt_dist: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
        for (&obj_id, &inst_count) in objs {
            counts.targets += 1;
            let em = err_models.get(&obj_id).ok_or_else(|| {
                Error::invalid(format!("{} obj {obj_id}", models_dir.display()), "no model for a target object")
            })?;
            let idx = by_target.get(&(scene_id, im_id, obj_id)).cloned().unwrap_or_default();
            if idx.is_empty() {
                counts.targets_without_estimates += 1;
            }
            let scores: Vec<f64> = idx.iter().map(|&i| results[i].score).collect();
            let top = top_n_by_score(&scores, inst_count as usize);
            let gt_ids: Vec<usize> = (0..gts.len()).filter(|&g| gts[g].obj_id == obj_id).collect();
            let top_poses: Vec<crate::Pose> = top.iter().map(|&e| results[idx[e]].pose).collect();
            // VSD renders, per group of VSD_BATCH_ESTIMATES estimates: those whose bounding sphere's projection
            // overlaps some GT's, and those GTs (once per image), in one depth batch; every other pair is settled by
            // the shortcut (VSD = 1).
            let overlap = |est: &crate::Pose, g: usize| {
                super::pose_error::overlapping_sphere_projections(0.5 * em.diameter_mm, &est.t_mm, &gts[g].pose.t_mm)
            };
            let mut est_dist: Vec<Option<Vec<f64>>> = vec![None; top.len()];
            let mut ests = Vec::with_capacity(top.len());
            for (j, &est_id) in top.iter().enumerate() {
                if let (Some((ctx, renderer)), 0) = (gpu, j % VSD_BATCH_ESTIMATES) {
                    let group = j..(j + VSD_BATCH_ESTIMATES).min(top.len());
                    let need_est: Vec<usize> =
                        group.filter(|&e| gt_ids.iter().any(|&g| overlap(&top_poses[e], g))).collect();
                    let need_gt: Vec<usize> = gt_ids
                        .iter()
                        .copied()
                        .filter(|&g| !gt_dist.contains_key(&g) && need_est.iter().any(|&e| overlap(&top_poses[e], g)))
                        .collect();
                    if !need_est.is_empty() {
                        let mesh = gpu_meshes.get(&obj_id).ok_or_else(|| Error::invalid("VSD", "no GPU mesh"))?;
                        let poses: Vec<crate::Pose> = need_est
                            .iter()
                            .map(|&e| top_poses[e])
                            .chain(need_gt.iter().map(|&g| gts[g].pose))
                            .collect();
                        let mut maps =
                            render_distances_mm(ctx, renderer, mesh, &poses, &cam.k, width, height)?.into_iter();
                        for &e in &need_est {
                            est_dist[e] = maps.next();
                        }
                        for &g in &need_gt {
                            gt_dist.insert(g, maps.next().unwrap_or_default());
                        }
                    }
                }
                let r = &results[idx[est_id]];
                let est = r.pose;
                let dist_est = est_dist[j].take();
                let mut errors = Vec::with_capacity(gt_ids.len());
                for &g in &gt_ids {
                    let gt = gts[g].pose;
                    let vsd = match gpu {
                        None => None,
                        Some(_) if !overlap(&est, g) => Some(vec![1.0; cfg.vsd.taus.len()]),
                        Some(_) => {
                            let missing = || Error::invalid("VSD", "a render the batch should have made is missing");
                            let de = dist_est.as_deref().ok_or_else(missing)?;
                            let dg = gt_dist.get(&g).map(|v| v.as_slice()).ok_or_else(missing)?;
                            Some(vsd_from_distances(&dist_test, de, dg, em.diameter_mm, &cfg.vsd)?)
                        }
                    };
                    errors.push(GtErrors {
                        gt_id: g,
                        mssd_mm: em.mssd_gated(&est, &gt),
                        mspd_px: em.mspd(&est, &gt, &cam.k),
                        vsd,
                        add_mm: em.add_gated(&est, &gt),
                        adi_mm: em.adi_gated(&est, &gt),
                        re_deg: re_deg(&est, &gt),
                        te_mm: te(&est, &gt),
                    });
                }
                records.push(EstimateRecord {
                    scene_id,
                    im_id,
                    obj_id,
                    est_id,
                    score: r.score,
                    errors: errors.clone(),
                    gt_visib_fracts: gt_ids.iter().map(|&g| (g, visib.as_ref().map(|v| v[g]))).collect(),
                });
                ests.push((r.score, errors));
                counts.evaluated += 1;
                done += 1;
                progress(done, total);
            }
            evals.push(TargetEval {
                obj_id,
                valid: valid.iter().zip(&gt_objs).map(|(&v, &o)| v && o == obj_id).collect(),
                mspd_width_px: table_width_px.unwrap_or(width),
                diameter_mm: em.diameter_mm,
                ests,
            });
        }
    }

    // Targets = valid GTs, per object.
    let mut obj_targets: BTreeMap<u32, usize> = obj_ids.iter().map(|&o| (o, 0)).collect();
    for t in &evals {
        *obj_targets.entry(t.obj_id).or_default() += t.valid.iter().filter(|&&v| v).count();
    }
    counts.valid_gts = obj_targets.values().sum();

    // One matching pass per (error, threshold): true positives overall and per object.
    let tp = |err: &dyn Fn(&TargetEval, &GtErrors) -> f64, th: f64| -> BTreeMap<u32, usize> {
        let mut out: BTreeMap<u32, usize> = BTreeMap::new();
        for t in &evals {
            let ests: Vec<EstimateErrs> = t
                .ests
                .iter()
                .map(|(s, errs)| EstimateErrs {
                    score: *s,
                    errors: errs.iter().map(|g| (g.gt_id, err(t, g))).collect(),
                })
                .collect();
            let m = match_poses(&ests, th, &t.valid);
            *out.entry(t.obj_id).or_default() += m.iter().filter(|x| x.is_some()).count();
        }
        out
    };
    let mut obj_rec: BTreeMap<u32, RecallLists> =
        obj_ids.iter().map(|&o| (o, (vec![[0.0; 10]; 10], [0.0; 10], [0.0; 10]))).collect();
    let mut all: RecallLists = (vec![[0.0; 10]; 10], [0.0; 10], [0.0; 10]);
    let total_recall = |m: &BTreeMap<u32, usize>| recall(m.values().sum(), counts.valid_gts);
    for (j, &th) in MSSD_THRESHOLDS.iter().enumerate() {
        // eval_calc_scores.py: e / diameter, then e < θ.
        let m = tp(&|t, g| g.mssd_mm / t.diameter_mm, th);
        all.1[j] = total_recall(&m);
        for (o, r) in obj_rec.iter_mut() {
            r.1[j] = recall(m.get(o).copied().unwrap_or(0), obj_targets[o]);
        }
    }
    for (j, &th) in MSPD_THRESHOLDS_PX.iter().enumerate() {
        // factor = 640 / width, then factor · e < θ.
        let m = tp(&|t, g| (640.0 / t.mspd_width_px as f64) * g.mspd_px, th);
        all.2[j] = total_recall(&m);
        for (o, r) in obj_rec.iter_mut() {
            r.2[j] = recall(m.get(o).copied().unwrap_or(0), obj_targets[o]);
        }
    }
    if cfg.compute_vsd {
        for ti in 0..cfg.vsd.taus.len().min(10) {
            for (j, &th) in VSD_THRESHOLDS.iter().enumerate() {
                let m = tp(&|_, g| g.vsd.as_ref().map_or(f64::INFINITY, |v| v[ti]), th);
                all.0[ti][j] = total_recall(&m);
                for (o, r) in obj_rec.iter_mut() {
                    r.0[ti][j] = recall(m.get(o).copied().unwrap_or(0), obj_targets[o]);
                }
            }
        }
    }
    let mk = |(v, s, p): RecallLists| Recalls { vsd: if cfg.compute_vsd { Some(v) } else { None }, mssd: s, mspd: p };
    let recalls = mk(all);
    let per_object: Vec<ObjectScores> = obj_rec
        .into_iter()
        .map(|(obj_id, r)| {
            let recalls = mk(r);
            ObjectScores { obj_id, targets: obj_targets[&obj_id], ar: recalls.average(), recalls }
        })
        .collect();
    Ok(EvalReport { ar: recalls.average(), recalls, per_object, estimates: records, counts, average_time_per_image_s })
}
