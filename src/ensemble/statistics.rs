//! Ensemble statistics per detection (paper § Ensemble Evaluation). Takes the members' poses (aligned through the
//! object's symmetries by [`super::alignment`]); gives the mean pose and, for every rotation representation and
//! the translation, the per-component mean and standard deviation that parameterise the Gaussians N(μ, σ²) the
//! calibration evaluates. Also the pixel-wise mean and std of the members' 12-D query images with the paper's
//! min–max normalisation ([`query_calibration_set`]).
//!
//! Conventions:
//! - Mean rotation: [`RotationMean::Chordal`] (default) = the chordal L2 mean, (1/N)·Σ R_i projected onto SO(3)
//!   (SVD, det +1); [`RotationMean::Markley`] = the quaternion average of Markley et al. 2007, the eigenvector of
//!   the largest eigenvalue of Σ q_i q_iᵀ (sign-invariant). Mean translation: the arithmetic mean.
//! - Components ([`Components`]): rotation matrix, 9 entries row-major; unit quaternion (w, x, y, z) with its sign
//!   chosen so that q·q_ref ≥ 0 for the reference member's q_ref (whose w ≥ 0); Euler angles intrinsic x-y-z
//!   (R = Rx(a)·Ry(b)·Rz(c)), each angle shifted by 2π to lie within π of the reference's; Rodrigues vector θ·axis,
//!   replaced by the equivalent (θ − 2π)·axis when that is closer to the reference's (only matters near θ = π);
//!   translation in mm.
//! - Per-component mean = arithmetic mean of the members' components; std = √(Σ (x − x̄)² / (N − ddof)) with
//!   ddof = 0 by default (numpy's `np.std`), so one member gives σ = 0.
//! - Targets (the GT) are aligned to the reference member through the symmetries like the members and expressed
//!   with the same sign/wrap rules ([`EnsembleStats::target_components`]).
//! - Euler angles near gimbal lock (|b| → π/2) are ill-conditioned: a, c can jump between members. Nothing hides
//!   that; the std shows it.

use super::alignment::{align_members, align_to, AlignedMembers, ContinuousMode, MemberPose};
use crate::geometry::rotation::{
    euler_xyz_from_matrix, nearest_rotation, rotvec_from_matrix, wrap_angles_near, Quaternion,
};
use crate::geometry::symmetry::Symmetries;
use crate::{Error, Pose, Result};
use nalgebra::{Matrix3, Matrix4, Vector3};
use serde::Serialize;
use std::f64::consts::TAU;

/// The representations the statistics (and the calibration) cover.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Representation {
    /// Rotation matrix, 9 entries row-major.
    RotationMatrix,
    /// Unit quaternion (w, x, y, z).
    Quaternion,
    /// Euler angles, intrinsic x-y-z, rad.
    EulerXyz,
    /// Rodrigues vector θ·axis, rad.
    Rotvec,
    /// Translation, mm.
    Translation,
}

impl Representation {
    /// Every representation, in report order.
    pub const ALL: [Representation; 5] = [
        Representation::RotationMatrix,
        Representation::Quaternion,
        Representation::EulerXyz,
        Representation::Rotvec,
        Representation::Translation,
    ];

    /// File/JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Representation::RotationMatrix => "rotation_matrix",
            Representation::Quaternion => "quaternion",
            Representation::EulerXyz => "euler_xyz",
            Representation::Rotvec => "rotvec",
            Representation::Translation => "translation",
        }
    }

    /// Names of the components.
    pub fn component_names(self) -> &'static [&'static str] {
        match self {
            Representation::RotationMatrix => &["r11", "r12", "r13", "r21", "r22", "r23", "r31", "r32", "r33"],
            Representation::Quaternion => &["w", "x", "y", "z"],
            Representation::EulerXyz => &["a_x", "b_y", "c_z"],
            Representation::Rotvec => &["v_x", "v_y", "v_z"],
            Representation::Translation => &["t_x", "t_y", "t_z"],
        }
    }
}

/// One pose in every representation (or, for [`EnsembleStats::std`], the std of each component).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Components {
    /// R row-major.
    pub rotation_matrix: [f64; 9],
    /// (w, x, y, z).
    pub quaternion: [f64; 4],
    /// Intrinsic x-y-z Euler angles, rad.
    pub euler_xyz_rad: [f64; 3],
    /// Rodrigues vector, rad.
    pub rotvec_rad: [f64; 3],
    /// Translation, mm.
    pub translation_mm: [f64; 3],
}

