//! The PLY writer: a [`Mesh`] as ascii or binary PLY bytes laid out as BOP's models are, readable by this
//! crate's reader, BOP's toolkit and MeshLab.

use super::PlyFormat;
use crate::geometry::Mesh;
use crate::{Error, Result};
use std::fmt::Write as _;
use std::path::Path;

/// Encodes `mesh` as PLY bytes: float x y z, then float nx ny nz, uchar red green blue (colours × 255, rounded)
/// and float texture_u texture_v when the mesh has them, and `list uchar int vertex_indices` triangles, as BOP's
/// models are laid out. `texture_file` becomes `comment TextureFile NAME` (its file name only, relative to the
/// PLY's folder). The bytes are a pure function of the mesh, so regenerated files compare equal.
pub fn encode_ply(mesh: &Mesh, format: PlyFormat) -> Result<Vec<u8>> {
    validate_for_write(mesh)?;
    let n = mesh.positions_mm.len();
    let mut head = String::new();
    head.push_str("ply\n");
    let _ = writeln!(head, "format {} 1.0", format.header_name());
    head.push_str("comment posemble generated\n");
    if let Some(t) = &mesh.texture_file {
        if let Some(name) = t.file_name() {
            let _ = writeln!(head, "comment TextureFile {}", name.to_string_lossy());
        }
    }
    let _ = writeln!(head, "element vertex {n}");
    for p in ["x", "y", "z"] {
        let _ = writeln!(head, "property float {p}");
    }
    if mesh.normals.is_some() {
        for p in ["nx", "ny", "nz"] {
            let _ = writeln!(head, "property float {p}");
        }
    }
    if mesh.colors.is_some() {
        for p in ["red", "green", "blue"] {
            let _ = writeln!(head, "property uchar {p}");
        }
    }
    if mesh.uvs.is_some() {
        for p in ["texture_u", "texture_v"] {
            let _ = writeln!(head, "property float {p}");
        }
    }
    let _ = writeln!(head, "element face {}", mesh.triangles.len());
    head.push_str("property list uchar int vertex_indices\nend_header\n");

    let color_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
    let mut out = head.into_bytes();
    match format {
        PlyFormat::Ascii => {
            let mut s = String::with_capacity(n * 40 + mesh.triangles.len() * 24);
            for i in 0..n {
                let p = mesh.positions_mm[i];
                let _ = write!(s, "{} {} {}", p[0], p[1], p[2]);
                if let Some(nr) = &mesh.normals {
                    let v = nr[i];
                    let _ = write!(s, " {} {} {}", v[0], v[1], v[2]);
                }
                if let Some(c) = &mesh.colors {
                    let v = c[i];
                    let _ = write!(s, " {} {} {}", color_u8(v[0]), color_u8(v[1]), color_u8(v[2]));
                }
                if let Some(uv) = &mesh.uvs {
                    let v = uv[i];
                    let _ = write!(s, " {} {}", v[0], v[1]);
                }
                s.push('\n');
            }
            for t in &mesh.triangles {
                let _ = writeln!(s, "3 {} {} {}", t[0], t[1], t[2]);
            }
            out.extend_from_slice(s.as_bytes());
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let be = format == PlyFormat::BinaryBigEndian;
            let f =
                |out: &mut Vec<u8>, v: f32| out.extend_from_slice(&if be { v.to_be_bytes() } else { v.to_le_bytes() });
            for i in 0..n {
                for &v in &mesh.positions_mm[i] {
                    f(&mut out, v);
                }
                if let Some(nr) = &mesh.normals {
                    for &v in &nr[i] {
                        f(&mut out, v);
                    }
                }
                if let Some(c) = &mesh.colors {
                    out.extend(c[i].iter().map(|&v| color_u8(v)));
                }
                if let Some(uv) = &mesh.uvs {
                    for &v in &uv[i] {
                        f(&mut out, v);
                    }
                }
            }
            for t in &mesh.triangles {
                out.push(3);
                for &k in t {
                    let k = k as i32; // validated: k < n ≤ i32::MAX
                    out.extend_from_slice(&if be { k.to_be_bytes() } else { k.to_le_bytes() });
                }
            }
        }
    }
    Ok(out)
}

/// Writes `mesh` to `path` as [`encode_ply`] lays it out.
pub fn write_ply(path: impl AsRef<Path>, mesh: &Mesh, format: PlyFormat) -> Result<()> {
    let path = path.as_ref();
    let bytes = encode_ply(mesh, format)?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

fn validate_for_write(mesh: &Mesh) -> Result<()> {
    let n = mesh.positions_mm.len();
    if n == 0 || mesh.triangles.is_empty() {
        return Err(Error::invalid("mesh", "empty mesh (no vertices or no triangles) cannot be written as PLY"));
    }
    if n > i32::MAX as usize {
        return Err(Error::invalid("mesh", format!("{n} vertices do not fit PLY int indices")));
    }
    let check = |name: &str, len: Option<usize>| match len {
        Some(l) if l != n => Err(Error::invalid("mesh", format!("{l} {name} for {n} vertices"))),
        _ => Ok(()),
    };
    check("normals", mesh.normals.as_ref().map(Vec::len))?;
    check("colours", mesh.colors.as_ref().map(Vec::len))?;
    check("uvs", mesh.uvs.as_ref().map(Vec::len))?;
    if let Some(i) = mesh.positions_mm.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(Error::invalid("mesh", format!("vertex {i} has a non-finite position")));
    }
    if let Some((i, t)) = mesh.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&k| k as usize >= n)) {
        return Err(Error::invalid("mesh", format!("triangle {i} {t:?} indexes past {n} vertices")));
    }
    Ok(())
}
