//! Symmetry alignment of ensemble members (paper § SurfEmb Deep Ensemble). Takes the members' poses with their
//! scores and the object's declared symmetries; gives every member's pose replaced by its symmetric equivalent
//! P·S closest to the reference member (the highest score), so that statistics over members are meaningful.
//!
//! **Distance.** The closeness of P·S to the reference P_ref is the geodesic angle between their rotations,
//! ∠(R_ref, R·R_S) = arccos((tr(R_refᵀ·R·R_S) − 1)/2); the symmetry's translation is carried along
//! (t' = R·t_S + t). Where two candidates have the same angle (within 1e-12 rad), the one with the smaller
//! translation distance ‖t' − t_ref‖ wins, so discrete symmetries that differ only by a shift are still ordered.
//!
//! **Symmetry set.** The candidates are BOP's set (see [`Symmetries::expand`]): D = [I, discrete…] and, per
//! continuous entry c, S = S_c(θ)·S_d. With [`ContinuousMode::Exact`] (default) the best θ of each (d, c) is
//! found in closed form: tr(R_refᵀ·R·R_c(θ)·R_d) = aᵀMa + (tr M − aᵀMa)·cos θ + tr(M·\[a\]×)·sin θ with
//! M = R_d·R_refᵀ·R and a the unit axis, maximal at θ = atan2(tr(M·\[a\]×), tr M − aᵀMa). So the alignment is
//! exact, not limited to the 315-step discretisation; [`ContinuousMode::Discretised`] uses BOP's finite set instead
//! (for comparison with BOP-evaluated numbers).

use crate::geometry::rotation::{geodesic_angle_rad, skew, validate_rotation};
use crate::geometry::symmetry::Symmetries;
use crate::{Error, Pose, Result};
use nalgebra::{Matrix3, Vector3};

/// Rotation tolerance on member and GT poses: max |RᵀR − I| (poses read from files carry ~7 digits).
pub const POSE_ROTATION_TOL: f64 = 1e-4;

/// One ensemble member's estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MemberPose {
    /// Model → camera pose (mm).
    pub pose: Pose,
    /// Confidence; the highest-scoring member is the alignment reference.
    pub score: f64,
}

/// How continuous symmetries are searched.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ContinuousMode {
    /// The optimal angle in closed form (exact).
    Exact,
    /// BOP's discretisation with this max_sym_disc_step (0.01 → 315 steps).
    Discretised(f64),
}

/// Members after alignment.
#[derive(Clone, Debug, PartialEq)]
pub struct AlignedMembers {
    /// Index of the reference member (highest score; the first of equal scores).
    pub reference: usize,
    /// The members in input order, each pose replaced by its aligned equivalent (the reference unchanged).
    pub members: Vec<MemberPose>,
    /// Per member, the symmetry S applied (identity for the reference).
    pub applied: Vec<Pose>,
    /// Per member, the geodesic angle to the reference after alignment, rad.
    pub angle_to_reference_rad: Vec<f64>,
}

/// Index of the highest score (first of ties). Errors on an empty list or a NaN score.
pub fn reference_index(members: &[MemberPose]) -> Result<usize> {
    if members.is_empty() {
        return Err(Error::invalid("members", "no ensemble members"));
    }
    let mut best = 0;
    for (i, m) in members.iter().enumerate() {
        if m.score.is_nan() {
            return Err(Error::invalid(format!("members[{i}].score"), "NaN"));
        }
        if m.score > members[best].score {
            best = i;
        }
    }
    Ok(best)
}

fn validate_pose(what: &str, p: &Pose) -> Result<()> {
    validate_rotation(&format!("{what}.R"), &p.r, POSE_ROTATION_TOL)?;
    if p.t_mm.iter().any(|v| !v.is_finite()) {
        return Err(Error::invalid(format!("{what}.t"), "non-finite translation"));
    }
    Ok(())
}

/// Rotation by `angle_rad` about the unit `axis` (as BOP's `rotation_matrix`).
fn axis_angle(axis: &Vector3<f64>, angle_rad: f64) -> Matrix3<f64> {
    let (s, c) = angle_rad.sin_cos();
    Matrix3::identity() * c + axis * axis.transpose() * (1.0 - c) + skew(axis) * s
}

