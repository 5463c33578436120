//! Triangle meshes in model coordinates (mm), and what the pipeline derives from them: area-uniform surface
//! samples with normals, the minimum bounding sphere, BOP's diameter. Takes a loaded mesh; gives validation, the
//! 3D bounding box and diameter of `models_info.json`, face areas/normals, seeded samples, and the sphere SurfEmb
//! normalises the key-net input with.

use super::diameter::check_points;
pub use super::diameter::max_pairwise_distance;
use crate::rng::CounterRng;
use crate::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use std::path::PathBuf;

/// Stream word of [`Mesh::sample_surface`]'s draws ("SURF").
pub const SAMPLE_STREAM: u32 = 0x5355_5246;
/// Seed of the fixed shuffle in [`min_bounding_sphere`] (its result does not depend on it beyond rounding).
const SPHERE_SEED: u64 = 0x5748_455a_4c00_0001;

/// A triangle mesh in model coordinates, millimetres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, mm.
    pub positions_mm: Vec<[f32; 3]>,
    /// Per-vertex normals (unit), when the file has them.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Per-vertex colours in [0, 1], when the file has them (alpha dropped).
    pub colors: Option<Vec<[f32; 3]>>,
    /// Per-vertex texture coordinates, when the file has them.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Triangles as vertex indices (polygons are fan-triangulated on load).
    pub triangles: Vec<[u32; 3]>,
    /// Texture image named by the file (it may not exist; that is not an error).
    pub texture_file: Option<PathBuf>,
}

/// Surface samples: (positions in mm, unit normals), one entry per sample.
pub type SurfaceSamples = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// An axis-aligned 3D box as `models_info.json` stores it (min_x.. and size_x..), mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest coordinate along each axis, mm.
    pub min_mm: Vector3<f64>,
    /// Extent along each axis (max − min), mm.
    pub size_mm: Vector3<f64>,
}

/// A sphere in model coordinates, mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    /// Centre, mm.
    pub center_mm: Vector3<f64>,
    /// Radius, mm.
    pub radius_mm: f64,
}

