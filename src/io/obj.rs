//! Wavefront OBJ meshes: takes a `.obj` file (through the `tobj` crate, triangulated, one index per vertex) and
//! gives a [`Mesh`] in mm, all groups/objects merged. Normals, texture coordinates and vertex colours are kept
//! when every vertex has them; the first material's diffuse texture becomes `texture_file`. Before tobj sees the
//! text, every `f`/`l` element is checked: at least 3 vertices, and every position, texture and normal index in
//! range (tobj would turn `f 1 2` into a degenerate triangle and ignore a texture index when the file has no
//! `vt`). Material libraries are read only as a plain file name beside the model, only a regular file (not a
//! link or a device) of at most [`MAX_MTL_BYTES`]; any other `mtllib` (`/dev/zero`, `../x.mtl`) is skipped with a
//! warning. A missing, refused or broken `.mtl` only loses the texture name; it is not an error. Malformed OBJ
//! data gives [`Error::Parse`] naming the file and the line.

use crate::geometry::Mesh;
use crate::{Error, Result};
use std::io::{BufReader, Read};
use std::path::{Component, Path};

/// The largest material library read, bytes (a real `.mtl` is a few kB).
pub const MAX_MTL_BYTES: u64 = 1 << 20;

/// Reads an OBJ mesh from `path` (materials looked up beside it).
pub fn read_obj(path: impl AsRef<Path>) -> Result<Mesh> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_obj(&bytes, path)
}

/// Parses OBJ bytes; `path` names the file in errors and is where `mtllib` files are looked up.
pub fn parse_obj(bytes: &[u8], path: &Path) -> Result<Mesh> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        Error::parse(path, "obj", format!("not UTF-8 text (byte {}): tobj reads text lines", e.valid_up_to()))
    })?;
    check_elements(text, path)?;
    let dir = path.parent().unwrap_or(Path::new("")).to_path_buf();
    let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let mut reader = BufReader::new(bytes);
    let (models, materials) = tobj::load_obj_buf(&mut reader, &options, |mtl| load_mtl_beside(path, &dir, mtl))
        .map_err(|e| Error::parse(path, "obj", format!("{e} (tobj)")))?;
    let materials = materials.unwrap_or_default();

    let total: usize = models.iter().map(|m| m.mesh.positions.len() / 3).sum();
    if total > u32::MAX as usize {
        return Err(Error::parse(path, "obj", format!("{total} vertices do not fit 32-bit indices")));
    }
    let all = |f: fn(&tobj::Mesh) -> (usize, usize)| {
        models.iter().all(|m| {
            let (len, per) = f(&m.mesh);
            len == m.mesh.positions.len() / 3 * per
        })
    };
    let keep_normals = all(|m| (m.normals.len(), 3));
    let keep_uvs = all(|m| (m.texcoords.len(), 2));
    let keep_colors = all(|m| (m.vertex_color.len(), 3));

    let mut mesh = Mesh { positions_mm: Vec::with_capacity(total), ..Default::default() };
    let mut normals = Vec::new();
    let mut uvs = Vec::new();
    let mut colors = Vec::new();
    for model in &models {
        let m = &model.mesh;
        let base = mesh.positions_mm.len();
        let n = m.positions.len() / 3;
        for (i, p) in m.positions.chunks_exact(3).enumerate() {
            if p.iter().any(|v| !v.is_finite()) {
                return Err(Error::parse(
                    path,
                    format!("object '{}' vertex {i}", model.name),
                    format!("non-finite position ({}, {}, {})", p[0], p[1], p[2]),
                ));
            }
            mesh.positions_mm.push([p[0], p[1], p[2]]);
        }
        if keep_normals {
            normals.extend(m.normals.chunks_exact(3).map(|v| [v[0], v[1], v[2]]));
        }
        if keep_uvs {
            uvs.extend(m.texcoords.chunks_exact(2).map(|v| [v[0], v[1]]));
        }
        if keep_colors {
            colors.extend(m.vertex_color.chunks_exact(3).map(|v| [v[0], v[1], v[2]]));
        }
        if m.indices.len() % 3 != 0 {
            return Err(Error::parse(path, format!("object '{}'", model.name), "face indices are not triangles"));
        }
        for (f, t) in m.indices.chunks_exact(3).enumerate() {
            if let Some(&k) = t.iter().find(|&&k| k as usize >= n) {
                return Err(Error::parse(
                    path,
                    format!("object '{}' face {f}", model.name),
                    format!("vertex index {k} ≥ {n} vertices"),
                ));
            }
            let b = base as u32;
            mesh.triangles.push([t[0] + b, t[1] + b, t[2] + b]);
        }
        if mesh.texture_file.is_none() {
            let tex = model.mesh.material_id.and_then(|id| materials.get(id)).and_then(|m| m.diffuse_texture.clone());
            mesh.texture_file = tex.filter(|t| !t.is_empty()).map(|t| dir.join(t));
        }
    }
    if mesh.positions_mm.is_empty() {
        return Err(Error::parse(path, "obj", "no vertices (empty mesh)"));
    }
    if mesh.triangles.is_empty() {
        return Err(Error::parse(path, "obj", "no faces (empty mesh)"));
    }
    mesh.normals = keep_normals.then_some(normals);
    mesh.uvs = keep_uvs.then_some(uvs);
    mesh.colors = keep_colors.then_some(colors);
    Ok(mesh)
}

