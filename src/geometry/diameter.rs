//! BOP's model diameter (`misc.calc_pts_diameter`): the largest distance between two vertices, computed exactly
//! (the same f64 as the brute-force double loop) without visiting all n² pairs. Takes points in mm; gives the
//! distance in mm.
//!
//! First every point is dropped whose distance to the bounding-box centre plus the cloud's radius cannot beat the
//! best pair of a few farthest-point hops: on most shapes only a handful of points remain. The rest (duplicates
//! removed) go into a binary tree of oriented boxes (principal axes of each node's points), searched as a dual
//! tree: a pair of nodes is opened only when an upper bound on the distance between their points can beat the
//! best pair so far. For a point p and a box with centre c, axes e_k, half-extents h_k the bound is
//! |w|² + 2·Σ|w·e_k|·h_k + Σh_k² for w = p − c (the box's farthest corner): along the line of sight a thin node (a
//! patch of a curved surface seen from its antipode) contributes only its thickness, so even points on a sphere,
//! where every point is on the convex hull and the filter keeps all of them, take about ten node pairs and a few
//! dozen distances per point. Comparisons are lowered by `REL_SLACK` and `ABS_SLACK` (1e-12) to cover rounding, and
//! pairs are measured exactly as the brute force does, so the result is bit-identical to it.

use crate::{Error, Result};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Most points in a leaf.
const LEAF_POINTS: usize = 8;
/// Nodes with fewer points than this reuse their parent's axes (an eigen-decomposition per small node would cost
/// more than it prunes).
const PCA_MIN_POINTS: usize = 16;
/// Relative slack on every comparison of a bound with the best pair, far above the few-ulp rounding of bounds.
const REL_SLACK: f64 = 1e-12;
/// Absolute slack, as a multiple of the largest coordinate magnitude: covers the rounding of centres and
/// projections, which is absolute (ulps of the coordinates), not relative to the node.
const ABS_SLACK: f64 = 1e-12;

/// A node of the search tree: an oriented box (centre, orthonormal axes, half-extents) over the points
/// `start..end`.
struct Node {
    center: Vector3<f64>,
    axes: [Vector3<f64>; 3],
    half: [f64; 3],
    /// √(Σ h_k²): the farthest a point can be from the centre.
    r: f64,
    /// Σ h_k².
    r2: f64,
    start: usize,
    end: usize,
    /// Index of the first child (the second follows it); 0 for a leaf.
    kids: usize,
}

impl Node {
    /// An upper bound on |p − q|² for every point q of the node (up to the slack applied by [`Threshold`]):
    /// with w = p − centre and q − centre = Σ t_k e_k, |t_k| ≤ h_k, |p − q|² = |w|² − 2 w·(q − centre) + |q − centre|²
    /// ≤ |w|² + 2 Σ |w·e_k| h_k + Σ h_k².
    #[inline]
    fn bound2(&self, p: &Vector3<f64>) -> f64 {
        let w = p - self.center;
        w.norm_squared() + 2.0 * self.support(&w) + self.r2
    }

    /// Σ |w·e_k| h_k: the most the box reaches along ±w from its centre, times |w|.
    #[inline]
    fn support(&self, w: &Vector3<f64>) -> f64 {
        w.dot(&self.axes[0]).abs() * self.half[0]
            + w.dot(&self.axes[1]).abs() * self.half[1]
            + w.dot(&self.axes[2]).abs() * self.half[2]
    }
}

/// The squared distance a bound must exceed for its node to be searched: the best distance so far, lowered by the
/// slacks, so that rounding in a bound can never skip a pair farther than the best.
struct Threshold {
    abs_mm: f64,
    best2: f64,
    prune2: f64,
}

impl Threshold {
    fn new(best2: f64, max_abs_coord_mm: f64) -> Self {
        let mut t = Threshold { abs_mm: ABS_SLACK * max_abs_coord_mm, best2: 0.0, prune2: 0.0 };
        t.set(best2);
        t
    }
    fn set(&mut self, best2: f64) {
        self.best2 = best2;
        let thr = best2.sqrt() * (1.0 - REL_SLACK) - self.abs_mm;
        self.prune2 = if thr > 0.0 { thr * thr * (1.0 - REL_SLACK) } else { -1.0 };
    }
    /// True when a node or point with this squared-distance bound may hold a pair farther than the best.
    #[inline]
    fn open(&self, bound2: f64) -> bool {
        bound2 > self.prune2
    }
}

/// How much work [`diameter_with_stats`] did, to check it stays near-linear (the brute force measures n(n−1)/2
/// distances).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DiameterStats {
    /// Points left after the ball filter and de-duplication (the tree's size).
    pub points_searched: usize,
    /// Node pairs taken off the search stack.
    pub node_pairs: u64,
    /// Point-pair distances measured in the leaves (beyond the O(n) hops and filter).
    pub distances: u64,
}

