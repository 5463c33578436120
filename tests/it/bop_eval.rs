//! BOP evaluation: pose errors against hand-derived values, VSD on hand-built distance maps and rendered poses,
//! matching and scoring rules, a hand-built 2-image dataset whose recalls are computed by hand (below), GT-as-results
//! giving AR = 1 on a synthetic dataset and on the real LM-O image, and clear errors on bad input.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::{Matrix3, Vector3};
use posemble::bop::eval::{average_time_per_image, evaluate, EvalConfig};
use posemble::bop::matching::{match_poses, top_n_by_score, valid_gts, EstimateErrs};
use posemble::bop::pose_error::{adi_brute_force, overlapping_sphere_projections, re_deg, te, ErrorModel};
use posemble::bop::score::{numpy_mean, numpy_sum, AverageRecalls};
use posemble::bop::vsd::{
    depth_to_distance_mm, render_distance_mm, render_distances_mm, vsd, vsd_from_distances, VsdParams,
};
use posemble::bop::{MSPD_THRESHOLDS_PX, VSD_TAUS};
use posemble::geometry::rotation::matrix_from_rotvec;
use posemble::geometry::{ContinuousSymmetry, Symmetries};
use posemble::io::bop::{self as bio, CameraEntry, DepthImage, GtEntry, GtInfo, Target};
use posemble::io::results_csv::{read_results_csv, write_results_csv, PoseResult};
use posemble::rng::CounterRng;
use posemble::{Intrinsics, Pose};
use std::collections::BTreeMap;
use std::path::Path;

fn pose(r: Matrix3<f64>, t: [f64; 3]) -> Pose {
    Pose::new(r, Vector3::new(t[0], t[1], t[2]))
}

fn rot_z(angle_rad: f64) -> Matrix3<f64> {
    matrix_from_rotvec(&Vector3::new(0.0, 0.0, angle_rad))
}

// ------------------------------------------------------------------------------------------------ thresholds

#[test]
fn thresholds_are_numpy_aranges_floats() {
    // np.arange(start, stop, step) fills start + i·delta with delta = (start + step) − start (NumPy's fill loop).
    let (start, step) = (0.05f64, 0.05f64);
    let delta = (start + step) - start;
    let ar: Vec<f64> = (0..10).map(|i| start + i as f64 * delta).collect();
    assert_eq!(ar, VSD_TAUS.to_vec());
    assert_eq!(VSD_TAUS[2], 0.15000000000000002);
    assert_eq!(VSD_TAUS[6], 0.35000000000000003);
    assert_eq!(MSPD_THRESHOLDS_PX.to_vec(), (1..=10).map(|i| 5.0 * i as f64).collect::<Vec<_>>());
}

#[test]
fn numpy_sum_is_pairwise() {
    // Known NumPy fact: np.sum([0.1] * 10) == 1.0 while Python's sum gives 0.9999999999999999.
    let tenths = [0.1f64; 10];
    assert_eq!(numpy_sum(&tenths), 1.0);
    assert_eq!(tenths.iter().fold(0.0, |a, b| a + b), 0.9999999999999999);
    // Fewer than 8 values: plain left-to-right.
    assert_eq!(numpy_sum(&[0.1, 0.2, 0.3]), (0.1 + 0.2) + 0.3);
    // Above 128 values: split recursively; exact integers are exact in any order.
    let ints: Vec<f64> = (0..1000).map(|i| i as f64).collect();
    assert_eq!(numpy_sum(&ints), 499_500.0);
    let a = AverageRecalls::from_recalls(Some(&[1.0; 100]), &[1.0; 10], &[1.0; 10]);
    assert_eq!((a.ar, a.ar_vsd, a.ar_mssd, a.ar_mspd), (Some(1.0), Some(1.0), 1.0, 1.0));
    assert!(numpy_mean(&[]).is_nan());
}

// ------------------------------------------------------------------------------------------------ pose errors

fn random_points(seed: u64, n: usize, scale: f64) -> Vec<Vector3<f64>> {
    let mut rng = CounterRng::new(seed, [1, 2, 3]);
    (0..n).map(|_| Vector3::new(rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5) * scale).collect()
}

#[test]
fn identity_and_pure_translation() {
    let seed = common::seed("bop_identity_translation");
    let pts = random_points(seed, 500, 100.0);
    let m = ErrorModel::from_points(pts.clone(), 160.0, &Symmetries::default()).expect("model");
    let k = Intrinsics::new(572.4, 573.6, 325.3, 242.0).expect("K");
    let gt = pose(rot_z(0.3), [10.0, -20.0, 800.0]);
    assert_eq!(m.mssd(&gt, &gt), 0.0);
    assert_eq!(m.mspd(&gt, &gt, &k), 0.0);
    assert_eq!(m.add(&gt, &gt), 0.0);
    assert_eq!(m.adi(&gt, &gt), 0.0);
    assert!(re_deg(&gt, &gt) < 1e-6 && te(&gt, &gt) == 0.0);
    // A pure translation by d moves every vertex by d: MSSD = ADD = te = d.
    let d = Vector3::new(3.0, -4.0, 12.0); // |d| = 13
    let est = Pose::new(gt.r, gt.t_mm + d);
    assert!((m.mssd(&est, &gt) - 13.0).abs() < 1e-9);
    assert!((m.add(&est, &gt) - 13.0).abs() < 1e-9);
    assert!((te(&est, &gt) - 13.0).abs() < 1e-12);
    assert!(m.adi(&est, &gt) <= m.add(&est, &gt) + 1e-12);
    // Rotation by 30° about any axis: re = 30°.
    let est =
        Pose::new(matrix_from_rotvec(&(Vector3::new(1.0, 2.0, -0.5).normalize() * 30f64.to_radians())) * gt.r, gt.t_mm);
    assert!((re_deg(&est, &gt) - 30.0).abs() < 1e-9);
}

#[test]
fn mspd_of_a_sideways_shift_of_a_plane_is_fx_d_over_z() {
    // All vertices at z = 1000 (a plane facing the camera): a shift d along x moves every projection by fx·d/z.
    let pts: Vec<Vector3<f64>> =
        (0..50).map(|i| Vector3::new((i % 7) as f64 * 5.0, (i / 7) as f64 * 4.0, 0.0)).collect();
    let m = ErrorModel::from_points(pts, 60.0, &Symmetries::default()).expect("model");
    let k = Intrinsics::new(500.0, 520.0, 320.0, 240.0).expect("K");
    let gt = pose(Matrix3::identity(), [0.0, 0.0, 1000.0]);
    let est = pose(Matrix3::identity(), [7.0, 0.0, 1000.0]);
    assert!((m.mspd(&est, &gt, &k) - 500.0 * 7.0 / 1000.0).abs() < 1e-9);
}

