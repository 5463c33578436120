//! PLY meshes: takes a `.ply` file (ascii, binary little- or big-endian 1.0, any scalar types) and gives a
//! [`Mesh`] in mm; takes a [`Mesh`] and gives a PLY file (ascii or binary) that this reader, BOP's toolkit and
//! MeshLab read back.
//!
//! What is read: vertex `x y z` (required), `nx ny nz`, `red green blue` (`alpha` ignored; integer colours are
//! divided by 255, float colours kept), `texture_u texture_v` (also `texture_s/t`, `s/t`, `u/v`); faces from the
//! `vertex_indices` (or `vertex_index`) list, polygons fan-triangulated; `comment TextureFile X` names the
//! texture (relative to the file's folder; it need not exist). Every other property and element (per-face
//! `texcoord`, `edge`, `material`, ...) is read past and dropped. A malformed file gives [`Error::Parse`] naming
//! the file and the header line, element or property at fault; arbitrary bytes never panic.

use crate::geometry::Mesh;
use crate::{Error, Result};
use std::path::Path;

mod header;
mod write;

use header::{clip, parse_header, Element, Header, PropKind, Scalar};
pub use write::{encode_ply, write_ply};

/// How the element data is encoded, as the `format` header line says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    /// `format ascii 1.0`: whitespace-separated text, one element per line.
    Ascii,
    /// `format binary_little_endian 1.0` (what BOP ships).
    BinaryLittleEndian,
    /// `format binary_big_endian 1.0`.
    BinaryBigEndian,
}

impl PlyFormat {
    fn header_name(self) -> &'static str {
        match self {
            PlyFormat::Ascii => "ascii",
            PlyFormat::BinaryLittleEndian => "binary_little_endian",
            PlyFormat::BinaryBigEndian => "binary_big_endian",
        }
    }
}

/// Reads a PLY mesh from `path`.
pub fn read_ply(path: impl AsRef<Path>) -> Result<Mesh> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_ply(&bytes, path)
}

/// Parses PLY bytes; `path` is used in error messages and to resolve `comment TextureFile` (it is not read).
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<Mesh> {
    let header = parse_header(bytes, path)?;
    let data = bytes.get(header.data_start..).unwrap_or(&[]);
    match header.format {
        PlyFormat::Ascii => {
            let mut src = AsciiSrc { data, pos: 0, line: header.lines + 1 };
            read_body(&header, &mut src, data.len(), path)
        }
        PlyFormat::BinaryLittleEndian => {
            read_body(&header, &mut BinSrc { data, pos: 0, big_endian: false }, data.len(), path)
        }
        PlyFormat::BinaryBigEndian => {
            read_body(&header, &mut BinSrc { data, pos: 0, big_endian: true }, data.len(), path)
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Data sources

/// Why a value could not be read.
enum Fail {
    Eof,
    /// A token that is not a number of the type (ascii only).
    BadToken {
        line: usize,
        token: String,
        ty: Scalar,
    },
    /// A negative list count.
    NegativeCount(i64),
}

/// One element value at a time, from ascii or binary data.
trait Source {
    /// A scalar of type `ty` as f64.
    fn scalar(&mut self, ty: Scalar) -> Result<f64, Fail>;
    /// An integer-typed value (list count, index) as i64.
    fn integer(&mut self, ty: Scalar) -> Result<i64, Fail>;
    /// Reads past one value.
    fn skip(&mut self, ty: Scalar) -> Result<(), Fail>;
}

struct AsciiSrc<'a> {
    data: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> AsciiSrc<'a> {
    fn token(&mut self) -> Result<&'a [u8], Fail> {
        let d = self.data;
        let mut p = self.pos;
        while p < d.len() && d[p].is_ascii_whitespace() {
            if d[p] == b'\n' {
                self.line += 1;
            }
            p += 1;
        }
        let start = p;
        while p < d.len() && !d[p].is_ascii_whitespace() {
            p += 1;
        }
        self.pos = p;
        if start == p {
            Err(Fail::Eof)
        } else {
            Ok(&d[start..p])
        }
    }
    fn bad(&self, tok: &[u8], ty: Scalar) -> Fail {
        Fail::BadToken { line: self.line, token: clip(&String::from_utf8_lossy(tok)), ty }
    }
}

impl Source for AsciiSrc<'_> {
    fn scalar(&mut self, ty: Scalar) -> Result<f64, Fail> {
        let tok = self.token()?;
        let v = std::str::from_utf8(tok).ok().and_then(|s| s.parse::<f64>().ok());
        match v {
            Some(v) if !ty.is_integer() || v.fract() == 0.0 => Ok(v),
            _ => Err(self.bad(tok, ty)),
        }
    }
    fn integer(&mut self, ty: Scalar) -> Result<i64, Fail> {
        let tok = self.token()?;
        let s = std::str::from_utf8(tok).ok();
        if let Some(v) = s.and_then(|s| s.parse::<i64>().ok()) {
            return Ok(v);
        }
        // Some writers print integers as "3.0".
        match s.and_then(|s| s.parse::<f64>().ok()) {
            Some(v) if v.fract() == 0.0 && v.abs() < 9.0e15 => Ok(v as i64),
            _ => Err(self.bad(tok, ty)),
        }
    }
    fn skip(&mut self, _ty: Scalar) -> Result<(), Fail> {
        self.token().map(|_| ())
    }
}

