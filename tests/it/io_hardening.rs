//! Issue 12's reproductions for meshes (PLY, OBJ), the diameter, models_info.json and detection files: each test
//! feeds the exact bad input of the issue (or a small generated stand-in for a bomb) and checks the error names the
//! file and the field, or, for the diameter, that the fast exact search gives the brute-force value bit for bit.

use crate::common;
use nalgebra::Vector3;
use posemble::geometry::diameter::{diameter_with_stats, max_pairwise_distance};
use posemble::rng::CounterRng;

fn rng(name: &str) -> CounterRng {
    CounterRng::new(common::seed(name), [0, 0, 0])
}

/// bop_toolkit's `calc_pts_diameter`: the maximum over all pairs, in the same f64 arithmetic.
fn brute_diameter(p: &[Vector3<f64>]) -> f64 {
    let mut d: f64 = 0.0;
    for i in 0..p.len() {
        for j in i + 1..p.len() {
            d = d.max((p[i] - p[j]).norm());
        }
    }
    d
}

#[test]
fn diameter_is_bit_identical_to_brute_force_on_many_shapes() {
    let mut r = rng("diameter_is_bit_identical_to_brute_force_on_many_shapes");
    let unit = |r: &mut CounterRng| Vector3::new(r.next_normal(), r.next_normal(), r.next_normal()).normalize();
    let mut shapes: Vec<(String, Vec<Vector3<f64>>)> = Vec::new();
    // Off-centre clouds in plain f64 (not f32 values), where any re-centring changes the rounding.
    let off = Vector3::new(1234.5678, -987.654321, 55.5);
    shapes.push(("sphere surface".into(), (0..3000).map(|_| off + unit(&mut r) * 40.0).collect()));
    shapes.push((
        "solid cube".into(),
        (0..2000).map(|_| off + Vector3::new(r.next_f64(), r.next_f64(), r.next_f64()) * 100.0).collect(),
    ));
    shapes.push((
        "elongated".into(),
        (0..2000).map(|_| off + Vector3::new(r.next_f64() * 300.0, r.next_normal() * 5.0, r.next_normal())).collect(),
    ));
    shapes.push((
        "ellipsoid surface".into(),
        (0..2000).map(|_| off + unit(&mut r).component_mul(&Vector3::new(70.0, 30.0, 10.0))).collect(),
    ));
    let circle: Vec<Vector3<f64>> = (0..1500)
        .map(|_| {
            let a = r.next_f64() * std::f64::consts::TAU;
            off + Vector3::new(a.cos(), a.sin(), 0.0) * 25.0
        })
        .collect();
    shapes.push(("coplanar circle".into(), circle.clone()));
    shapes.push(("collinear".into(), (0..1000).map(|_| off + Vector3::new(1.0, 2.0, -0.5) * r.next_f64()).collect()));
    let mut dup: Vec<Vector3<f64>> = circle.iter().take(300).flat_map(|p| [*p, *p, *p]).collect();
    dup.extend((0..200).map(|_| off + unit(&mut r) * 10.0));
    shapes.push(("duplicates".into(), dup));
    shapes.push((
        "two clusters of copies".into(),
        (0..1000).map(|i| if i % 2 == 0 { off } else { off + Vector3::new(3.0, 4.0, 12.0) }).collect(),
    ));
    shapes.push(("one point".into(), vec![off]));
    shapes.push(("all equal".into(), vec![off; 50]));
    // Mesh-like: f32 vertices of a sphere and a cube grid.
    shapes.push(("f32 sphere".into(), (0..2000).map(|_| (unit(&mut r) * 33.3).map(|v| v as f32 as f64)).collect()));
    let grid: Vec<Vector3<f64>> =
        (0..1000).map(|i| Vector3::new((i % 10) as f64, ((i / 10) % 10) as f64, (i / 100) as f64) * 7.25).collect();
    shapes.push(("cube grid (many equal pairs)".into(), grid));
    for (name, pts) in &shapes {
        let fast = max_pairwise_distance(pts).expect("diameter");
        let brute = brute_diameter(pts);
        assert_eq!(fast.to_bits(), brute.to_bits(), "{name}: fast {fast:e} vs brute force {brute:e}");
    }
    assert!(max_pairwise_distance(&[]).is_err());
    assert!(max_pairwise_distance(&[Vector3::new(f64::NAN, 0.0, 0.0)]).is_err());
}