#[test]
fn rotation_about_a_continuous_symmetry_axis_leaves_only_the_discretisation() {
    // Vertices on a circle of radius r about z: rotating the estimate by θ about z leaves 2·r·sin(Δ/2), where Δ is
    // θ's distance to the nearest multiple of BOP's step 2π/315 (bop.md §3).
    let r = 40.0;
    let pts: Vec<Vector3<f64>> = (0..360)
        .map(|i| Vector3::new(r * (i as f64).to_radians().cos(), r * (i as f64).to_radians().sin(), 5.0))
        .collect();
    let sym = Symmetries {
        discrete: vec![],
        continuous: vec![ContinuousSymmetry { axis: Vector3::new(0.0, 0.0, 1.0), offset_mm: Vector3::zeros() }],
    };
    let m = ErrorModel::from_points(pts, 2.0 * r, &sym).expect("model");
    assert_eq!(m.syms.len(), 315);
    let gt = pose(Matrix3::identity(), [0.0, 0.0, 700.0]);
    let theta = 37f64.to_radians();
    let est = pose(rot_z(theta), [0.0, 0.0, 700.0]);
    let step = 2.0 * std::f64::consts::PI / 315.0;
    let delta = (theta - (theta / step).round() * step).abs();
    let expected = 2.0 * r * (delta / 2.0).sin();
    assert!((m.mssd(&est, &gt) - expected).abs() < 1e-9, "{} vs {expected}", m.mssd(&est, &gt));
    assert!(expected <= r * step / 2.0 + 1e-12);
    // Without the symmetry the same rotation is a large error: 2·r·sin(θ/2).
    let plain = ErrorModel::from_points(m.pts_mm.clone(), 2.0 * r, &Symmetries::default()).expect("model");
    assert!((plain.mssd(&est, &gt) - 2.0 * r * (theta / 2.0).sin()).abs() < 1e-9);
    // A declared discrete 180° symmetry absorbs a 180° rotation exactly.
    let half = Symmetries { discrete: vec![pose(rot_z(std::f64::consts::PI), [0.0; 3])], continuous: vec![] };
    let pts2 = random_points(common::seed("bop_discrete_sym"), 100, 50.0);
    let mut sym_pts = pts2.clone();
    sym_pts.extend(pts2.iter().map(|p| Vector3::new(-p.x, -p.y, p.z)));
    let md = ErrorModel::from_points(sym_pts, 100.0, &half).expect("model");
    let est = pose(rot_z(std::f64::consts::PI), [0.0, 0.0, 700.0]);
    assert!(md.mssd(&est, &gt) < 1e-9);
    let k = Intrinsics::new(500.0, 500.0, 320.0, 240.0).expect("K");
    assert!(md.mspd(&est, &gt, &k) < 1e-9);
}

#[test]
fn adi_grid_matches_brute_force() {
    let seed = common::seed("bop_adi_grid");
    let mesh = posemble::io::models::load_mesh(common::asset("models/lmo/obj_000005.ply")).expect("model");
    // A seeded subset of LM-O obj 5's vertices (brute force is O(n²)), plus random clouds.
    let mut rng = CounterRng::new(seed, [7, 0, 0]);
    let n = mesh.positions_mm.len();
    let sub: Vec<Vector3<f64>> = (0..1500)
        .map(|_| {
            let p = mesh.positions_mm[rng.below(n as u32) as usize];
            Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
        })
        .collect();
    for (ci, pts) in [sub, random_points(seed ^ 5, 800, 120.0)].into_iter().enumerate() {
        let m = ErrorModel::from_points(pts.clone(), 200.0, &Symmetries::default()).expect("model");
        for trial in 0..6 {
            let mut r = CounterRng::new(seed, [ci as u32, trial, 9]);
            let axis = Vector3::new(r.next_f64() - 0.5, r.next_f64() - 0.5, r.next_f64() - 0.5);
            let gt = pose(Matrix3::identity(), [0.0, 0.0, 900.0]);
            // Small to very large offsets (the query points may lie far outside the grid).
            let s = [0.5, 5.0, 40.0, 150.0, 400.0, 2000.0][trial as usize];
            let est = pose(matrix_from_rotvec(&(axis * s / 100.0)), [s * 0.3, -s * 0.2, 900.0 + s]);
            let a = m.adi(&est, &gt);
            let b = adi_brute_force(&est, &gt, &pts);
            assert!((a - b).abs() <= 1e-9 * b.max(1.0), "cloud {ci} trial {trial}: grid {a} vs brute force {b}");
        }
    }
}

#[test]
fn gating_is_at_one_diameter_and_strict() {
    let pts = random_points(3, 50, 10.0);
    let m = ErrorModel::from_points(pts, 100.0, &Symmetries::default()).expect("model");
    let gt = pose(Matrix3::identity(), [0.0, 0.0, 1000.0]);
    let at = pose(Matrix3::identity(), [100.0, 0.0, 1000.0]); // exactly d apart: gated (≥)
    let below = pose(Matrix3::identity(), [99.999, 0.0, 1000.0]);
    assert_eq!(m.mssd_gated(&at, &gt), f64::INFINITY);
    assert_eq!(m.add_gated(&at, &gt), f64::INFINITY);
    assert_eq!(m.adi_gated(&at, &gt), f64::INFINITY);
    assert!((m.mssd_gated(&below, &gt) - 99.999).abs() < 1e-9);
    // Sphere projections: centres (0,0,1000) and (x,0,1000) with r = 50 overlap iff x/1000 < 50·(2/1000).
    let p = Vector3::new(0.0, 0.0, 1000.0);
    assert!(overlapping_sphere_projections(50.0, &p, &Vector3::new(99.9, 0.0, 1000.0)));
    assert!(!overlapping_sphere_projections(50.0, &p, &Vector3::new(100.0, 0.0, 1000.0)));
    assert!(!overlapping_sphere_projections(50.0, &p, &Vector3::new(0.0, 0.0, 0.0)));
}

// ------------------------------------------------------------------------------------------------ VSD

