//! Pose errors of bop_toolkit's `pose_error.py` on the CPU in f64 (spec: bop.md §4): takes an estimated and a GT
//! pose, the model's vertices (models_eval), its expanded symmetries and K, and gives MSSD (mm), MSPD (px), ADD,
//! ADI (mm), re (deg), te (mm). [`ErrorModel`] holds one object's vertices, diameter and symmetry set; its
//! `*_gated` methods apply `eval_calc_errors.py`'s shortcuts (MSSD/ADD/ADI = +∞ when ‖t_e − t_g‖ ≥ diameter).

use super::score::numpy_mean;
use crate::geometry::Symmetries;
use crate::io::models_info::ModelInfo;
use crate::{Error, Intrinsics, Mesh, Pose, Result};
use nalgebra::{Vector2, Vector3};

/// One object prepared for error computation: vertices in f64, BOP diameter, expanded symmetries.
#[derive(Clone, Debug)]
pub struct ErrorModel {
    /// Model vertices, mm (model frame).
    pub pts_mm: Vec<Vector3<f64>>,
    /// The models_info diameter, mm (what the thresholds and the gating use).
    pub diameter_mm: f64,
    /// The symmetry set of `Symmetries::expand(MAX_SYM_DISC_STEP)`, identity first.
    pub syms: Vec<Pose>,
}

impl ErrorModel {
    /// From a mesh and its models_info entry; errors on an empty mesh, non-finite vertices, a diameter that is not
    /// finite and > 0, or invalid symmetries.
    pub fn new(mesh: &Mesh, info: &ModelInfo) -> Result<Self> {
        if mesh.positions_mm.is_empty() {
            return Err(Error::invalid("model", "no vertices"));
        }
        let pts: Vec<Vector3<f64>> =
            mesh.positions_mm.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
        if pts.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(Error::invalid("model", "non-finite vertex"));
        }
        if !(info.diameter_mm.is_finite() && info.diameter_mm > 0.0) {
            return Err(Error::invalid("models_info diameter", format!("{} is not a length > 0", info.diameter_mm)));
        }
        let syms = info.symmetries.try_expand(super::MAX_SYM_DISC_STEP)?;
        Ok(ErrorModel { pts_mm: pts, diameter_mm: info.diameter_mm, syms })
    }

    /// From points, a diameter and declared symmetries (tests and scripting).
    pub fn from_points(pts_mm: Vec<Vector3<f64>>, diameter_mm: f64, symmetries: &Symmetries) -> Result<Self> {
        let mesh = Mesh {
            positions_mm: pts_mm.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
            ..Default::default()
        };
        let info = ModelInfo { diameter_mm, symmetries: symmetries.clone(), ..Default::default() };
        let mut m = Self::new(&mesh, &info)?;
        m.pts_mm = pts_mm;
        Ok(m)
    }

    /// MSSD (mm) without gating.
    pub fn mssd(&self, est: &Pose, gt: &Pose) -> f64 {
        mssd(est, gt, &self.pts_mm, &self.syms)
    }

    /// MSPD (px) without gating (MSPD has none in the eval script).
    pub fn mspd(&self, est: &Pose, gt: &Pose, k: &Intrinsics) -> f64 {
        mspd(est, gt, k, &self.pts_mm, &self.syms)
    }

    /// ADD (mm) without gating.
    pub fn add(&self, est: &Pose, gt: &Pose) -> f64 {
        add(est, gt, &self.pts_mm)
    }

    /// ADI (mm) without gating: `np.mean` over the GT-posed vertices of the distance to the nearest estimate-posed
    /// vertex, as the toolkit's cKDTree query gives it.
    pub fn adi(&self, est: &Pose, gt: &Pose) -> f64 {
        numpy_mean(&self.adi_nn_dists_mm(est, gt))
    }

    /// ADI's nearest-neighbour distances (mm), one per GT-posed vertex, exactly as `pose_error.adi` computes them:
    /// both vertex sets are posed in the camera frame (R used as stored) and each T_g·x is matched against a grid
    /// over the T_e·y. The grid is built per call: a pose from a file is orthonormal only to ~1e-4 (LM-O's GT), so
    /// T_e⁻¹·T_g is not a rigid motion and a model-frame grid (built once) gave 0.0042 mm for two identical
    /// LM-O poses instead of 0.
    pub fn adi_nn_dists_mm(&self, est: &Pose, gt: &Pose) -> Vec<f64> {
        let pe: Vec<Vector3<f64>> = self.pts_mm.iter().map(|p| est.transform_vec(p)).collect();
        let grid = NnGrid::new(&pe);
        self.pts_mm.iter().map(|p| grid.nearest_dist(&pe, &gt.transform_vec(p))).collect()
    }

    /// True when the centres are closer than the diameter (`spheres_overlap` of eval_calc_errors.py).
    pub fn spheres_overlap(&self, est: &Pose, gt: &Pose) -> bool {
        te(est, gt) < self.diameter_mm
    }

    /// MSSD as the eval script computes it: +∞ when ‖t_e − t_g‖ ≥ diameter.
    pub fn mssd_gated(&self, est: &Pose, gt: &Pose) -> f64 {
        if self.spheres_overlap(est, gt) {
            self.mssd(est, gt)
        } else {
            f64::INFINITY
        }
    }

    /// ADD with the eval script's gating (+∞ when ‖t_e − t_g‖ ≥ diameter).
    pub fn add_gated(&self, est: &Pose, gt: &Pose) -> f64 {
        if self.spheres_overlap(est, gt) {
            self.add(est, gt)
        } else {
            f64::INFINITY
        }
    }

    /// ADI with the eval script's gating (+∞ when ‖t_e − t_g‖ ≥ diameter).
    pub fn adi_gated(&self, est: &Pose, gt: &Pose) -> f64 {
        if self.spheres_overlap(est, gt) {
            self.adi(est, gt)
        } else {
            f64::INFINITY
        }
    }
}

