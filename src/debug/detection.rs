//! The debug view of one engine detection: crop, mask probability (members' mean), first member's query
//! embedding as colour, every member's pose as a silhouette outline on the crop, a heat map of the first
//! member's hypothesis scores (each hypothesis splatted at its projected object centre), the per-component
//! standard deviations, and the caller's reliability curves.

use super::{heatmap, overlay_masks, pca_rgb, Curve, DebugImage, DebugView};
use crate::engine::{DetectionResult, Engine};
use crate::ensemble::Representation;
use crate::geometry::rotation::geodesic_angle_rad;
use crate::render::RenderItem;
use crate::{Error, Result};

/// Distinct outline colours for the members (cycled).
const MEMBER_COLOURS: [[u8; 3]; 10] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
    [250, 190, 190],
];

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The hypothesis-score heat map: every scored hypothesis of `hyps` splatted (3×3) at its projected centre,
/// keeping the best score per pixel; pixels no hypothesis reached are NaN (drawn black).
pub fn hypothesis_heatmap(
    hyps: &[(crate::Pose, f64)],
    k_crop: &crate::Intrinsics,
    res_px: usize,
) -> (Vec<f32>, f32, f32) {
    let mut img = vec![f32::NAN; res_px * res_px];
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for (p, s) in hyps {
        let Some(uv) = k_crop.project(&p.t_mm) else { continue };
        let s = *s as f32;
        lo = lo.min(s);
        hi = hi.max(s);
        let (u, v) = (uv.x.round() as i64, uv.y.round() as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (x, y) = (u + dx, v + dy);
                if x >= 0 && y >= 0 && (x as usize) < res_px && (y as usize) < res_px {
                    let c = &mut img[y as usize * res_px + x as usize];
                    if c.is_nan() || *c < s {
                        *c = s;
                    }
                }
            }
        }
    }
    (img, lo, hi)
}

/// Builds the [`DebugView`] of `det` (which must carry debug data: [`crate::EngineConfig::keep_debug`]).
pub fn detection_view(
    engine: &Engine,
    title: String,
    det: &DetectionResult,
    reliability: Vec<Curve>,
    reliability_note: &str,
) -> Result<DebugView> {
    let dbg = det.debug.as_ref().ok_or_else(|| Error::invalid("debug view", "the result carries no debug data"))?;
    let crop = det.crop.ok_or_else(|| Error::invalid("debug view", "the detection has no crop"))?;
    let res = dbg.res_px;
    let n = res * res;
    let rgb = DebugImage::from_rgb(res as u32, res as u32, &dbg.crop_rgb)?;
    let mut panels = vec![("crop".to_string(), rgb.clone())];
    if !dbg.mask_logits.is_empty() {
        let mut prob = vec![0f32; n];
        for l in &dbg.mask_logits {
            for (p, &x) in prob.iter_mut().zip(l) {
                *p += sigmoid(x) / dbg.mask_logits.len() as f32;
            }
        }
        let valid: Vec<bool> = prob.iter().map(|&p| p > 0.5).collect();
        panels.push(("mask probability (members' mean)".into(), heatmap(&prob, res as u32, res as u32, 0.0, 1.0)?));
        panels.push((
            "query, first 3 PCs (member 0)".into(),
            pca_rgb(&dbg.queries[0], res as u32, res as u32, crate::correspondence::EMB_DIM, Some(&valid))?,
        ));
    }
    if let Some(mesh) = engine.gpu_mesh(det.detection.obj_id) {
        let items: Vec<RenderItem> = det
            .member_poses
            .iter()
            .map(|(_, m)| RenderItem { mesh, pose: m.pose, instance_id: 1, albedo: [0.5; 3] })
            .collect();
        let mut masks = Vec::new();
        for (it, (mi, _)) in items.iter().zip(&det.member_poses) {
            if let Ok(s) = engine.renderer().silhouettes(
                engine.context(),
                std::slice::from_ref(it),
                &crop.k_crop,
                res as u32,
                res as u32,
            ) {
                masks.push((s.into_iter().next().unwrap_or_default(), MEMBER_COLOURS[mi % MEMBER_COLOURS.len()]));
            }
        }
        if let Some(gt) = det.detection.gt_pose {
            let it = RenderItem { mesh, pose: gt, instance_id: 1, albedo: [0.5; 3] };
            if let Ok(s) = engine.renderer().silhouettes(engine.context(), &[it], &crop.k_crop, res as u32, res as u32)
            {
                masks.push((s.into_iter().next().unwrap_or_default(), [255, 255, 255]));
            }
        }
        panels.push(("member poses (white: GT)".into(), overlay_masks(&rgb, &masks)?));
    }
    if let Some(h) = dbg.hypotheses.first() {
        let (img, lo, hi) = hypothesis_heatmap(h, &crop.k_crop, res);
        panels.push((
            format!("hypothesis scores, member 0 ({} scored, {lo:.2}…{hi:.2})", h.len()),
            heatmap(&img, res as u32, res as u32, lo, hi)?,
        ));
    }
    let mut std_table = Vec::new();
    let mut notes = Vec::new();
    if let Some(s) = &det.ensemble {
        for rep in Representation::ALL {
            let unit = match rep {
                Representation::Translation => " mm",
                Representation::EulerXyz | Representation::Rotvec => " rad",
                _ => "",
            };
            let comps =
                rep.component_names().iter().zip(s.std.get(rep)).map(|(c, &v)| (format!("{c}{unit}"), v)).collect();
            std_table.push((rep.name().to_string(), comps));
        }
        let t = s.mean_pose.t_mm;
        notes.push(format!("ensemble mean t = ({:.1}, {:.1}, {:.1}) mm", t.x, t.y, t.z));
        if let Some(gt) = det.detection.gt_pose {
            let aligned = s.target_components(&gt).map(|(p, _)| p).unwrap_or(gt);
            notes.push(format!(
                "vs GT: {:.2}° rotation, {:.1} mm translation",
                geodesic_angle_rad(&s.mean_pose.r, &aligned.r).to_degrees(),
                (s.mean_pose.t_mm - aligned.t_mm).norm()
            ));
        }
    }
    notes.push(format!(
        "{} of {} members gave a pose; scores {}",
        det.member_poses.len(),
        det.members.len(),
        det.member_poses.iter().map(|(_, m)| format!("{:.2}", m.score)).collect::<Vec<_>>().join(" ")
    ));
    if let Some(r) = &det.reason {
        notes.push(format!("note: {r}"));
    }
    notes.push(reliability_note.to_string());
    Ok(DebugView {
        title,
        subtitle: format!("{} ensemble, {} members", engine.source().label(), engine.members()),
        panels,
        std_table,
        reliability,
        notes,
    })
}