impl Mesh {
    /// Checks that the mesh can be used: vertices and triangles non-empty, indices in range, positions finite, and
    /// optional per-vertex arrays as long as the positions. The error says what is wrong.
    pub fn validate(&self) -> Result<()> {
        let n = self.positions_mm.len();
        if n == 0 {
            return Err(Error::invalid("mesh", "has no vertices"));
        }
        if self.triangles.is_empty() {
            return Err(Error::invalid("mesh", "has no triangles"));
        }
        if let Some(i) = self.positions_mm.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(Error::invalid(
                "mesh",
                format!("vertex {i} has a non-finite position {:?}", self.positions_mm[i]),
            ));
        }
        for (f, tri) in self.triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&k| k as usize >= n) {
                return Err(Error::invalid(
                    "mesh",
                    format!("triangle {f} uses vertex {bad}, but there are {n} vertices"),
                ));
            }
        }
        let lens = [
            ("normals", self.normals.as_ref().map(Vec::len)),
            ("colors", self.colors.as_ref().map(Vec::len)),
            ("uvs", self.uvs.as_ref().map(Vec::len)),
        ];
        for (name, len) in lens {
            if let Some(l) = len.filter(|&l| l != n) {
                return Err(Error::invalid("mesh", format!("{l} {name} for {n} vertices")));
            }
        }
        Ok(())
    }

    /// Vertex `i` in f64, mm.
    pub fn vertex(&self, i: usize) -> Option<Vector3<f64>> {
        self.positions_mm.get(i).map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
    }

    fn vertices_f64(&self) -> Vec<Vector3<f64>> {
        self.positions_mm.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect()
    }

    /// The 3D bounding box of all vertices (models_info.json's min_* and size_*). Errors on an invalid mesh.
    pub fn bounding_box(&self) -> Result<Aabb> {
        self.validate()?;
        let v = self.vertices_f64();
        let (lo, hi) = v.iter().fold((v[0], v[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        Ok(Aabb { min_mm: lo, size_mm: hi - lo })
    }

    /// BOP's `diameter` (`misc.calc_pts_diameter`): the largest distance between any two vertices, exact (see
    /// [`max_pairwise_distance`]). Errors on an invalid mesh.
    pub fn diameter_mm(&self) -> Result<f64> {
        self.validate()?;
        max_pairwise_distance(&self.vertices_f64())
    }

    /// Per-triangle cross product (b − a) × (c − a): direction = normal, length = 2·area. Assumes a valid mesh.
    fn face_cross(&self) -> Vec<Vector3<f64>> {
        let v = |k: u32| {
            let p = self.positions_mm[k as usize];
            Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
        };
        self.triangles
            .iter()
            .map(|t| {
                let a = v(t[0]);
                (v(t[1]) - a).cross(&(v(t[2]) - a))
            })
            .collect()
    }

    /// Area of each triangle, mm². Errors on an invalid mesh.
    pub fn face_areas_mm2(&self) -> Result<Vec<f64>> {
        self.validate()?;
        Ok(self.face_cross().iter().map(|c| 0.5 * c.norm()).collect())
    }

    /// Unit normal of each triangle, right-handed from its index order (zero for a degenerate triangle). Errors on
    /// an invalid mesh.
    pub fn face_normals(&self) -> Result<Vec<Vector3<f64>>> {
        self.validate()?;
        Ok(self.face_cross().iter().map(|c| c.try_normalize(0.0).unwrap_or_else(Vector3::zeros)).collect())
    }

    /// Total surface area, mm². Errors on an invalid mesh.
    pub fn surface_area_mm2(&self) -> Result<f64> {
        Ok(self.face_areas_mm2()?.iter().sum())
    }

    /// `n` points uniform by area on the surface (as `trimesh.sample`, which SurfEmb draws its negatives with): a
    /// triangle from the area CDF (one f64 draw), then barycentric (1 − √r1, √r1·(1 − r2), √r1·r2) (two f64 draws),
    /// all from `CounterRng::new(seed, [SAMPLE_STREAM, 0, 0])`, so the same seed gives the same samples. Normals are
    /// **face normals**, never interpolated vertex normals (SurfEmb's samples take the face normal too). Errors on
    /// an invalid mesh or zero total area. Returns (points_mm, unit normals).
    pub fn sample_surface(&self, n: usize, seed: u64) -> Result<SurfaceSamples> {
        self.validate()?;
        let cross = self.face_cross();
        let mut cdf = Vec::with_capacity(cross.len());
        let mut total = 0.0;
        for c in &cross {
            total += 0.5 * c.norm();
            cdf.push(total);
        }
        let last = match cross.iter().rposition(|c| c.norm() > 0.0) {
            Some(l) if total.is_finite() && total > 0.0 => l,
            _ => return Err(Error::invalid("mesh", format!("cannot sample a surface of area {total} mm²"))),
        };
        let mut rng = CounterRng::new(seed, [SAMPLE_STREAM, 0, 0]);
        let (mut points_mm, mut normals) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let u = rng.next_f64() * total;
            let f = cdf.partition_point(|&c| c <= u).min(last);
            let (r1, r2) = (rng.next_f64(), rng.next_f64());
            let s = r1.sqrt();
            let t = self.triangles[f];
            let [a, b, c] = t.map(|k| self.vertex(k as usize).unwrap_or_else(Vector3::zeros));
            let p = a * (1.0 - s) + b * (s * (1.0 - r2)) + c * (s * r2);
            let nrm = cross[f].normalize();
            points_mm.push([p.x as f32, p.y as f32, p.z as f32]);
            normals.push([nrm.x as f32, nrm.y as f32, nrm.z as f32]);
        }
        Ok((points_mm, normals))
    }

    /// The minimum bounding sphere of all vertices (what trimesh's `bounding_sphere` gives SurfEmb as offset and
    /// scale). Errors on an invalid mesh.
    pub fn bounding_sphere(&self) -> Result<Sphere> {
        self.validate()?;
        min_bounding_sphere(&self.vertices_f64())
    }
}

/// The minimum enclosing sphere of `points_mm` by Welzl's algorithm (iterative form with 1–4 fixed support
/// points, over a shuffle with a fixed seed, so deterministic and expected O(n)). The sphere is solved from its
/// support points in coordinates relative to the bounding-box centre; containment is tested with a slack of
/// 1e-12 × the bounding-box diagonal, so every point lies within radius + 1e-12·diagonal. Errors on an empty or
/// non-finite input.
pub fn min_bounding_sphere(points_mm: &[Vector3<f64>]) -> Result<Sphere> {
    check_points("points for the bounding sphere", points_mm)?;
    let (lo, hi) = points_mm.iter().fold((points_mm[0], points_mm[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let c0 = (lo + hi) * 0.5;
    let mut p: Vec<Vector3<f64>> = points_mm.iter().map(|q| q - c0).collect();
    let mut rng = CounterRng::new(SPHERE_SEED, [0, 0, 0]);
    for i in (1..p.len()).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        p.swap(i, j);
    }
    let slack = 1e-12 * (hi - lo).norm();
    let inside = |s: &Sphere, q: &Vector3<f64>| (q - s.center_mm).norm() <= s.radius_mm + slack;
    let mut s = Sphere { center_mm: p[0], radius_mm: 0.0 };
    for i in 1..p.len() {
        if inside(&s, &p[i]) {
            continue;
        }
        s = Sphere { center_mm: p[i], radius_mm: 0.0 };
        for j in 0..i {
            if inside(&s, &p[j]) {
                continue;
            }
            s = sphere2(&p[i], &p[j]);
            for k in 0..j {
                if inside(&s, &p[k]) {
                    continue;
                }
                s = sphere3(&p[i], &p[j], &p[k]);
                for l in 0..k {
                    if !inside(&s, &p[l]) {
                        s = sphere4(&p[i], &p[j], &p[k], &p[l]);
                    }
                }
            }
        }
    }
    Ok(Sphere { center_mm: s.center_mm + c0, radius_mm: s.radius_mm })
}

/// The sphere with segment ab as diameter.
fn sphere2(a: &Vector3<f64>, b: &Vector3<f64>) -> Sphere {
    Sphere { center_mm: (a + b) * 0.5, radius_mm: 0.5 * (a - b).norm() }
}

/// The smallest sphere with a, b, c on its boundary (centre = circumcentre in their plane); for (numerically)
/// collinear points, the sphere over the farthest pair.
fn sphere3(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>) -> Sphere {
    let (u, v) = (b - a, c - a);
    let (uu, vv, uv) = (u.dot(&u), v.dot(&v), u.dot(&v));
    let det = uu * vv - uv * uv;
    if det <= 1e-14 * uu * vv {
        return [sphere2(a, b), sphere2(a, c), sphere2(b, c)].into_iter().fold(sphere2(a, b), |m, s| {
            if s.radius_mm > m.radius_mm {
                s
            } else {
                m
            }
        });
    }
    let alpha = 0.5 * vv * (uu - uv) / det;
    let beta = 0.5 * uu * (vv - uv) / det;
    let x = u * alpha + v * beta;
    Sphere { center_mm: a + x, radius_mm: x.norm().max((x - u).norm()).max((x - v).norm()) }
}

/// The sphere with a, b, c, d on its boundary; for (numerically) coplanar points, the smallest of the four
/// triangle spheres that holds the fourth point.
fn sphere4(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>, d: &Vector3<f64>) -> Sphere {
    let (u, v, w) = (b - a, c - a, d - a);
    let m = Matrix3::from_rows(&[u.transpose(), v.transpose(), w.transpose()]);
    let det = m.determinant();
    let inv = if det.abs() > 1e-12 * u.norm() * v.norm() * w.norm() { m.try_inverse() } else { None };
    if let Some(inv) = inv {
        let x = inv * Vector3::new(u.norm_squared(), v.norm_squared(), w.norm_squared()) * 0.5;
        let r = x.norm().max((x - u).norm()).max((x - v).norm()).max((x - w).norm());
        return Sphere { center_mm: a + x, radius_mm: r };
    }
    let cands = [(sphere3(a, b, c), d), (sphere3(a, b, d), c), (sphere3(a, c, d), b), (sphere3(b, c, d), a)];
    let holds = |s: &Sphere, q: &Vector3<f64>| (q - s.center_mm).norm() <= s.radius_mm * (1.0 + 1e-9);
    cands
        .iter()
        .filter(|(s, q)| holds(s, q))
        .map(|(s, _)| *s)
        .min_by(|x, y| x.radius_mm.total_cmp(&y.radius_mm))
        .unwrap_or_else(|| {
            cands.iter().map(|(s, _)| *s).fold(cands[0].0, |m, s| if s.radius_mm > m.radius_mm { s } else { m })
        })
}