#[test]
fn vsd_on_hand_built_distance_maps() {
    // 4 pixels. test = [100, 100, 100, 0], gt = [100, 100, 0, 0], est = [100, 110, 100, 0], δ = 15, d = 100.
    // V_g = {0, 1}; V_e = {0, 1 (10 ≤ 15), 2}; U = 3, I = 2; |g − e| / d on I = [0, 0.1].
    // τ = 0.05: (1 + 1) / 3; τ = 0.15: (0 + 1) / 3; τ = 0.1: the cost is ≥ τ, so 0.1 counts: 2 / 3.
    let p = VsdParams { delta_mm: 15.0, taus: vec![0.05, 0.1, 0.15], normalized_by_diameter: true };
    let e = vsd_from_distances(
        &[100.0, 100.0, 100.0, 0.0],
        &[100.0, 110.0, 100.0, 0.0],
        &[100.0, 100.0, 0.0, 0.0],
        100.0,
        &p,
    )
    .expect("vsd");
    assert_eq!(e, vec![2.0 / 3.0, 2.0 / 3.0, 1.0 / 3.0]);
    // Missing test depth counts as visible (bop19); an occluded GT pixel (test 50 mm in front) is not visible, and the
    // estimate's pixel there is visible only through V_g (it is not).
    let e = vsd_from_distances(&[0.0, 50.0], &[100.0, 100.0], &[100.0, 100.0], 100.0, &p).expect("vsd");
    assert_eq!(e, vec![0.0; 3], "pixel 1 is hidden for both: U = I = {{0}}");
    // The estimate's pixel is kept by (V_g ∧ d_e > 0) even when it alone would fail the δ test.
    let e = vsd_from_distances(&[100.0], &[130.0], &[100.0], 100.0, &p).expect("vsd");
    assert_eq!(e, vec![1.0, 1.0, 1.0], "I = {{0}} with cost 0.3 ≥ every τ");
    // Empty union: 1 for every τ.
    assert_eq!(vsd_from_distances(&[0.0], &[0.0], &[0.0], 100.0, &p).expect("vsd"), vec![1.0; 3]);
    assert!(vsd_from_distances(&[0.0], &[0.0, 1.0], &[0.0], 100.0, &p).is_err());
}

#[test]
fn vsd_with_renders_self_zero_far_one() {
    let mesh = posemble::io::models::load_mesh(common::asset("models/lmo/obj_000005.ply")).expect("model");
    let gm = posemble::render::GpuMesh::new(ctx(), &mesh, "obj 5").expect("upload");
    let scene = bio::Scene::open(common::data("lmo/test/000002"), 2).expect("scene");
    let cam = *scene.camera(3).expect("camera");
    let gt = scene.gt.as_ref().expect("gt")[&3].iter().find(|g| g.obj_id == 5).expect("obj 5").pose;
    let depth = scene.read_depth_mm(3).expect("depth");
    let dist = depth_to_distance_mm(&depth.depth_mm, depth.width_px, &cam.k);
    let p = VsdParams::default();
    let d = 201.404;
    let e = vsd(ctx(), renderer(), &gm, &gt, &gt, &dist, &cam.k, 640, 480, d, &p).expect("vsd");
    assert_eq!(e, vec![0.0; 10], "a pose against itself");
    let far = Pose::new(gt.r, gt.t_mm + Vector3::new(400.0, 0.0, 0.0));
    assert_eq!(vsd(ctx(), renderer(), &gm, &far, &gt, &dist, &cam.k, 640, 480, d, &p).expect("vsd"), vec![1.0; 10]);
    // Rendered but disjoint silhouettes (spheres' projections overlap, models do not): also 1 for every τ.
    let side = Pose::new(gt.r, gt.t_mm + Vector3::new(0.0, 190.0, 0.0));
    assert!(overlapping_sphere_projections(d / 2.0, &side.t_mm, &gt.t_mm));
    let e = vsd(ctx(), renderer(), &gm, &side, &gt, &dist, &cam.k, 640, 480, d, &p).expect("vsd");
    assert!(e.iter().all(|&x| x > 0.99), "{e:?}");
    // The runner's batched distance maps are the one-render-per-pose maps, exactly.
    let batch = render_distances_mm(ctx(), renderer(), &gm, &[side, gt, far], &cam.k, 640, 480).expect("batch");
    for (i, pose) in [side, gt, far].iter().enumerate() {
        let single = render_distance_mm(ctx(), renderer(), &gm, pose, &cam.k, 640, 480).expect("single");
        assert!(batch[i] == single, "pose {i}: batched distances differ");
    }
    // Depth → distance along the ray: at the principal point they agree; elsewhere dist = z·|(x/z, y/z, 1)|.
    let k = Intrinsics::new(500.0, 500.0, 1.0, 0.0).expect("K");
    let dd = depth_to_distance_mm(&[1000.0, 1000.0, 0.0], 3, &k);
    assert_eq!(dd[1], 1000.0);
    assert!((dd[0] - 1000.0 * (1.0f64 + 1.0 / 250_000.0).sqrt()).abs() < 1e-9);
    assert_eq!(dd[2], 0.0);
}

// ------------------------------------------------------------------------------------------------ matching

#[test]
fn valid_gts_rank_by_visibility_with_stable_ties() {
    let objs = [1, 2, 1, 1, 2];
    let vis = [0.5, 0.9, 0.8, 0.5, 0.05];
    let counts: BTreeMap<u32, u32> = [(1, 2), (2, 1)].into_iter().collect();
    // obj 1: 0.8 (gt 2), then the tie 0.5 → gt 0 before gt 3; obj 2: gt 1.
    assert_eq!(valid_gts(&objs, Some(&vis), &counts, "info").expect("valid"), vec![true, true, true, false, false]);
    // Without visibility: fine while no object has more GTs than its count, else an error naming the file.
    let one: BTreeMap<u32, u32> = [(2, 2)].into_iter().collect();
    assert_eq!(valid_gts(&objs, None, &one, "info").expect("valid"), vec![false, true, false, false, true]);
    let e = valid_gts(&objs, None, &counts, "x/scene_gt_info.json").unwrap_err();
    assert!(e.to_string().contains("scene_gt_info.json"), "{e}");
    assert_eq!(top_n_by_score(&[0.5, 0.9, 0.5, 0.1], 3), vec![1, 0, 2]);
}

