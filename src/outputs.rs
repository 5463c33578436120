//! The estimator on network outputs made elsewhere (a SurfEmb member in PyTorch, `.npy` files): takes, per member,
//! one crop's query image (res×res×12) and mask logits (res×res) and the member's keys of given surface points
//! (m×12), plus the points and normals, K_crop and the object (its diameter; its mesh for refinement; its
//! symmetries for the statistics); gives per member the best hypothesis with its score and counts, the refined
//! pose, and the ensemble statistics over the members — what the engine does after its own networks, through the
//! same [`hypotheses::estimate_with_depth`] and [`ensemble_stats`]. The Python binding's `estimate_from_outputs`
//! and the CLI call [`estimate_outputs`]; [`detection_statistics`] is the engine's last stage on member estimates.

use crate::correspondence::pool::validate_output;
use crate::correspondence::{NetOutput, EMB_DIM};
use crate::engine::{limits, DetectionSkip};
use crate::ensemble::{ensemble_stats, EnsembleStats, MemberPose, StatsConfig};
use crate::geometry::rotation::nearest_rotation;
use crate::geometry::Symmetries;
use crate::gpu::GpuContext;
use crate::hypotheses::estimator::Timings;
use crate::hypotheses::{self, DepthCrop, DetectionInput, EstimatorConfig, KeyFn, MemberEstimate, MemberModel};
use crate::io::models::load_mesh;
use crate::io::models_info::read_models_info;
use crate::render::{GpuMesh, Renderer};
use crate::{Error, Intrinsics, Mesh, Pose, Result};
use std::path::Path;

/// The object the outputs show: surface samples with normals, diameter, symmetries and (for refinement) the mesh.
#[derive(Clone, Debug)]
pub struct OutputsObject {
    /// The m surface points the keys belong to (model frame, mm).
    pub points_mm: Vec<[f32; 3]>,
    /// Their unit normals (the scoring's facing test).
    pub normals: Vec<[f32; 3]>,
    /// Diameter, mm: hypothesis pruning, refinement steps and every threshold scale with it.
    pub diameter_mm: f64,
    /// Declared symmetries, for aligning the members (none: no symmetry).
    pub symmetries: Symmetries,
    /// The mesh: refinement and depth refinement render the visible surface with it; without one they cannot run.
    pub mesh: Option<Mesh>,
}

impl OutputsObject {
    /// From files: `mesh` a .ply/.obj model, `models_info` a models_info.json with the object's id (diameter and
    /// symmetries). The diameter is `diameter_mm` if given, else the models_info entry's, else the mesh's (BOP's
    /// definition: the largest vertex distance); one of the three is needed.
    pub fn load(
        points_mm: Vec<[f32; 3]>,
        normals: Vec<[f32; 3]>,
        mesh: Option<&Path>,
        models_info: Option<(&Path, u32)>,
        diameter_mm: Option<f64>,
    ) -> Result<Self> {
        let mesh = mesh.map(load_mesh).transpose()?;
        let info = match models_info {
            Some((path, obj_id)) => Some(
                read_models_info(path)?
                    .remove(&obj_id)
                    .ok_or_else(|| Error::parse(path, format!("obj {obj_id}"), "object id not listed"))?,
            ),
            None => None,
        };
        let diameter_mm = match (diameter_mm, &info, &mesh) {
            (Some(d), _, _) => d,
            (None, Some(i), _) => i.diameter_mm,
            (None, None, Some(m)) => m.diameter_mm()?,
            (None, None, None) => {
                return Err(Error::invalid("object", "no diameter: give the diameter, a models_info entry or a mesh"))
            }
        };
        let symmetries = info.map(|i| i.symmetries).unwrap_or_default();
        let object = OutputsObject { points_mm, normals, diameter_mm, symmetries, mesh };
        object.validate()?;
        Ok(object)
    }

    /// Checks sizes and values: points and normals of one length m within the engine's bounds, all finite, a
    /// diameter > 0, valid symmetries.
    pub fn validate(&self) -> Result<()> {
        let m = self.points_mm.len();
        limits::check_surface_samples("surface points (m)", m)?;
        if self.normals.len() != m {
            return Err(Error::shape("normals (m×3)", &[m, 3], &[self.normals.len(), 3]));
        }
        for (what, v) in [("points_mm", &self.points_mm), ("normals", &self.normals)] {
            if let Some(i) = v.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
                return Err(Error::invalid(format!("{what}[{i}]"), format!("not finite: {:?}", v[i])));
            }
        }
        if !(self.diameter_mm.is_finite() && self.diameter_mm > 0.0) {
            return Err(Error::invalid("diameter_mm", format!("{} is not a length > 0", self.diameter_mm)));
        }
        self.symmetries.validate()
    }
}