struct BinSrc<'a> {
    data: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl BinSrc<'_> {
    #[inline]
    fn take<const N: usize>(&mut self) -> Result<[u8; N], Fail> {
        let end = self.pos.checked_add(N).ok_or(Fail::Eof)?;
        let s = self.data.get(self.pos..end).ok_or(Fail::Eof)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if self.big_endian {
            a.reverse();
        }
        self.pos = end;
        Ok(a)
    }
}

impl Source for BinSrc<'_> {
    #[inline]
    fn scalar(&mut self, ty: Scalar) -> Result<f64, Fail> {
        Ok(match ty {
            Scalar::I8 => i8::from_le_bytes(self.take()?) as f64,
            Scalar::U8 => u8::from_le_bytes(self.take()?) as f64,
            Scalar::I16 => i16::from_le_bytes(self.take()?) as f64,
            Scalar::U16 => u16::from_le_bytes(self.take()?) as f64,
            Scalar::I32 => i32::from_le_bytes(self.take()?) as f64,
            Scalar::U32 => u32::from_le_bytes(self.take()?) as f64,
            Scalar::F32 => f32::from_le_bytes(self.take()?) as f64,
            Scalar::F64 => f64::from_le_bytes(self.take()?),
        })
    }
    #[inline]
    fn integer(&mut self, ty: Scalar) -> Result<i64, Fail> {
        Ok(match ty {
            Scalar::I8 => i8::from_le_bytes(self.take()?) as i64,
            Scalar::U8 => u8::from_le_bytes(self.take()?) as i64,
            Scalar::I16 => i16::from_le_bytes(self.take()?) as i64,
            Scalar::U16 => u16::from_le_bytes(self.take()?) as i64,
            Scalar::I32 => i32::from_le_bytes(self.take()?) as i64,
            Scalar::U32 => u32::from_le_bytes(self.take()?) as i64,
            // Float-typed values are only skipped or rejected by the header checks; read them as truncated ints.
            Scalar::F32 => f32::from_le_bytes(self.take()?) as i64,
            Scalar::F64 => f64::from_le_bytes(self.take()?) as i64,
        })
    }
    #[inline]
    fn skip(&mut self, ty: Scalar) -> Result<(), Fail> {
        let end = self.pos.checked_add(ty.size()).ok_or(Fail::Eof)?;
        if end > self.data.len() {
            return Err(Fail::Eof);
        }
        self.pos = end;
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Body

/// What a vertex property is used for.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Role {
    Pos(usize),
    Normal(usize),
    Color(usize),
    Uv(usize),
    Skip,
}

fn fail_to_error(path: &Path, f: Fail, element: &str, index: usize, prop: &str) -> Error {
    match f {
        Fail::Eof => Error::parse(
            path,
            format!("{element} {index}"),
            format!("unexpected end of file (reading property {prop})"),
        ),
        Fail::BadToken { line, token, ty } => Error::parse(
            path,
            format!("line {line}, {element} {index} property {prop}"),
            format!("expected a number of type {}, got '{token}'", ty.name()),
        ),
        Fail::NegativeCount(n) => {
            Error::parse(path, format!("{element} {index} property {prop}"), format!("negative list length {n}"))
        }
    }
}

