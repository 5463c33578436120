//! Equality with bop_toolkit (issue 12, items 19–20): ADI's nearest-neighbour distances equal a brute-force f64
//! scan for every query (so ADI of identical poses is exactly 0, also for LM-O's not-quite-orthonormal GT
//! rotations), and VSD equals the toolkit's own `pose_error.vsd` with its vispy renderer within 1e-3 for every τ
//! (reference values in tests/data/bop_toolkit/vsd_reference.json, made by make_vsd_reference.py there).

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::Vector3;
use posemble::bop::pose_error::{adi_nn_dists_brute_force, ErrorModel};
use posemble::bop::score::numpy_mean;
use posemble::bop::vsd::{depth_to_distance_mm, vsd, VsdParams};
use posemble::geometry::rotation::matrix_from_rotvec;
use posemble::io::bop::{read_depth_mm, read_scene_gt};
use posemble::io::models_info::read_models_info;
use posemble::render::GpuMesh;
use posemble::rng::CounterRng;
use posemble::{Intrinsics, Mesh, Pose};
use serde_json::Value;

/// LM-O scene 2, image 3: obj 5's GT pose as stored (‖RᵀR − I‖_max = 7.1e-5).
fn lmo_obj5_gt() -> Pose {
    let gt = read_scene_gt(common::data("lmo/test/000002/scene_gt.json")).expect("scene_gt");
    gt[&3].iter().find(|g| g.obj_id == 5).expect("obj 5").pose
}

fn model(rel_asset: &str, obj_id: u32) -> (Mesh, ErrorModel) {
    let path = common::asset(rel_asset);
    let mesh = posemble::io::models::load_mesh(&path).expect("mesh");
    let info_path = path.parent().expect("dir").join("models_info.json");
    let infos = read_models_info(&info_path).expect("models_info");
    let em = ErrorModel::new(&mesh, &infos[&obj_id]).expect("error model");
    (mesh, em)
}

#[test]
fn adi_of_identical_lmo_poses_is_exactly_zero() {
    // The reproduction: `pose-error` on two identical LM-O obj 5 poses gave ADI = 0.0042 mm.
    let (_, em) = model("models/lmo/obj_000005.ply", 5);
    let gt = lmo_obj5_gt();
    assert_eq!(em.adi(&gt, &gt), 0.0);
    assert_eq!(em.adi_gated(&gt, &gt), 0.0);
    assert_eq!(em.add(&gt, &gt), 0.0);
    assert_eq!(em.mssd(&gt, &gt), 0.0);
}

/// Poses for the brute-force comparison: identical, near-identical (sub-µm and µm offsets, where the nearest vertex
/// is the vertex itself or a close tie), random rotations with offsets within the diameter, and a GT whose R is
/// orthonormal only to ~1e-4 (as LM-O's).
fn test_poses(seed: u64, diameter_mm: f64) -> Vec<(Pose, Pose)> {
    let lmo = lmo_obj5_gt();
    let mut out = vec![(lmo, lmo)];
    let near = |p: &Pose, rad: f64, mm: f64| {
        Pose::new(
            matrix_from_rotvec(&(Vector3::new(0.3, -0.5, 0.8).normalize() * rad)) * p.r,
            p.t_mm + Vector3::repeat(mm),
        )
    };
    out.push((near(&lmo, 1e-9, 1e-7), lmo));
    out.push((near(&lmo, 2e-5, 1e-3), lmo));
    let mut rng = CounterRng::new(seed, [19, 0, 0]);
    let mut unit = || Vector3::new(rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5);
    for _ in 0..3 {
        let gt = Pose::new(matrix_from_rotvec(&(unit() * 6.0)), Vector3::new(20.0, -30.0, 900.0));
        let est = Pose::new(matrix_from_rotvec(&(unit() * 6.0)), gt.t_mm + unit() * diameter_mm);
        out.push((est, gt));
    }
    out
}

/// The grid's distances against brute force for the query vertices `step` apart (every vertex when step = 1);
/// every compared distance must be the same f64.
fn assert_nn_exact(name: &str, em: &ErrorModel, est: &Pose, gt: &Pose, step: usize) {
    let grid = em.adi_nn_dists_mm(est, gt);
    assert_eq!(grid.len(), em.pts_mm.len());
    if step == 1 {
        let brute = adi_nn_dists_brute_force(est, gt, &em.pts_mm);
        assert!(grid == brute, "{name}: grid and brute-force NN distances differ");
        assert_eq!(em.adi(est, gt), numpy_mean(&brute), "{name}");
        return;
    }
    let pe: Vec<Vector3<f64>> = em.pts_mm.iter().map(|p| est.transform_vec(p)).collect();
    for (i, p) in em.pts_mm.iter().enumerate().step_by(step) {
        let g = gt.transform_vec(p);
        let b = pe.iter().map(|e| (e - g).norm_squared()).fold(f64::INFINITY, f64::min).sqrt();
        assert_eq!(grid[i], b, "{name}: query vertex {i}");
    }
}