/// One member's outputs for the crop and its keys of the object's surface points.
#[derive(Clone, Copy)]
pub struct MemberOutputs<'a> {
    /// res×res×12 queries, pixel-major (row, column, channel).
    pub queries: &'a [f32],
    /// res×res mask logits.
    pub mask_logits: &'a [f32],
    /// m×12 keys of [`OutputsObject::points_mm`].
    pub keys: &'a [f32],
}

/// Everything one detection's estimate reads.
pub struct OutputsInput<'a> {
    /// The object.
    pub object: &'a OutputsObject,
    /// Crop side, px (the outputs are res×res).
    pub res_px: usize,
    /// The crop's intrinsics (K_crop = M·K).
    pub k_crop: Intrinsics,
    /// Per member, in member order.
    pub members: Vec<MemberOutputs<'a>>,
    /// Per member, keys of arbitrary surface points (refinement keys the rendered visible surface); empty when
    /// there are none, and then refinement cannot run.
    pub key_fns: Vec<&'a dyn KeyFn>,
    /// Keys the random streams (the engine's per-detection id gives the engine's draws).
    pub detection_id: u32,
    /// Sensor depth warped into the crop (res×res, mm, 0 where there is no measurement), for depth refinement.
    pub depth_mm: Option<&'a [f32]>,
}

/// What [`estimate_outputs`] gives.
#[derive(Clone, Debug)]
pub struct OutputsResult {
    /// Per member, in member order: best hypothesis, score, counts, refined pose, reasons.
    pub members: Vec<MemberEstimate>,
    /// The members' final poses (see [`member_poses`]) with member index and score.
    pub member_poses: Vec<(usize, MemberPose)>,
    /// The symmetry-aligned mean and standard deviations (None with too few member poses: `reason` says why).
    pub ensemble: Option<EnsembleStats>,
    /// Why there are no statistics.
    pub reason: Option<DetectionSkip>,
    /// Stage timings of the estimator.
    pub timings: Timings,
}

/// Stands in for a key function when refinement is off (nothing calls it then); NaN keys would make the refinement
/// objective non-finite, so a call could only ever skip refinement.
struct NoKeyFn;

impl KeyFn for NoKeyFn {
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        vec![f32::NAN; points_mm.len() * EMB_DIM]
    }
}

/// Checks one member's outputs and keys against the crop side and m; errors name the member and the array.
fn validate_member(i: usize, m: &MemberOutputs, res_px: usize, n_points: usize) -> Result<()> {
    validate_output(&NetOutput { res_px, queries: m.queries, mask_logits: m.mask_logits })
        .map_err(|e| e.context(format!("member {i}")))?;
    if m.keys.len() != n_points * EMB_DIM {
        return Err(Error::shape(format!("member {i} keys (m×12)"), &[n_points, EMB_DIM], &[m.keys.len()]));
    }
    if let Some(j) = m.keys.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            format!("member {i} keys[{}, {}]", j / EMB_DIM, j % EMB_DIM),
            format!("not finite: {}", m.keys[j]),
        ));
    }
    Ok(())
}