#[test]
fn matching_is_greedy_by_score_strict_and_one_to_one() {
    let est = |score, errors: Vec<(usize, f64)>| EstimateErrs { score, errors };
    // The best-scoring estimate takes the GT with the smallest error below θ; the next must take another.
    let ests = vec![est(0.2, vec![(0, 0.01), (1, 0.03)]), est(0.9, vec![(0, 0.02), (1, 0.01)])];
    assert_eq!(match_poses(&ests, 0.05, &[true, true]), vec![Some(0), Some(1)]);
    // Strictly below: an error equal to θ does not match.
    assert_eq!(match_poses(&[est(1.0, vec![(0, 0.05)])], 0.05, &[true]), vec![None]);
    // Invalid GTs never match; ties in error keep the lower gt_id.
    assert_eq!(match_poses(&[est(1.0, vec![(0, 0.01), (1, 0.02)])], 0.05, &[false, true]), vec![Some(1)]);
    assert_eq!(match_poses(&[est(1.0, vec![(0, 0.02), (1, 0.02)])], 0.05, &[true, true]), vec![Some(0)]);
    // +∞ never matches.
    assert_eq!(match_poses(&[est(1.0, vec![(0, f64::INFINITY)])], 0.5, &[true]), vec![None]);
}

#[test]
fn average_time_follows_the_toolkit() {
    let r = |im_id, time_s| PoseResult { scene_id: 1, im_id, obj_id: 1, score: 1.0, pose: Pose::identity(), time_s };
    assert_eq!(average_time_per_image(&[r(1, 2.0), r(1, 2.0005), r(2, 4.0)]).expect("t"), 3.0);
    assert_eq!(average_time_per_image(&[r(1, 2.0), r(2, -1.0)]).expect("t"), -1.0);
    assert!(average_time_per_image(&[r(1, 2.0), r(1, 2.5)]).is_err());
}

// ------------------------------------------------------------------------------------------------ hand-built dataset

/// A 64 × 64 mm square plate in the model's z = 0 plane (two triangles), as a PLY.
fn plate_ply() -> String {
    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\n\
     property list uchar int vertex_indices\nend_header\n-32 -32 0\n32 -32 0\n32 32 0\n-32 32 0\n3 0 1 2\n3 0 2 3\n"
        .to_string()
}

const PLATE_D: f64 = 90.50966799187809; // 64·√2

fn at(x: f64) -> Pose {
    pose(Matrix3::identity(), [x, 0.0, 1000.0])
}

fn info(visib_fract: f64) -> GtInfo {
    GtInfo {
        bbox_obj: [0, 0, 31, 31],
        bbox_visib: [0, 0, 31, 31],
        px_count_all: 1024,
        px_count_valid: 0,
        px_count_visib: (1024.0 * visib_fract) as u64,
        visib_fract,
    }
}

/// Writes the 2-image dataset; returns (root, estimates). See `hand_built_dataset_gives_hand_computed_recalls`.
fn hand_dataset(name: &str) -> (std::path::PathBuf, Vec<PoseResult>) {
    let root = common::tmp_dir(name);
    let models = root.join("models");
    std::fs::create_dir_all(&models).expect("models dir");
    for id in [1, 2] {
        std::fs::write(models.join(format!("obj_{id:06}.ply")), plate_ply()).expect("ply");
    }
    let mi = format!(
        "{{\"1\": {{\"diameter\": {PLATE_D}, \"min_x\": -32, \"min_y\": -32, \"min_z\": 0, \"size_x\": 64, \"size_y\": 64, \"size_z\": 0}},\n \
         \"2\": {{\"diameter\": {PLATE_D}, \"min_x\": -32, \"min_y\": -32, \"min_z\": 0, \"size_x\": 64, \"size_y\": 64, \"size_z\": 0}}}}"
    );
    std::fs::write(models.join("models_info.json"), mi).expect("models_info");
    let scene = root.join("test/000001");
    std::fs::create_dir_all(scene.join("depth")).expect("scene dir");
    // 320 × 240, fx = fy = 500, principal point at (160, 120): the plate at z = 1000 covers exactly 32 × 32
    // pixels with its edges half-way between pixel centres in VSD's renders, which sample pixel (u, v) at
    // (u + ½, v + ½) as bop_toolkit's renderer does (`vsd::toolkit_render_k`): at x = 0 its edges are at image
    // x = 144 and 176, between the samples 143.5 | 144.5 and 175.5 | 176.5, so it covers columns 144..=175.
    let k = Intrinsics::new(500.0, 500.0, 160.0, 120.0).expect("K");
    let mut cams = BTreeMap::new();
    for im in [1, 2] {
        cams.insert(im, CameraEntry { k, depth_scale: 1.0, w2c: None, view_level: None });
        // No depth measurement anywhere: bop19 VSD then compares the two silhouettes.
        bio::write_depth_png(
            bio::depth_path(&scene, im),
            &DepthImage::new(320, 240, vec![0.0; 320 * 240]).expect("d"),
            1.0,
        )
        .expect("depth png");
    }
    bio::write_scene_camera(scene.join("scene_camera.json"), &cams).expect("camera");
    let g = |obj_id, x| GtEntry { obj_id, pose: at(x) };
    let mut gt = BTreeMap::new();
    gt.insert(1, vec![g(1, 0.0), g(1, 150.0), g(2, -100.0)]);
    gt.insert(2, vec![g(1, 0.0), g(1, 100.0), g(2, -100.0)]);
    bio::write_scene_gt(scene.join("scene_gt.json"), &gt).expect("gt");
    let mut gi = BTreeMap::new();
    gi.insert(1, vec![info(1.0), info(0.8), info(1.0)]);
    gi.insert(2, vec![info(0.9), info(0.05), info(1.0)]);
    bio::write_scene_gt_info(scene.join("scene_gt_info.json"), &gi).expect("gt info");
    let t = |im_id, obj_id, inst_count| Target { scene_id: 1, im_id, obj_id, inst_count };
    bio::write_targets(root.join("test_targets_bop19.json"), &[t(1, 1, 2), t(1, 2, 1), t(2, 1, 1), t(2, 2, 1)])
        .expect("targets");
    let e = |im_id, obj_id, score, x| PoseResult { scene_id: 1, im_id, obj_id, score, pose: at(x), time_s: 0.5 };
    let ests = vec![
        e(1, 1, 0.9, 16.0),  // gt 0 shifted 16 mm (8 px)
        e(1, 1, 0.8, 150.0), // gt 1 exactly
        e(1, 1, 0.1, 0.0),   // gt 0 exactly, but beyond inst_count 2: ignored
        e(1, 2, 0.5, -60.0), // gt 2 shifted 40 mm (20 px)
        e(2, 1, 0.9, 100.0), // the invalid gt 1 exactly (visib 0.05; only 1 instance asked for)
        e(2, 1, 0.3, 0.0),   // gt 0 exactly, but beyond inst_count 1: ignored
        e(2, 2, 0.7, 100.0), // gt 2 shifted 200 mm: gated
        e(2, 3, 0.7, 0.0),   // obj 3 is no target of image 2
        e(3, 1, 0.7, 0.0),   // image 3 has no targets
    ];
    (root, ests)
}