/// The largest distance between two of `points_mm` (0 for one point), exactly the value of the brute-force
/// maximum of `(p_i − p_j).norm()` over all pairs (same subtraction, same sum of squares, same square root).
/// Errors on an empty or non-finite input.
pub fn max_pairwise_distance(points_mm: &[Vector3<f64>]) -> Result<f64> {
    diameter_with_stats(points_mm).map(|(d, _)| d)
}

/// [`max_pairwise_distance`] and the work it took.
pub fn diameter_with_stats(points_mm: &[Vector3<f64>]) -> Result<(f64, DiameterStats)> {
    check_points("points for the diameter", points_mm)?;
    let mut stats = DiameterStats::default();
    let max_abs = points_mm.iter().fold(0.0f64, |m, p| m.max(p.amax()));
    let mut thr = Threshold::new(farthest_hops(points_mm), max_abs);
    // Only points far enough from the box centre can be in a farther pair: |p − q| ≤ |p − c| + max_r |r − c|.
    let (lo, hi) = points_mm.iter().fold((points_mm[0], points_mm[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let c = (lo + hi) * 0.5;
    let reach = points_mm.iter().fold(0.0f64, |m, p| m.max((p - c).norm()));
    let mut pts: Vec<Vector3<f64>> = points_mm
        .iter()
        .filter(|&&p| {
            let b = (p - c).norm() + reach;
            thr.open(b * b * (1.0 + REL_SLACK))
        })
        .copied()
        .collect();
    pts.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)).then(a.z.total_cmp(&b.z)));
    pts.dedup();
    stats.points_searched = pts.len();
    if pts.len() < 2 {
        return Ok((thr.best2.sqrt(), stats));
    }
    let nodes = build_tree(&mut pts);
    // Dual-tree search over node pairs (a, b), a's points before b's (or a = b), each pair of points once; the
    // most promising pair of children is searched first, so the best pair grows early.
    let mut stack: Vec<(usize, usize, f64)> = vec![(0, 0, f64::INFINITY)];
    let mut cand: Vec<(usize, usize, f64)> = Vec::with_capacity(3);
    while let Some((a, b, u)) = stack.pop() {
        stats.node_pairs += 1;
        if !thr.open(u) {
            continue;
        }
        let (na, nb) = (&nodes[a], &nodes[b]);
        if na.kids == 0 && nb.kids == 0 {
            for i in na.start..na.end {
                let p = pts[i];
                // A point-to-box bound skips most of a leaf pair's distances.
                if a != b && !thr.open(nb.bound2(&p)) {
                    continue;
                }
                let from = if a == b { i + 1 } else { nb.start };
                stats.distances += (nb.end - from) as u64;
                for q in &pts[from..nb.end] {
                    let d2 = (p - q).norm_squared();
                    if d2 > thr.best2 {
                        thr.set(d2);
                    }
                }
            }
            continue;
        }
        cand.clear();
        if a == b {
            let (x, y) = (na.kids, na.kids + 1);
            cand.extend([(x, x), (x, y), (y, y)].map(|(i, j)| (i, j, pair_bound2(&nodes[i], &nodes[j], i == j))));
        } else if nb.kids == 0 || (na.kids != 0 && na.end - na.start >= nb.end - nb.start) {
            let (x, y) = (na.kids, na.kids + 1);
            cand.extend([x, y].map(|i| (i, b, pair_bound2(&nodes[i], nb, false))));
        } else {
            let (x, y) = (nb.kids, nb.kids + 1);
            cand.extend([x, y].map(|j| (a, j, pair_bound2(na, &nodes[j], false))));
        }
        cand.sort_unstable_by(|x, y| x.2.total_cmp(&y.2));
        for &c in &cand {
            if thr.open(c.2) {
                stack.push(c);
            }
        }
    }
    Ok((thr.best2.sqrt(), stats))
}

/// An upper bound on |x − y|² over x in `a`, y in `b` (or any two points of `a` when `same`): with
/// w = centre_a − centre_b, |x − y|² ≤ |w|² + 2 Σ|w·e^a_k| h^a_k + 2 Σ|w·e^b_k| h^b_k + (r_a + r_b)².
#[inline]
fn pair_bound2(a: &Node, b: &Node, same: bool) -> f64 {
    if same {
        return 4.0 * a.r2;
    }
    let w = a.center - b.center;
    let r = a.r + b.r;
    w.norm_squared() + 2.0 * (a.support(&w) + b.support(&w)) + r * r
}

