//! Procedural T-LESS-like parts: takes a few dimensions and gives closed triangle meshes (mm, centred at their
//! bounding-box centre as BOP models are, outward counter-clockwise triangles, per-vertex normals) with their
//! [`ModelInfo`] (analytic diameter, bounding box and declared symmetries), and writes them as a BOP models
//! folder (`obj_000001.ply` … + `models_info.json`). The three shipped parts cover the three kinds of symmetry
//! the evaluation must handle:
//!
//! | id | part | symmetry |
//! |----|------|----------|
//! | 1 | box 60 × 40 × 25 mm | discrete only: 180° about x, y and z |
//! | 2 | closed cylinder r 15 mm, h 40 mm | continuous about z + discrete 180° flip about x |
//! | 3 | stepped cone (flange r 15.5 mm, frustum, neck r 6 mm; h 32 mm) | continuous about z only |
//!
//! The tessellations are chosen so that every declared discrete symmetry, and every quarter turn about the
//! axis, maps the stored (f32) vertex set exactly onto itself: ring angles are built from the first octant by
//! exact swaps and sign flips. Other rotations by multiples of 2π/segments map it onto itself up to the f32
//! rounding of the ring coordinates, which the radii below 16 mm keep under 1e-6 mm.

use crate::geometry::{ContinuousSymmetry, Mesh, Pose, Symmetries};
use crate::io::models_info::{write_models_info, ModelInfo};
use crate::io::ply::{write_ply, PlyFormat};
use crate::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

/// Angular steps of the shipped revolved parts: a multiple of 4 (exact 90° and mirror symmetry of the rings),
/// fine enough that the faceted volume is within 1e-3 of the smooth solid's (1 − sin(2π/n)/(2π/n) ≈ 7e-4).
pub const SEGMENTS: usize = 96;

/// A procedural part with everything a test or a synthetic scene needs to know about it.
#[derive(Clone, Debug)]
pub struct Part {
    /// BOP object id it is written under.
    pub id: u32,
    /// Short name, for logs.
    pub name: &'static str,
    /// The mesh, mm.
    pub mesh: Mesh,
    /// Its models_info entry (analytic diameter and bbox, declared symmetries).
    pub info: ModelInfo,
    /// Exact volume of the tessellated solid, mm³ (what the mesh's signed volume must equal).
    pub volume_mm3: f64,
    /// Volume of the smooth solid the mesh approximates, mm³ (equal to `volume_mm3` for the box).
    pub smooth_volume_mm3: f64,
    /// For revolved parts, the number of equal angular steps about the symmetry axis: rotations by multiples
    /// of 2π/segments map the vertex set onto itself. `None` for the box.
    pub segments: Option<usize>,
}

/// The three shipped parts, ids 1–3 (see the module table).
pub fn tless_like_parts() -> Result<Vec<Part>> {
    Ok(vec![
        box_part(1, [60.0, 40.0, 25.0], [6, 4, 3])?,
        cylinder_part(2, 15.0, 40.0, SEGMENTS)?,
        lathe_part(
            3,
            "stepped_cone",
            &[[0.0, -16.0], [15.5, -16.0], [15.5, -10.0], [9.0, 8.0], [6.0, 8.0], [6.0, 16.0], [0.0, 16.0]],
            SEGMENTS,
            false,
        )?,
    ])
}

/// Writes [`tless_like_parts`] into `dir` (created if needed) as binary little-endian `obj_{id:06}.ply` files and
/// a BOP-layout `models_info.json`; the bytes depend on nothing but this code, so a regenerated folder equals the
/// committed assets/models/tless_like/.
pub fn write_parts(dir: impl AsRef<Path>) -> Result<()> {
    let dir = dir.as_ref();
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut infos = BTreeMap::new();
    for part in tless_like_parts()? {
        write_ply(dir.join(format!("obj_{:06}.ply", part.id)), &part.mesh, PlyFormat::BinaryLittleEndian)?;
        infos.insert(part.id, part.info);
    }
    write_models_info(dir.join("models_info.json"), &infos)
}