impl Components {
    /// The components of `pose`, with the quaternion sign, Euler wrap and Rodrigues branch chosen relative to
    /// `reference` when given (see the module docs); without one the quaternion has w ≥ 0 and angles are in
    /// their principal ranges.
    pub fn of(pose: &Pose, reference: Option<&Components>) -> Components {
        let q = Quaternion::from_matrix(&pose.r);
        let mut euler = euler_xyz_from_matrix(&pose.r);
        let mut v = rotvec_from_matrix(&pose.r);
        let q = match reference {
            Some(r) => {
                let qr = Quaternion::from_array(r.quaternion).unwrap_or_else(|_| Quaternion::identity());
                euler = wrap_angles_near(euler, r.euler_xyz_rad);
                let vr = Vector3::from(r.rotvec_rad);
                let th = v.norm();
                if th > 0.0 {
                    let alt = v * (1.0 - TAU / th);
                    if (alt - vr).norm() < (v - vr).norm() {
                        v = alt;
                    }
                }
                q.aligned_with(&qr)
            }
            None => q,
        };
        Components {
            rotation_matrix: pose.r_row_major(),
            quaternion: q.to_array(),
            euler_xyz_rad: euler,
            rotvec_rad: [v.x, v.y, v.z],
            translation_mm: [pose.t_mm.x, pose.t_mm.y, pose.t_mm.z],
        }
    }

    /// The components of one representation.
    pub fn get(&self, rep: Representation) -> &[f64] {
        match rep {
            Representation::RotationMatrix => &self.rotation_matrix,
            Representation::Quaternion => &self.quaternion,
            Representation::EulerXyz => &self.euler_xyz_rad,
            Representation::Rotvec => &self.rotvec_rad,
            Representation::Translation => &self.translation_mm,
        }
    }

    fn get_mut(&mut self, rep: Representation) -> &mut [f64] {
        match rep {
            Representation::RotationMatrix => &mut self.rotation_matrix,
            Representation::Quaternion => &mut self.quaternion,
            Representation::EulerXyz => &mut self.euler_xyz_rad,
            Representation::Rotvec => &mut self.rotvec_rad,
            Representation::Translation => &mut self.translation_mm,
        }
    }

    fn zero() -> Components {
        Components {
            rotation_matrix: [0.0; 9],
            quaternion: [0.0; 4],
            euler_xyz_rad: [0.0; 3],
            rotvec_rad: [0.0; 3],
            translation_mm: [0.0; 3],
        }
    }
}

/// Which mean rotation [`EnsembleStats::mean_pose`] carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RotationMean {
    /// (1/N)·Σ R_i projected onto SO(3).
    Chordal,
    /// Markley et al.'s quaternion average.
    Markley,
}

/// Options of [`ensemble_stats`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StatsConfig {
    /// Mean rotation of the mean pose.
    pub rotation_mean: RotationMean,
    /// Delta degrees of freedom of the std (0 = population std, numpy's default; 1 = sample std).
    pub ddof: usize,
    /// Continuous-symmetry search of the alignment.
    pub continuous: ContinuousMode,
}

impl Default for StatsConfig {
    fn default() -> Self {
        StatsConfig { rotation_mean: RotationMean::Chordal, ddof: 0, continuous: ContinuousMode::Exact }
    }
}

/// The statistics of one detection's ensemble.
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleStats {
    /// The aligned members (reference index, applied symmetries).
    pub aligned: AlignedMembers,
    /// Mean rotation (per [`StatsConfig::rotation_mean`]) and mean translation.
    pub mean_pose: Pose,
    /// The chordal L2 mean rotation.
    pub mean_rotation_chordal: Matrix3<f64>,
    /// Markley's quaternion-average rotation.
    pub mean_rotation_markley: Matrix3<f64>,
    /// The reference member's components (the sign/wrap anchor).
    pub reference_components: Components,
    /// Each aligned member's components, in input order.
    pub member_components: Vec<Components>,
    /// Per-component arithmetic means (μ of the Gaussians).
    pub mean: Components,
    /// Per-component standard deviations (σ of the Gaussians).
    pub std: Components,
    /// The options used.
    pub config: StatsConfig,
    /// The object's symmetries (for aligning targets).
    pub symmetries: Symmetries,
}

/// Markley et al. 2007: the unit quaternion maximising Σ (qᵀq_i)², i.e. the top eigenvector of Σ q_i q_iᵀ.
pub fn markley_mean(quaternions: &[Quaternion]) -> Result<Quaternion> {
    if quaternions.is_empty() {
        return Err(Error::invalid("quaternions", "no rotations to average"));
    }
    let mut m = Matrix4::<f64>::zeros();
    for q in quaternions {
        let v = nalgebra::Vector4::from(q.to_array());
        m += v * v.transpose();
    }
    let eig = m.symmetric_eigen();
    let (imax, _) =
        eig.eigenvalues.iter().enumerate().fold((0, f64::NEG_INFINITY), |b, (i, &l)| if l > b.1 { (i, l) } else { b });
    let v = eig.eigenvectors.column(imax);
    let q = Quaternion::new(v[0], v[1], v[2], v[3])?;
    Ok(q.aligned_with(&quaternions[0]))
}

