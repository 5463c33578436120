//! Picking each item's best hypothesis from the one readback of the batch, and the checks that keep a refined
//! pose local. Host code, f64.

use super::{Counts, NoPose};
use crate::hypotheses::cpu::CpuHyp;
use crate::hypotheses::generate::status;
use crate::Pose;

/// max |RᵀR − I| a kept hypothesis may have (f32 solutions of good sets reach ~1e-6).
pub const HYPOTHESIS_ROTATION_TOL: f64 = 1e-3;

pub(super) fn is_rotation(p: &Pose) -> bool {
    let e = p.r.transpose() * p.r - nalgebra::Matrix3::identity();
    e.iter().all(|x| x.abs() <= HYPOTHESIS_ROTATION_TOL)
        && p.r.determinant() > 0.0
        && p.t_mm.iter().all(|x| x.is_finite())
}

/// Picks the best kept hypothesis of one item: counts, pose, score, reason.
pub fn select_best(hyps: &[CpuHyp], scores: &[f64]) -> (Counts, Option<(usize, f64)>, Option<NoPose>) {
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
        Some(NoPose::NoHypotheses)
    } else if invalid == hyps.len() {
        Some(NoPose::NoCellWeight)
    } else if c.solved == 0 {
        Some(NoPose::NoP3pSolution)
    } else if c.scored == 0 {
        Some(NoPose::AllPruned { solved: c.solved })
    } else {
        Some(NoPose::NoProjection)
    };
    (c, best, reason)
}

pub(super) fn to_cpu_hyp(h: &crate::correspondence::batch::GpuHyp) -> CpuHyp {
    let sol = crate::hypotheses::p3p::GpuSolution { rt: h.rt };
    CpuHyp { pose: sol.pose(), status: h.status, n_solutions: h.n_solutions }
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