/// A box with side lengths `size_mm` (x, y, z), centred at the origin, each face a grid with `divisions` cells
/// along each axis (shared by the faces meeting at an edge, so no T-junctions). Declares the three 180°
/// rotations about x, y and z (the box's symmetry group when the sides are distinct).
pub fn box_part(id: u32, size_mm: [f64; 3], divisions: [usize; 3]) -> Result<Part> {
    if size_mm.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(Error::invalid("box size_mm", format!("{size_mm:?}: sides must be positive")));
    }
    if divisions.iter().any(|&d| d == 0 || d > 10_000) {
        return Err(Error::invalid("box divisions", format!("{divisions:?}: each must be in 1..=10000")));
    }
    let half = size_mm.map(|s| s / 2.0);
    // Grid coordinates along each axis, mirror-exact: g[n - i] == -g[i].
    let grid: Vec<Vec<f32>> = (0..3)
        .map(|a| {
            let n = divisions[a];
            let raw: Vec<f64> = (0..=n).map(|i| -half[a] + size_mm[a] * i as f64 / n as f64).collect();
            (0..=n).map(|i| if 2 * i <= n { raw[i] as f32 } else { -(raw[n - i] as f32) }).collect()
        })
        .collect();
    let mut mesh = Mesh { normals: Some(Vec::new()), ..Default::default() };
    for a in 0..3 {
        for sign in [1.0f32, -1.0] {
            // (u, v, normal) right-handed so the grid's CCW quads face outward.
            let (u, v) = if sign > 0.0 { ((a + 1) % 3, (a + 2) % 3) } else { ((a + 2) % 3, (a + 1) % 3) };
            let mut normal = [0f32; 3];
            normal[a] = sign;
            let base = mesh.positions_mm.len() as u32;
            let (nu, nv) = (divisions[u], divisions[v]);
            for j in 0..=nv {
                for i in 0..=nu {
                    let mut p = [0f32; 3];
                    p[a] = sign * half[a] as f32;
                    p[u] = grid[u][i];
                    p[v] = grid[v][j];
                    mesh.positions_mm.push(p);
                    if let Some(n) = mesh.normals.as_mut() {
                        n.push(normal);
                    }
                }
            }
            let at = |i: usize, j: usize| base + (j * (nu + 1) + i) as u32;
            for j in 0..nv {
                for i in 0..nu {
                    mesh.triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                    mesh.triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
                }
            }
        }
    }
    let volume = size_mm[0] * size_mm[1] * size_mm[2];
    let flip = |d: [f64; 3]| Pose::new(Matrix3::from_diagonal(&Vector3::from(d)), Vector3::zeros());
    let info = ModelInfo {
        diameter_mm: (size_mm[0].powi(2) + size_mm[1].powi(2) + size_mm[2].powi(2)).sqrt(),
        min_mm: half.map(|h| -h),
        size_mm,
        symmetries: Symmetries {
            discrete: vec![flip([1.0, -1.0, -1.0]), flip([-1.0, 1.0, -1.0]), flip([-1.0, -1.0, 1.0])],
            continuous: vec![],
        },
        missing: Vec::new(),
    };
    Ok(Part { id, name: "box", mesh, info, volume_mm3: volume, smooth_volume_mm3: volume, segments: None })
}

/// A closed cylinder of `radius_mm` and `height_mm` about z, centred at the origin, `segments` facets around
/// (a multiple of 4). Declares the continuous symmetry about z and the 180° flip about x (top ↔ bottom).
pub fn cylinder_part(id: u32, radius_mm: f64, height_mm: f64, segments: usize) -> Result<Part> {
    let (r, h) = (radius_mm, height_mm / 2.0);
    lathe_part(id, "cylinder", &[[0.0, -h], [r, -h], [r, h], [0.0, h]], segments, true)
}