/// The material loader: `mtl` only as a plain file name in `dir`, only a regular file up to [`MAX_MTL_BYTES`];
/// anything else is refused (logged; the mesh just has no texture).
fn load_mtl_beside(obj: &Path, dir: &Path, mtl: &Path) -> tobj::MTLLoadResult {
    let refuse = |why: String| {
        log::warn!("{}: mtllib {} not read: {why}", obj.display(), mtl.display());
        Err(tobj::LoadError::OpenFileFailed)
    };
    let mut parts = mtl.components();
    let (Some(Component::Normal(name)), None) = (parts.next(), parts.next()) else {
        return refuse("only a file name beside the model is read".into());
    };
    let full = dir.join(name);
    let meta = match std::fs::symlink_metadata(&full) {
        Ok(m) => m,
        Err(e) => return refuse(e.to_string()),
    };
    if !meta.file_type().is_file() {
        return refuse("not a regular file".into());
    }
    if meta.len() > MAX_MTL_BYTES {
        return refuse(format!("{} bytes > {MAX_MTL_BYTES}", meta.len()));
    }
    let mut buf = Vec::new();
    let read = std::fs::File::open(&full).and_then(|f| f.take(MAX_MTL_BYTES + 1).read_to_end(&mut buf));
    match read {
        Err(e) => refuse(e.to_string()),
        Ok(n) if n as u64 > MAX_MTL_BYTES => refuse(format!("more than {MAX_MTL_BYTES} bytes")),
        Ok(_) => tobj::load_mtl_buf(&mut BufReader::new(&buf[..])),
    }
}

/// Checks every face (`f`) and polyline (`l`) line as tobj will read it: at least 3 vertices, each
/// `v[/vt[/vn]]` index a non-zero integer within the positions, texture coordinates and normals of the file
/// (negative indices count back from the last one defined so far). The error names the line.
fn check_elements(text: &str, path: &Path) -> Result<()> {
    let mut total = [0usize; 3];
    for line in text.lines() {
        match line.split_whitespace().next() {
            Some("v") => total[0] += 1,
            Some("vt") => total[1] += 1,
            Some("vn") => total[2] += 1,
            _ => {}
        }
    }
    const KINDS: [&str; 3] = ["vertex", "texture coordinate", "normal"];
    let mut so_far = [0usize; 3];
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        let kw = words.next();
        let k = match kw {
            Some("v") => 0,
            Some("vt") => 1,
            Some("vn") => 2,
            Some("f") | Some("l") => 3,
            _ => continue,
        };
        if k < 3 {
            so_far[k] += 1;
            continue;
        }
        let err = |msg: String| Error::parse(path, format!("line {}", n + 1), msg);
        let corners: Vec<&str> = words.collect();
        if corners.len() < 3 {
            return Err(err(format!(
                "'{}' element with {} vertices; a face needs at least 3",
                kw.unwrap_or(""),
                corners.len()
            )));
        }
        for (c, corner) in corners.iter().enumerate() {
            let parts: Vec<&str> = corner.split('/').collect();
            if parts.len() > 3 || parts[0].is_empty() {
                return Err(err(format!("face vertex {c} '{corner}' is not v, v/vt, v//vn or v/vt/vn")));
            }
            for (kind, idx) in parts.iter().enumerate() {
                if idx.is_empty() {
                    continue;
                }
                let what = KINDS[kind];
                let i: i64 =
                    idx.parse().map_err(|_| err(format!("face vertex {c}: {what} index '{idx}' is not an integer")))?;
                let ok = match i {
                    0 => false,
                    i if i > 0 => (i as u64) <= total[kind] as u64,
                    i => i.unsigned_abs() <= so_far[kind] as u64,
                };
                if !ok {
                    return Err(err(format!(
                        "face vertex {c}: {what} index {i} out of range (the file has {} {what}s)",
                        total[kind]
                    )));
                }
            }
        }
    }
    Ok(())
}