#[test]
fn hand_built_dataset_gives_hand_computed_recalls() {
    let (root, ests) = hand_dataset("bop_hand_dataset");
    let rep = evaluate(Some((ctx(), renderer())), &root, &ests, &EvalConfig::default(), |_, _| {}).expect("eval");
    // Valid GTs: image 1 gt 0, 1 (obj 1), gt 2 (obj 2); image 2 gt 0 (obj 1), gt 2 (obj 2) → 5 targets.
    assert_eq!(rep.counts.valid_gts, 5);
    assert_eq!((rep.counts.evaluated, rep.counts.skipped_beyond_inst_count, rep.counts.skipped_not_target), (5, 2, 2));
    // Per-estimate errors by hand: the 16 mm shift gives MSSD 16, MSPD 8 px (×640/320 = 16 when thresholded),
    // VSD (0 + 512) / 1280 = 0.4 at every τ (columns 144..=175 vs 152..=183, same depth); the 40 mm shift gives 40,
    // 20 px and 1280 / 1664; the 200 mm shift is gated (MSSD = ∞, VSD = 1).
    let e1 = &rep.estimates[0].errors[0];
    assert_eq!(e1.gt_id, 0);
    assert!((e1.mssd_mm - 16.0).abs() < 1e-9 && (e1.mspd_px - 8.0).abs() < 1e-9);
    assert_eq!(e1.vsd.as_deref(), Some(&[0.4; 10][..]));
    let e4 = rep.estimates.iter().find(|e| e.im_id == 1 && e.obj_id == 2).expect("e4");
    assert!((e4.errors[0].mssd_mm - 40.0).abs() < 1e-9 && (e4.errors[0].mspd_px - 20.0).abs() < 1e-9);
    assert_eq!(e4.errors[0].vsd.as_deref(), Some(&[1280.0 / 1664.0; 10][..]));
    let e7 = rep.estimates.iter().find(|e| e.im_id == 2 && e.obj_id == 2).expect("e7");
    assert_eq!(e7.errors[0].mssd_mm, f64::INFINITY);
    assert_eq!(e7.errors[0].vsd.as_deref(), Some(&[1.0; 10][..]));
    // Correct estimates per threshold: the exact one (image 1 gt 1) always; the 16 mm one for MSSD θ ≥ 0.2
    // (16 / 90.51 = 0.177), MSPD θ ≥ 20 px, VSD θ ≥ 0.45; the 40 mm one for MSSD θ ≥ 0.45 (0.442), MSPD θ ≥ 45.
    let mssd = [1, 1, 1, 2, 2, 2, 2, 2, 3, 3].map(|n| n as f64 / 5.0);
    let mspd = [1, 1, 1, 2, 2, 2, 2, 2, 3, 3].map(|n| n as f64 / 5.0);
    let vsd_row = [1, 1, 1, 1, 1, 1, 1, 1, 2, 2].map(|n| n as f64 / 5.0);
    assert_eq!(rep.recalls.mssd, mssd);
    assert_eq!(rep.recalls.mspd, mspd);
    assert_eq!(rep.recalls.vsd.as_ref().expect("vsd"), &vec![vsd_row; 10]);
    // AR_MSSD = AR_MSPD = (3·0.2 + 5·0.4 + 2·0.6) / 10 = 0.38; AR_VSD = (8·0.2 + 2·0.4) / 10 = 0.24; AR = 1/3.
    assert!((rep.ar.ar_mssd - 0.38).abs() < 1e-15 && (rep.ar.ar_mspd - 0.38).abs() < 1e-15);
    assert!((rep.ar.ar_vsd.expect("vsd") - 0.24).abs() < 1e-15);
    assert!((rep.ar.ar.expect("ar") - 1.0 / 3.0).abs() < 1e-15);
    // Per object: obj 1 has 3 targets (MSSD recall 1/3 below θ = 0.2, 2/3 from it), obj 2 has 2 (1/2 at θ ≥ 0.45).
    let o1 = &rep.per_object[0];
    assert_eq!((o1.obj_id, o1.targets), (1, 3));
    assert!((o1.ar.ar_mssd - (3.0 / 3.0 + 7.0 * 2.0 / 3.0) / 10.0).abs() < 1e-12);
    let o2 = &rep.per_object[1];
    assert_eq!((o2.obj_id, o2.targets), (2, 2));
    assert!((o2.ar.ar_mssd - 0.1).abs() < 1e-12);
    // The report file writes the gated MSSD as Infinity.
    assert!(rep.to_json().to_pretty().contains("\"mssd\": Infinity"));
    // The ground truth as results scores exactly 1.
    let gt_res = gt_as_results(&root);
    let rep = evaluate(Some((ctx(), renderer())), &root, &gt_res, &EvalConfig::default(), |_, _| {}).expect("eval");
    assert_eq!(rep.ar.ar, Some(1.0));
}

