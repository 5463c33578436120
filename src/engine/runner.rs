//! The dataset runner: streams a BOP split through an [`Engine`], image by image, and writes what other tools read
//! — one BOP19 CSV per member and one for the ensemble mean, and a JSON-lines file with every detection's member
//! poses, mean and standard deviations. Resumable: each finished image is appended (and flushed) to
//! `OUT/images.jsonl`; a rerun with the same configuration (dataset and detection paths compared canonicalised)
//! skips the images already there, and a different configuration in the same folder is refused. On resume every
//! line is checked: an image twice, an image that is not the run's, or a line whose detections are not what this
//! run gives that image is an error naming the line. One run per folder at a time ([`lock`]).
//!
//! A run can be one shard of many ([`Shard`], [`run_dataset_shard`]): every N-th image of the run's order into
//! its own folder, which `merge` ([`merge_runs`]) joins into the folder the whole run would have written.

use super::{frame_id, Detection, Engine, ImageResult, StageTimings};
use crate::ensemble::Representation;
use crate::io::bop::BopDataset;
use crate::io::detections::read_detections;
use crate::{Error, Pose, Result};
use serde_json::{json, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};

mod lines;
pub mod lock;
mod merge;
mod shard;

pub use merge::{finished_run, merge_runs, FinishedRun, MergeSummary, MergedShard};
pub use shard::{Shard, ENV_COUNT, ENV_INDEX, MAX_SHARDS, SHARD_FILE};

/// Where the detections come from.
#[derive(Clone, Debug, PartialEq)]
pub enum DetectionSource {
    /// One detection per GT instance the targets ask for, boxed by its visible box (`bbox_visib`), score 1.
    GtCrops,
    /// A BOP default-detections file (JSON or gzip); each is matched to the GT instance of its object with the
    /// highest box IoU (needed by the simulated source, and recorded for the reports).
    File(PathBuf),
}

/// What to run.
#[derive(Clone, Debug)]
pub struct RunConfig {
    /// Dataset root.
    pub dataset: PathBuf,
    /// Split folder name ("test").
    pub split: String,
    /// Detections.
    pub detections: DetectionSource,
    /// Output folder.
    pub out: PathBuf,
    /// Stop after this many images (all when None).
    pub max_images: Option<usize>,
    /// Pass the depth image to the engine when the dataset has one (its depth refinement runs when
    /// `EstimatorConfig::depth_refine` is on).
    pub use_depth: bool,
    /// A description of the engine's settings; a rerun in the same folder must match it.
    pub fingerprint: Value,
}

/// What a run wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    /// Images in the run (after `max_images`).
    pub images: usize,
    /// Images taken over from an earlier, interrupted run.
    pub images_resumed: usize,
    /// Detections run (all images).
    pub detections: usize,
    /// Detections with an ensemble mean.
    pub detections_with_mean: usize,
    /// One CSV per member.
    pub member_csvs: Vec<PathBuf>,
    /// The ensemble-mean CSV.
    pub ensemble_csv: PathBuf,
    /// Per-detection results (JSON lines, one image per line).
    pub images_jsonl: PathBuf,
    /// Summed stage timings of the images run now (not the resumed ones).
    pub timings: StageTimings,
    /// Images run now.
    pub images_run_now: usize,
    /// Which shard of the run this folder holds (0/1: the whole run).
    pub shard: Shard,
}

fn pose_json(p: &Pose) -> Value {
    json!({ "R": p.r_row_major(), "t": [p.t_mm.x, p.t_mm.y, p.t_mm.z] })
}