/// Item 9: the search measures O(n) distances, not the n²/2 of the old pruned loop (169 s for a 200 000-vertex
/// model), even on a sphere, where every point is on the convex hull and none can be filtered out.
#[test]
fn diameter_work_is_near_linear_even_on_a_sphere() {
    let mut r = rng("diameter_work_is_near_linear_even_on_a_sphere");
    let n = 50_000usize;
    let mut unit = || Vector3::new(r.next_normal(), r.next_normal(), r.next_normal()).normalize();
    let sphere: Vec<Vector3<f64>> = (0..n).map(|_| (unit() * 50.0).map(|v| v as f32 as f64)).collect();
    let (d, st) = diameter_with_stats(&sphere).expect("diameter");
    assert!(d <= 100.0 + 1e-5 && d > 99.9, "{d}");
    assert_eq!(st.points_searched, n, "no point of a sphere can be filtered out");
    assert!(st.distances < 200 * n as u64 && st.node_pairs < 100 * n as u64, "{st:?} for {n} points");
    let ellipsoid: Vec<Vector3<f64>> =
        (0..n).map(|_| unit().component_mul(&Vector3::new(120.0, 40.0, 20.0)).map(|v| v as f32 as f64)).collect();
    let (_, st) = diameter_with_stats(&ellipsoid).expect("diameter");
    assert!(
        st.points_searched < 1000 && st.distances < 10 * n as u64,
        "{st:?}: an elongated model keeps its tips only"
    );
}

fn assert_contains(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} lacks {p:?}");
    }
}

/// Runs `f` on a thread and fails (instead of hanging the suite) when it takes more than 20 s.
fn within_20_s<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(std::time::Duration::from_secs(20)).unwrap_or_else(|_| panic!("{what}: no answer within 20 s"))
}

const TRI: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";

// ----------------------------------------------------------------------------------------------------------------
// OBJ (items 5 and 14)

#[test]
fn obj_mtllib_dev_zero_is_not_read_and_geometry_loads() {
    let dir = common::tmp_dir("obj_mtllib_dev_zero");
    let path = dir.join("zero.obj");
    std::fs::write(&path, format!("mtllib /dev/zero\n{TRI}usemtl x\nf 1 2 3\n")).unwrap();
    let mesh = within_20_s("mtllib /dev/zero", move || posemble::io::models::load_mesh(&path));
    let mesh = mesh.expect("the geometry loads without its material library");
    assert_eq!((mesh.positions_mm.len(), mesh.triangles.len(), mesh.texture_file), (3, 1, None));
}

#[test]
fn obj_material_libraries_are_read_only_beside_the_model() {
    let root = common::tmp_dir("obj_mtl_beside");
    let dir = root.join("model");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(root.join("outside.mtl"), "newmtl skin\nmap_Kd stolen.png\n").unwrap();
    std::fs::write(dir.join("inside.mtl"), "newmtl skin\nmap_Kd skin.png\n").unwrap();
    let texture = |mtllib: &str| {
        let p = dir.join("m.obj");
        std::fs::write(&p, format!("mtllib {mtllib}\n{TRI}usemtl skin\nf 1 2 3\n")).unwrap();
        posemble::io::obj::read_obj(&p).expect("geometry loads").texture_file
    };
    assert_eq!(texture("inside.mtl"), Some(dir.join("skin.png")), "a library beside the model is read");
    assert_eq!(texture("../outside.mtl"), None, "a library outside the model's folder is not read");
    let abs = root.join("outside.mtl").display().to_string();
    assert_eq!(texture(&abs), None, "an absolute path is not read");
    assert_eq!(texture("/etc/passwd"), None);
    // Larger than MAX_MTL_BYTES: not read.
    let mut big = String::from("newmtl skin\nmap_Kd big.png\n");
    big.push_str(&"# padding\n".repeat((posemble::io::obj::MAX_MTL_BYTES / 10 + 1) as usize));
    std::fs::write(dir.join("big.mtl"), big).unwrap();
    assert_eq!(texture("big.mtl"), None, "a library over the size limit is not read");
}

