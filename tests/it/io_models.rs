//! Mesh and models_info I/O: the shipped BOP models, every PLY encoding and scalar type, malformed files (each
//! error names its field), OBJ, models_info.json with symmetries, and the procedural T-LESS-like parts.

use crate::common::{asset, data, seed, tmp_dir};
use posemble::geometry::Pose;
use posemble::io::models::{load_mesh, ModelSet};
use posemble::io::models_info::{models_info_to_string, parse_models_info, read_models_info, ModelInfo};
use posemble::io::obj::read_obj;
use posemble::io::ply::{encode_ply, parse_ply, read_ply, write_ply, PlyFormat};
use posemble::rng::CounterRng;
use posemble::synth::parts::{tless_like_parts, write_parts, Part};
use posemble::Mesh;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

// ----------------------------------------------------------------------------------------------------------------
// Helpers

/// Parses `text` as if it were the file `name` and returns the error message (panics if it parses).
fn ply_error(name: &str, bytes: &[u8]) -> String {
    match parse_ply(bytes, Path::new(name)) {
        Ok(m) => panic!("{name}: expected an error, parsed {} vertices", m.positions_mm.len()),
        Err(e) => e.to_string(),
    }
}

fn assert_contains(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} lacks {p:?}");
    }
}

/// The same geometry and attributes, ignoring `texture_file`.
fn assert_same_mesh(a: &Mesh, b: &Mesh) {
    assert_eq!(a.positions_mm, b.positions_mm);
    assert_eq!(a.normals, b.normals);
    assert_eq!(a.colors, b.colors);
    assert_eq!(a.uvs, b.uvs);
    assert_eq!(a.triangles, b.triangles);
}

const TYPES: [&str; 8] = ["char", "uchar", "short", "ushort", "int", "uint", "float", "double"];

/// A test-local PLY encoder independent of the library's writer: one value per property, given as f64 and
/// encoded in the declared type (integer types get integral values).
#[derive(Clone)]
enum Val {
    S(&'static str, f64),
    L(&'static str, &'static str, Vec<f64>),
}

fn encode_scalar(out: &mut Vec<u8>, ty: &str, v: f64, be: bool) {
    macro_rules! put {
        ($t:ty) => {{
            let x = v as $t;
            out.extend_from_slice(&if be { x.to_be_bytes() } else { x.to_le_bytes() })
        }};
    }
    match ty {
        "char" | "int8" => put!(i8),
        "uchar" | "uint8" => put!(u8),
        "short" | "int16" => put!(i16),
        "ushort" | "uint16" => put!(u16),
        "int" | "int32" => put!(i32),
        "uint" | "uint32" => put!(u32),
        "float" | "float32" => put!(f32),
        "double" | "float64" => put!(f64),
        _ => panic!("type {ty}"),
    }
}

/// One element for [`encode_custom`]: name, property declarations, rows.
type ElementSpec<'a> = (&'a str, Vec<String>, Vec<Vec<Val>>);