#[test]
fn adi_nn_distances_equal_brute_force() {
    let seed = common::seed("toolkit_adi_brute_force");
    // LM-O obj 5 (22 831 vertices: every 11th query), the YCB-V can (7846) and the T-LESS-like parts (grid-aligned
    // vertices: ties on cell boundaries) in full.
    let ycbv_mesh = posemble::io::models::load_mesh(common::data("ply/ycbv_obj_000001_binary_le.ply")).expect("can");
    let ycbv_pts: Vec<Vector3<f64>> =
        ycbv_mesh.positions_mm.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
    let ycbv = ErrorModel::from_points(ycbv_pts, 172.063, &Default::default()).expect("can model");
    let models = [
        ("lmo obj 5", model("models/lmo/obj_000005.ply", 5).1, 11),
        ("ycbv obj 1", ycbv, 1),
        ("tless-like obj 1", model("models/tless_like/obj_000001.ply", 1).1, 1),
        ("tless-like obj 2", model("models/tless_like/obj_000002.ply", 2).1, 1),
        ("tless-like obj 3", model("models/tless_like/obj_000003.ply", 3).1, 1),
    ];
    for (name, em, step) in &models {
        for (j, (est, gt)) in test_poses(seed, em.diameter_mm).iter().enumerate() {
            assert_nn_exact(&format!("{name}, pose {j}"), em, est, gt, *step);
        }
        let gt = lmo_obj5_gt();
        assert_eq!(em.adi(&gt, &gt), 0.0, "{name}: identical poses");
    }
}

// ------------------------------------------------------------------------------------------------ VSD

fn nums(v: &Value, key: &str) -> Vec<f64> {
    v[key].as_array().unwrap_or_else(|| panic!("{key}")).iter().map(|x| x.as_f64().expect("number")).collect()
}

#[test]
fn vsd_equals_the_toolkits_within_1e_3() {
    let path = common::data("bop_toolkit/vsd_reference.json");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("reference")).expect("json");
    let params = VsdParams::default();
    assert_eq!(nums(&doc, "taus"), params.taus, "the reference's τ are BOP19's");
    assert_eq!(doc["delta_mm"].as_f64(), Some(params.delta_mm));
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cases = doc["cases"].as_array().expect("cases");
    assert!(cases.len() >= 5);
    for c in cases {
        let name = c["name"].as_str().expect("name");
        let mesh = posemble::io::models::load_mesh(root.join(c["model"].as_str().expect("model"))).expect("mesh");
        let infos = read_models_info(root.join(c["models_info"].as_str().expect("info"))).expect("models_info");
        let obj_id = c["obj_id"].as_u64().expect("obj_id") as u32;
        let em = ErrorModel::new(&mesh, &infos[&obj_id]).expect("error model");
        let k = Intrinsics::from_row_major(&nums(c, "K")).expect("K");
        let (w, h) = (c["width"].as_u64().expect("w") as u32, c["height"].as_u64().expect("h") as u32);
        let depth = match c["depth"].as_str() {
            Some(p) => {
                let d = read_depth_mm(root.join(p), c["depth_scale"].as_f64().expect("scale")).expect("depth");
                assert_eq!(d.size_px(), (w, h));
                d.depth_mm
            }
            None => vec![0.0; (w * h) as usize],
        };
        let est = Pose::from_bop(&nums(c, "R_est"), &nums(c, "t_est")).expect("est");
        let gt = Pose::from_bop(&nums(c, "R_gt"), &nums(c, "t_gt")).expect("gt");
        assert_eq!(c["diameter"].as_f64(), Some(em.diameter_mm));
        let gm = GpuMesh::new(ctx(), &mesh, name).expect("gpu mesh");
        let dist = depth_to_distance_mm(&depth, w, &k);
        let ours = vsd(ctx(), renderer(), &gm, &est, &gt, &dist, &k, w, h, em.diameter_mm, &params).expect("vsd");
        let theirs = nums(c, "vsd");
        let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        eprintln!("{name}: posemble {ours:.6?}\n{name}: toolkit  {theirs:.6?} (max diff {worst:.2e})");
        assert!(worst <= 1e-3, "{name}: VSD differs from bop_toolkit's by {worst}");
        // The point errors the script recorded (vertices rounded to f32, as posemble reads them).
        for (key, val) in [("add", em.add(&est, &gt)), ("adi", em.adi(&est, &gt)), ("mssd", em.mssd(&est, &gt))] {
            if let Some(r) = c.get(key).and_then(Value::as_f64) {
                assert!((val - r).abs() <= 1e-12 * r.max(1.0), "{name}: {key} {val} vs toolkit {r}");
            }
        }
    }
}
