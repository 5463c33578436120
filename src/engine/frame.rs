//! Per-image estimation ([`Engine::estimate_frame`]): crops → member outputs → hypotheses per object → ensemble
//! statistics, with the key-net adaptor refinement uses and the per-detection RNG ids.

use super::{
    normalised_points, Detection, DetectionDebug, DetectionResult, DetectionSkip, Engine, ImageResult, MemberSource,
    StageTimings,
};
use crate::correspondence::pool::pack_outputs;
use crate::correspondence::{NetOutput, EMB_DIM};
use crate::ensemble::{ensemble_stats, MemberPose};
use crate::geometry::crop::SquareCrop;
use crate::gpu::GpuBuffer;
use crate::gpu::GpuContext;
use crate::hypotheses::{self, KeyFn, MemberModel, ObjectModel};
use crate::io::bop::DepthImage;
use crate::nets;
use crate::nets::simulated::{simulate_net_output, SimulatedConfig};
use crate::render::{RenderItem, RenderOptions};
use crate::{Error, Intrinsics, Pose, Result};
use std::collections::BTreeMap;
use std::time::Instant;

/// Keys of arbitrary points from a member's key net (refinement needs keys of the rendered visible surface).
struct NetKeyFn<'a> {
    ctx: &'a GpuContext,
    ensemble: &'a nets::Networks,
    member: usize,
    object: usize,
    center_mm: [f64; 3],
    radius_mm: f64,
}

impl KeyFn for NetKeyFn<'_> {
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        let pts = normalised_points(points_mm, self.center_mm, self.radius_mm);
        match self.ensemble.member_keys(self.ctx, self.member, self.object, &pts) {
            Ok(v) => v,
            Err(e) => {
                // NaN keys make the refinement objective non-finite: refinement then reports itself skipped.
                log::warn!("key net of member {} failed: {e}", self.member);
                vec![f32::NAN; points_mm.len() * EMB_DIM]
            }
        }
    }
}

/// Keys of visible points for many (object, member) passes: the networks run them as one dispatch sequence.
struct NetBatchKeyFn<'a> {
    ctx: &'a GpuContext,
    ensemble: &'a nets::Networks,
    /// Per surface-set object: (the networks' object index, centre mm, radius mm).
    objects: Vec<(usize, [f64; 3], f64)>,
}

impl hypotheses::BatchKeyFn for NetBatchKeyFn<'_> {
    fn keys_many(&self, jobs: &[hypotheses::VisibleKeyJob]) -> Vec<Vec<f32>> {
        let points: Vec<Vec<f32>> = jobs
            .iter()
            .map(|j| {
                let (_, c, r) = self.objects[j.object];
                normalised_points(j.points_mm, c, r)
            })
            .collect();
        let net_jobs: Vec<nets::KeyJob> = jobs
            .iter()
            .zip(&points)
            .map(|(j, p)| nets::KeyJob { member: j.member, object: self.objects[j.object].0, points: p })
            .collect();
        match self.ensemble.keys_many(self.ctx, &net_jobs) {
            Ok(v) => v,
            Err(e) => {
                // NaN keys make the refinement objective non-finite: refinement then reports itself skipped.
                log::warn!("key nets failed: {e}");
                jobs.iter().map(|j| vec![f32::NAN; j.points_mm.len() * EMB_DIM]).collect()
            }
        }
    }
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