fn encode_custom(format: &str, comments: &[&str], elements: &[ElementSpec]) -> Vec<u8> {
    let mut out = format!("ply\nformat {format} 1.0\n");
    for c in comments {
        out += &format!("comment {c}\n");
    }
    for (name, props, rows) in elements {
        out += &format!("element {name} {}\n", rows.len());
        for p in props {
            out += &format!("property {p}\n");
        }
    }
    out += "end_header\n";
    let mut bytes = out.into_bytes();
    for (_, _, rows) in elements {
        for row in rows {
            match format {
                "ascii" => {
                    let mut line = Vec::new();
                    for v in row {
                        match v {
                            Val::S(_, x) => line.push(format!("{x}")),
                            Val::L(_, _, xs) => {
                                line.push(xs.len().to_string());
                                line.extend(xs.iter().map(|x| format!("{x}")));
                            }
                        }
                    }
                    bytes.extend_from_slice(line.join(" ").as_bytes());
                    bytes.push(b'\n');
                }
                _ => {
                    let be = format == "binary_big_endian";
                    for v in row {
                        match v {
                            Val::S(t, x) => encode_scalar(&mut bytes, t, *x, be),
                            Val::L(ct, it, xs) => {
                                encode_scalar(&mut bytes, ct, xs.len() as f64, be);
                                for x in xs {
                                    encode_scalar(&mut bytes, it, *x, be);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    bytes
}

/// A small mesh with every attribute: colours k/255 (exact through uchar), normals and uvs arbitrary floats.
fn attributed_mesh(seed: u64) -> Mesh {
    let mut rng = CounterRng::new(seed, [1, 0, 0]);
    let n = 50;
    let mut f = || (rng.next_f64() * 200.0 - 100.0) as f32;
    let positions_mm: Vec<[f32; 3]> = (0..n).map(|_| [f(), f(), f()]).collect();
    let normals: Vec<[f32; 3]> = (0..n).map(|_| [f() / 100.0, f() / 100.0, f() / 100.0]).collect();
    let uvs: Vec<[f32; 2]> = (0..n).map(|_| [f() / 100.0, f() / 100.0]).collect();
    let mut rng = CounterRng::new(seed, [2, 0, 0]);
    let mut c = || rng.below(256) as f32 / 255.0;
    let colors: Vec<[f32; 3]> = (0..n).map(|_| [c(), c(), c()]).collect();
    let mut rng = CounterRng::new(seed, [3, 0, 0]);
    let triangles: Vec<[u32; 3]> =
        (0..80).map(|_| [rng.below(n as u32), rng.below(n as u32), rng.below(n as u32)]).collect();
    Mesh { positions_mm, normals: Some(normals), colors: Some(colors), uvs: Some(uvs), triangles, texture_file: None }
}

// ----------------------------------------------------------------------------------------------------------------
// Shipped models

#[test]
fn shipped_models_have_bop_counts() {
    let lm = read_ply(asset("models/lmo/obj_000005.ply")).expect("lmo obj 5");
    assert_eq!((lm.positions_mm.len(), lm.triangles.len()), (22831, 45666));
    assert_eq!(lm.normals.as_ref().map(Vec::len), Some(22831));
    assert_eq!(lm.colors.as_ref().map(Vec::len), Some(22831));
    assert!(lm.uvs.is_none() && lm.texture_file.is_none());
    // First vertex of the file: -6.631 -40.9674 -76.6654, normal -0.119051 -0.991294 -0.0562379, colour 197 187 184.
    assert_eq!(lm.positions_mm[0], [-6.631, -40.9674, -76.6654]);
    assert_eq!(lm.normals.as_ref().unwrap()[0], [-0.119051, -0.991294, -0.0562379]);
    assert_eq!(lm.colors.as_ref().unwrap()[0], [197.0 / 255.0, 187.0 / 255.0, 184.0 / 255.0]);
    // BOP's diameter of LM-O obj 5 is 201.404 mm: no vertex pair may be farther apart; the bbox diagonal bounds it.
    let info = ModelInfo::from_mesh(&lm, 201.404).expect("from_mesh");
    let diag = info.size_mm.iter().map(|s| s * s).sum::<f64>().sqrt();
    assert!((201.404..201.404 * 1.8).contains(&diag), "bbox diagonal {diag}");

    let y1 = read_ply(asset("models/ycbv/obj_000001.ply")).expect("ycbv obj 1");
    assert_eq!((y1.positions_mm.len(), y1.triangles.len()), (9951, 15728));
    assert!(y1.normals.is_some() && y1.uvs.as_ref().map(Vec::len) == Some(9951) && y1.colors.is_none());
    // The texture is named but not shipped: that is fine.
    let tex = y1.texture_file.clone().expect("TextureFile comment");
    assert_eq!(tex, asset("models/ycbv/obj_000001.png"));
    assert!(!tex.exists());

    let y2 = read_ply(asset("models/ycbv/obj_000002.ply")).expect("ycbv obj 2");
    assert_eq!(y2.positions_mm.len(), 8291);
    assert!(y2.normals.is_some() && y2.uvs.is_some() && !y2.triangles.is_empty());

    let bin = read_ply(data("ply/ycbv_obj_000001_binary_le.ply")).expect("binary LE");
    assert_eq!((bin.positions_mm.len(), bin.triangles.len()), (7846, 15642));
    assert!(bin.normals.is_none() && bin.colors.is_none() && bin.uvs.is_none());
    // The decimated binary model spans the same box as the full ASCII one, to within a few mm.
    let a = ModelInfo::from_mesh(&y1, 0.0).unwrap();
    let b = ModelInfo::from_mesh(&bin, 0.0).unwrap();
    for k in 0..3 {
        assert!((a.min_mm[k] - b.min_mm[k]).abs() < 5.0 && (a.size_mm[k] - b.size_mm[k]).abs() < 10.0);
    }
}

#[test]
fn lm_model_parses_quickly() {
    let path = asset("models/lmo/obj_000005.ply");
    let bytes = std::fs::read(&path).unwrap();
    let t = std::time::Instant::now();
    let m = parse_ply(&bytes, &path).unwrap();
    let dt = t.elapsed().as_secs_f64();
    eprintln!("parsed {} bytes, {} vertices in {dt:.3} s", bytes.len(), m.positions_mm.len());
    // Release takes ~30 ms; this bound leaves room for unoptimised test builds and slow CI machines.
    assert!(dt < 3.0, "{dt} s");
}

#[test]
fn load_mesh_dispatches_on_extension() {
    let dir = tmp_dir("load_mesh_dispatch");
    let src = std::fs::read(data("ply/quad_pentagon.ply")).unwrap();
    std::fs::write(dir.join("Quad.PLY"), &src).unwrap();
    assert_eq!(load_mesh(dir.join("Quad.PLY")).unwrap().triangles.len(), 5);
    std::fs::write(dir.join("tri.OBJ"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    assert_eq!(load_mesh(dir.join("tri.OBJ")).unwrap().triangles, vec![[0, 1, 2]]);
    std::fs::write(dir.join("x.stl"), "solid").unwrap();
    assert_contains(&load_mesh(dir.join("x.stl")).unwrap_err().to_string(), &["x.stl", "extension", ".stl"]);
    assert_contains(&load_mesh(dir.join("noext")).unwrap_err().to_string(), &["noext", "extension"]);
    assert_contains(&load_mesh(dir.join("missing.ply")).unwrap_err().to_string(), &["missing.ply"]);
}

// ----------------------------------------------------------------------------------------------------------------
// Encodings

#[test]
fn big_endian_and_ascii_read_like_little_endian() {
    let le = read_ply(data("ply/ycbv_obj_000001_binary_le.ply")).unwrap();
    let dir = tmp_dir("big_endian");
    for format in [PlyFormat::BinaryBigEndian, PlyFormat::Ascii, PlyFormat::BinaryLittleEndian] {
        let p = dir.join(format!("{format:?}.ply"));
        write_ply(&p, &le, format).unwrap();
        let back = read_ply(&p).unwrap();
        assert_same_mesh(&back, &le);
    }
    // The LE file re-encoded by the library is the same bytes apart from the header comment line.
    let ours = encode_ply(&le, PlyFormat::BinaryLittleEndian).unwrap();
    let orig = std::fs::read(data("ply/ycbv_obj_000001_binary_le.ply")).unwrap();
    let body = |b: &[u8]| {
        let i = b.windows(11).position(|w| w == b"end_header\n").unwrap();
        b[i + 11..].to_vec()
    };
    assert_eq!(body(&ours), body(&orig));
    // And the big-endian body is the little-endian body with every 4-byte word (and list count) swapped.
    let be = encode_ply(&le, PlyFormat::BinaryBigEndian).unwrap();
    assert_eq!(body(&be).len(), body(&orig).len());
    assert_ne!(body(&be), body(&orig));
}

#[test]
fn every_scalar_type_in_every_encoding() {
    // Vertex x/y/z/nx/ny/nz/red/green/blue/u/v each in turn take every type; values exactly representable.
    let rows_per_type = |ty: &'static str| -> Vec<Vec<Val>> {
        let small = matches!(ty, "char" | "uchar" | "int8" | "uint8");
        let unsigned = matches!(ty, "uchar" | "ushort" | "uint" | "uint8" | "uint16" | "uint32");
        (0..4)
            .map(|i| {
                let base = if unsigned { 10.0 + i as f64 } else { -3.0 + 2.0 * i as f64 };
                let frac = if matches!(ty, "float" | "double") { 0.5 } else { 0.0 };
                let pos = [base + frac, base + 1.0, if small { 7.0 } else { 300.0 + i as f64 }];
                let mut row: Vec<Val> = pos.iter().zip(["x", "y", "z"]).map(|(&v, _)| Val::S(ty, v)).collect();
                row.extend([Val::S(ty, 0.0), Val::S(ty, 1.0), Val::S(ty, 0.0)]);
                let blue = if matches!(ty, "char" | "int8") { 127.0 } else { 255.0 };
                row.extend([Val::S(ty, 51.0), Val::S(ty, 102.0), Val::S(ty, blue)]);
                row.extend([Val::S(ty, 1.0), Val::S(ty, 0.0)]);
                row
            })
            .collect()
    };
    for ty in TYPES.iter().chain(["int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64"].iter()) {
        let ty: &'static str = ty;
        let props: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "texture_u", "texture_v"]
            .iter()
            .map(|p| format!("{ty} {p}"))
            .collect();
        let rows = rows_per_type(ty);
        let faces = [vec![Val::L("uchar", "int", vec![0.0, 1.0, 2.0, 3.0])]];
        let mut meshes = Vec::new();
        for (fmt, ct, it) in [
            ("ascii", "uchar", "int"),
            ("binary_little_endian", ty, "uint"),
            ("binary_big_endian", "ushort", ty),
            ("binary_big_endian", "int", "short"),
        ] {
            if !matches!(
                ct,
                "char"
                    | "uchar"
                    | "short"
                    | "ushort"
                    | "int"
                    | "uint"
                    | "int8"
                    | "uint8"
                    | "int16"
                    | "uint16"
                    | "int32"
                    | "uint32"
            ) {
                continue; // a list count must be an integer type
            }
            if matches!(it, "float" | "double" | "float32" | "float64") {
                continue; // so must an index
            }
            let faces: Vec<Vec<Val>> = faces
                .iter()
                .map(|r| {
                    r.iter()
                        .map(|v| if let Val::L(_, _, xs) = v { Val::L(ct, it, xs.clone()) } else { v.clone() })
                        .collect()
                })
                .collect();
            let bytes = encode_custom(
                fmt,
                &[],
                &[
                    ("vertex", props.clone(), rows.clone()),
                    ("face", vec![format!("list {ct} {it} vertex_indices")], faces),
                ],
            );
            let m = parse_ply(&bytes, Path::new(&format!("{ty}-{fmt}.ply")))
                .unwrap_or_else(|e| panic!("{ty} {fmt} count {ct} index {it}: {e}"));
            meshes.push(m);
        }
        assert!(!meshes.is_empty());
        for m in &meshes {
            assert_same_mesh(m, &meshes[0]);
            assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
            assert_eq!(m.positions_mm.len(), 4);
            let col = m.colors.as_ref().unwrap()[0];
            if matches!(ty, "float" | "double" | "float32" | "float64") {
                assert_eq!(col, [51.0, 102.0, 255.0], "float colours are kept as they are");
            } else if matches!(ty, "char" | "int8") {
                assert_eq!(col, [0.2, 0.4, 127.0 / 255.0]);
            } else {
                assert_eq!(col, [0.2, 0.4, 1.0], "{ty}: integer colours are divided by 255");
            }
            assert_eq!(m.uvs.as_ref().unwrap()[0], [1.0, 0.0]);
        }
    }
}

#[test]
fn writer_round_trips_every_attribute() {
    let s = seed("writer_round_trips_every_attribute");
    let mut mesh = attributed_mesh(s);
    let dir = tmp_dir("writer_round_trip");
    mesh.texture_file = Some(dir.join("tex.png"));
    for format in [PlyFormat::Ascii, PlyFormat::BinaryLittleEndian, PlyFormat::BinaryBigEndian] {
        let p = dir.join(format!("m_{format:?}.ply"));
        write_ply(&p, &mesh, format).unwrap();
        let back = read_ply(&p).unwrap();
        assert_eq!(back, mesh, "{format:?}");
    }
    // Partial attribute sets round-trip too.
    let mut bare = mesh.clone();
    bare.colors = None;
    bare.uvs = None;
    bare.texture_file = None;
    let back = parse_ply(&encode_ply(&bare, PlyFormat::Ascii).unwrap(), Path::new("bare.ply")).unwrap();
    assert_eq!(back, bare);
    // Inconsistent meshes are refused rather than written.
    let mut broken = bare.clone();
    broken.triangles.push([0, 1, 500]);
    assert!(encode_ply(&broken, PlyFormat::Ascii).is_err());
    let mut broken = bare.clone();
    broken.normals.as_mut().unwrap().pop();
    assert!(encode_ply(&broken, PlyFormat::BinaryLittleEndian).is_err());
    assert!(encode_ply(&Mesh::default(), PlyFormat::Ascii).is_err());
}

// ----------------------------------------------------------------------------------------------------------------
// Layout features

#[test]
fn polygons_are_fan_triangulated() {
    let m = read_ply(data("ply/quad_pentagon.ply")).unwrap();
    assert_eq!(m.positions_mm.len(), 9);
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8]]);
    assert!(m.normals.is_none() && m.colors.is_none() && m.uvs.is_none() && m.texture_file.is_none());
}

#[test]
fn unknown_properties_and_elements_are_skipped() {
    let m = read_ply(data("ply/extras.ply")).unwrap();
    assert_eq!(m.positions_mm, vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(m.triangles, vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]);
    assert_eq!(m.normals.as_ref().unwrap()[3], [1.0, 1.0, 1.0]);
    assert_eq!(m.colors.as_ref().unwrap()[3], [0.2, 0.4, 0.6]);
    assert_eq!(m.uvs.as_ref().unwrap()[1], [1.0, 0.0]);
    assert_eq!(m.uvs.as_ref().unwrap()[3], [0.5, 0.5]);
    // A texture that is named but missing is not an error.
    assert_eq!(m.texture_file, Some(data("ply/no_such_texture.png")));
    // The same layout in binary (both byte orders), built by the test-local encoder, reads the same.
    let vprops: Vec<String> = ["double x", "float quality", "double y", "list uchar float weights", "double z"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let rows: Vec<Vec<Val>> = m
        .positions_mm
        .iter()
        .enumerate()
        .map(|(i, p)| {
            vec![
                Val::S("double", p[0] as f64),
                Val::S("float", 0.5),
                Val::S("double", p[1] as f64),
                Val::L("uchar", "float", vec![1.0; i]),
                Val::S("double", p[2] as f64),
            ]
        })
        .collect();
    let edges = vec![vec![Val::S("int", 0.0), Val::S("int", 1.0), Val::L("ushort", "uchar", vec![9.0])]; 3];
    let faces: Vec<Vec<Val>> = m
        .triangles
        .iter()
        .map(|t| {
            vec![
                Val::L("uchar", "uint", t.iter().map(|&k| k as f64).collect()),
                Val::L("uchar", "float", vec![0.25; 6]),
                Val::S("int", -1.0),
            ]
        })
        .collect();
    for fmt in ["binary_little_endian", "binary_big_endian", "ascii"] {
        let bytes = encode_custom(
            fmt,
            &["TextureFile no_such_texture.png"],
            &[
                ("vertex", vprops.clone(), rows.clone()),
                (
                    "edge",
                    vec!["int vertex1".into(), "int vertex2".into(), "list ushort uchar tags".into()],
                    edges.clone(),
                ),
                (
                    "face",
                    vec!["list uchar uint vertex_index".into(), "list uchar float texcoord".into(), "int flags".into()],
                    faces.clone(),
                ),
                ("material", vec!["float shininess".into()], vec![vec![Val::S("float", 2.0)]]),
            ],
        );
        let b = parse_ply(&bytes, &data("ply/binary_extras.ply")).unwrap_or_else(|e| panic!("{fmt}: {e}"));
        assert_eq!(b.positions_mm, m.positions_mm, "{fmt}");
        assert_eq!(b.triangles, m.triangles, "{fmt}");
        assert_eq!(b.texture_file, m.texture_file);
        assert!(b.normals.is_none() && b.colors.is_none() && b.uvs.is_none());
    }
}

// ----------------------------------------------------------------------------------------------------------------
// Malformed files

const TRI: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                   element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";

#[test]
fn malformed_ply_errors_name_file_and_field() {
    assert!(parse_ply(TRI.as_bytes(), Path::new("ok.ply")).is_ok());
    // Truncated: ascii and binary.
    let msg = ply_error("trunc.ply", TRI.replace("0 1 0\n3 0 1 2\n", "0 1").as_bytes());
    assert_contains(&msg, &["trunc.ply", "vertex 2", "unexpected end of file"]);
    let bin = std::fs::read(data("ply/ycbv_obj_000001_binary_le.ply")).unwrap();
    let hdr = bin.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let msg = ply_error("trunc_bin.ply", &bin[..hdr + 123 * 12 + 5]);
    assert_contains(&msg, &["trunc_bin.ply", "vertex 123", "unexpected end of file"]);
    let msg = ply_error("trunc_faces.ply", &bin[..bin.len() - 7]);
    assert_contains(&msg, &["face 15641", "unexpected end of file"]);
    // Unknown format.
    let msg = ply_error("fmt.ply", TRI.replace("ascii", "binary_middle_endian").as_bytes());
    assert_contains(&msg, &["fmt.ply", "header", "unknown format", "binary_middle_endian"]);
    // Non-numeric token: line 12 of the file is the third vertex.
    let msg = ply_error("nan_token.ply", TRI.replace("0 1 0\n", "0 abc 0\n").as_bytes());
    assert_contains(&msg, &["nan_token.ply", "line 12, vertex 2 property y", "abc"]);
    // Index out of range.
    let msg = ply_error("range.ply", TRI.replace("3 0 1 2", "3 0 1 99999").as_bytes());
    assert_contains(&msg, &["range.ply", "face 0", "vertex index 99999 ≥ 3 vertices"]);
    let msg = ply_error("neg.ply", TRI.replace("3 0 1 2", "3 0 -1 2").as_bytes());
    assert_contains(&msg, &["face 0", "negative"]);
    // A face with 2 vertices.
    let msg = ply_error("two.ply", TRI.replace("3 0 1 2", "2 0 1").as_bytes());
    assert_contains(&msg, &["two.ply", "face 0", "at least 3"]);
    // Empty meshes.
    let empty_v = TRI.replace("vertex 3", "vertex 0").replace("0 0 0\n1 0 0\n0 1 0\n", "");
    assert_contains(&ply_error("empty.ply", empty_v.as_bytes()), &["empty.ply", "vertex", "empty mesh"]);
    let empty_f = TRI.replace("face 1", "face 0").replace("3 0 1 2\n", "");
    assert_contains(&ply_error("nofaces.ply", empty_f.as_bytes()), &["face", "empty mesh"]);
    let no_face_elem = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                        property float z\nend_header\n0 0 0\n";
    assert_contains(&ply_error("noface.ply", no_face_elem.as_bytes()), &["header", "face"]);
    // Missing x.
    let msg = ply_error("nox.ply", TRI.replace("property float x\n", "property float w\n").as_bytes());
    assert_contains(&msg, &["nox.ply", "header", "property x"]);
    // Non-finite position.
    let msg = ply_error("inf.ply", TRI.replace("1 0 0\n", "1 inf 0\n").as_bytes());
    assert_contains(&msg, &["vertex 1", "non-finite"]);
    let msg = ply_error("nan.ply", TRI.replace("1 0 0\n", "NaN 0 0\n").as_bytes());
    assert_contains(&msg, &["vertex 1", "non-finite"]);
    let msg = ply_error("big.ply", TRI.replace("1 0 0\n", "1e300 0 0\n").as_bytes());
    assert_contains(&msg, &["vertex 1", "non-finite"]);
    // Bad headers.
    assert_contains(&ply_error("magic.ply", b"plx\n"), &["header", "not a PLY"]);
    assert_contains(&ply_error("noend.ply", TRI.replace("end_header\n", "").as_bytes()), &["header"]);
    assert_contains(&ply_error("type.ply", TRI.replace("float y", "float16 y").as_bytes()), &["header", "float16"]);
    assert_contains(
        &ply_error("kw.ply", TRI.replace("element face", "elephant face").as_bytes()),
        &["header", "elephant"],
    );
    assert_contains(
        &ply_error("count.ply", TRI.replace("list uchar int", "list float int").as_bytes()),
        &["header", "count type"],
    );
    assert_contains(&ply_error("ver.ply", TRI.replace("ascii 1.0", "ascii 2.0").as_bytes()), &["header", "version"]);
    assert_contains(
        &ply_error("xlist.ply", TRI.replace("property float x", "property list uchar float x").as_bytes()),
        &["header", "x", "list"],
    );
    assert_contains(
        &ply_error(
            "nolist.ply",
            TRI.replace("property list uchar int vertex_indices", "property int vertex_indices").as_bytes(),
        ),
        &["header", "list"],
    );
    assert_contains(
        &ply_error("count_bad.ply", TRI.replace("vertex 3", "vertex three").as_bytes()),
        &["header", "three"],
    );
    // Errors from the file system name the file.
    assert_contains(&read_ply(data("ply/does_not_exist.ply")).unwrap_err().to_string(), &["does_not_exist.ply"]);
}

#[test]
fn arbitrary_bytes_never_panic() {
    let s = seed("arbitrary_bytes_never_panic");
    let mut rng = CounterRng::new(s, [0, 0, 0]);
    let ascii = std::fs::read(data("ply/extras.ply")).unwrap();
    let bin = encode_ply(&attributed_mesh(s), PlyFormat::BinaryLittleEndian).unwrap();
    let be = encode_ply(&attributed_mesh(s), PlyFormat::BinaryBigEndian).unwrap();
    let (mut ok, mut err) = (0, 0);
    let mut tally = |r: posemble::Result<Mesh>| match r {
        Ok(_) => ok += 1,
        Err(_) => err += 1,
    };
    for file in [&ascii, &bin, &be] {
        // Truncations at every byte of the header and at many cut points in the body.
        for cut in (0..file.len()).step_by(if file.len() > 2000 { 7 } else { 1 }) {
            tally(parse_ply(&file[..cut], Path::new("cut.ply")));
        }
        let hdr = file.windows(10).position(|w| w == b"end_header").unwrap() + 11;
        // Random byte flips in the header (including into digits, so counts change) and in the body.
        for _ in 0..3000 {
            let mut f = file.clone();
            for _ in 0..1 + rng.below(3) {
                let at = if rng.below(4) == 0 {
                    hdr + rng.below((f.len() - hdr) as u32) as usize
                } else {
                    rng.below(hdr as u32) as usize
                };
                f[at] = match rng.below(3) {
                    0 => rng.below(256) as u8,
                    1 => b"0123456789"[rng.below(10) as usize],
                    _ => f[at] ^ (1 << rng.below(8)),
                };
            }
            tally(parse_ply(&f, Path::new("flip.ply")));
        }
    }
    // Pure noise, and headers that promise far more than the file holds.
    for i in 0..500 {
        let n = rng.below(400) as usize;
        let mut f: Vec<u8> = if i % 2 == 0 { b"ply\nformat binary_little_endian 1.0\n".to_vec() } else { Vec::new() };
        f.extend((0..n).map(|_| rng.below(256) as u8));
        tally(parse_ply(&f, Path::new("noise.ply")));
    }
    let liar = TRI.replace("vertex 3", "vertex 4000000000").replace("face 1", "face 18446744073709551615");
    tally(parse_ply(liar.as_bytes(), Path::new("liar.ply")));
    let liar = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                property float z\nelement face 1\nproperty list uint uint vertex_indices\nend_header\n";
    let mut liar = liar.as_bytes().to_vec();
    liar.extend([0u8; 36]);
    liar.extend(u32::MAX.to_le_bytes());
    tally(parse_ply(&liar, Path::new("liar_bin.ply")));
    eprintln!("{ok} parsed, {err} rejected, none panicked");
    assert!(err > 0 && ok > 0);
}

// ----------------------------------------------------------------------------------------------------------------
// OBJ

#[test]
fn obj_reads_with_missing_mtl_and_names_file_on_error() {
    let dir = tmp_dir("obj_reads");
    let text = "mtllib missing.mtl\no part\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\nvt 1 0\nvt 1 1\n\
                vt 0 1\nusemtl nothing\nf 1/1/1 2/2/1 3/3/1 4/4/1\no second\nv 0 0 2\nv 1 0 2\nv 0 1 2\nf 5/1/1 6/2/1 7/3/1\n";
    std::fs::write(dir.join("quad.obj"), text).unwrap();
    let m = read_obj(dir.join("quad.obj")).unwrap();
    assert_eq!(m.triangles.len(), 3, "quad → 2 triangles, plus 1");
    let area_z0 = m.triangles.iter().filter(|t| t.iter().all(|&k| m.positions_mm[k as usize][2] == 0.0)).count();
    assert_eq!(area_z0, 2);
    assert!(m.triangles.iter().flatten().all(|&k| (k as usize) < m.positions_mm.len()));
    assert_eq!(m.normals.as_ref().map(Vec::len), Some(m.positions_mm.len()));
    assert!(m.normals.as_ref().unwrap().iter().all(|n| *n == [0.0, 0.0, 1.0]));
    assert_eq!(m.uvs.as_ref().map(Vec::len), Some(m.positions_mm.len()));
    // With a material file naming a texture that does not exist.
    std::fs::write(dir.join("tex.mtl"), "newmtl skin\nmap_Kd skin.png\n").unwrap();
    std::fs::write(dir.join("tex.obj"), "mtllib tex.mtl\nusemtl skin\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let m = read_obj(dir.join("tex.obj")).unwrap();
    assert_eq!(m.texture_file, Some(dir.join("skin.png")));
    assert!(m.normals.is_none() && m.uvs.is_none());
    // Malformed: bad index, garbage coordinates, no faces, missing file.
    for (name, body) in [
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
        ("garbage.obj", "v 0 zero 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        ("nofaces.obj", "v 0 0 0\nv 1 0 0\n"),
        ("empty.obj", ""),
    ] {
        std::fs::write(dir.join(name), body).unwrap();
        let e = read_obj(dir.join(name)).expect_err(name).to_string();
        assert_contains(&e, &[name]);
    }
    assert_contains(&read_obj(dir.join("nope.obj")).unwrap_err().to_string(), &["nope.obj"]);
}

// ----------------------------------------------------------------------------------------------------------------
// models_info.json

#[test]
fn models_info_reads_happypose_and_symmetries() {
    let infos = read_models_info(data("happypose/models_info_ycbv_obj2.json")).unwrap();
    assert_eq!(infos.len(), 1);
    let i = &infos[&2];
    assert_eq!(i.diameter_mm, 269.573);
    assert_eq!(i.min_mm, [-35.865, -81.9885, -106.743]);
    assert_eq!(i.size_mm, [71.73, 163.977, 213.486]);
    assert!(i.symmetries.discrete.is_empty() && i.symmetries.continuous.is_empty());

    let path = data("ply/models_info_symmetries.json");
    let infos = read_models_info(&path).unwrap();
    assert_eq!(infos.keys().copied().collect::<Vec<_>>(), vec![1, 5, 12]);
    let one = &infos[&1];
    assert_eq!(one.size_mm[2], 61.0);
    assert_eq!(one.symmetries.continuous.len(), 1);
    assert_eq!(one.symmetries.continuous[0].axis, nalgebra::Vector3::z());
    assert_eq!(one.symmetries.discrete.len(), 1);
    assert_eq!(
        one.symmetries.discrete[0].r,
        nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, -1.0, -1.0))
    );
    let five = &infos[&5].symmetries.discrete;
    assert_eq!(five.len(), 2);
    assert_eq!(five[0].t_mm, nalgebra::Vector3::new(0.232611, -0.0844437, 0.0509318));
    assert_eq!(five[0].r[(1, 2)], 0.0153314, "row-major");
    assert_eq!(five[1].t_mm[2], 1e-5);
    assert_eq!(infos[&12].symmetries.continuous[0].offset_mm, nalgebra::Vector3::new(0.0, 0.0, -12.5));
    // The writer reproduces the BOP-layout fixture byte for byte.
    assert_eq!(models_info_to_string(&infos).unwrap(), std::fs::read_to_string(&path).unwrap());
    // And its output parses back to the same values.
    let again = parse_models_info(&models_info_to_string(&infos).unwrap(), Path::new("again.json")).unwrap();
    assert_eq!(again, infos);
}

#[test]
fn models_info_errors_name_file_object_and_field() {
    let good =
        r#"{"5": {"diameter": 201.404, "min_x": -1, "min_y": -2, "min_z": -3, "size_x": 2, "size_y": 4, "size_z": 6}}"#;
    assert!(parse_models_info(good, Path::new("models_info.json")).is_ok());
    let err = |text: &str| parse_models_info(text, Path::new("models_info.json")).unwrap_err().to_string();
    assert_eq!(
        err(&good.replace("201.404", "\"big\"")),
        r#"models_info.json: obj 5: field "diameter": expected a number, got a string"#
    );
    // A missing bounding-box field is computed from the mesh (issue 12 item 22); a missing diameter is an error.
    assert_contains(&err(&good.replace("\"diameter\": 201.404, ", "")), &["obj 5", "\"diameter\"", "missing"]);
    assert_contains(&err(&good.replace("\"size_z\": 6", "\"size_z\": [6]")), &["obj 5", "\"size_z\"", "number"]);
    assert_contains(&err(&good.replace("\"size_z\": 6", "\"size_z\": -6")), &["obj 5", "\"size_z\"", "negative"]);
    assert_contains(&err(&good.replace("\"5\"", "\"five\"")), &["models_info.json", "five", "object id"]);
    assert_contains(&err("[1, 2]"), &["models_info.json", "object"]);
    assert_contains(&err("{\"5\": 3}"), &["obj 5", "object"]);
    assert_contains(&err("{\"5\": {"), &["models_info.json", "line 1"]);
    let with = |extra: &str| good.replace("\"size_z\": 6", &format!("\"size_z\": 6, {extra}"));
    let ident = "1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1";
    assert!(parse_models_info(&with(&format!("\"symmetries_discrete\": [[{ident}]]")), Path::new("m.json")).is_ok());
    assert_contains(
        &err(&with(&format!("\"symmetries_discrete\": [[{ident}], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]]"))),
        &["obj 5", "symmetries_discrete[1]", "16", "12"],
    );
    assert_contains(
        &err(&with("\"symmetries_discrete\": [[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]")),
        &["obj 5", "symmetries_discrete[0]", "rigid"],
    );
    assert_contains(
        &err(&with("\"symmetries_discrete\": [[-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]")),
        &["symmetries_discrete[0]", "reflection"],
    );
    assert_contains(
        &err(&with("\"symmetries_discrete\": [[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1]]")),
        &["symmetries_discrete[0]", "last row"],
    );
    assert_contains(&err(&with("\"symmetries_discrete\": {}")), &["symmetries_discrete", "array"]);
    assert_contains(
        &err(&with("\"symmetries_discrete\": [[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, \"1\"]]")),
        &["symmetries_discrete[0][15]", "number"],
    );
    assert_contains(
        &err(&with("\"symmetries_continuous\": [{\"axis\": [0, 0, 1]}]")),
        &["obj 5", "symmetries_continuous[0].offset", "missing"],
    );
    assert_contains(
        &err(&with("\"symmetries_continuous\": [{\"axis\": [0, 0], \"offset\": [0, 0, 0]}]")),
        &["symmetries_continuous[0].axis", "3"],
    );
    assert_contains(
        &err(&with("\"symmetries_continuous\": [{\"axis\": [0, 0, 0], \"offset\": [0, 0, 0]}]")),
        &["symmetries_continuous[0].axis", "zero"],
    );
    assert_contains(&err(&with("\"symmetries_continuous\": [7]")), &["symmetries_continuous[0]"]);
    let e = read_models_info(data("ply/no_models_info.json")).unwrap_err().to_string();
    assert_contains(&e, &["no_models_info.json"]);
}

#[test]
fn model_info_from_mesh_fills_the_bbox() {
    let m = read_ply(data("ply/extras.ply")).unwrap();
    let i = ModelInfo::from_mesh(&m, 2f64.sqrt()).unwrap();
    assert_eq!((i.min_mm, i.size_mm, i.max_mm()), ([0.0; 3], [1.0; 3], [1.0; 3]));
    assert_eq!(i.diameter_mm, 2f64.sqrt());
    let computed = ModelInfo::compute(&m).unwrap();
    assert!((computed.diameter_mm - 2f64.sqrt()).abs() < 1e-12 && computed.min_mm == i.min_mm);
    // On the procedural box, the computed diameter is the analytic one.
    let parts = tless_like_parts().unwrap();
    let c = ModelInfo::compute(&parts[0].mesh).unwrap();
    assert!(
        (c.diameter_mm - parts[0].info.diameter_mm).abs() < 1e-9,
        "{} vs {}",
        c.diameter_mm,
        parts[0].info.diameter_mm
    );
    assert!(ModelInfo::from_mesh(&Mesh::default(), 1.0).is_err());
    assert!(ModelInfo::compute(&Mesh::default()).is_err());
    assert!(ModelInfo::from_mesh(&m, f64::NAN).is_err());
}

// ----------------------------------------------------------------------------------------------------------------
// T-LESS-like parts

fn signed_volume_mm3(m: &Mesh) -> f64 {
    let p = |k: u32| nalgebra::Vector3::from(m.positions_mm[k as usize].map(|v| v as f64));
    m.triangles.iter().map(|t| p(t[0]).dot(&p(t[1]).cross(&p(t[2]))) / 6.0).sum()
}

/// Every edge, after welding vertices with identical positions, is used by exactly two triangles, once in
/// each direction (closed, consistently oriented).
fn assert_closed(part: &Part) {
    let m = &part.mesh;
    let mut weld: HashMap<[u32; 3], u32> = HashMap::new();
    let ids: Vec<u32> = m
        .positions_mm
        .iter()
        .map(|p| {
            let n = weld.len() as u32;
            *weld.entry(p.map(f32::to_bits)).or_insert(n)
        })
        .collect();
    let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
    for t in &m.triangles {
        let w = t.map(|k| ids[k as usize]);
        assert!(w[0] != w[1] && w[1] != w[2] && w[0] != w[2], "{}: degenerate triangle {t:?}", part.name);
        for e in 0..3 {
            *edges.entry((w[e], w[(e + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &n) in &edges {
        assert_eq!(n, 1, "{}: directed edge {a}→{b} used {n} times", part.name);
        assert_eq!(edges.get(&(b, a)), Some(&1), "{}: edge {a}–{b} has no opposite", part.name);
    }
}

/// Largest distance from a transformed vertex to the nearest vertex.
fn symmetry_residual_mm(m: &Mesh, s: &Pose) -> f64 {
    let pts: Vec<nalgebra::Vector3<f64>> =
        m.positions_mm.iter().map(|p| nalgebra::Vector3::from(p.map(|v| v as f64))).collect();
    pts.iter()
        .map(|p| {
            let q = s.transform_vec(p);
            pts.iter().map(|v| (v - q).norm()).fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max)
}

fn rotation_about(axis: nalgebra::Vector3<f64>, angle: f64, offset: nalgebra::Vector3<f64>) -> Pose {
    let r = *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix();
    Pose::new(r, offset - r * offset)
}

#[test]
fn tless_like_parts_are_closed_outward_and_symmetric() {
    let parts = tless_like_parts().unwrap();
    assert_eq!(parts.iter().map(|p| p.id).collect::<Vec<_>>(), vec![1, 2, 3]);
    let kinds: Vec<(usize, usize)> =
        parts.iter().map(|p| (p.info.symmetries.discrete.len(), p.info.symmetries.continuous.len())).collect();
    assert_eq!(kinds, vec![(3, 0), (1, 1), (0, 1)], "discrete-only, continuous + discrete, continuous-only");
    for part in &parts {
        let m = &part.mesh;
        assert_closed(part);
        let v = signed_volume_mm3(m);
        assert!(v > 0.0, "{}: inward triangles (volume {v})", part.name);
        assert!(
            (v - part.volume_mm3).abs() <= 1e-6 * part.volume_mm3,
            "{}: {v} vs tessellated {}",
            part.name,
            part.volume_mm3
        );
        let rel = (v - part.smooth_volume_mm3).abs() / part.smooth_volume_mm3;
        assert!(rel <= 1e-3, "{}: {v} vs smooth {} ({rel:.1e})", part.name, part.smooth_volume_mm3);
        // Normals: unit, and agreeing with the triangles' facing.
        let normals = m.normals.as_ref().expect("normals");
        assert_eq!(normals.len(), m.positions_mm.len());
        for t in &m.triangles {
            let p = t.map(|k| nalgebra::Vector3::from(m.positions_mm[k as usize].map(|x| x as f64)));
            let face = (p[1] - p[0]).cross(&(p[2] - p[0])).normalize();
            for &k in t {
                let n = nalgebra::Vector3::from(normals[k as usize].map(|x| x as f64));
                assert!((n.norm() - 1.0).abs() < 1e-6);
                assert!(n.dot(&face) > 0.0, "{}: vertex normal {n:?} opposes face {face:?}", part.name);
            }
        }
        // Bounding box centred at the origin, matching the analytic info, and the analytic diameter is the vertex
        // diameter.
        let from = ModelInfo::from_mesh(m, part.info.diameter_mm).unwrap();
        for k in 0..3 {
            assert!((from.min_mm[k] - part.info.min_mm[k]).abs() < 1e-5, "{}: min {k}", part.name);
            assert!((from.size_mm[k] - part.info.size_mm[k]).abs() < 1e-5, "{}: size {k}", part.name);
            assert!((from.min_mm[k] + from.size_mm[k] / 2.0).abs() < 1e-5, "{}: not centred", part.name);
        }
        let pts: Vec<nalgebra::Vector3<f64>> =
            m.positions_mm.iter().map(|p| nalgebra::Vector3::from(p.map(|v| v as f64))).collect();
        let mut diam: f64 = 0.0;
        for a in &pts {
            for b in &pts {
                diam = diam.max((a - b).norm());
            }
        }
        assert!(
            (diam - part.info.diameter_mm).abs() < 1e-4,
            "{}: vertex diameter {diam} vs {}",
            part.name,
            part.info.diameter_mm
        );
        // Declared discrete symmetries map the vertex set onto itself exactly.
        for (i, s) in part.info.symmetries.discrete.iter().enumerate() {
            let r = symmetry_residual_mm(m, s);
            assert_eq!(r, 0.0, "{}: discrete symmetry {i} residual {r:e} mm", part.name);
        }
        // Continuous: rotations by multiples of 2π/segments about the axis (quarter turns are exact; the others
        // carry the f32 rounding of the rotated ring coordinates, kept under 1e-6 mm by radii below 16 mm).
        for c in &part.info.symmetries.continuous {
            let n = part.segments.expect("revolved part");
            let mut worst: f64 = 0.0;
            for j in 1..n {
                let s = rotation_about(c.axis, std::f64::consts::TAU * j as f64 / n as f64, c.offset_mm);
                let r = symmetry_residual_mm(m, &s);
                if j % (n / 4) == 0 {
                    // Exact in f32; what is left is cos(π/2) ≠ 0 in the f64 rotation matrix.
                    assert!(r < 1e-12, "{}: quarter turn {j} residual {r:e}", part.name);
                }
                worst = worst.max(r);
            }
            eprintln!("{}: worst residual over {n} rotation steps {worst:.2e} mm", part.name);
            assert!(worst <= 1e-6, "{}: rotation residual {worst:e} mm", part.name);
            // A rotation by half a step is not a symmetry of the tessellation (sanity check of the test).
            assert!(
                symmetry_residual_mm(m, &rotation_about(c.axis, std::f64::consts::PI / n as f64, c.offset_mm)) > 0.1
            );
        }
    }
}

/// Set POSEMBLE_BLESS_ASSETS=1 to rewrite assets/models/tless_like/ from the code.
#[test]
fn tless_like_assets_match_regenerated_files() {
    let committed = asset("models/tless_like");
    if std::env::var("POSEMBLE_BLESS_ASSETS").is_ok_and(|v| v == "1") {
        write_parts(&committed).unwrap();
    }
    let dir = tmp_dir("tless_like_assets");
    write_parts(&dir).unwrap();
    let mut names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["models_info.json", "obj_000001.ply", "obj_000002.ply", "obj_000003.ply"]);
    for n in &names {
        let fresh = std::fs::read(dir.join(n)).unwrap();
        let shipped =
            std::fs::read(committed.join(n)).unwrap_or_else(|e| panic!("{n}: {e} (run with POSEMBLE_BLESS_ASSETS=1)"));
        assert!(fresh == shipped, "{n} differs from the regenerated file (run with POSEMBLE_BLESS_ASSETS=1)");
    }
    // And the folder loads as a BOP model set that agrees with the code.
    let set = ModelSet::load(&committed).unwrap();
    assert_eq!(set.ids(), vec![1, 2, 3]);
    let parts = tless_like_parts().unwrap();
    for p in &parts {
        let m = set.get(p.id).unwrap();
        assert_eq!(m.mesh, p.mesh);
        let back: BTreeMap<u32, ModelInfo> = [(p.id, m.info.clone())].into();
        let want: BTreeMap<u32, ModelInfo> = [(p.id, p.info.clone())].into();
        assert_eq!(models_info_to_string(&back).unwrap(), models_info_to_string(&want).unwrap());
        assert!((m.info.diameter_mm - p.info.diameter_mm).abs() < 1e-12);
    }
    let some = ModelSet::load_ids(&committed, &[2]).unwrap();
    assert_eq!(some.ids(), vec![2]);
    assert!(some.get(1).is_none());
    assert_contains(&ModelSet::load_ids(&committed, &[7]).unwrap_err().to_string(), &["models_info.json", "obj 7"]);
    assert_contains(&ModelSet::load(dir.join("nowhere")).unwrap_err().to_string(), &["models_info.json"]);
}