fn skip_list<S: Source>(src: &mut S, count: Scalar, item: Scalar) -> Result<(), Fail> {
    let n = src.integer(count)?;
    if n < 0 {
        return Err(Fail::NegativeCount(n));
    }
    for _ in 0..n {
        src.skip(item)?;
    }
    Ok(())
}

fn read_body<S: Source>(header: &Header, src: &mut S, data_len: usize, path: &Path) -> Result<Mesh> {
    let vertex = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .ok_or_else(|| Error::parse(path, "header", "no vertex element"))?;
    // Roles of the vertex properties.
    let mut roles = vec![Role::Skip; vertex.props.len()];
    let mut assign = |names: &[&str], make: fn(usize) -> Role, required: bool| -> Result<bool> {
        let idx: Vec<Option<usize>> = names.iter().map(|n| vertex.prop(n)).collect();
        if idx.iter().any(|i| i.is_none()) {
            if required {
                let missing = names.iter().zip(&idx).find(|(_, i)| i.is_none()).map_or("?", |(n, _)| *n);
                return Err(Error::parse(path, "header", format!("vertex element has no property {missing}")));
            }
            return Ok(false);
        }
        for (k, i) in idx.into_iter().flatten().enumerate() {
            if let PropKind::List { .. } = vertex.props[i].kind {
                if required {
                    return Err(Error::parse(
                        path,
                        "header",
                        format!("vertex property {} must be a scalar, not a list", names[k]),
                    ));
                }
                return Ok(false);
            }
        }
        for (k, n) in names.iter().enumerate() {
            if let Some(i) = vertex.prop(n) {
                roles[i] = make(k);
            }
        }
        Ok(true)
    };
    assign(&["x", "y", "z"], Role::Pos, true)?;
    let has_normals = assign(&["nx", "ny", "nz"], Role::Normal, false)?;
    let has_colors = assign(&["red", "green", "blue"], Role::Color, false)?
        || assign(&["diffuse_red", "diffuse_green", "diffuse_blue"], Role::Color, false)?;
    let mut has_uvs = false;
    for pair in [["texture_u", "texture_v"], ["texture_s", "texture_t"], ["s", "t"], ["u", "v"]] {
        if assign(&pair, Role::Uv, false)? {
            has_uvs = true;
            break;
        }
    }
    let color_scale: [f64; 3] = {
        let mut s = [1.0; 3];
        for (i, p) in vertex.props.iter().enumerate() {
            if let (Role::Color(c), PropKind::Scalar(t)) = (roles[i], p.kind) {
                if t.is_integer() {
                    s[c] = 1.0 / 255.0;
                }
            }
        }
        s
    };

    let face = header
        .elements
        .iter()
        .find(|e| e.name == "face")
        .ok_or_else(|| Error::parse(path, "header", "no face element (a mesh needs triangles)"))?;
    let index_prop = face.prop("vertex_indices").or_else(|| face.prop("vertex_index")).ok_or_else(|| {
        Error::parse(path, "header", "face element has no vertex_indices (or vertex_index) list property")
    })?;
    match face.props[index_prop].kind {
        PropKind::List { item, .. } if item.is_integer() => {}
        PropKind::List { item, .. } => {
            return Err(Error::parse(
                path,
                "header",
                format!("face vertex indices must have an integer type, not {}", item.name()),
            ))
        }
        PropKind::Scalar(_) => {
            return Err(Error::parse(path, "header", "face vertex indices must be a list property"));
        }
    }
    if vertex.count == 0 {
        return Err(Error::parse(path, "vertex", "no vertices (empty mesh)"));
    }
    if face.count == 0 {
        return Err(Error::parse(path, "face", "no faces (empty mesh)"));
    }
    let nv = vertex.count;
    if nv > u32::MAX as usize {
        return Err(Error::parse(path, "vertex", format!("{nv} vertices do not fit 32-bit indices")));
    }

    let mut mesh = Mesh::default();
    // Pre-allocate no more than the data could hold, so a lying count cannot exhaust memory.
    let cap = |e: &Element| e.count.min(data_len / e.min_entry_bytes(header.format) + 1);
    let mut normals: Vec<[f32; 3]> = Vec::new();
    let mut colors: Vec<[f32; 3]> = Vec::new();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut poly: Vec<u32> = Vec::new();

    for element in &header.elements {
        if element.props.is_empty() {
            continue; // nothing stored per entry
        }
        if std::ptr::eq(element, vertex) {
            let c = cap(element);
            mesh.positions_mm.reserve(c);
            if has_normals {
                normals.reserve(c);
            }
            if has_colors {
                colors.reserve(c);
            }
            if has_uvs {
                uvs.reserve(c);
            }
            let (mut pos, mut nrm, mut col, mut uv) = ([0f64; 3], [0f64; 3], [0f64; 3], [0f64; 2]);
            for i in 0..nv {
                for (k, p) in element.props.iter().enumerate() {
                    let r: Result<(), Fail> = match p.kind {
                        PropKind::Scalar(t) => match roles[k] {
                            Role::Skip => src.skip(t),
                            role => src.scalar(t).map(|v| match role {
                                Role::Pos(j) => pos[j] = v,
                                Role::Normal(j) => nrm[j] = v,
                                Role::Color(j) => col[j] = v * color_scale[j],
                                Role::Uv(j) => uv[j] = v,
                                Role::Skip => {}
                            }),
                        },
                        PropKind::List { count, item } => skip_list(src, count, item),
                    };
                    r.map_err(|f| fail_to_error(path, f, "vertex", i, &p.name))?;
                }
                let p32 = [pos[0] as f32, pos[1] as f32, pos[2] as f32];
                if p32.iter().any(|v| !v.is_finite()) {
                    return Err(Error::parse(
                        path,
                        format!("vertex {i}"),
                        format!("non-finite position ({}, {}, {})", pos[0], pos[1], pos[2]),
                    ));
                }
                mesh.positions_mm.push(p32);
                if has_normals {
                    normals.push([nrm[0] as f32, nrm[1] as f32, nrm[2] as f32]);
                }
                if has_colors {
                    colors.push([col[0] as f32, col[1] as f32, col[2] as f32]);
                }
                if has_uvs {
                    uvs.push([uv[0] as f32, uv[1] as f32]);
                }
            }
        } else if std::ptr::eq(element, face) {
            mesh.triangles.reserve(cap(element));
            for i in 0..element.count {
                for (k, p) in element.props.iter().enumerate() {
                    let (count_ty, item_ty) = match p.kind {
                        PropKind::Scalar(t) => {
                            src.skip(t).map_err(|f| fail_to_error(path, f, "face", i, &p.name))?;
                            continue;
                        }
                        PropKind::List { count, item } => (count, item),
                    };
                    if k != index_prop {
                        skip_list(src, count_ty, item_ty).map_err(|f| fail_to_error(path, f, "face", i, &p.name))?;
                        continue;
                    }
                    let n = src.integer(count_ty).map_err(|f| fail_to_error(path, f, "face", i, &p.name))?;
                    if n < 3 {
                        // Includes negative counts.
                        return Err(Error::parse(
                            path,
                            format!("face {i}"),
                            format!("{n} vertex indices; a face needs at least 3"),
                        ));
                    }
                    poly.clear();
                    for _ in 0..n {
                        let v = src.integer(item_ty).map_err(|f| fail_to_error(path, f, "face", i, &p.name))?;
                        if v < 0 {
                            return Err(Error::parse(
                                path,
                                format!("face {i}"),
                                format!("vertex index {v} is negative"),
                            ));
                        }
                        if v as u64 >= nv as u64 {
                            return Err(Error::parse(
                                path,
                                format!("face {i}"),
                                format!("vertex index {v} ≥ {nv} vertices"),
                            ));
                        }
                        poly.push(v as u32);
                    }
                    for j in 1..poly.len() - 1 {
                        mesh.triangles.push([poly[0], poly[j], poly[j + 1]]);
                    }
                }
            }
        } else {
            for i in 0..element.count {
                for p in &element.props {
                    let r = match p.kind {
                        PropKind::Scalar(t) => src.skip(t),
                        PropKind::List { count, item } => skip_list(src, count, item),
                    };
                    r.map_err(|f| fail_to_error(path, f, &element.name, i, &p.name))?;
                }
            }
        }
    }
    mesh.normals = has_normals.then_some(normals);
    mesh.colors = has_colors.then_some(colors);
    mesh.uvs = has_uvs.then_some(uvs);
    mesh.texture_file = header.texture_file.as_ref().map(|t| path.parent().unwrap_or(Path::new("")).join(t));
    Ok(mesh)
}
