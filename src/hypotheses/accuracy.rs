//! Accuracy of the estimator on synthetic scenes with the simulated query source, as a function of query noise σ
//! and of the fraction of wrong correspondences: takes a mesh, renders it alone at B random poses into 224² crops,
//! runs [`estimate`] once over all B detections (one member) per (σ, wrong fraction) and gives median rotation and
//! translation errors and success rates. Used by `benches/estimator_accuracy.rs` (the tables) and by a test (the
//! trend at two points).
//!
//! Success: ADD < 10 % of the diameter (mean distance of the model's surface samples under estimate and truth,
//! LINEMOD's ADD-0.1d), and, stricter, rotation < 5° and translation < 10 mm. A detection without a pose counts
//! as failed with infinite error.

use super::estimator::{estimate, DetectionInput, EstimatorConfig, MemberModel, ObjectModel};
use crate::correspondence::NetOutput;
use crate::geometry::rotation::geodesic_angle_rad;
use crate::gpu::GpuContext;
use crate::nets::simulated::{simulate_net_output, FourierKeys, SimulatedConfig};
use crate::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use crate::rng::CounterRng;
use crate::{Intrinsics, Mesh, Pose, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Crop side, px.
pub const CROP_PX: usize = 224;

/// B synthetic detections of one object: random poses (uniform rotation, t ∈ ±30 mm × ±30 mm × 600–800 mm) in a
/// 224² crop with f = 380 px (a 572 px camera cropped at scale ≈ 0.67), renders of model coordinates and masks, and
/// the simulated keys (random Fourier features, amplitude 2.5, frequency scale 0.8).
pub struct SyntheticScene {
    /// The uploaded mesh.
    pub gpu_mesh: GpuMesh,
    /// Surface samples, mm.
    pub points: Vec<[f32; 3]>,
    /// Their normals.
    pub normals: Vec<[f32; 3]>,
    /// The simulated key function.
    pub keys_fn: FourierKeys,
    /// Keys of `points`.
    pub keys: Vec<f32>,
    /// Model diameter, mm.
    pub diameter_mm: f64,
    /// Crop intrinsics.
    pub k_crop: Intrinsics,
    /// True pose per detection.
    pub truths: Vec<Pose>,
    /// Per detection: model coordinates under each pixel and the object mask.
    pub renders: Vec<(Vec<[f32; 3]>, Vec<bool>)>,
}

impl SyntheticScene {
    /// `n_detections` poses from `seed`, `n_samples` surface samples.
    pub fn new(
        ctx: &GpuContext,
        renderer: &Renderer,
        mesh: &Mesh,
        n_detections: usize,
        n_samples: usize,
        seed: u64,
    ) -> Result<Self> {
        let gpu_mesh = GpuMesh::new(ctx, mesh, "synthetic scene")?;
        let k_crop = Intrinsics::new(380.0, 380.0, 111.5, 112.5)?;
        let (points, normals) = mesh.sample_surface(n_samples, seed)?;
        let sphere = mesh.bounding_sphere()?;
        let keys_fn = FourierKeys::new(seed, sphere.center_mm, sphere.radius_mm, 2.5, 0.8)?;
        let keys = keys_fn.keys(&points);
        let mut rng = CounterRng::new(seed, [0x5c3e_0001, 0, 0]);
        let (mut truths, mut renders) = (Vec::new(), Vec::new());
        for _ in 0..n_detections {
            let q = Quaternion::new(rng.next_normal(), rng.next_normal(), rng.next_normal(), rng.next_normal());
            let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix().into_inner();
            let t = Vector3::new(
                rng.next_f64() * 60.0 - 30.0,
                rng.next_f64() * 60.0 - 30.0,
                600.0 + rng.next_f64() * 200.0,
            );
            let pose = Pose::new(r, t);
            let item = RenderItem { mesh: &gpu_mesh, pose, instance_id: 1, albedo: [0.5; 3] };
            let out =
                renderer.render(ctx, &[item], &k_crop, CROP_PX as u32, CROP_PX as u32, &RenderOptions::default())?;
            let mask = out.visible_mask(1);
            renders.push((out.xyz_mm, mask));
            truths.push(pose);
        }
        Ok(SyntheticScene {
            gpu_mesh,
            points,
            normals,
            keys_fn,
            keys,
            diameter_mm: mesh.diameter_mm()?,
            k_crop,
            truths,
            renders,
        })
    }

    /// Rotation error (deg), translation error (mm) and ADD (mm) of `est` against detection `d`.
    pub fn errors(&self, d: usize, est: &Pose) -> (f64, f64, f64) {
        let t = &self.truths[d];
        let add = self
            .points
            .iter()
            .map(|p| {
                let x = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                ((est.r * x + est.t_mm) - (t.r * x + t.t_mm)).norm()
            })
            .sum::<f64>()
            / self.points.len().max(1) as f64;
        (geodesic_angle_rad(&est.r, &t.r).to_degrees(), (est.t_mm - t.t_mm).norm(), add)
    }
}

/// Errors of one (σ, wrong fraction) setting over all detections.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AccuracyRow {
    /// Query noise σ per channel.
    pub sigma: f64,
    /// Fraction of object pixels with a wrong correspondence.
    pub wrong_fraction: f64,
    /// Detections.
    pub detections: usize,
    /// Median rotation error of the best hypothesis, deg.
    pub hyp_rot_deg: f64,
    /// Median translation error of the best hypothesis, mm.
    pub hyp_t_mm: f64,
    /// Median rotation error of the refined pose (the hypothesis where refinement is off or failed), deg.
    pub rot_deg: f64,
    /// Median translation error of the refined pose, mm.
    pub t_mm: f64,
    /// Share of detections with ADD < 0.1 · diameter (refined pose).
    pub success_add: f64,
    /// Share with rotation < 5° and translation < 10 mm (refined pose).
    pub success_5deg_10mm: f64,
    /// Refinement BFGS time per refined item, s.
    pub refine_s_per_item: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Runs the estimator over every detection of `scene` with simulated queries of noise σ and wrong fraction
/// `wrong` (noise seeded by `cfg.seed`).
pub fn accuracy_row(
    ctx: &GpuContext,
    renderer: &Renderer,
    scene: &SyntheticScene,
    sigma: f64,
    wrong: f64,
    cfg: &EstimatorConfig,
) -> Result<AccuracyRow> {
    let sim = SimulatedConfig { sigma, outlier_fraction: wrong, seed: cfg.seed, ..Default::default() };
    let outs: Vec<(Vec<f32>, Vec<f32>)> = scene
        .renders
        .iter()
        .enumerate()
        .map(|(d, (xyz, mask))| simulate_net_output(xyz, mask, &scene.keys_fn, &scene.points, &sim, 0, d as u32))
        .collect::<Result<_>>()?;
    let object = ObjectModel {
        points_mm: &scene.points,
        normals: &scene.normals,
        diameter_mm: scene.diameter_mm,
        mesh: &scene.gpu_mesh,
    };
    let members = [MemberModel { keys: &scene.keys, key_fn: &scene.keys_fn }];
    let dets: Vec<DetectionInput> = outs
        .iter()
        .enumerate()
        .map(|(d, (q, l))| DetectionInput {
            detection_id: d as u32,
            k_crop: scene.k_crop,
            outputs: vec![NetOutput { res_px: CROP_PX, queries: q, mask_logits: l }],
        })
        .collect();
    let est = estimate(ctx, renderer, &object, &members, &dets, cfg)?;
    let inf = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let (mut hyp, mut fin, mut refined) = (Vec::new(), Vec::new(), 0usize);
    for (d, items) in est.items.iter().enumerate() {
        let e = &items[0];
        hyp.push(e.pose.map_or(inf, |p| scene.errors(d, &p)));
        refined += e.refined.is_some() as usize;
        fin.push(e.refined.or(e.pose).map_or(inf, |p| scene.errors(d, &p)));
    }
    let n = fin.len().max(1) as f64;
    Ok(AccuracyRow {
        sigma,
        wrong_fraction: wrong,
        detections: fin.len(),
        hyp_rot_deg: median(hyp.iter().map(|e| e.0).collect()),
        hyp_t_mm: median(hyp.iter().map(|e| e.1).collect()),
        rot_deg: median(fin.iter().map(|e| e.0).collect()),
        t_mm: median(fin.iter().map(|e| e.1).collect()),
        success_add: fin.iter().filter(|e| e.2 < 0.1 * scene.diameter_mm).count() as f64 / n,
        success_5deg_10mm: fin.iter().filter(|e| e.0 < 5.0 && e.1 < 10.0).count() as f64 / n,
        refine_s_per_item: est.timings.refine_bfgs_s / refined.max(1) as f64,
    })
}

/// A Markdown table of `rows`.
pub fn format_table(rows: &[AccuracyRow]) -> String {
    let mut s = String::from(
        "| σ | wrong | hyp. rot ° | hyp. t mm | refined rot ° | refined t mm | ADD<0.1d | <5° & <10 mm |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {:.2} | {:.1} | {:.2} | {:.1} | {:.2} | {:.2} |\n",
            r.sigma, r.wrong_fraction, r.hyp_rot_deg, r.hyp_t_mm, r.rot_deg, r.t_mm, r.success_add, r.success_5deg_10mm
        ));
    }
    s
}