impl Engine<'_> {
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
    /// set; the same id, seed and input give the same poses). Detections that cannot be run (a box with w or h ≤ 0,
    /// unknown object, box outside the image, no true pose for the simulated source) get a result with a `reason`,
    /// never an error;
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
        let counters_before = self.ctx.counters();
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
            if let Some(why) = d.degenerate_box_reason() {
                results[i].reason = Some(DetectionSkip::DegenerateBox(why));
                continue;
            }
            if !self.objects.contains_key(&d.obj_id) {
                results[i].reason = Some(DetectionSkip::UnknownObject { obj_id: d.obj_id });
                continue;
            }
            if matches!(self.source, MemberSource::Simulated(_)) {
                let Some(gt) = d.gt_pose else {
                    results[i].reason = Some(DetectionSkip::NoTruePose);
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
                Err(e) => results[i].reason = Some(DetectionSkip::NoCrop(e.to_string())),
            }
        }
        timings.crop_s = t.elapsed().as_secs_f64();

        // RNG id of each detection, shared by the simulated source and the estimator.
        let det_ids: Vec<u32> = (0..detections.len()).map(|i| hash_u32(&[frame_id, i as u64])).collect();

        // Stage 2: member outputs. WGSL networks leave them on the device (one buffer, member-major); the CPU
        // backend and the simulated source make them on the host, [detection][member] = (queries, mask logits).
        let t = Instant::now();
        let mut outputs: Vec<Vec<(Vec<f32>, Vec<f32>)>> = vec![Vec::new(); detections.len()];
        let mut on_device: Option<nets::ForwardOutput> = None;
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
                    match ensemble.forward_outputs(self.ctx, &crops, *rotation_ensemble)? {
                        nets::MemberOutputs::Device(f) => on_device = Some(f),
                        nets::MemberOutputs::Host(per_member) => {
                            let mut per_member: Vec<std::vec::IntoIter<nets::CropOutput>> =
                                per_member.into_iter().map(|m| m.into_iter()).collect();
                            for &i in &runnable {
                                outputs[i] = per_member
                                    .iter_mut()
                                    .map(|m| m.next().map(|c| (c.query, c.mask_logits)))
                                    .collect::<Option<_>>()
                                    .ok_or_else(|| Error::invalid("network outputs", "fewer crops than asked"))?;
                            }
                        }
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

        // Stage 3: hypotheses for every detection × member of the image in one batch: the outputs uploaded once,
        // the surfaces bound from the engine's set.
        let mut est_cfg = self.config.estimator;
        est_cfg.keep_hypotheses = self.config.keep_debug;
        // The sensor's validity mask (depth > 0), once per image, when depth refinement will use it.
        let depth_valid: Option<Vec<f32>> = depth
            .filter(|_| est_cfg.depth_refine)
            .map(|d| d.depth_mm.iter().map(|&z| if z > 0.0 { 1.0 } else { 0.0 }).collect());
        // Depth crops (sensor depth and its validity, warped like the image) when depth refinement is on.
        let depth_crops: Vec<Option<(Vec<f32>, Vec<f32>)>> = runnable
            .iter()
            .map(|&i| match (depth, &depth_valid) {
                (Some(d), Some(valid)) => {
                    let c = results[i].crop.expect("cropped");
                    Ok(Some((c.resample_f32(&d.depth_mm, w, h, 1)?, c.resample_f32(valid, w, h, 1)?)))
                }
                _ => Ok(None),
            })
            .collect::<Result<_>>()?;
        let object_order: BTreeMap<u32, usize> = self.objects.keys().enumerate().map(|(i, &id)| (id, i)).collect();
        let net_key_fns: Vec<Vec<NetKeyFn>> = self
            .objects
            .iter()
            .map(|(obj_id, obj)| match &self.source {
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
            })
            .collect();
        let image_objects: Vec<hypotheses::ImageObject> = self
            .objects
            .values()
            .zip(&net_key_fns)
            .map(|(obj, key_fns)| hypotheses::ImageObject {
                model: ObjectModel {
                    points_mm: &obj.points_mm,
                    normals: &obj.normals,
                    diameter_mm: obj.diameter_mm,
                    mesh: &obj.mesh,
                },
                members: (0..n_members)
                    .map(|m| MemberModel {
                        keys: &obj.keys[m],
                        key_fn: match &self.source {
                            MemberSource::Networks { .. } => &key_fns[m] as &dyn KeyFn,
                            MemberSource::Simulated(_) => &obj.fourier[m] as &dyn KeyFn,
                        },
                    })
                    .collect(),
            })
            .collect();
        let batch_keys = match &self.source {
            MemberSource::Networks { ensemble, object_index, .. } => Some(NetBatchKeyFn {
                ctx: self.ctx,
                ensemble,
                objects: self.objects.iter().map(|(id, o)| (object_index[id], o.center_mm, o.radius_mm)).collect(),
            }),
            MemberSource::Simulated(_) => None,
        };
        if !runnable.is_empty() {
            let t = Instant::now();
            // The image's outputs on the device and each (runnable detection, member) block's first f32.
            let (device_outputs, offsets): (GpuBuffer<f32>, Vec<usize>) = match on_device.take() {
                Some(f) => {
                    let offsets = (0..runnable.len()).flat_map(|ri| (0..n_members).map(move |m| (ri, m)));
                    let offsets = offsets.map(|(ri, m)| f.block_offset(m, ri)).collect();
                    if self.config.keep_debug {
                        // The debug view shows the outputs: read back for it only.
                        let per_member = f.read(self.ctx)?;
                        for (ri, &i) in runnable.iter().enumerate() {
                            outputs[i] =
                                per_member.iter().map(|m| (m[ri].query.clone(), m[ri].mask_logits.clone())).collect();
                        }
                    }
                    (f.data, offsets)
                }
                None => {
                    let blocks: Vec<NetOutput> = runnable
                        .iter()
                        .flat_map(|&i| {
                            outputs[i].iter().map(|(q, l)| NetOutput { res_px: res, queries: q, mask_logits: l })
                        })
                        .collect();
                    let (data, offsets) = pack_outputs(&blocks, |i| {
                        format!("detection {} member {} output", runnable[i / n_members], i % n_members)
                    })?;
                    (GpuBuffer::from_slice(self.ctx, "image outputs", &data)?, offsets)
                }
            };
            timings.select_s += t.elapsed().as_secs_f64();
            let dets: Vec<hypotheses::ImageDetection> = runnable
                .iter()
                .enumerate()
                .map(|(ri, &i)| hypotheses::ImageDetection {
                    object: object_order[&detections[i].obj_id],
                    detection_id: det_ids[i],
                    k_crop: results[i].crop.expect("cropped").k_crop,
                    res_px: res,
                    out_offsets: offsets[ri * n_members..(ri + 1) * n_members].to_vec(),
                    depth: depth_crops[ri].as_ref().map(|(s, v)| hypotheses::DepthCrop { sensor_mm: s, valid: v }),
                })
                .collect();
            let inputs = hypotheses::ImageInputs {
                surfaces: &self.surfaces,
                objects: &image_objects,
                outputs: &device_outputs,
                detections: &dets,
                batch_keys: batch_keys.as_ref().map(|b| b as &dyn hypotheses::BatchKeyFn),
            };
            let est = hypotheses::estimator::estimate_image(self.ctx, &self.renderer, &inputs, &est_cfg)?;
            timings.add_estimator(&est.timings);
            for (&i, per_member) in runnable.iter().zip(est.items) {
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
                r.reason = Some(DetectionSkip::TooFewMemberPoses { with_pose: poses.len(), members: n_members });
            } else {
                match ensemble_stats(&poses, &obj.symmetries, &self.config.stats) {
                    Ok(s) => r.ensemble = Some(s),
                    Err(e) => r.reason = Some(DetectionSkip::Statistics(e.to_string())),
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
        timings.gpu = self.ctx.counters().since(&counters_before);
        Ok(ImageResult { detections: results, timings })
    }
}