/// MSSD: min over the symmetries S of max over the vertices of ‖T_e x − (T_g∘S) x‖, mm. A symmetry's scan stops as
/// soon as its running max reaches the best min so far (the result is the same: that S cannot win).
pub fn mssd(est: &Pose, gt: &Pose, pts_mm: &[Vector3<f64>], syms: &[Pose]) -> f64 {
    let pe: Vec<Vector3<f64>> = pts_mm.iter().map(|p| est.transform_vec(p)).collect();
    let mut best = f64::INFINITY;
    for s in syms {
        let g = gt.compose(s);
        let mut worst_sq = 0.0f64;
        let best_sq = best * best;
        for (p, e) in pts_mm.iter().zip(&pe) {
            let d = (g.transform_vec(p) - e).norm_squared();
            if d > worst_sq {
                worst_sq = d;
                if worst_sq >= best_sq {
                    break;
                }
            }
        }
        if worst_sq < best_sq {
            best = worst_sq.sqrt();
        }
    }
    best
}

/// Pinhole projection without a z check, as `misc.project_pts` (K·(R x + t), divided by the third coordinate).
fn project(k: &Intrinsics, p_cam: &Vector3<f64>) -> Vector2<f64> {
    k.project_unchecked(p_cam)
}

/// MSPD: min over S of max over the vertices of the 2D distance between the projections, px.
pub fn mspd(est: &Pose, gt: &Pose, k: &Intrinsics, pts_mm: &[Vector3<f64>], syms: &[Pose]) -> f64 {
    let pe: Vec<Vector2<f64>> = pts_mm.iter().map(|p| project(k, &est.transform_vec(p))).collect();
    let mut best = f64::INFINITY;
    for s in syms {
        let g = gt.compose(s);
        let mut worst_sq = 0.0f64;
        let best_sq = best * best;
        for (p, e) in pts_mm.iter().zip(&pe) {
            let d = (project(k, &g.transform_vec(p)) - e).norm_squared();
            // A NaN (a vertex at z = 0) must not hide: NumPy's max propagates it.
            if d.is_nan() {
                worst_sq = f64::NAN;
                break;
            }
            if d > worst_sq {
                worst_sq = d;
                if worst_sq >= best_sq {
                    break;
                }
            }
        }
        if worst_sq < best_sq {
            best = worst_sq.sqrt();
        }
    }
    best
}

/// ADD: `np.mean` over the vertices of ‖T_e x − T_g x‖, mm.
pub fn add(est: &Pose, gt: &Pose, pts_mm: &[Vector3<f64>]) -> f64 {
    let d: Vec<f64> = pts_mm.iter().map(|p| (est.transform_vec(p) - gt.transform_vec(p)).norm()).collect();
    numpy_mean(&d)
}

/// ADI's nearest-neighbour distances by brute force (O(n²)): the reference [`ErrorModel::adi_nn_dists_mm`]'s grid
/// is tested against (the same f64 arithmetic: ‖e − g‖² summed x, y, z, then √).
pub fn adi_nn_dists_brute_force(est: &Pose, gt: &Pose, pts_mm: &[Vector3<f64>]) -> Vec<f64> {
    let pe: Vec<Vector3<f64>> = pts_mm.iter().map(|p| est.transform_vec(p)).collect();
    pts_mm
        .iter()
        .map(|p| {
            let g = gt.transform_vec(p);
            pe.iter().map(|e| (e - g).norm_squared()).fold(f64::INFINITY, f64::min).sqrt()
        })
        .collect()
}

/// ADI by brute force: `np.mean` of [`adi_nn_dists_brute_force`].
pub fn adi_brute_force(est: &Pose, gt: &Pose, pts_mm: &[Vector3<f64>]) -> f64 {
    numpy_mean(&adi_nn_dists_brute_force(est, gt, pts_mm))
}