/// |a − b| without the overflow of a − b or of its squares (finite translations near ±f64::MAX): the plain
/// norm, or half-differences scaled by their largest magnitude when the plain one is not finite.
fn distance_mm(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let d = (a - b).norm();
    if d.is_finite() {
        return d;
    }
    let h = a * 0.5 - b * 0.5;
    let m = h.amax();
    if m == 0.0 {
        return 0.0;
    }
    (h / m).norm() * m * 2.0
}

/// The symmetry S (from `syms`, searched per `mode`) that brings `pose·S` closest to `reference`, with that
/// angle. Assumes `syms` validated.
pub fn closest_symmetry(pose: &Pose, reference: &Pose, syms: &Symmetries, mode: ContinuousMode) -> (Pose, f64) {
    let mut best = (Pose::identity(), f64::INFINITY, f64::INFINITY);
    let mut consider = |s: Pose| {
        let cand = pose.compose(&s);
        let ang = geodesic_angle_rad(&reference.r, &cand.r);
        let dt = distance_mm(&cand.t_mm, &reference.t_mm);
        if ang < best.1 - 1e-12 || (ang <= best.1 + 1e-12 && dt < best.2) {
            best = (s, ang, dt);
        }
    };
    match mode {
        ContinuousMode::Discretised(step) => {
            for s in syms.expand(step) {
                consider(s);
            }
        }
        ContinuousMode::Exact => {
            let mut d = vec![Pose::identity()];
            d.extend(syms.discrete.iter().copied());
            if syms.continuous.is_empty() {
                for s in d {
                    consider(s);
                }
            } else {
                for c in &syms.continuous {
                    let Some(a) = c.axis.try_normalize(1e-12) else { continue };
                    for sd in &d {
                        let m = sd.r * reference.r.transpose() * pose.r;
                        let ama = (a.transpose() * m * a)[(0, 0)];
                        let alpha = m.trace() - ama;
                        let beta = (m * skew(&a)).trace();
                        let theta = beta.atan2(alpha);
                        let rc = axis_angle(&a, theta);
                        let sc = Pose::new(rc, -(rc * c.offset_mm) + c.offset_mm);
                        consider(sc.compose(sd));
                    }
                }
            }
        }
    }
    (best.0, best.1)
}

/// Aligns every member to the highest-scoring one through the object's symmetries (see the module docs).
/// Errors: no members, a NaN score, a member pose that is not a rotation (max |RᵀR − I| > [`POSE_ROTATION_TOL`])
/// or has a non-finite translation, invalid symmetries, a bad discretisation step.
pub fn align_members(members: &[MemberPose], syms: &Symmetries, mode: ContinuousMode) -> Result<AlignedMembers> {
    let reference = reference_index(members)?;
    for (i, m) in members.iter().enumerate() {
        validate_pose(&format!("members[{i}].pose"), &m.pose)?;
    }
    syms.validate()?;
    if let ContinuousMode::Discretised(step) = mode {
        if !(step.is_finite() && step > 0.0) {
            return Err(Error::invalid("max_sym_disc_step", format!("must be finite and > 0, got {step}")));
        }
    }
    let ref_pose = members[reference].pose;
    let mut out = Vec::with_capacity(members.len());
    let mut applied = Vec::with_capacity(members.len());
    let mut angles = Vec::with_capacity(members.len());
    for (i, m) in members.iter().enumerate() {
        if i == reference {
            out.push(*m);
            applied.push(Pose::identity());
            angles.push(0.0);
            continue;
        }
        let (s, ang) = closest_symmetry(&m.pose, &ref_pose, syms, mode);
        out.push(MemberPose { pose: m.pose.compose(&s), score: m.score });
        applied.push(s);
        angles.push(ang);
    }
    Ok(AlignedMembers { reference, members: out, applied, angle_to_reference_rad: angles })
}

/// A pose (e.g. the GT) replaced by its symmetric equivalent closest to `reference`, as members are aligned.
pub fn align_to(pose: &Pose, reference: &Pose, syms: &Symmetries, mode: ContinuousMode) -> Result<Pose> {
    validate_pose("pose", pose)?;
    validate_pose("reference", reference)?;
    syms.validate()?;
    let (s, _) = closest_symmetry(pose, reference, syms, mode);
    Ok(pose.compose(&s))
}