/// Runs the estimator on one detection's member outputs, then the ensemble statistics. Refinement
/// (`cfg.refine`) and depth refinement need the object's mesh, and refinement a key function per member; asking
/// for them without is an error. `ctx`/`renderer`: the device the estimator runs on.
pub fn estimate_outputs(
    ctx: &GpuContext,
    renderer: &Renderer,
    input: &OutputsInput,
    cfg: &EstimatorConfig,
    stats: &StatsConfig,
) -> Result<OutputsResult> {
    let object = input.object;
    object.validate()?;
    input.k_crop.validate()?;
    let n = input.members.len();
    limits::check_members("members", n)?;
    limits::check_res_px("crop resolution (res_px)", u32::try_from(input.res_px).unwrap_or(u32::MAX), false)?;
    limits::check_hypotheses("hypotheses (n_hyp)", cfg.n_hyp)?;
    for (i, m) in input.members.iter().enumerate() {
        validate_member(i, m, input.res_px, object.points_mm.len())?;
    }
    if (cfg.refine || cfg.depth_refine) && object.mesh.is_none() {
        return Err(Error::invalid(
            "refinement",
            "refinement and depth refinement render the object's visible surface: give its mesh, or turn them off",
        ));
    }
    if cfg.refine && input.key_fns.len() != n {
        return Err(Error::invalid(
            "refinement",
            format!(
                "refinement needs keys of the rendered visible surface: a key function per member ({} for {n} \
                 members), or refinement off",
                input.key_fns.len()
            ),
        ));
    }
    let res2 = input.res_px * input.res_px;
    if let Some(d) = input.depth_mm {
        if d.len() != res2 {
            return Err(Error::shape("depth crop (res×res)", &[input.res_px, input.res_px], &[d.len()]));
        }
        if let Some(j) = d.iter().position(|z| !(z.is_finite() && *z >= 0.0)) {
            return Err(Error::invalid(
                format!("depth[{}, {}]", j / input.res_px, j % input.res_px),
                format!("{} is not a depth ≥ 0 mm", d[j]),
            ));
        }
    }
    // The sensor's validity as the engine makes it (depth > 0), here already in the crop.
    let valid: Option<Vec<f32>> = input.depth_mm.map(|d| d.iter().map(|&z| if z > 0.0 { 1.0 } else { 0.0 }).collect());
    let depth = input.depth_mm.zip(valid.as_deref()).map(|(sensor_mm, valid)| DepthCrop { sensor_mm, valid });
    // Without a mesh nothing renders (both refinements are off, checked above), but the estimator's object holds
    // a device mesh: the surface points as one degenerate triangle fill it and are never drawn.
    let placeholder;
    let mesh = match &object.mesh {
        Some(m) => m,
        None => {
            placeholder =
                Mesh { positions_mm: object.points_mm.clone(), triangles: vec![[0, 0, 0]], ..Default::default() };
            &placeholder
        }
    };
    let gpu_mesh = GpuMesh::new(ctx, mesh, "outputs object")?;
    let model = hypotheses::ObjectModel {
        points_mm: &object.points_mm,
        normals: &object.normals,
        diameter_mm: object.diameter_mm,
        mesh: &gpu_mesh,
    };
    let members: Vec<MemberModel> = input
        .members
        .iter()
        .enumerate()
        .map(|(i, m)| MemberModel { keys: m.keys, key_fn: input.key_fns.get(i).copied().unwrap_or(&NoKeyFn) })
        .collect();
    let det = DetectionInput {
        detection_id: input.detection_id,
        k_crop: input.k_crop,
        outputs: input
            .members
            .iter()
            .map(|m| NetOutput { res_px: input.res_px, queries: m.queries, mask_logits: m.mask_logits })
            .collect(),
    };
    let est = hypotheses::estimate_with_depth(ctx, renderer, &model, &members, &[det], &[depth], cfg)?;
    let estimates = est.items.into_iter().next().unwrap_or_default();
    let (member_poses, ensemble, reason) = detection_statistics(&estimates, &object.symmetries, stats, n);
    Ok(OutputsResult { members: estimates, member_poses, ensemble, reason, timings: est.timings })
}

/// Each member's final pose — depth-refined, else refined, else the best hypothesis — projected onto SO(3) (f32
/// solutions carry |RᵀR − I| up to ~1e-4), with its score; members without a pose are left out.
pub fn member_poses(members: &[MemberEstimate]) -> Vec<(usize, MemberPose)> {
    members
        .iter()
        .filter_map(|e| {
            let p = e.depth_refined.or(e.refined).or(e.pose)?;
            let r = nearest_rotation(&p.r).ok()?;
            Some((e.member, MemberPose { pose: Pose::new(r, p.t_mm), score: e.score }))
        })
        .collect()
}

/// The ensemble stage of one detection: the member poses, and their statistics or why there are none (fewer
/// than max(2, ddof + 1) poses among `n_members`, or the statistics failed).
pub fn detection_statistics(
    members: &[MemberEstimate],
    symmetries: &Symmetries,
    cfg: &StatsConfig,
    n_members: usize,
) -> (Vec<(usize, MemberPose)>, Option<EnsembleStats>, Option<DetectionSkip>) {
    let with_pose = member_poses(members);
    let poses: Vec<MemberPose> = with_pose.iter().map(|(_, m)| *m).collect();
    if poses.len() < 2.max(cfg.ddof + 1) {
        let why = DetectionSkip::TooFewMemberPoses { with_pose: poses.len(), members: n_members };
        return (with_pose, None, Some(why));
    }
    match ensemble_stats(&poses, symmetries, cfg) {
        Ok(s) => (with_pose, Some(s), None),
        Err(e) => (with_pose, None, Some(DetectionSkip::Statistics(e.to_string()))),
    }
}