/// A lower bound on the largest squared distance: a few farthest-point hops, starting from the point farthest from
/// the centroid (on most shapes this already is the answer).
fn farthest_hops(pts: &[Vector3<f64>]) -> f64 {
    let centroid = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
    let farthest = |from: &Vector3<f64>| {
        pts.iter().fold((pts[0], 0.0), |best, q| {
            let d2 = (q - from).norm_squared();
            if d2 > best.1 {
                (*q, d2)
            } else {
                best
            }
        })
    };
    let mut q = farthest(&centroid).0;
    let mut best2 = 0.0f64;
    for _ in 0..4 {
        let (far, d2) = farthest(&q);
        if d2 <= best2 {
            break;
        }
        best2 = d2;
        q = far;
    }
    best2
}

/// Builds the tree over `pts`, reordering them so that each node's points are contiguous; the root is node 0.
fn build_tree(pts: &mut [Vector3<f64>]) -> Vec<Node> {
    let identity = [Vector3::x(), Vector3::y(), Vector3::z()];
    let mut nodes = vec![make_node(pts, 0, pts.len(), identity)];
    let mut todo = vec![0usize];
    while let Some(k) = todo.pop() {
        let (start, end) = (nodes[k].start, nodes[k].end);
        if end - start <= LEAF_POINTS {
            continue;
        }
        let axis = (0..3).fold(0, |m, j| if nodes[k].half[j] > nodes[k].half[m] { j } else { m });
        let e = nodes[k].axes[axis];
        // Split at the box's middle along its longest axis (a partition, cheaper than a median), or at the
        // median when that leaves fewer than 1/8 on one side, so the depth stays O(log n).
        let cut = nodes[k].center.dot(&e);
        let slice = &mut pts[start..end];
        let mut m = 0;
        for j in 0..slice.len() {
            if slice[j].dot(&e) < cut {
                slice.swap(m, j);
                m += 1;
            }
        }
        let mut mid = start + m;
        if m * 8 < slice.len() || m * 8 > slice.len() * 7 {
            mid = start + (end - start) / 2;
            slice.select_nth_unstable_by(mid - start, |a, b| a.dot(&e).total_cmp(&b.dot(&e)));
        }
        let axes = nodes[k].axes;
        nodes[k].kids = nodes.len();
        for (s, t) in [(start, mid), (mid, end)] {
            todo.push(nodes.len());
            nodes.push(make_node(pts, s, t, axes));
        }
    }
    nodes
}

/// The node over `pts[start..end]`: principal axes (or `parent_axes` for a small node), then the box centre and
/// its half-extents along them.
fn make_node(pts: &[Vector3<f64>], start: usize, end: usize, parent_axes: [Vector3<f64>; 3]) -> Node {
    let p = &pts[start..end];
    let axes = if p.len() >= PCA_MIN_POINTS { principal_axes(p).unwrap_or(parent_axes) } else { parent_axes };
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for q in p {
        for k in 0..3 {
            let t = q.dot(&axes[k]);
            lo[k] = lo[k].min(t);
            hi[k] = hi[k].max(t);
        }
    }
    let center = (0..3).map(|k| axes[k] * (0.5 * (lo[k] + hi[k]))).sum::<Vector3<f64>>();
    let half = [0, 1, 2].map(|k| 0.5 * (hi[k] - lo[k]));
    let r2 = half[0] * half[0] + half[1] * half[1] + half[2] * half[2];
    Node { center, axes, half, r: r2.sqrt(), r2, start, end, kids: 0 }
}

/// Orthonormal eigenvectors of the points' covariance, or None when it is not finite or does not converge. They
/// only steer how tight the boxes are; every bound holds for any orthonormal axes.
fn principal_axes(p: &[Vector3<f64>]) -> Option<[Vector3<f64>; 3]> {
    let o = p[0];
    let (sum, sq) = p.iter().fold((Vector3::zeros(), Matrix3::zeros()), |(s, m), q| {
        let d = q - o;
        (s + d, m + d * d.transpose())
    });
    let n = p.len() as f64;
    let mean = sum / n;
    let cov = sq / n - mean * mean.transpose();
    if cov.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::try_new(cov, 1e-12, 200)?;
    let v = eig.eigenvectors;
    // Re-orthonormalise (Gram–Schmidt) so the box decomposition holds to rounding.
    let e0 = v.column(0).into_owned().try_normalize(0.0)?;
    let v1 = v.column(1).into_owned();
    let e1 = (v1 - e0 * e0.dot(&v1)).try_normalize(0.0)?;
    Some([e0, e1, e0.cross(&e1)])
}

/// Rejects an empty, oversized or non-finite point list, naming `what`.
pub(crate) fn check_points(what: &str, points: &[Vector3<f64>]) -> Result<()> {
    if points.is_empty() {
        return Err(Error::invalid(what, "empty"));
    }
    if points.len() > u32::MAX as usize {
        return Err(Error::invalid(what, format!("too many points ({})", points.len())));
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(Error::invalid(what, format!("point {i} is not finite")));
    }
    Ok(())
}