#[test]
fn mspd_is_normalised_by_the_toolkits_dataset_width() {
    use posemble::bop::toolkit_image_width_px as width;
    assert_eq!(width("lmo", None), Some(640));
    assert_eq!(width("YCBV", None), Some(640));
    assert_eq!(width("tless", Some("primesense")), Some(720));
    assert_eq!(width("tless", None), Some(720));
    assert_eq!(width("itodd", None), Some(1280));
    assert_eq!(width("hopev2", None), Some(1920));
    assert_eq!(width("handal", None), Some(1920));
    assert_eq!(width("tless", Some("canon")), None, "not in the spec's table: the image's width");
    assert_eq!(width("posemble-synth", None), None);
    // The hand-built 320-px dataset in a folder named "tless": MSPD is scaled by 640/720 instead of 640/320. The
    // 8 px estimate becomes 7.11 (correct from θ = 10), the 20 px one 17.8 (from θ = 20), the exact one always, and
    // image 2's obj-1 estimate, 100 mm = 50 px from the valid GT 0, 44.4 (from θ = 45; at 640/320 it never is).
    let (src, ests) = hand_dataset("bop_mspd_width_src");
    let root = common::tmp_dir("bop_mspd_width").join("tless");
    std::fs::rename(&src, &root).expect("rename");
    let cfg = EvalConfig { compute_vsd: false, ..Default::default() };
    let rep = evaluate(None, &root, &ests, &cfg, |_, _| {}).expect("eval");
    assert_eq!(rep.recalls.mspd, [1, 2, 2, 3, 3, 3, 3, 3, 4, 4].map(|n| n as f64 / 5.0));
    // The same folder under its own name keeps the image's width (the hand-built test's recalls).
    let back = common::tmp_dir("bop_mspd_width_back").join("posemble-hand");
    std::fs::rename(&root, &back).expect("rename");
    let rep = evaluate(None, &back, &ests, &cfg, |_, _| {}).expect("eval");
    assert_eq!(rep.recalls.mspd, [1, 1, 1, 2, 2, 2, 2, 2, 3, 3].map(|n| n as f64 / 5.0));
}

/// Every GT as an estimate with score = visib_fract (so the top inst_count are the valid GTs).
fn gt_as_results(root: &Path) -> Vec<PoseResult> {
    let ds = bio::BopDataset::open(root, "test").expect("dataset");
    let mut out = Vec::new();
    for &s in &ds.scene_ids {
        let scene = ds.scene(s).expect("scene");
        let (gt, info) = scene.gt_and_info().expect("gt");
        for (&im, list) in gt {
            for (g, i) in list.iter().zip(&info[&im]) {
                out.push(PoseResult {
                    scene_id: s,
                    im_id: im,
                    obj_id: g.obj_id,
                    score: i.visib_fract,
                    pose: g.pose,
                    time_s: -1.0,
                });
            }
        }
    }
    out
}