#[test]
fn obj_faces_with_fewer_than_three_vertices_are_errors() {
    let dir = common::tmp_dir("obj_short_faces");
    for (name, face, line) in
        [("one.obj", "f 1", "line 5"), ("two.obj", "f 1 2", "line 5"), ("l.obj", "l 1 2", "line 5")]
    {
        let p = dir.join(name);
        std::fs::write(&p, format!("{TRI}f 1 2 3\n{face}\n")).unwrap();
        let e = posemble::io::models::load_mesh(&p).expect_err(face).to_string();
        assert_contains(&e, &[name, line, "at least 3"]);
    }
}

#[test]
fn obj_out_of_range_texture_and_normal_indices_are_errors() {
    let dir = common::tmp_dir("obj_bad_indices");
    for (name, body, parts) in [
        ("tn99.obj", format!("{TRI}f 1/99/99 2/99/99 3/99/99\n"), ["line 4", "texture coordinate index 99"]),
        ("n2.obj", format!("{TRI}vn 0 0 1\nf 1//1 2//1 3//2\n"), ["line 5", "normal index 2"]),
        ("v0.obj", format!("{TRI}f 0 1 2\n"), ["line 4", "vertex index 0"]),
        ("rel.obj", format!("{TRI}f -1 -2 -4\n"), ["line 4", "vertex index -4"]),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, body).unwrap();
        let e = posemble::io::obj::read_obj(&p).expect_err(name).to_string();
        assert_contains(&e, &[name, parts[0], parts[1], "out of range"]);
    }
    // In range, relative and absolute, with and without texture/normal: still read.
    let p = dir.join("ok.obj");
    std::fs::write(&p, format!("{TRI}vt 0 0\nvn 0 0 1\nf -3/1/1 -2/1/1 -1/1/1\nf 1 2 3\n")).unwrap();
    assert_eq!(posemble::io::obj::read_obj(&p).expect("valid").triangles.len(), 2);
}

// ----------------------------------------------------------------------------------------------------------------
// PLY: counts from the header never size an allocation beyond what the body holds

#[test]
fn ply_huge_header_counts_with_a_tiny_body_are_errors() {
    let dir = common::tmp_dir("ply_huge_counts");
    let head = |nv: u64, nf: u64, ct: &str| {
        format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n\
             property float z\nelement face {nf}\nproperty list {ct} int vertex_indices\nend_header\n"
        )
        .into_bytes()
    };
    let body: Vec<u8> = [0f32, 0., 0., 1., 0., 0., 0., 1., 0.].iter().flat_map(|v| v.to_le_bytes()).collect();
    let tri: Vec<u8> = [0i32, 1, 2].iter().flat_map(|v| v.to_le_bytes()).collect();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("nv.ply", [head(4294967295, 1, "uchar"), body.clone()].concat(), "vertex 3"),
        (
            "list.ply",
            [head(3, 1, "uint"), body.clone(), u32::MAX.to_le_bytes().to_vec(), tri.clone()].concat(),
            "face 0",
        ),
        ("nf.ply", [head(3, 4294967295, "uchar"), body.clone(), vec![3], tri.clone()].concat(), "face 1"),
    ];
    for (name, bytes, at) in cases {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        let e = within_20_s(name, move || posemble::io::ply::read_ply(&p)).expect_err(name).to_string();
        assert_contains(&e, &[name, at]);
    }
}

// ----------------------------------------------------------------------------------------------------------------
// models_info.json (items 15 and 22)

const ENTRY: &str = r#"{"diameter": 1.5, "min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1, "size_z": 1}"#;