/// A solid of revolution about z from a profile of (radius, z) points in mm that starts and ends on the axis
/// (radius 0) and runs bottom → outside → top, so the surface faces outward. Each profile segment is a band
/// with its own vertices (sharp creases between bands, smooth normals around). Declares the continuous
/// symmetry about z and, with `flip_x`, the 180° rotation about x (only valid for a profile symmetric in z).
/// The profile's bounding box must be centred on z = 0 for the BOP convention; this is checked.
pub fn lathe_part(id: u32, name: &'static str, profile: &[[f64; 2]], segments: usize, flip_x: bool) -> Result<Part> {
    let bad = |msg: String| Error::invalid(format!("lathe profile of {name}"), msg);
    if segments < 8 || segments % 4 != 0 || segments > 100_000 {
        return Err(Error::invalid("segments", format!("{segments}: must be a multiple of 4 in 8..=100000")));
    }
    if profile.len() < 3 || profile.iter().flatten().any(|v| !v.is_finite()) {
        return Err(bad("needs at least 3 finite points".into()));
    }
    let (first, last) = (profile[0], profile[profile.len() - 1]);
    if first[0] != 0.0 || last[0] != 0.0 || profile[1..profile.len() - 1].iter().any(|p| p[0] <= 0.0) {
        return Err(bad("must start and end on the axis (radius 0) with positive radii between".into()));
    }
    if profile.windows(2).any(|w| w[0] == w[1]) {
        return Err(bad("repeated consecutive point".into()));
    }
    let z_lo = profile.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
    let z_hi = profile.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
    if (z_lo + z_hi).abs() > 1e-9 * (z_hi - z_lo) {
        return Err(bad(format!("z range [{z_lo}, {z_hi}] is not centred on 0")));
    }
    let ring = unit_ring(segments);
    let n = segments;
    let mut mesh = Mesh { normals: Some(Vec::new()), ..Default::default() };
    let mut normals = Vec::new();
    for w in profile.windows(2) {
        let ([r0, z0], [r1, z1]) = (w[0], w[1]);
        let len = ((r1 - r0).powi(2) + (z1 - z0).powi(2)).sqrt();
        let (nr, nz) = ((z1 - z0) / len, -(r1 - r0) / len);
        // Ring of profile point (r, z): one vertex on the axis, else `n` around.
        let mut push_ring = |r: f64, z: f64| -> Vec<u32> {
            let start = mesh.positions_mm.len() as u32;
            if r == 0.0 {
                mesh.positions_mm.push([0.0, 0.0, z as f32]);
                normals.push([0.0, 0.0, nz.signum() as f32]);
            } else {
                for &[c, s] in &ring {
                    mesh.positions_mm.push([(r * c) as f32, (r * s) as f32, z as f32]);
                    normals.push([(nr * c) as f32, (nr * s) as f32, nz as f32]);
                }
            }
            (start..mesh.positions_mm.len() as u32).collect()
        };
        let a = push_ring(r0, z0);
        let b = push_ring(r1, z1);
        for k in 0..n {
            let k1 = (k + 1) % n;
            match (a.len(), b.len()) {
                (1, _) => mesh.triangles.push([a[0], b[k1], b[k]]),
                (_, 1) => mesh.triangles.push([a[k], a[k1], b[0]]),
                _ => {
                    mesh.triangles.push([a[k], a[k1], b[k1]]);
                    mesh.triangles.push([a[k], b[k1], b[k]]);
                }
            }
        }
    }
    mesh.normals = Some(normals);

    // Σ over bands of ∫ r(z)² dz; the n-gon cross-section has area (n/2)·sin(2π/n)·r², the circle π·r².
    let int_r2: f64 = profile
        .windows(2)
        .map(|w| (w[1][1] - w[0][1]) * (w[0][0].powi(2) + w[0][0] * w[1][0] + w[1][0].powi(2)) / 3.0)
        .sum();
    let ngon = n as f64 / 2.0 * (std::f64::consts::TAU / n as f64).sin();
    // Diameter: farthest pair of profile points on opposite sides of the axis (antipodal vertices exist since
    // n is even).
    let mut diameter: f64 = 0.0;
    for p in profile {
        for q in profile {
            diameter = diameter.max(((p[0] + q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
        }
    }
    let r_max = profile.iter().map(|p| p[0]).fold(0.0, f64::max);
    let mut discrete = vec![];
    if flip_x {
        discrete.push(Pose::new(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)), Vector3::zeros()));
    }
    let info = ModelInfo {
        diameter_mm: diameter,
        min_mm: [-r_max, -r_max, z_lo],
        size_mm: [2.0 * r_max, 2.0 * r_max, z_hi - z_lo],
        symmetries: Symmetries {
            discrete,
            continuous: vec![ContinuousSymmetry { axis: Vector3::z(), offset_mm: Vector3::zeros() }],
        },
        missing: Vec::new(),
    };
    Ok(Part {
        id,
        name,
        mesh,
        info,
        volume_mm3: ngon * int_r2,
        smooth_volume_mm3: std::f64::consts::PI * int_r2,
        segments: Some(n),
    })
}

/// (cos, sin) of 2πk/n for k in 0..n (n a multiple of 4), built from the first octant by exact swaps and sign
/// changes so that the set is closed under 90° rotations and mirrors bit for bit.
fn unit_ring(n: usize) -> Vec<[f64; 2]> {
    let q = n / 4;
    let angle = |k: usize| std::f64::consts::TAU * k as f64 / n as f64;
    let quadrant: Vec<[f64; 2]> = (0..=q)
        .map(|k| {
            if 2 * k == q {
                let c = angle(k).cos();
                [c, c]
            } else if 2 * k < q {
                [angle(k).cos(), angle(k).sin()]
            } else {
                let j = q - k;
                [angle(j).sin(), angle(j).cos()]
            }
        })
        .collect();
    (0..n)
        .map(|k| {
            let [c, s] = quadrant[k % q];
            // `+ 0.0` turns -0.0 into 0.0, so no file holds a negative zero.
            match k / q {
                0 => [c + 0.0, s + 0.0],
                1 => [-s + 0.0, c + 0.0],
                2 => [-c + 0.0, -s + 0.0],
                _ => [s + 0.0, -c + 0.0],
            }
        })
        .collect()
}