#[test]
fn bad_inputs_are_clear_errors_or_counted_skips() {
    let (root, ests) = hand_dataset("bop_bad_inputs");
    let cfg = EvalConfig { compute_vsd: false, ..Default::default() };
    // Malformed CSV rows name the line and the field.
    let csv = root.join("bad.csv");
    std::fs::write(&csv, "scene_id,im_id,obj_id,score,R,t,time\n1,1,1,0.5,1 0 0 0 1 0 0 0 1,0 0,1\n").expect("csv");
    let e = read_results_csv(&csv).unwrap_err().to_string();
    assert!(e.contains("line 2") && e.contains("\"t\""), "{e}");
    // A target object without a model: the models_info file is named.
    std::fs::write(root.join("t.json"), r#"[{"scene_id": 1, "im_id": 1, "obj_id": 7, "inst_count": 1}]"#).expect("t");
    let c = EvalConfig { targets_path: Some(root.join("t.json")), ..cfg.clone() };
    let e = evaluate(None, &root, &ests, &c, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("models_info.json") && e.contains("obj 7"), "{e}");
    // A missing models folder.
    let c = EvalConfig { models_dir: Some(root.join("nope")), ..cfg.clone() };
    assert!(evaluate(None, &root, &ests, &c, |_, _| {}).unwrap_err().to_string().contains("nope"));
    // Duplicate targets.
    std::fs::write(
        root.join("dup.json"),
        r#"[{"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 1}, {"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 2}]"#,
    )
    .expect("dup");
    let c = EvalConfig { targets_path: Some(root.join("dup.json")), ..cfg.clone() };
    assert!(evaluate(None, &root, &ests, &c, |_, _| {}).unwrap_err().to_string().contains("twice"));
    // Times that differ within an image.
    let mut bad_t = ests.clone();
    bad_t[1].time_s = 3.0;
    assert!(evaluate(None, &root, &bad_t, &cfg, |_, _| {}).unwrap_err().to_string().contains("time"));
    // VSD without a GPU is refused, not silently skipped.
    assert!(evaluate(None, &root, &ests, &EvalConfig::default(), |_, _| {}).is_err());
    // Without VSD the MSSD/MSPD numbers are the same as with it, AR_VSD and AR are None; skips are counted.
    let rep = evaluate(None, &root, &ests, &cfg, |_, _| {}).expect("eval");
    assert_eq!((rep.ar.ar, rep.ar.ar_vsd), (None, None));
    assert!((rep.ar.ar_mssd - 0.38).abs() < 1e-15);
    assert_eq!(rep.counts.skipped_not_target, 2);
    // The paper's in-domain split (visib_fract ≥ 0.1 and ≥ 1024 visible px): of the 5 valid GTs only image 1 gt 0
    // and gt 2 and image 2 gt 2 have 1024 px (info() gives 1024·visib_fract), so the exact estimate of image 1 gt 1
    // no longer counts: MSSD recall 0 below θ = 0.2, 1/3 up to 0.4 (the 16 mm shift), 2/3 from 0.45 (the 40 mm one).
    let c = EvalConfig { domain: posemble::bop::eval::DomainFilter::InDomain, ..cfg.clone() };
    let rep = evaluate(None, &root, &ests, &c, |_, _| {}).expect("eval");
    assert_eq!(rep.counts.valid_gts, 3);
    assert_eq!(rep.recalls.mssd, [0, 0, 0, 1, 1, 1, 1, 1, 2, 2].map(|n| n as f64 / 3.0));
}

// ------------------------------------------------------------------------------------------------ real and synthetic data

#[test]
fn toolkit_csvs_parse() {
    for (f, n_min) in [
        ("bop_toolkit/gt-pbrreal-rgb-mmodel_lmo-test_lmo.csv", 1000),
        ("bop_toolkit/gt-pbrreal-rgb-mmodel_tless-test_tless.csv", 1000),
        ("bop_toolkit/cnos-fastsammegapose_lmo-test_16ab01bd-f020-4194-9750-d42fc7f875d2.csv", 1000),
    ] {
        let r = read_results_csv(common::data(f)).expect(f);
        assert!(r.len() >= n_min, "{f}: {}", r.len());
    }
}

#[test]
fn lmo_gt_as_results_gives_ar_one_on_what_we_can_evaluate() {
    // The real LM-O image (scene 2, image 3) with only obj 5's model: targets restricted to obj 5, every other line of
    // the toolkit's GT-as-results CSV is skipped (counted). scene_gt_info.json is absent; obj 5 has one instance, so
    // the visibility ranking is not needed.
    let root = common::tmp_dir("bop_lmo_gt");
    let scene = root.join("test/000002");
    std::fs::create_dir_all(scene.join("depth")).expect("dirs");
    std::fs::create_dir_all(scene.join("rgb")).expect("dirs");
    for f in ["scene_camera.json", "scene_gt.json", "depth/000003.png", "rgb/000003.png"] {
        std::fs::copy(common::data(&format!("lmo/test/000002/{f}")), scene.join(f)).expect("copy");
    }
    std::fs::write(
        root.join("test_targets_bop19.json"),
        r#"[{"scene_id": 2, "im_id": 3, "obj_id": 5, "inst_count": 1}]"#,
    )
    .expect("targets");
    let results = read_results_csv(common::data("bop_toolkit/gt-pbrreal-rgb-mmodel_lmo-test_lmo.csv")).expect("csv");
    let cfg = EvalConfig { models_dir: Some(common::asset("models/lmo")), ..Default::default() };
    let rep = evaluate(Some((ctx(), renderer())), &root, &results, &cfg, |_, _| {}).expect("eval");
    assert_eq!(rep.counts.evaluated, 1);
    assert_eq!(rep.counts.skipped_not_target, results.len() - 1);
    assert_eq!(rep.ar.ar, Some(1.0), "{:?}", rep.ar);
    let e = &rep.estimates[0].errors[0];
    assert!(e.mssd_mm < 0.01 && e.mspd_px < 0.01, "{e:?}");
}

#[test]
fn runner_vsd_in_batches_equals_one_render_per_pose() {
    // The real LM-O image with one obj-5 target of inst_count 17 and 17 estimates: more than one batch group of
    // the runner (16), near poses (rendered), a far one (the sphere shortcut) and one behind the camera. Each
    // estimate's VSD must equal the old path's: one full render per pose, then vsd_from_distances.
    let root = common::tmp_dir("bop_vsd_batches");
    let scene = root.join("test/000002");
    std::fs::create_dir_all(scene.join("depth")).expect("dirs");
    for f in ["scene_camera.json", "scene_gt.json", "depth/000003.png"] {
        std::fs::copy(common::data(&format!("lmo/test/000002/{f}")), scene.join(f)).expect("copy");
    }
    std::fs::write(
        root.join("test_targets_bop19.json"),
        r#"[{"scene_id": 2, "im_id": 3, "obj_id": 5, "inst_count": 17}]"#,
    )
    .expect("targets");
    let s = bio::Scene::open(&scene, 2).expect("scene");
    let cam = *s.camera(3).expect("camera");
    let gt = s.gt.as_ref().expect("gt")[&3].iter().find(|g| g.obj_id == 5).expect("obj 5").pose;
    let mut rng = CounterRng::new(common::seed("bop_vsd_batches"), [0; 3]);
    let mut poses: Vec<Pose> = (0..15)
        .map(|_| {
            let w = Vector3::new(rng.next_normal(), rng.next_normal(), rng.next_normal()) * 0.05;
            let dt = Vector3::new(rng.next_normal(), rng.next_normal(), rng.next_normal()) * 15.0;
            Pose::new(matrix_from_rotvec(&w) * gt.r, gt.t_mm + dt)
        })
        .collect();
    poses.push(Pose::new(gt.r, gt.t_mm + Vector3::new(600.0, 0.0, 0.0)));
    poses.push(Pose::new(gt.r, Vector3::new(0.0, 0.0, -900.0)));
    let results: Vec<PoseResult> = poses
        .iter()
        .enumerate()
        .map(|(i, &pose)| PoseResult {
            scene_id: 2,
            im_id: 3,
            obj_id: 5,
            score: 1.0 - i as f64 / 100.0,
            pose,
            time_s: 1.0,
        })
        .collect();
    let cfg = EvalConfig { models_dir: Some(common::asset("models/lmo")), ..Default::default() };
    let rep = evaluate(Some((ctx(), renderer())), &root, &results, &cfg, |_, _| {}).expect("eval");
    assert_eq!(rep.counts.evaluated, 17);
    let mesh = posemble::io::models::load_mesh(common::asset("models/lmo/obj_000005.ply")).expect("model");
    let gm = posemble::render::GpuMesh::new(ctx(), &mesh, "obj 5").expect("upload");
    let depth = s.read_depth_mm(3).expect("depth");
    let dist = depth_to_distance_mm(&depth.depth_mm, depth.width_px, &cam.k);
    let d = 201.404;
    let dg = render_distance_mm(ctx(), renderer(), &gm, &gt, &cam.k, 640, 480).expect("gt render");
    let mut rendered = 0;
    for rec in &rep.estimates {
        let est = poses[rec.est_id];
        let want = if overlapping_sphere_projections(d / 2.0, &est.t_mm, &gt.t_mm) {
            rendered += 1;
            let de = render_distance_mm(ctx(), renderer(), &gm, &est, &cam.k, 640, 480).expect("render");
            vsd_from_distances(&dist, &de, &dg, d, &VsdParams::default()).expect("vsd")
        } else {
            vec![1.0; 10]
        };
        assert_eq!(rec.errors[0].vsd.as_deref(), Some(&want[..]), "estimate {}", rec.est_id);
    }
    assert!(rendered >= 15, "{rendered} estimates needed a render");
}

#[test]
fn synthetic_dataset_gt_gives_one_and_shifts_give_hand_recalls() {
    let seed = common::seed("bop_synth_eval");
    let root = common::tmp_dir("bop_synth_eval");
    let models = posemble::io::models::ModelSet::load(common::asset("models/tless_like")).expect("models");
    let mut cfg = posemble::synth::SynthConfig { scenes: 1, images_per_scene: 2, seed, ..Default::default() };
    cfg.scene.width = 160;
    cfg.scene.height = 120;
    cfg.scene.k = Intrinsics::new(143.1, 143.4, 81.2, 60.3).expect("K");
    cfg.scene.objects_per_image = (3, 4);
    posemble::synth::synthesize(ctx(), renderer(), &models, &cfg, &root, |_, _| {}).expect("synth");
    let gt = gt_as_results(&root);
    let rep = evaluate(Some((ctx(), renderer())), &root, &gt, &EvalConfig::default(), |_, _| {}).expect("eval");
    assert_eq!(rep.ar.ar, Some(1.0), "{:?}", rep.recalls);
    // Shift each estimate sideways (camera x) by a fraction f of its diameter, f cycling over 0.03, 0.12, 0.27,
    // 0.6 (each ≥ 0.02 from every θ): MSSD = f·d (a translation moves every vertex by it), so the MSSD recall at θ
    // is the share of valid GTs whose f < θ.
    let fr = [0.03, 0.12, 0.27, 0.6];
    let mut shifted = gt.clone();
    for (i, r) in shifted.iter_mut().enumerate() {
        let d = models.get(r.obj_id).expect("model").info.diameter_mm;
        r.pose.t_mm.x += fr[i % 4] * d;
    }
    let rep = evaluate(None, &root, &shifted, &EvalConfig { compute_vsd: false, ..Default::default() }, |_, _| {})
        .expect("eval");
    let mut groups: BTreeMap<(u32, u32, u32), Vec<usize>> = BTreeMap::new();
    for (i, r) in shifted.iter().enumerate() {
        groups.entry((r.scene_id, r.im_id, r.obj_id)).or_default().push(i);
    }
    let valid_fracs: Vec<f64> =
        rep.estimates.iter().map(|e| fr[groups[&(e.scene_id, e.im_id, e.obj_id)][e.est_id] % 4]).collect();
    assert_eq!(valid_fracs.len(), rep.counts.valid_gts);
    for (j, &th) in posemble::bop::MSSD_THRESHOLDS.iter().enumerate() {
        let expect = valid_fracs.iter().filter(|&&f| f < th).count() as f64 / valid_fracs.len() as f64;
        assert_eq!(rep.recalls.mssd[j], expect, "θ = {th}");
    }
    let _ = write_results_csv(root.join("shifted.csv"), &shifted);
}

// ------------------------------------------------------------------------------------------------ CLI

fn posemble(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn cli_bop_eval_pose_error_and_paper_table() {
    let (root, ests) = hand_dataset("bop_cli");
    let csv = root.join("hand_synthetic-test.csv");
    write_results_csv(&csv, &ests).expect("csv");
    let out = root.join("eval");
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_string();
    let (code, stdout, err) = posemble(&["bop-eval", "--dataset", &s(&root), "--results", &s(&csv), "--out", &s(&out)]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    assert!((v["AR"].as_f64().expect("AR") - 1.0 / 3.0).abs() < 1e-12, "{v}");
    assert_eq!(v["counts"]["skipped_not_target"], 2);
    let report = std::fs::read_to_string(out.join("bop_eval.json")).expect("report");
    assert!(report.contains("Infinity"));
    // Standard JSON once Infinity is quoted; the recalls are the hand-computed ones.
    let rv: serde_json::Value = serde_json::from_str(&report.replace("Infinity", "\"Infinity\"")).expect("json");
    assert_eq!(rv["recalls"]["mssd"][3].as_f64(), Some(0.4));
    // Members: the estimates and the GT; ensemble: the GT.
    let members = root.join("members");
    std::fs::create_dir_all(&members).expect("dir");
    std::fs::copy(&csv, members.join("m1.csv")).expect("copy");
    write_results_csv(members.join("m2.csv"), &gt_as_results(&root)).expect("csv");
    let (code, stdout, err) = posemble(&[
        "paper-table",
        "--dataset",
        &s(&root),
        "--members",
        &s(&members),
        "--ensemble",
        &s(&members.join("m2.csv")),
        "--out",
        &s(&root.join("table")),
        "--no-vsd",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("json");
    let b = &v["table"]["baseline"][1]; // AR_MSSD: members 0.38 and 1.0
    assert!((b["mean"].as_f64().expect("mean") - 0.69).abs() < 1e-12, "{v}");
    assert!((b["std"].as_f64().expect("std") - (0.62f64 * 0.62 / 2.0).sqrt()).abs() < 1e-12);
    let md = std::fs::read_to_string(root.join("table/paper_table.md")).expect("md");
    assert!(md.contains("| AR_MSSD | 0.380 | 1.000 | 0.690 ± 0.438 | 1.000 |"), "{md}");
    // Without --ensemble, the members' symmetry-aligned mean is computed, written and evaluated.
    let (code, stdout, err) = posemble(&[
        "paper-table",
        "--dataset",
        &s(&root),
        "--members",
        &s(&members),
        "--out",
        &s(&root.join("table2")),
        "--no-vsd",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(root.join("table2/ensemble_mean.csv").exists(), "{stdout}");
    let md = std::fs::read_to_string(root.join("table2/paper_table.md")).expect("md");
    assert!(!md.lines().find(|l| l.starts_with("| AR_MSSD")).expect("row").ends_with("| – |"), "{md}");
    // pose-error: the 16 mm case of the hand dataset.
    let cases = root.join("cases.json");
    std::fs::write(
        &cases,
        r#"[{"model": "models/obj_000001.ply", "models_info": "models/models_info.json", "obj_id": 1,
             "K": [500, 0, 160.5, 0, 500, 120.5, 0, 0, 1], "width": 320, "height": 240,
             "R_est": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_est": [16, 0, 1000],
             "R_gt": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_gt": [0, 0, 1000], "depth": null, "depth_scale": 1.0}]"#,
    )
    .expect("cases");
    let (code, _, err) = posemble(&["pose-error", "--cases", &s(&cases), "--out", &s(&root.join("e.json"))]);
    assert_eq!(code, 0, "{err}");
    let e: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("e.json")).expect("e")).expect("json");
    let c = &e["cases"][0];
    assert!(
        (c["mssd"].as_f64().expect("mssd") - 16.0).abs() < 1e-9
            && (c["mspd"].as_f64().expect("mspd") - 8.0).abs() < 1e-9
    );
    assert_eq!(c["vsd"][0].as_f64(), Some(0.4));
    // Errors name the file and field, exit 1.
    std::fs::write(&cases, r#"[{"model": "models/obj_000001.ply"}]"#).expect("cases");
    let (code, _, err) = posemble(&["pose-error", "--cases", &s(&cases), "--out", &s(&root.join("e.json"))]);
    assert_eq!(code, 1);
    assert!(err.contains("cases.json") && err.contains("models_info"), "{err}");
}