#[test]
fn models_info_duplicate_keys_are_errors() {
    use posemble::io::models_info::read_models_info;
    let dir = common::tmp_dir("models_info_duplicates");
    let p = dir.join("models_info.json");
    std::fs::write(&p, format!(r#"{{"1": {ENTRY}, "1": {}}}"#, ENTRY.replace("1.5", "9"))).unwrap();
    let e = read_models_info(&p).expect_err("duplicate id").to_string();
    assert_contains(&e, &["models_info.json", "duplicate key \"1\""]);
    std::fs::write(&p, r#"{"1": {"diameter": 1.5, "diameter": 2, "min_x": 0}}"#).unwrap();
    let e = read_models_info(&p).expect_err("duplicate field").to_string();
    assert_contains(&e, &["models_info.json", "duplicate key \"diameter\" in \"1\""]);
}

#[test]
fn models_info_diameter_of_zero_is_an_error_naming_file_and_object() {
    use posemble::io::models_info::read_models_info;
    let dir = common::tmp_dir("models_info_diameter_zero");
    let p = dir.join("models_info.json");
    for d in ["0", "0.0", "-0.0"] {
        std::fs::write(&p, format!(r#"{{"7": {}}}"#, ENTRY.replace("1.5", d))).unwrap();
        let e = read_models_info(&p).expect_err("a diameter of 0").to_string();
        assert_contains(&e, &["models_info.json", "7", "diameter", "> 0"]);
    }
}

/// A tetrahedron with vertices (0,0,0), (10,0,0), (0,20,0), (0,0,30) mm.
fn tetra() -> posemble::geometry::Mesh {
    posemble::geometry::Mesh {
        positions_mm: vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 30.0]],
        triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        ..Default::default()
    }
}

#[test]
fn models_info_without_bbox_or_diameter_is_completed_from_the_mesh() {
    use posemble::io::models_info::{models_info_to_string, read_models_info};
    let dir = common::tmp_dir("models_info_partial");
    posemble::io::ply::write_ply(dir.join("obj_000001.ply"), &tetra(), posemble::io::ply::PlyFormat::Ascii).unwrap();
    posemble::io::ply::write_ply(dir.join("obj_000002.ply"), &tetra(), posemble::io::ply::PlyFormat::Ascii).unwrap();
    let sym = r#""symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]"#;
    let info_path = dir.join("models_info.json");
    std::fs::write(&info_path, format!(r#"{{"1": {{"diameter": 99.5, {sym}}}, "2": {{}}}}"#)).unwrap();
    // What synth, infer and bop-eval load: the missing fields come from the mesh.
    let set = posemble::io::models::ModelSet::load(&dir).expect("BOP tools need only the diameter and symmetries");
    let (one, two) = (&set.get(1).unwrap().info, &set.get(2).unwrap().info);
    assert_eq!((one.min_mm, one.size_mm), ([0.0; 3], [10.0, 20.0, 30.0]));
    assert_eq!(one.diameter_mm, 99.5, "a given diameter is kept");
    assert_eq!(one.symmetries.continuous.len(), 1);
    assert_eq!(two.diameter_mm, (20f64 * 20.0 + 30.0 * 30.0).sqrt(), "an absent diameter is BOP's, from the mesh");
    assert!(one.missing.is_empty() && two.missing.is_empty());
    // Without a mesh the diameter stays required, the bounding box is reported missing, and not written as 0.
    let e = read_models_info(&info_path).expect_err("no diameter for obj 2").to_string();
    assert_contains(&e, &["models_info.json", "obj 2", "\"diameter\"", "missing"]);
    std::fs::write(&info_path, format!(r#"{{"1": {{"diameter": 99.5, {sym}}}}}"#)).unwrap();
    let infos = read_models_info(&info_path).expect("diameter and symmetries are enough");
    assert_eq!(infos[&1].missing, ["min_x", "min_y", "min_z", "size_x", "size_y", "size_z"]);
    let e = models_info_to_string(&infos).expect_err("unknown fields are not written").to_string();
    assert_contains(&e, &["obj 1", "min_x"]);
}

// ----------------------------------------------------------------------------------------------------------------
// Detections (items 8 and 13)

fn det_json(bbox: &str) -> String {
    format!(r#"{{"scene_id": 1, "image_id": 2, "category_id": 3, "score": 0.5, "bbox": {bbox}}}"#)
}

#[test]
fn detections_with_zero_or_negative_size_are_errors() {
    let dir = common::tmp_dir("detections_bbox");
    for (bbox, idx) in
        [("[5, 5, 0, 12]", "detection 1"), ("[5, 5, 12, -3]", "detection 1"), ("[0, 0, -1, -1]", "detection 1")]
    {
        let p = dir.join("dets.json");
        std::fs::write(&p, format!("[{}, {}]", det_json("[10, 10, 20, 20]"), det_json(bbox))).unwrap();
        let e = posemble::io::detections::read_detections(&p).expect_err(bbox).to_string();
        assert_contains(&e, &["dets.json", idx, "\"bbox\"", "> 0"]);
    }
}

#[test]
fn detections_rle_size_is_bounded() {
    let dir = common::tmp_dir("detections_rle_size");
    let p = dir.join("dets.json");
    let seg = r#""segmentation": {"size": [4294967295, 4294967295], "counts": [18446744065119617025]}"#;
    std::fs::write(&p, format!("[{}]", det_json("[1, 1, 2, 2]").replace('}', &format!(", {seg}}}")))).unwrap();
    let e = posemble::io::detections::read_detections(&p).expect_err("2^64-pixel mask").to_string();
    assert_contains(&e, &["dets.json", "segmentation", "268435456"]);
}

#[test]
fn detections_gzip_bomb_stops_at_the_limit() {
    use flate2::{write::GzEncoder, Compression};
    use std::io::Write;
    const LIMIT: u64 = 1 << 20;
    let dir = common::tmp_dir("detections_gzip_bomb");
    // 4 MiB of JSON whitespace around a valid list: 4× the lowered limit, a few kB compressed.
    let mut enc = GzEncoder::new(Vec::new(), Compression::best());
    enc.write_all(b"[").unwrap();
    enc.write_all(&vec![b' '; 4 << 20]).unwrap();
    enc.write_all(b"]").unwrap();
    let gz = enc.finish().unwrap();
    assert!(gz.len() < 64 << 10);
    let p = dir.join("bomb.json.gz");
    std::fs::write(&p, &gz).unwrap();
    let e = posemble::io::detections::read_detections_limited(&p, LIMIT).expect_err("bomb").to_string();
    assert_contains(&e, &["bomb.json.gz", "inflates to more than 1048576 bytes"]);
    // The same JSON under the default limit is an empty list.
    assert_eq!(posemble::io::detections::read_detections(&p).expect("4 MiB is fine"), vec![]);
    // A plain file over the limit.
    let p = dir.join("big.json");
    std::fs::write(&p, format!("[{}]", " ".repeat(LIMIT as usize + 10))).unwrap();
    let e = posemble::io::detections::read_detections_limited(&p, LIMIT).expect_err("big").to_string();
    assert_contains(&e, &["big.json", "more than 1048576 bytes"]);
    assert_eq!(posemble::io::detections::MAX_DETECTIONS_JSON_BYTES, 1 << 30);
}

/// Item 22 end to end: `synth` on a models folder whose models_info.json has only the symmetries (no bounding box,
/// no diameter) renders, and the dataset it writes carries the entries completed from the meshes.
#[test]
fn synth_accepts_models_info_without_bbox_and_writes_it_complete() {
    use crate::gpu_shared::{ctx, renderer};
    use posemble::io::models_info::read_models_info;
    let src = common::asset("models/tless_like");
    let dir = common::tmp_dir("synth_partial_models_info");
    let models = dir.join("models");
    std::fs::create_dir_all(&models).unwrap();
    let full = read_models_info(src.join("models_info.json")).unwrap();
    let mut text = String::from("{");
    for (k, id) in full.keys().enumerate() {
        let name = format!("obj_{id:06}.ply");
        std::fs::copy(src.join(&name), models.join(&name)).unwrap();
        text.push_str(&format!("{}\"{id}\": {{}}", if k > 0 { ", " } else { "" }));
    }
    text.push('}');
    std::fs::write(models.join("models_info.json"), text).unwrap();
    let set = posemble::io::models::ModelSet::load(&models).expect("fields computed from the meshes");
    let mut cfg = posemble::synth::SynthConfig { scenes: 1, images_per_scene: 1, seed: 5, ..Default::default() };
    cfg.scene.width = 64;
    cfg.scene.height = 48;
    cfg.scene.k = posemble::Intrinsics::new(60.0, 60.0, 32.0, 24.0).unwrap();
    cfg.scene.objects_per_image = (1, 1);
    let out = dir.join("out");
    posemble::synth::synthesize(ctx(), renderer(), &set, &cfg, &out, |_, _| {}).expect("synth");
    let written = read_models_info(out.join("models/models_info.json")).expect("complete models_info");
    for m in &set.models {
        let w = &written[&m.id];
        let bb = m.mesh.bounding_box().unwrap();
        assert!(w.missing.is_empty());
        assert_eq!((w.min_mm, w.size_mm), (bb.min_mm.into(), bb.size_mm.into()), "obj {}", m.id);
        assert_eq!(w.diameter_mm, m.mesh.diameter_mm().unwrap(), "obj {}", m.id);
    }
}