/// The chordal L2 mean: (1/N)·Σ R_i projected onto SO(3).
pub fn chordal_mean(rotations: &[Matrix3<f64>]) -> Result<Matrix3<f64>> {
    if rotations.is_empty() {
        return Err(Error::invalid("rotations", "no rotations to average"));
    }
    let s: Matrix3<f64> = rotations.iter().sum::<Matrix3<f64>>() / rotations.len() as f64;
    nearest_rotation(&s)
}

/// Mean and standard deviation √(Σ(x − x̄)²/(n − ddof)) of finite values without intermediate overflow (e.g.
/// x = ±1e308) or underflow: direct when every intermediate is a finite normal number, else computed on x/max|x|
/// and scaled back. The result is ±∞ only when the true value is beyond
/// f64. n > ddof ≥ 0 and n ≥ 1 assumed.
pub fn mean_std(xs: &[f64], ddof: usize) -> (f64, f64) {
    let n = xs.len() as f64;
    let dof = n - ddof as f64;
    let mu = xs.iter().sum::<f64>() / n;
    let ss = xs.iter().map(|x| (x - mu).powi(2)).sum::<f64>();
    let all_equal = xs.iter().all(|&x| x == xs[0]);
    if mu.is_finite() && ss.is_finite() && (ss >= f64::MIN_POSITIVE || (ss == 0.0 && all_equal)) {
        return (mu, (ss / dof).sqrt());
    }
    let m = xs.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    if m == 0.0 || !m.is_finite() {
        return (mu, (ss / dof).sqrt());
    }
    let mu_s = xs.iter().map(|x| x / m).sum::<f64>() / n;
    let ss_s = xs.iter().map(|x| (x / m - mu_s).powi(2)).sum::<f64>();
    (mu_s * m, (ss_s / dof).sqrt() * m)
}

/// Aligns the members ([`align_members`]) and computes their statistics ([`mean_std`] per component). Errors: as
/// [`align_members`], plus N ≤ ddof (the std would divide by zero) and a mean or std beyond f64 (e.g. ddof = 1
/// and t = ±1.7e308).
pub fn ensemble_stats(members: &[MemberPose], syms: &Symmetries, cfg: &StatsConfig) -> Result<EnsembleStats> {
    if members.len() <= cfg.ddof {
        return Err(Error::invalid(
            "members",
            format!("{} member(s) cannot give a std with ddof = {}", members.len(), cfg.ddof),
        ));
    }
    let aligned = align_members(members, syms, cfg.continuous)?;
    let reference_components = Components::of(&aligned.members[aligned.reference].pose, None);
    let member_components: Vec<Components> =
        aligned.members.iter().map(|m| Components::of(&m.pose, Some(&reference_components))).collect();
    let mut mean = Components::zero();
    let mut std = Components::zero();
    for rep in Representation::ALL {
        let k = mean.get(rep).len();
        for c in 0..k {
            let xs: Vec<f64> = member_components.iter().map(|m| m.get(rep)[c]).collect();
            let (mu, sd) = mean_std(&xs, cfg.ddof);
            if !(mu.is_finite() && sd.is_finite()) {
                return Err(Error::invalid(
                    format!("members' {} {}", rep.name(), rep.component_names()[c]),
                    format!(
                        "the mean ({mu:e}) or std ({sd:e}, ddof = {}) of these finite values is beyond the f64 \
                         range (|x| > {:e})",
                        cfg.ddof,
                        f64::MAX
                    ),
                ));
            }
            mean.get_mut(rep)[c] = mu;
            std.get_mut(rep)[c] = sd;
        }
    }
    let rots: Vec<Matrix3<f64>> = aligned.members.iter().map(|m| m.pose.r).collect();
    let chordal = chordal_mean(&rots)?;
    let quats: Vec<Quaternion> =
        member_components.iter().map(|c| Quaternion::from_array(c.quaternion)).collect::<Result<_>>()?;
    let markley = markley_mean(&quats)?.to_matrix();
    let t = Vector3::from(mean.translation_mm);
    let r = match cfg.rotation_mean {
        RotationMean::Chordal => chordal,
        RotationMean::Markley => markley,
    };
    Ok(EnsembleStats {
        aligned,
        mean_pose: Pose::new(r, t),
        mean_rotation_chordal: chordal,
        mean_rotation_markley: markley,
        reference_components,
        member_components,
        mean,
        std,
        config: *cfg,
        symmetries: syms.clone(),
    })
}