/// Rotation error arccos((tr(R_e R_gᵀ) − 1) / 2) in degrees, the argument clipped to [−1, 1] (`pose_error.re`;
/// R_g⁻¹ = R_gᵀ for a rotation).
pub fn re_deg(est: &Pose, gt: &Pose) -> f64 {
    let inv = gt.r.try_inverse().unwrap_or_else(|| gt.r.transpose());
    let c = (0.5 * ((est.r * inv).trace() - 1.0)).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Translation error ‖t_e − t_g‖, mm.
pub fn te(est: &Pose, gt: &Pose) -> f64 {
    (gt.t_mm - est.t_mm).norm()
}

/// `misc.overlapping_sphere_projections`: do the projections of two spheres of `radius_mm` centred at `p1`, `p2`
/// (camera frame) overlap? Compares the distance of the normalised centre projections (x/z, y/z) with
/// r·(1/z₁ + 1/z₂), strictly; false when either z is 0. VSD is 1 for every τ when this is false.
pub fn overlapping_sphere_projections(radius_mm: f64, p1: &Vector3<f64>, p2: &Vector3<f64>) -> bool {
    if p1.z == 0.0 || p2.z == 0.0 {
        return false;
    }
    let a = Vector2::new(p1.x / p1.z, p1.y / p1.z);
    let b = Vector2::new(p2.x / p2.z, p2.y / p2.z);
    (a - b).norm() < radius_mm * (1.0 / p1.z + 1.0 / p2.z)
}

/// A uniform grid over model vertices for exact nearest-neighbour distances (ADI's KD-tree query).
#[derive(Clone, Debug)]
struct NnGrid {
    lo: Vector3<f64>,
    cell_mm: f64,
    dims: [usize; 3],
    /// Start of each cell's run in `order` (len = cells + 1).
    starts: Vec<u32>,
    /// Vertex indices sorted by cell.
    order: Vec<u32>,
}

impl NnGrid {
    fn new(pts: &[Vector3<f64>]) -> Self {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in pts {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let ext = (hi - lo).map(|v| v.max(1e-9));
        // About two vertices per cell, at most 128 cells a side.
        let vol = ext.x * ext.y * ext.z;
        let mut cell = (2.0 * vol / pts.len().max(1) as f64).cbrt();
        let max_ext = ext.max();
        if !(cell.is_finite() && cell > 0.0) || max_ext / cell > 128.0 {
            cell = max_ext / 128.0;
        }
        let cell = cell.max(max_ext / 128.0).max(1e-9);
        let dims = [0, 1, 2].map(|a| ((ext[a] / cell).floor() as usize + 1).min(129));
        let n_cells = dims[0] * dims[1] * dims[2];
        let mut counts = vec![0u32; n_cells + 1];
        let cell_of = |p: &Vector3<f64>| -> usize {
            let c = [0, 1, 2].map(|a| (((p[a] - lo[a]) / cell).floor().max(0.0) as usize).min(dims[a] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let cells: Vec<usize> = pts.iter().map(cell_of).collect();
        for &c in &cells {
            counts[c + 1] += 1;
        }
        for i in 0..n_cells {
            counts[i + 1] += counts[i];
        }
        let mut fill = counts.clone();
        let mut order = vec![0u32; pts.len()];
        for (i, &c) in cells.iter().enumerate() {
            order[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        NnGrid { lo, cell_mm: cell, dims, starts: counts, order }
    }

    /// Exact distance from `q` to the nearest of `pts` (the same f64 value as a brute-force scan): shells of cells
    /// around q's (clamped) cell r = 0, 1, …, stopping once the best distance is ≤ (r − 10⁻⁶)·cell: a point in a
    /// cell r + 1 or more cells away along some axis is more than r·cell away from q along that axis (also when q
    /// lies outside the grid and its cell is clamped); the 10⁻⁶ cell margin covers the rounding of the cell
    /// coordinates, so a tie at the boundary is never cut off.
    fn nearest_dist(&self, pts: &[Vector3<f64>], q: &Vector3<f64>) -> f64 {
        let rel = (q - self.lo) / self.cell_mm;
        let d = self.dims.map(|v| v as i64);
        let c: [i64; 3] = [0, 1, 2].map(|a| {
            let f = rel[a].floor();
            if f.is_nan() {
                0
            } else {
                (f.clamp(-1.0, d[a] as f64) as i64).clamp(0, d[a] - 1)
            }
        });
        let max_r = d[0].max(d[1]).max(d[2]);
        let mut best_sq = f64::INFINITY;
        for r in 0..=max_r {
            for z in (c[2] - r).max(0)..=(c[2] + r).min(d[2] - 1) {
                for y in (c[1] - r).max(0)..=(c[1] + r).min(d[1] - 1) {
                    let on_shell = (z - c[2]).abs() == r || (y - c[1]).abs() == r;
                    let step = if on_shell || r == 0 { 1 } else { 2 * r };
                    let mut x = c[0] - r;
                    while x <= c[0] + r {
                        if x >= 0 && x < d[0] {
                            let cell = ((z * d[1] + y) * d[0] + x) as usize;
                            for &i in &self.order[self.starts[cell] as usize..self.starts[cell + 1] as usize] {
                                let dd = (pts[i as usize] - q).norm_squared();
                                if dd < best_sq {
                                    best_sq = dd;
                                }
                            }
                        }
                        x += step;
                    }
                }
            }
            let bound = (r as f64 - 1e-6).max(0.0) * self.cell_mm;
            if best_sq <= bound * bound {
                break;
            }
        }
        best_sq.sqrt()
    }
}