/// A `{"R": [9], "t": [3]}` pose of the JSON lines; errors name `path` and `field`.
pub fn pose_from_json(v: &Value, path: &Path, field: &str) -> Result<Pose> {
    let nums = |k: &str, n: usize| -> Result<Vec<f64>> {
        let a =
            v.get(k).and_then(Value::as_array).ok_or_else(|| Error::parse(path, format!("{field}.{k}"), "missing"))?;
        let x: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
        if x.len() != n {
            return Err(Error::parse(path, format!("{field}.{k}"), format!("expected {n} numbers")));
        }
        Ok(x)
    };
    Pose::from_bop(&nums("R", 9)?, &nums("t", 3)?).map_err(|e| Error::parse(path, field, e.to_string()))
}

/// One image's result as a JSON line (what the CSVs and reports are made from).
pub fn image_json(scene_id: u32, im_id: u32, r: &ImageResult, gt_ids: &[Option<usize>], members: usize) -> Value {
    let dets: Vec<Value> = r
        .detections
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let gt_id = gt_ids.get(i).copied().flatten();
            let members_v: Vec<Value> = d
                .members
                .iter()
                .map(|e| {
                    let fin = d.member_poses.iter().find(|(m, _)| *m == e.member).map(|(_, p)| p.pose);
                    json!({
                        "member": e.member,
                        "pose": fin.as_ref().map(pose_json),
                        "score": if e.score.is_finite() { json!(e.score) } else { Value::Null },
                        "refined": e.refined.is_some(),
                        "depth_refined": e.depth_refined.is_some(),
                        "counts": e.counts,
                        "reason": e.reason,
                        "refine_note": e.refine_note,
                    })
                })
                .collect();
            let ens = d.ensemble.as_ref().map(|s| {
                let mut std = serde_json::Map::new();
                let mut mean = serde_json::Map::new();
                for rep in Representation::ALL {
                    std.insert(rep.name().into(), json!(s.std.get(rep)));
                    mean.insert(rep.name().into(), json!(s.mean.get(rep)));
                }
                json!({
                    "mean_pose": pose_json(&s.mean_pose),
                    "reference_member": s.aligned.reference,
                    "mean": mean,
                    "std": std,
                })
            });
            json!({
                "obj_id": d.detection.obj_id,
                "bbox": d.detection.bbox_xywh_px,
                "det_score": d.detection.score,
                "gt_id": gt_id,
                "score": if d.score().is_finite() { json!(d.score()) } else { Value::Null },
                "members": members_v,
                "ensemble": ens,
                "reason": d.reason,
            })
        })
        .collect();
    json!({
        "scene_id": scene_id,
        "im_id": im_id,
        "members": members,
        "time_s": r.timings.total_s,
        "timings": r.timings,
        "detections": dets,
    })
}

fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let (ax2, ay2, bx2, by2) = (a[0] + a[2], a[1] + a[3], b[0] + b[2], b[1] + b[3]);
    let iw = (ax2.min(bx2) - a[0].max(b[0])).max(0.0);
    let ih = (ay2.min(by2) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = a[2] * a[3] + b[2] * b[3] - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// The images of the run: those the targets name (or every image), sorted.
pub fn run_images(ds: &BopDataset) -> Result<Vec<(u32, u32)>> {
    let mut set = BTreeSet::new();
    match &ds.targets {
        Some(t) => set.extend(t.iter().map(|t| (t.scene_id, t.im_id))),
        None => {
            for &s in &ds.scene_ids {
                set.extend(ds.scene(s)?.image_ids().into_iter().map(|i| (s, i)));
            }
        }
    }
    Ok(set.into_iter().collect())
}

/// One image's detections with their GT instance ids (when matched). GT crops include instances whose
/// `bbox_visib` has a width or height ≤ 0 (not visible): [`Engine::estimate_frame`] gives those a reason instead
/// of dropping them silently.
pub fn image_detections(
    ds: &BopDataset,
    scene: &crate::io::bop::Scene,
    im_id: u32,
    source: &DetectionSource,
    file_dets: &BTreeMap<(u32, u32), Vec<crate::io::detections::Detection>>,
) -> Result<(Vec<Detection>, Vec<Option<usize>>)> {
    let gt_info = scene.gt_with_info(im_id)?;
    let mut dets = Vec::new();
    let mut ids = Vec::new();
    match source {
        DetectionSource::GtCrops => {
            let Some((gt, info)) = gt_info else {
                return Err(Error::invalid(
                    format!("scene {} image {im_id}", scene.scene_id),
                    format!(
                        "--gt-crops needs this image in {} and {}",
                        scene.gt_path().display(),
                        scene.gt_info_path().display()
                    ),
                ));
            };
            let wanted: BTreeSet<u32> = ds.targets_for_image(scene.scene_id, im_id).iter().map(|t| t.obj_id).collect();
            for (gt_id, (g, i)) in gt.iter().zip(info).enumerate() {
                if !(wanted.is_empty() || wanted.contains(&g.obj_id)) {
                    continue;
                }
                let b = i.bbox_visib.map(|x| x as f64);
                dets.push(Detection { obj_id: g.obj_id, bbox_xywh_px: b, score: 1.0, gt_pose: Some(g.pose) });
                ids.push(Some(gt_id));
            }
        }
        DetectionSource::File(_) => {
            for d in file_dets.get(&(scene.scene_id, im_id)).into_iter().flatten() {
                let mut best: Option<(usize, f64)> = None;
                if let Some((gt, info)) = gt_info {
                    for (gt_id, (g, i)) in gt.iter().zip(info).enumerate() {
                        if g.obj_id != d.obj_id {
                            continue;
                        }
                        let o = iou(d.bbox_px, i.bbox_visib.map(|x| x as f64))
                            .max(iou(d.bbox_px, i.bbox_obj.map(|x| x as f64)));
                        if o > 0.0 && best.is_none_or(|b| o > b.1) {
                            best = Some((gt_id, o));
                        }
                    }
                }
                let gt_pose = best.and_then(|(g, _)| gt_info.and_then(|(l, _)| l.get(g)).map(|e| e.pose));
                dets.push(Detection { obj_id: d.obj_id, bbox_xywh_px: d.bbox_px, score: d.score, gt_pose });
                ids.push(best.map(|b| b.0));
            }
        }
    }
    Ok((dets, ids))
}

/// The detections file of `source` grouped by (scene, image); empty for GT crops.
pub fn detections_by_image(
    source: &DetectionSource,
) -> Result<BTreeMap<(u32, u32), Vec<crate::io::detections::Detection>>> {
    let mut m: BTreeMap<(u32, u32), Vec<_>> = BTreeMap::new();
    if let DetectionSource::File(p) = source {
        for d in read_detections(p)? {
            m.entry((d.scene_id, d.im_id)).or_default().push(d);
        }
    }
    Ok(m)
}

/// `path` made absolute and free of `..` and links when it exists (so that `./ds` and `/abs/ds` are one
/// configuration), else as given.
fn canonical(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

/// The configuration a rerun in the same folder must match (paths canonical); a shard's adds `shard`, which is
/// all that the shards of one run differ in (the merge drops it: the whole run's run.json).
fn run_fingerprint(cfg: &RunConfig, shard: Shard) -> Value {
    let det = match &cfg.detections {
        DetectionSource::GtCrops => DetectionSource::GtCrops,
        DetectionSource::File(p) => DetectionSource::File(canonical(p)),
    };
    let mut v = json!({
        "dataset": canonical(&cfg.dataset), "split": cfg.split, "detections": format!("{det:?}"),
        "use_depth": cfg.use_depth, "engine": cfg.fingerprint,
    });
    if !shard.is_whole() {
        v["shard"] = json!(shard);
    }
    v
}

/// Checks the lines of an earlier run against this run: no image twice, every image one of the run's (`all`,
/// before `max_images`; a shard's images for a shard), and each line's detections (count and objects, in order)
/// what this run gives the image.
fn check_resumed(
    path: &Path,
    lines: &[lines::ImageLine],
    all: &BTreeSet<(u32, u32)>,
    shard: Shard,
    expected: &mut dyn FnMut(u32, u32) -> Result<Vec<u32>>,
) -> Result<()> {
    let mut first: BTreeMap<(u32, u32), usize> = BTreeMap::new();
    for l in lines {
        let key = (l.scene_id, l.im_id);
        let at = |msg: String| Error::parse(path, format!("line {}", l.line_no), msg);
        if let Some(j) = first.insert(key, l.line_no) {
            return Err(at(format!(
                "scene {} image {} is also on line {j}: a run writes each image once",
                key.0, key.1
            )));
        }
        if !all.contains(&key) {
            let of = if shard.is_whole() { String::new() } else { format!(" shard {shard}") };
            return Err(at(format!(
                "scene {} image {} is not an image of this run{of} (the targets, or the split's images)",
                key.0, key.1
            )));
        }
        let want = expected(key.0, key.1)?;
        let got: Vec<u32> = l.dets.iter().map(|d| d.obj_id).collect();
        if got != want {
            return Err(at(format!(
                "scene {} image {} has {} detections (objects {got:?}) but this run gives it {} (objects {want:?}): \
                 delete the line (or the folder) to rerun the image",
                key.0,
                key.1,
                got.len(),
                want.len()
            )));
        }
    }
    Ok(())
}

/// Runs the engine over the dataset. `progress(images_done, images_total, detections_done)` after each image.
/// Holds the folder's lock ([`lock`]) while it runs.
pub fn run_dataset(engine: &Engine, cfg: &RunConfig, progress: impl FnMut(usize, usize, usize)) -> Result<RunSummary> {
    run_dataset_shard(engine, cfg, Shard::WHOLE, progress)
}

/// [`run_dataset`] over one shard of the run: the images at positions `shard.index() + k·shard.count()` of
/// [`run_images`] (after `max_images`). A shard's folder also gets `shard.json` (see [`SHARD_FILE`]); its run.json
/// names the shard, so a folder never mixes shards, and a resumed shard's lines must be that shard's images.
pub fn run_dataset_shard(
    engine: &Engine,
    cfg: &RunConfig,
    shard: Shard,
    mut progress: impl FnMut(usize, usize, usize),
) -> Result<RunSummary> {
    let ds = BopDataset::open(&cfg.dataset, &cfg.split)?;
    let objs = engine.object_ids();
    ds.check_target_models(|o| objs.contains(&o), &format!("the engine's objects {objs:?}"))?;
    let all_images = run_images(&ds)?;
    let all: BTreeSet<(u32, u32)> = shard.select(&all_images).into_iter().collect();
    let mut run_order = all_images;
    if let Some(n) = cfg.max_images {
        run_order.truncate(n);
    }
    let images = shard.select(&run_order);
    std::fs::create_dir_all(&cfg.out).map_err(|e| Error::io(&cfg.out, e))?;
    let _lock = lock::take(&cfg.out)?;
    let run_json = cfg.out.join("run.json");
    let jsonl = cfg.out.join("images.jsonl");
    let fingerprint = run_fingerprint(cfg, shard);
    if run_json.is_file() {
        let old: Value =
            serde_json::from_str(&std::fs::read_to_string(&run_json).map_err(|e| Error::io(&run_json, e))?)
                .map_err(|e| Error::parse(&run_json, "json", e.to_string()))?;
        if let Some((field, was, now)) = shard::first_difference(&old, &fingerprint) {
            return Err(Error::invalid(
                run_json.display().to_string(),
                format!(
                    "this folder holds a run with a different configuration ({field}: {was} there, {now} now): pass \
                     another --out, or delete it to restart"
                ),
            ));
        }
    } else {
        let _ = std::fs::remove_file(&jsonl);
        std::fs::write(&run_json, fingerprint.to_string()).map_err(|e| Error::io(&run_json, e))?;
    }
    let members = engine.members();
    if !shard.is_whole() {
        shard::ShardFile { images: run_order.clone(), members, shard }.write(&cfg.out)?;
    }
    let file_dets = detections_by_image(&cfg.detections)?;
    let mut scenes: BTreeMap<u32, crate::io::bop::Scene> = BTreeMap::new();
    let mut done = lines::read_lines(&jsonl, members)?;
    check_resumed(&jsonl, &done, &all, shard, &mut |scene_id, im_id| {
        if let std::collections::btree_map::Entry::Vacant(e) = scenes.entry(scene_id) {
            e.insert(ds.scene(scene_id)?);
        }
        let scene = &scenes[&scene_id];
        Ok(image_detections(&ds, scene, im_id, &cfg.detections, &file_dets)?.0.iter().map(|d| d.obj_id).collect())
    })?;
    // Rewrite the finished lines (drops a truncated tail), then append.
    {
        let mut f = std::fs::File::create(&jsonl).map_err(|e| Error::io(&jsonl, e))?;
        for (i, l) in done.iter_mut().enumerate() {
            writeln!(f, "{}", l.value).map_err(|e| Error::io(&jsonl, e))?;
            l.line_no = i + 1;
        }
    }
    let done_keys: BTreeSet<(u32, u32)> = done.iter().map(|l| (l.scene_id, l.im_id)).collect();
    let wanted: BTreeSet<(u32, u32)> = images.iter().copied().collect();
    let images_resumed = images.iter().filter(|k| done_keys.contains(k)).count();
    let mut out = std::fs::OpenOptions::new().append(true).open(&jsonl).map_err(|e| Error::io(&jsonl, e))?;
    let mut timings = StageTimings::default();
    let mut n_done = images_resumed;
    let mut dets_done: usize =
        done.iter().filter(|l| wanted.contains(&(l.scene_id, l.im_id))).map(|l| l.dets.len()).sum();
    progress(n_done, images.len(), dets_done);
    let mut run_now = 0;
    for &(scene_id, im_id) in &images {
        if done_keys.contains(&(scene_id, im_id)) {
            continue;
        }
        if let std::collections::btree_map::Entry::Vacant(e) = scenes.entry(scene_id) {
            e.insert(ds.scene(scene_id)?);
        }
        let scene = &scenes[&scene_id];
        let cam = scene.camera(im_id)?;
        let rgb = scene.read_rgb(im_id)?;
        let depth = if cfg.use_depth && crate::io::bop::depth_path(&scene.dir, im_id).is_file() {
            Some(scene.read_depth_mm(im_id)?)
        } else {
            None
        };
        let (dets, gt_ids) = image_detections(&ds, scene, im_id, &cfg.detections, &file_dets)?;
        let r = engine.estimate_frame(frame_id(scene_id, im_id), &rgb, &cam.k, &dets, depth.as_ref())?;
        timings.accumulate(&r.timings);
        let line = image_json(scene_id, im_id, &r, &gt_ids, members);
        writeln!(out, "{line}").map_err(|e| Error::io(&jsonl, e))?;
        out.flush().map_err(|e| Error::io(&jsonl, e))?;
        done.push(lines::parse_line(&jsonl, done.len() + 1, line, members)?);
        n_done += 1;
        run_now += 1;
        dets_done += dets.len();
        progress(n_done, images.len(), dets_done);
    }
    let done: Vec<&lines::ImageLine> = done.iter().filter(|l| wanted.contains(&(l.scene_id, l.im_id))).collect();
    let (member_csvs, ensemble_csv, n_dets, n_mean) = lines::write_csvs(&cfg.out, &done, members)?;
    Ok(RunSummary {
        images: images.len(),
        images_resumed,
        detections: n_dets,
        detections_with_mean: n_mean,
        member_csvs,
        ensemble_csv,
        images_jsonl: jsonl,
        timings,
        images_run_now: run_now,
        shard,
    })
}