impl EnsembleStats {
    /// The pose of the reference member (after alignment: unchanged).
    pub fn reference_pose(&self) -> Pose {
        self.aligned.members[self.aligned.reference].pose
    }

    /// The target (GT) pose aligned to the reference member through the symmetries, and its components with the
    /// same sign/wrap anchors as the members: the y_t of the calibration.
    pub fn target_components(&self, gt: &Pose) -> Result<(Pose, Components)> {
        let aligned = align_to(gt, &self.reference_pose(), &self.symmetries, self.config.continuous)?;
        Ok((aligned, Components::of(&aligned, Some(&self.reference_components))))
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Query images

/// Per-dimension minimum and maximum of a set of D-dimensional values (row-major, D per entry).
#[derive(Clone, Debug, PartialEq)]
pub struct MinMax {
    /// Per-dimension minimum.
    pub min: Vec<f64>,
    /// Per-dimension maximum.
    pub max: Vec<f64>,
}

impl MinMax {
    /// Min and max per dimension over every entry of every slice. Errors on a length that is not a multiple of
    /// `dims`, non-finite values, an empty set.
    pub fn of(what: &str, sets: &[&[f32]], dims: usize) -> Result<MinMax> {
        if dims == 0 {
            return Err(Error::invalid(what, "dims must be ≥ 1"));
        }
        let mut min = vec![f64::INFINITY; dims];
        let mut max = vec![f64::NEG_INFINITY; dims];
        let mut any = false;
        for (k, s) in sets.iter().enumerate() {
            if s.len() % dims != 0 {
                return Err(Error::shape(format!("{what}[{k}]"), &[s.len() / dims, dims], &[s.len()]));
            }
            for (i, &v) in s.iter().enumerate() {
                if !v.is_finite() {
                    return Err(Error::invalid(format!("{what}[{k}][{i}]"), format!("not finite: {v}")));
                }
                let d = i % dims;
                min[d] = min[d].min(v as f64);
                max[d] = max[d].max(v as f64);
                any = true;
            }
        }
        if !any {
            return Err(Error::invalid(what, "empty set"));
        }
        Ok(MinMax { min, max })
    }

    /// (v − min_d)/(max_d − min_d); a dimension with max = min is an error (nothing to normalise by).
    pub fn normalise(&self, what: &str, values: &[f32]) -> Result<Vec<f64>> {
        let dims = self.min.len();
        for d in 0..dims {
            if self.max[d] <= self.min[d] {
                return Err(Error::invalid(
                    format!("{what} dimension {d}"),
                    "constant: min = max, cannot min–max normalise",
                ));
            }
        }
        Ok(values
            .iter()
            .enumerate()
            .map(|(i, &v)| (v as f64 - self.min[i % dims]) / (self.max[i % dims] - self.min[i % dims]))
            .collect())
    }
}

/// The query-level calibration set of the paper: member queries (N slices, each P pixels × D dims, row-major)
/// and the target keys (P × D) are min–max normalised, each with its own per-dimension min and max (the
/// predictions over all members and pixels; the targets over all pixels), then per pixel and dimension μ = mean
/// over members and σ = std (ddof) over members. Returns (μ, σ, y), each P·D long, for [`crate::calibration`].
pub fn query_calibration_set(
    member_queries: &[&[f32]],
    target_keys: &[f32],
    dims: usize,
    ddof: usize,
) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    if member_queries.len() <= ddof {
        return Err(Error::invalid("member_queries", format!("{} member(s) with ddof = {ddof}", member_queries.len())));
    }
    for (k, q) in member_queries.iter().enumerate() {
        if q.len() != target_keys.len() {
            return Err(Error::shape(format!("member_queries[{k}]"), &[target_keys.len()], &[q.len()]));
        }
    }
    let mm_pred = MinMax::of("member_queries", member_queries, dims)?;
    let mm_true = MinMax::of("target_keys", &[target_keys], dims)?;
    let normed: Vec<Vec<f64>> =
        member_queries.iter().map(|q| mm_pred.normalise("member_queries", q)).collect::<Result<_>>()?;
    let y = mm_true.normalise("target_keys", target_keys)?;
    let n = normed.len() as f64;
    let mut mu = vec![0.0; y.len()];
    let mut sd = vec![0.0; y.len()];
    for i in 0..y.len() {
        let m = normed.iter().map(|q| q[i]).sum::<f64>() / n;
        let ss = normed.iter().map(|q| (q[i] - m).powi(2)).sum::<f64>();
        mu[i] = m;
        sd[i] = (ss / (n - ddof as f64)).sqrt();
    }
    Ok((mu, sd, y))
}
