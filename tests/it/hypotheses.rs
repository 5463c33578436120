//! Correspondences and hypotheses: the WGSL RNG against `CounterRng` bit for bit; grid pooling by hand; the fused
//! log-sum-exp, sampling, P3P + pruning and scoring kernels against their f64 CPU references on the same draws;
//! the refinement gradient against central differences; depth refinement by hand; the estimator on simulated
//! queries (σ = 0 recovers the pose; noise and wrong correspondences degrade it); edge cases never panic.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::{SVector, Vector3};
use posemble::correspondence::cpu::{logz_cpu, sample_cpu};
use posemble::correspondence::logz::logz_gpu;
use posemble::correspondence::sample::{rng_check_gpu, sample_gpu};
use posemble::correspondence::{downsample, BatchItem, CellTerms, GpuBatch, Grid, NetOutput, SelectMode, EMB_DIM};
use posemble::geometry::rotation::geodesic_angle_rad;
use posemble::hypotheses::cpu::{generate_cpu, score_cpu};
use posemble::hypotheses::estimator::refine_depth_rendered;
use posemble::hypotheses::generate::{generate_gpu, status};
use posemble::hypotheses::refine::gpu::GpuObjectives;
use posemble::hypotheses::refine::{
    refine_depth, refine_poses, Objective, RefineBackend, RefineImages, RefineProblem, RefineSurface,
};
use posemble::hypotheses::score::score_gpu;
use posemble::hypotheses::{
    estimate, estimate_with_depth, DepthCrop, DetectionInput, EstimatorConfig, MemberModel, ObjectModel,
};
use posemble::nets::simulated::{simulate_net_output, FourierKeys, SimulatedConfig};
use posemble::render::{GpuMesh, RenderItem, RenderOptions};
use posemble::rng::CounterRng;
use posemble::{Intrinsics, Pose};
use std::sync::OnceLock;

#[test]
fn wgsl_rng_reproduces_counter_rng_bit_for_bit() {
    let mut rng = CounterRng::new(common::seed("wgsl_rng"), [7, 3, 0x5a3b_0001]);
    // Across the u32 wrap of the counter, more than one workgroup.
    let first = u32::MAX - 1000;
    let (u, f) = rng_check_gpu(ctx(), rng.key(), first, 3000).expect("rng kernel");
    for i in 0..3000u32 {
        let c = first.wrapping_add(i);
        assert_eq!(u[i as usize], rng.u32_at(c), "draw {c}");
        assert_eq!(f[i as usize], ((rng.u32_at(c) >> 8) as f32) * (1.0 / 16_777_216.0), "f32 draw {c}");
    }
    // next_f32 of a fresh stream is draw 0's uniform.
    let (_, f0) = rng_check_gpu(ctx(), rng.key(), 0, 1).expect("rng kernel");
    assert_eq!(f0[0], rng.next_f32());
}

#[test]
fn grid_pooling_matches_a_hand_computed_case() {
    // 6×6 crop, scale 3 → 2×2 cells. Logit at pixel p = p (0..35); queries channel c = p + c.
    let logits: Vec<f32> = (0..36).map(|p| (p as f32 - 18.0) * 0.5).collect();
    let queries: Vec<f32> = (0..36).flat_map(|p| (0..12).map(move |c| (p + c) as f32)).collect();
    let k = Intrinsics::new(300.0, 300.0, 2.5, 2.5).expect("K");
    let g = downsample(&NetOutput { res_px: 6, queries: &queries, mask_logits: &logits }, &k, 3).expect("grid");
    assert_eq!(g.side, 2);
    // K_s: fx/3 = 100, cx_s = (2.5 + 0.5)/3 − 0.5 = 0.5.
    assert_eq!((g.k_s.fx, g.k_s.cx), (100.0, 0.5));
    // Cell (0,0) covers pixels {0,1,2,6,7,8,12,13,14}: mean p = 7, mean logit (7 − 18)/2 = −5.5.
    let c0 = &g.cells[0];
    assert!((c0.q[0] - 7.0).abs() < 1e-6 && (c0.q[11] - 18.0).abs() < 1e-6);
    assert!((c0.p_mask as f64 - 1.0 / (1.0 + 5.5f64.exp())).abs() < 1e-7);
    // L⁺ after the 3×3 cell max: the max over all 36 pixels of log σ(ℓ) = log σ(8.5) (pixel 35).
    let ls = |x: f64| -(-x).exp().ln_1p();
    assert!((c0.l_plus as f64 - ls(8.5)).abs() < 1e-6);
    // L⁻: max of log σ(−ℓ) over all = log σ(9) (pixel 0).
    assert!((c0.l_minus as f64 - ls(9.0)).abs() < 1e-6);
    // Wrong shapes are errors.
    assert!(downsample(&NetOutput { res_px: 7, queries: &queries, mask_logits: &logits }, &k, 3).is_err());
}

fn random_grid(rng: &mut CounterRng, side: usize, k_s: Intrinsics) -> Grid {
    let cells = (0..side * side)
        .map(|_| {
            let mut c = CellTerms::default();
            for q in c.q.iter_mut() {
                *q = rng.next_normal() as f32;
            }
            c.p_mask = rng.next_f32();
            c.l_plus = -(rng.next_f32() * 3.0);
            c.l_minus = -(rng.next_f32() * 3.0);
            c
        })
        .collect();
    Grid { side, k_s, cells }
}

#[test]
fn fused_logsumexp_matches_the_f64_reference() {
    let mut rng = CounterRng::new(common::seed("logz_gpu"), [0; 3]);
    let k_s = Intrinsics::new(100.0, 100.0, 10.0, 10.0).expect("K");
    let grid = random_grid(&mut rng, 25, k_s); // 625 cells: two workgroups of 512, partly filled vec4 lanes
    let m = 1000; // not a multiple of the 64-key tile
    let keys: Vec<f32> = (0..m * EMB_DIM).map(|_| (rng.next_normal() * 0.8) as f32).collect();
    let pts: Vec<[f32; 3]> = (0..m).map(|_| [rng.next_f32(), rng.next_f32(), rng.next_f32()]).collect();
    let item = BatchItem {
        grid: &grid,
        keys: &keys,
        points_mm: &pts,
        normals: &pts,
        diameter_mm: 1.0,
        n_hyp: 0,
        rng_key: [0; 4],
        mode: SelectMode::FourthPoint,
        alpha: 1.5,
        dist_2d_min: 0.1,
    };
    let batch = GpuBatch::new(ctx(), &[item, item]).expect("batch");
    logz_gpu(ctx(), &batch).expect("logz");
    let gpu = batch.logz.read(ctx()).expect("read");
    let cpu = logz_cpu(&item);
    for (c, ref_v) in cpu.iter().enumerate() {
        for it in 0..2 {
            let g = gpu[it * 625 + c];
            // f32 dot products of magnitude ~10 and 1000-term sums: 1e-4 absolute.
            assert!((g[0] as f64 - ref_v[0]).abs() < 1e-4, "cell {c}: {} vs {}", g[0], ref_v[0]);
            assert!((g[1] as f64 - ref_v[1]).abs() < 1e-4, "cell {c}: {} vs {}", g[1], ref_v[1]);
        }
    }
    // Identity check of the reference: log Z ≥ max_j s_j and ≤ max + ln m.
    let s_max = (0..m)
        .map(|j| posemble::correspondence::cpu::dot(&grid.cells[0].q, &keys[j * 12..j * 12 + 12]))
        .fold(f64::MIN, f64::max);
    assert!(cpu[0][0] >= s_max && cpu[0][0] <= s_max + (m as f64).ln());
}

/// A shared scene: LM-O obj 5 rendered alone into a 224² crop, surface samples, simulated keys and queries.
struct Scene {
    gpu_mesh: GpuMesh,
    k_crop: Intrinsics,
    truth: Pose,
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    fk: FourierKeys,
    keys: Vec<f32>,
    diameter_mm: f64,
    xyz: Vec<[f32; 3]>,
    mask: Vec<bool>,
}

fn scene() -> &'static Scene {
    static S: OnceLock<Scene> = OnceLock::new();
    S.get_or_init(|| {
        let mesh = posemble::io::models::load_mesh(common::asset("models/lmo/obj_000005.ply")).expect("model");
        let gpu_mesh = GpuMesh::new(ctx(), &mesh, "obj 5").expect("upload");
        // A 224 crop of a 572-px-focal camera around an object at 700 mm: K_crop = M·K with scale ≈ 0.67.
        let k_crop = Intrinsics::new(380.0, 380.0, 111.5, 112.5).expect("K");
        let r = posemble::geometry::rotation::matrix_from_euler_xyz([2.2, -0.4, 0.9]);
        let truth = Pose::new(r, Vector3::new(8.0, -5.0, 700.0));
        let (points, normals) = mesh.sample_surface(4000, 11).expect("samples");
        let sphere = mesh.bounding_sphere().expect("sphere");
        let fk = FourierKeys::new(5, sphere.center_mm, sphere.radius_mm, 2.5, 0.8).expect("keys");
        let keys = fk.keys(&points);
        let item = RenderItem { mesh: &gpu_mesh, pose: truth, instance_id: 1, albedo: [0.5; 3] };
        let out = renderer().render(ctx(), &[item], &k_crop, 224, 224, &RenderOptions::default()).expect("render");
        let mask = out.visible_mask(1);
        Scene { diameter_mm: 201.404, gpu_mesh, k_crop, truth, points, normals, fk, keys, xyz: out.xyz_mm, mask }
    })
}

fn sim(cfg: &SimulatedConfig, member: u32) -> (Vec<f32>, Vec<f32>) {
    let s = scene();
    simulate_net_output(&s.xyz, &s.mask, &s.fk, &s.points, cfg, member, 0).expect("simulate")
}

#[test]
fn sampling_generation_and_scoring_match_the_cpu_on_the_same_draws() {
    let s = scene();
    let (q, l) = sim(&SimulatedConfig { sigma: 0.3, seed: common::seed("hyp_gpu_cpu"), ..Default::default() }, 0);
    let grid = downsample(&NetOutput { res_px: 224, queries: &q, mask_logits: &l }, &s.k_crop, 3).expect("grid");
    let mk = |mode, n_hyp, member: u32| BatchItem {
        grid: &grid,
        keys: &s.keys,
        points_mm: &s.points,
        normals: &s.normals,
        diameter_mm: s.diameter_mm,
        n_hyp,
        rng_key: CounterRng::new(common::seed("hyp_gpu_cpu_rng"), [member, 0, 1]).key(),
        mode,
        alpha: 1.5,
        dist_2d_min: 0.1,
    };
    let items = [mk(SelectMode::FourthPoint, 200, 0), mk(SelectMode::RandomBranch, 72, 1)];
    let batch = GpuBatch::new(ctx(), &items).expect("batch");
    logz_gpu(ctx(), &batch).expect("logz");
    sample_gpu(ctx(), &batch).expect("sample");
    generate_gpu(ctx(), &batch).expect("generate");
    score_gpu(ctx(), &batch).expect("score");
    let draws = batch.draws.read(ctx()).expect("draws");
    let hyps = batch.hyps.read(ctx()).expect("hyps");
    let scores = batch.scores.read(ctx()).expect("scores");
    let logz = logz_cpu(&items[0]);
    let (mut same_draw, mut n_draw, mut compared, mut same_status, mut kept) = (0, 0, 0, 0, 0);
    for (ii, item) in items.iter().enumerate() {
        let r = batch.hyp_range(ii);
        let cpu_draws = sample_cpu(item, &logz);
        let gd = &draws[r.start * 4..r.end * 4];
        for (a, b) in gd.iter().zip(&cpu_draws) {
            n_draw += 1;
            same_draw += (a == b) as usize;
        }
        // Generation from the GPU's own draws: same status, same pose; scores of the GPU pose agree.
        let cpu_h = generate_cpu(item, gd);
        for (h, (g, c)) in hyps[r.clone()].iter().zip(&cpu_h).enumerate() {
            assert!(g.status <= 5, "hypothesis {h} unwritten");
            compared += 1;
            if g.status != c.status {
                continue;
            }
            same_status += 1;
            if g.status != status::KEPT {
                assert_eq!(scores[r.start + h][0], f32::NEG_INFINITY);
                continue;
            }
            kept += 1;
            let gp = posemble::hypotheses::p3p::GpuSolution { rt: g.rt }.pose();
            assert!(geodesic_angle_rad(&gp.r, &c.pose.r) < 2e-3, "hyp {h} rotation");
            assert!((gp.t_mm - c.pose.t_mm).norm() < 2e-3 * c.pose.t_mm.norm(), "hyp {h} translation");
            let sc = score_cpu(item, &logz, &gp);
            let gs = scores[r.start + h];
            // Scores are means of f32 terms; a cell whose winning sample changes under f32 projection moves the
            // coord mean by ≤ 1/|V|·(term range), hence 2e-3.
            assert!((gs[0] as f64 - sc.score).abs() < 2e-3, "hyp {h}: gpu {} cpu {}", gs[0], sc.score);
            assert!((gs[3] as i64 - sc.n_visible as i64).abs() <= 3, "hyp {h} |V|: {} vs {}", gs[3], sc.n_visible);
        }
    }
    eprintln!("draws equal {same_draw}/{n_draw}, statuses equal {same_status}/{compared}, kept {kept}");
    assert!(same_draw as f64 >= 0.99 * n_draw as f64);
    assert!(same_status as f64 >= 0.98 * compared as f64);
    assert!(kept > 10, "too few kept hypotheses to compare: {kept}");
    // Same seed → same draws.
    let batch2 = GpuBatch::new(ctx(), &items).expect("batch");
    logz_gpu(ctx(), &batch2).expect("logz");
    sample_gpu(ctx(), &batch2).expect("sample");
    assert_eq!(batch2.draws.read(ctx()).expect("draws"), draws);
}

fn run_estimator(cfg_sim: &SimulatedConfig, members: u32, cfg: &EstimatorConfig) -> posemble::hypotheses::Estimates {
    let s = scene();
    let outs: Vec<(Vec<f32>, Vec<f32>)> = (0..members).map(|m| sim(cfg_sim, m)).collect();
    let object =
        ObjectModel { points_mm: &s.points, normals: &s.normals, diameter_mm: s.diameter_mm, mesh: &s.gpu_mesh };
    let mm: Vec<MemberModel> = (0..members).map(|_| MemberModel { keys: &s.keys, key_fn: &s.fk }).collect();
    let det = DetectionInput {
        detection_id: 0,
        k_crop: s.k_crop,
        outputs: outs.iter().map(|(q, l)| NetOutput { res_px: 224, queries: q, mask_logits: l }).collect(),
    };
    estimate(ctx(), renderer(), &object, &mm, &[det], cfg).expect("estimate")
}

fn errors(p: &Pose) -> (f64, f64) {
    let t = &scene().truth;
    (geodesic_angle_rad(&p.r, &t.r).to_degrees(), (p.t_mm - t.t_mm).norm())
}

#[test]
fn estimator_recovers_the_true_pose_at_sigma_zero_and_degrades_with_noise() {
    let cfg = EstimatorConfig {
        n_hyp: 300,
        refine_logz_samples: 1024,
        seed: common::seed("estimator_sigma"),
        ..Default::default()
    };
    let clean = run_estimator(&SimulatedConfig::default(), 1, &cfg);
    let e = &clean.items[0][0];
    let pose = e.pose.expect("a pose at σ = 0");
    let (rot, tr) = errors(&pose);
    eprintln!("σ=0: {rot:.3}° {tr:.2} mm, score {:.4}, counts {:?}", e.score, e.counts);
    // Tolerance at σ = 0 before refinement, 300 hypotheses: 6° and 30 mm (15 % of the 201 mm diameter) — the
    // 2D points are cell centres 3 px apart, so P3P poses are coarse, mostly in depth.
    assert!(rot < 6.0 && tr < 30.0, "{rot}° {tr} mm");
    let refined = e.refined.unwrap_or_else(|| panic!("refined: {:?}", e.refine_note));
    let (rr, rt) = errors(&refined);
    eprintln!("σ=0 refined: {rr:.3}° {rt:.2} mm; {:?}", e.refine_report);
    // Refinement against exact queries: within 1° and 5 mm.
    assert!(rr < 1.0 && rt < 5.0, "refined {rr}° {rt} mm");
    assert_eq!(e.counts.sampled, 300);
    assert_eq!(e.counts.solved, e.counts.pruned + e.counts.scored);
    // Noise and wrong correspondences lower the best score.
    let noisy = run_estimator(
        &SimulatedConfig { sigma: 2.0, outlier_fraction: 0.3, seed: 1, ..Default::default() },
        1,
        &EstimatorConfig { refine: false, ..cfg },
    );
    let n = &noisy.items[0][0];
    eprintln!("σ=2, 30 % wrong: score {:.4}, pose {:?}", n.score, n.pose.map(|p| errors(&p)));
    assert!(n.score < e.score, "noisy score {} vs clean {}", n.score, e.score);
}

#[test]
fn empty_mask_all_zero_queries_and_bad_input_give_clear_results() {
    let s = scene();
    let object =
        ObjectModel { points_mm: &s.points, normals: &s.normals, diameter_mm: s.diameter_mm, mesh: &s.gpu_mesh };
    let mm = [MemberModel { keys: &s.keys, key_fn: &s.fk }];
    let cfg = EstimatorConfig { n_hyp: 64, refine: true, refine_logz_samples: 256, seed: 3, ..Default::default() };
    // Empty mask: logits so negative that σ is exactly 0 → no cell can be drawn.
    let q = vec![0.5f32; 224 * 224 * 12];
    let l = vec![-1000.0f32; 224 * 224];
    let det = |q: &'static [f32], l: &'static [f32]| DetectionInput {
        detection_id: 1,
        k_crop: s.k_crop,
        outputs: vec![NetOutput { res_px: 224, queries: q, mask_logits: l }],
    };
    let q: &'static [f32] = Box::leak(q.into_boxed_slice());
    let l: &'static [f32] = Box::leak(l.into_boxed_slice());
    let r = estimate(ctx(), renderer(), &object, &mm, &[det(q, l)], &cfg).expect("estimate");
    let e = &r.items[0][0];
    assert!(e.pose.is_none() && e.score == f64::NEG_INFINITY);
    assert_eq!(e.reason, Some(posemble::hypotheses::estimator::NoPose::NoCellWeight));
    assert!(e.reason.as_ref().is_some_and(|r| r.to_string().contains("empty mask")), "{:?}", e.reason);
    assert!(e.refined.is_none());
    // All-zero queries with a full mask: a uniform correspondence distribution; any result, no panic, finite counts.
    let zq: &'static [f32] = Box::leak(vec![0.0f32; 224 * 224 * 12].into_boxed_slice());
    let fl: &'static [f32] = Box::leak(vec![3.0f32; 224 * 224].into_boxed_slice());
    let r = estimate(ctx(), renderer(), &object, &mm, &[det(zq, fl)], &cfg).expect("estimate");
    let e = &r.items[0][0];
    assert_eq!(e.counts.sampled, 64);
    assert!(e.pose.is_some() || e.reason.is_some());
    // Wrong shapes are errors naming the detection.
    let short: &'static [f32] = Box::leak(vec![0.0f32; 10].into_boxed_slice());
    let err = estimate(ctx(), renderer(), &object, &mm, &[det(short, fl)], &cfg).expect_err("bad shape");
    assert!(err.to_string().contains("detection 0"), "{err}");
}

#[test]
fn border_and_partly_behind_camera_scenes_never_panic() {
    let s = scene();
    let object =
        ObjectModel { points_mm: &s.points, normals: &s.normals, diameter_mm: s.diameter_mm, mesh: &s.gpu_mesh };
    let mm = [MemberModel { keys: &s.keys, key_fn: &s.fk }];
    let cfg = EstimatorConfig { n_hyp: 64, refine: true, refine_logz_samples: 256, seed: 4, ..Default::default() };
    // Object at the crop border, and an object so close that part of it is behind the camera (centre at 60 mm,
    // radius ≈ 100 mm).
    for (name, t) in [("border", Vector3::new(180.0, 0.0, 700.0)), ("behind", Vector3::new(0.0, 0.0, 60.0))] {
        let pose = Pose::new(s.truth.r, t);
        let item = RenderItem { mesh: &s.gpu_mesh, pose, instance_id: 1, albedo: [0.5; 3] };
        let out = renderer().render(ctx(), &[item], &s.k_crop, 224, 224, &RenderOptions::default()).expect(name);
        let mask = out.visible_mask(1);
        let (q, l) =
            simulate_net_output(&out.xyz_mm, &mask, &s.fk, &s.points, &SimulatedConfig::default(), 0, 0).expect("sim");
        let det = DetectionInput {
            detection_id: 2,
            k_crop: s.k_crop,
            outputs: vec![NetOutput { res_px: 224, queries: &q, mask_logits: &l }],
        };
        let r = estimate(ctx(), renderer(), &object, &mm, &[det], &cfg).expect(name);
        let e = &r.items[0][0];
        eprintln!(
            "{name}: pose {:?} score {} reason {:?} refine {:?}",
            e.pose.map(|p| p.t_mm),
            e.score,
            e.reason,
            e.refine_note
        );
        assert!(e.pose.is_some() || (e.reason.is_some() && e.score == f64::NEG_INFINITY));
        if let Some(p) = e.pose {
            assert!(p.r.iter().chain(p.t_mm.iter()).all(|v| v.is_finite()));
            assert!(e.score.is_finite());
        }
    }
}

#[test]
fn refinement_gradient_matches_central_differences() {
    let mut rng = CounterRng::new(common::seed("refine_grad"), [0; 3]);
    let res = 32;
    // Smooth images: queries and logZ from low-frequency sinusoids.
    let queries: Vec<f32> = (0..res * res)
        .flat_map(|p| {
            let (x, y) = ((p % res) as f32 / res as f32, (p / res) as f32 / res as f32);
            (0..12).map(move |c| ((c as f32 + 1.0) * x * 3.0 + y * 2.0).sin())
        })
        .collect();
    let logz: Vec<f32> = (0..res * res).map(|p| ((p % res) as f32 * 0.1).cos() + (p / res) as f32 * 0.05).collect();
    let pts: Vec<Vector3<f64>> = (0..50)
        .map(|_| Vector3::new(rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5) * 40.0)
        .collect();
    let keys: Vec<f32> = (0..50 * 12).map(|_| rng.next_normal() as f32).collect();
    let surface = RefineSurface { points_mm: pts, keys };
    let k = Intrinsics::new(60.0, 60.0, 15.5, 15.5).expect("K");
    let r0 = posemble::geometry::rotation::matrix_from_euler_xyz([0.3, -0.2, 0.1]);
    let obj =
        Objective { images: RefineImages { res_px: res, queries: &queries, logz: &logz }, surface: &surface, k, r0 };
    let theta = SVector::<f64, 6>::new(0.01, -0.02, 0.015, 1.0, -2.0, 300.0);
    let (_, g) = obj.eval(&theta);
    for i in 0..6 {
        let h = if i < 3 { 1e-6 } else { 1e-4 };
        let mut tp = theta;
        tp[i] += h;
        let mut tm = theta;
        tm[i] -= h;
        let fd = (obj.eval(&tp).0 - obj.eval(&tm).0) / (2.0 * h);
        // Bilinear sampling is piecewise smooth; steps far below a pixel stay on one piece for almost all points.
        assert!((fd - g[i]).abs() <= 1e-4 * g[i].abs().max(1e-3), "θ{i}: analytic {} vs central {}", g[i], fd);
    }
}

#[test]
fn depth_refinement_shifts_along_the_centroid_ray() {
    // Hand case: sensor = rendered + 12 mm everywhere in a 3×3 block centred on pixel (5, 4) of a 10×10 crop.
    let res = 10;
    let k = Intrinsics::new(100.0, 100.0, 4.5, 4.5).expect("K");
    let mut sensor = vec![0.0f32; 100];
    let mut rendered = vec![0.0f32; 100];
    let valid = vec![1.0f32; 100];
    let mut w = vec![0.0f32; 100];
    for y in 3..6 {
        for x in 4..7 {
            rendered[y * res + x] = 500.0;
            sensor[y * res + x] = 512.0;
            w[y * res + x] = 1.0;
        }
    }
    let pose = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(1.0, 2.0, 500.0));
    let p = refine_depth(&pose, &k, res, &sensor, &valid, &rendered, &w).expect("ok").expect("refined");
    // Centroid (5, 4): a = ((5 − 4.5)/100, (4 − 4.5)/100, 1); t' = t + 12·a.
    let want = Vector3::new(1.0 + 12.0 * 0.005, 2.0 - 12.0 * 0.005, 512.0);
    assert!((p.t_mm - want).norm() < 1e-9, "{:?}", p.t_mm);
    // No weight anywhere → kept, reported as None.
    assert!(refine_depth(&pose, &k, res, &sensor, &valid, &rendered, &vec![0.0; 100]).expect("ok").is_none());
    assert!(refine_depth(&pose, &k, res, &sensor[..5], &valid, &rendered, &w).is_err());
}

/// Random images (values, not smooth), points and θ for one refinement item; `near` puts the object so close that
/// part of it is behind the camera.
struct RandomRefineItem {
    res: usize,
    queries: Vec<f32>,
    logz: Vec<f32>,
    surface: RefineSurface,
    k: Intrinsics,
    r0: nalgebra::Matrix3<f64>,
}

fn random_refine_item(rng: &mut CounterRng, res: usize, n_pts: usize) -> RandomRefineItem {
    let queries: Vec<f32> = (0..res * res * 12).map(|_| (rng.next_normal() * 2.0) as f32).collect();
    let logz: Vec<f32> = (0..res * res).map(|_| (10.0 + rng.next_normal() * 3.0) as f32).collect();
    let pts = (0..n_pts)
        .map(|_| Vector3::new(rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5) * 160.0)
        .collect();
    let keys = (0..n_pts * 12).map(|_| (rng.next_normal() * 2.5) as f32).collect();
    let f = res as f64 * 1.7;
    let k = Intrinsics::new(f, f * 1.02, (res as f64 - 1.0) / 2.0 + 0.7, (res as f64 - 1.0) / 2.0 - 0.4).expect("K");
    let e = [rng.next_f64() * 6.0, rng.next_f64() * 3.0, rng.next_f64() * 6.0];
    let r0 = posemble::geometry::rotation::matrix_from_euler_xyz(e);
    RandomRefineItem { res, queries, logz, surface: RefineSurface { points_mm: pts, keys }, k, r0 }
}

#[test]
fn refinement_objective_on_the_gpu_matches_the_f64_reference() {
    let mut rng = CounterRng::new(common::seed("refine_gpu_objective"), [0; 3]);
    // Three items: two chunks of 2 048 points, one partial chunk, five chunks with a small image.
    let items: Vec<RandomRefineItem> =
        [(40, 3000), (24, 700), (17, 9000)].iter().map(|&(r, n)| random_refine_item(&mut rng, r, n)).collect();
    let objs: Vec<Objective> = items
        .iter()
        .map(|it| Objective {
            images: RefineImages { res_px: it.res, queries: &it.queries, logz: &it.logz },
            surface: &it.surface,
            k: it.k,
            r0: it.r0,
        })
        .collect();
    let gpu = GpuObjectives::new(ctx(), &objs.iter().collect::<Vec<_>>()).expect("upload");
    // 15 evaluations, items interleaved; the last item's θ with t_z = 60 mm puts part of it behind the camera, and
    // some θ project most points outside the image (border clamping).
    let reqs: Vec<(usize, SVector<f64, 6>)> = (0..15)
        .map(|e| {
            let item = e % 3;
            let w = Vector3::new(rng.next_normal(), rng.next_normal(), rng.next_normal()) * 0.3;
            let tz = if item == 2 && e > 10 { 60.0 } else { 300.0 + rng.next_f64() * 400.0 };
            let txy = rng.next_normal() * if e % 5 == 4 { 300.0 } else { 20.0 };
            (item, SVector::<f64, 6>::new(w.x, w.y, w.z, txy, -txy * 0.5, tz))
        })
        .collect();
    // The kernel's outputs are made NaN before each dispatch; an unwritten value is an error in its slot.
    let got = gpu.eval(ctx(), &reqs).expect("gpu eval");
    let (mut worst_e, mut worst_g) = (0.0f64, 0.0f64);
    for (e, ((item, th), r)) in reqs.iter().zip(&got).enumerate() {
        let (ge, gg) = r.as_ref().unwrap_or_else(|err| panic!("evaluation {e}: {err}"));
        let (ce, cg) = objs[*item].eval(th);
        let de = (ge - ce).abs() / ce.abs().max(1.0);
        let dg = (gg - cg).amax() / cg.amax().max(1e-6);
        worst_e = worst_e.max(de);
        worst_g = worst_g.max(dg);
        // f32 per-pixel dot products (|q·k − log Z| ~ 30) and sums of ≤ 9 000 terms: 1e-5 relative on E; the
        // gradient also picks up the rare point that f32 projection moves across a pixel edge (a jump of the
        // bilinear slope divided by N): 2e-3 of ‖∇E‖∞.
        assert!(de < 1e-5, "evaluation {e} (item {item}): E gpu {ge} vs cpu {ce}");
        assert!(dg < 2e-3, "evaluation {e} (item {item}): ∇E gpu {gg:?} vs cpu {cg:?}");
    }
    eprintln!("refine objective gpu vs f64: max rel. |ΔE| {worst_e:.2e}, max |Δ∇E|∞/‖∇E‖∞ {worst_g:.2e}");
    // Bad requests are errors, not panics.
    assert!(gpu.eval(ctx(), &[(3, SVector::zeros())]).is_err());
    assert!(gpu.eval(ctx(), &[(0, SVector::repeat(f64::NAN))]).is_err());
}

#[test]
fn refinement_backends_gpu_and_cpu_reach_the_same_pose() {
    let s = scene();
    let (q, l) = sim(&SimulatedConfig { sigma: 0.1, seed: common::seed("refine_backends"), ..Default::default() }, 0);
    let net = NetOutput { res_px: 224, queries: &q, mask_logits: &l };
    let object =
        ObjectModel { points_mm: &s.points, normals: &s.normals, diameter_mm: s.diameter_mm, mesh: &s.gpu_mesh };
    let cfg = EstimatorConfig { refine_logz_samples: 1024, ..Default::default() };
    let logz = posemble::hypotheses::estimator::logz_image(ctx(), &net, &s.keys, &object, &cfg, 0, 0).expect("logZ");
    // Two starts off the truth: 3° and (6, −4, 15) mm; 2° and (−5, 3, −20) mm.
    let starts =
        [([0.03, -0.02, 0.04], Vector3::new(6.0, -4.0, 15.0)), ([-0.02, 0.03, 0.01], Vector3::new(-5.0, 3.0, -20.0))];
    let surfaces: Vec<(Pose, RefineSurface)> = starts
        .iter()
        .map(|(w, dt)| {
            let r = posemble::geometry::rotation::matrix_from_rotvec(&Vector3::new(w[0], w[1], w[2])) * s.truth.r;
            let pose = Pose::new(r, s.truth.t_mm + dt);
            let item = RenderItem { mesh: &s.gpu_mesh, pose, instance_id: 1, albedo: [0.5; 3] };
            let out =
                renderer().render(ctx(), &[item], &s.k_crop, 224, 224, &RenderOptions::default()).expect("render");
            let vis: Vec<[f32; 3]> =
                out.xyz_mm.iter().zip(&out.instance).filter(|(_, &i)| i == 1).map(|(x, _)| *x).collect();
            let keys = s.fk.keys(&vis);
            let pts = vis.iter().map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
            (pose, RefineSurface { points_mm: pts, keys })
        })
        .collect();
    let problems: Vec<RefineProblem> = surfaces
        .iter()
        .map(|(pose, surface)| RefineProblem {
            images: RefineImages { res_px: 224, queries: &q, logz: &logz },
            surface,
            k: s.k_crop,
            pose: *pose,
        })
        .collect();
    let mut res = Vec::new();
    for backend in [RefineBackend::Cpu, RefineBackend::Gpu] {
        let t = std::time::Instant::now();
        let r = refine_poses(ctx(), &problems, backend).expect("refine");
        let dt = t.elapsed().as_secs_f64();
        let poses: Vec<(Pose, _)> = r.into_iter().map(|x| x.expect("refined")).collect();
        for (i, (p, rep)) in poses.iter().enumerate() {
            let (rr, rt) = errors(p);
            eprintln!(
                "{backend:?} item {i} ({} points): {rr:.3}° {rt:.2} mm; {rep:?}",
                problems[i].surface.points_mm.len()
            );
            // σ = 0.1 queries: within 1° and 5 mm of the truth from 2–3° and 15–20 mm.
            assert!(rr < 1.0 && rt < 5.0, "{backend:?} item {i}: {rr}° {rt} mm");
        }
        eprintln!("{backend:?}: {:.3} s for {} items ({:.3} s per item)", dt, poses.len(), dt / poses.len() as f64);
        res.push(poses);
    }
    for (i, ((c, _), (g, _))) in res[0].iter().zip(&res[1]).enumerate() {
        // Same minimiser, f32 vs f64 objective: the optima agree to a fraction of a degree and a millimetre.
        let dr = geodesic_angle_rad(&c.r, &g.r).to_degrees();
        let dt = (c.t_mm - g.t_mm).norm();
        eprintln!("item {i}: cpu vs gpu refined poses differ by {dr:.4}° {dt:.3} mm");
        assert!(dr < 0.3 && dt < 2.0, "item {i}: {dr}° {dt} mm");
    }
}

/// Translation error along the line of sight of the true translation, mm (signed).
fn along_ray_error_mm(p: &Pose) -> f64 {
    let t = &scene().truth.t_mm;
    (p.t_mm - t).dot(&(t / t.norm()))
}

#[test]
fn depth_refinement_removes_a_depth_offset_on_a_simulated_scene() {
    let s = scene();
    // Sensor depth: the truth's rendered depth, valid wherever the object is.
    let item = RenderItem { mesh: &s.gpu_mesh, pose: s.truth, instance_id: 1, albedo: [0.5; 3] };
    let out = renderer().render(ctx(), &[item], &s.k_crop, 224, 224, &RenderOptions::default()).expect("render");
    let sensor: Vec<f32> = out.depth_mm.clone();
    let valid: Vec<f32> = sensor.iter().map(|&z| if z > 0.0 { 1.0 } else { 0.0 }).collect();
    let depth = DepthCrop { sensor_mm: &sensor, valid: &valid };
    let (q, l) = sim(&SimulatedConfig { sigma: 0.2, seed: common::seed("depth_refine_sim"), ..Default::default() }, 0);
    let net = NetOutput { res_px: 224, queries: &q, mask_logits: &l };
    // The true pose pushed 40 mm farther along its ray, with a 1° rotation error.
    let dir = s.truth.t_mm / s.truth.t_mm.norm();
    let r = posemble::geometry::rotation::matrix_from_rotvec(&Vector3::new(0.0, 0.0175, 0.0)) * s.truth.r;
    let start = Pose::new(r, s.truth.t_mm + dir * 40.0);
    let p = refine_depth_rendered(ctx(), renderer(), &s.gpu_mesh, &net, &s.k_crop, &start, &depth)
        .expect("depth refinement")
        .expect("pixels with weight");
    let (before, after) = (along_ray_error_mm(&start), along_ray_error_mm(&p));
    eprintln!(
        "depth refinement: along-ray error {before:.2} → {after:.2} mm, total {:.2} → {:.2} mm",
        errors(&start).1,
        errors(&p).1
    );
    // One median shift removes a 40 mm offset to within 3 mm (the 1° tilt and the silhouette shrink of the farther
    // render move the median by a few mm at most).
    assert!(after.abs() < 3.0, "{before} → {after}");
    assert!(geodesic_angle_rad(&p.r, &start.r) == 0.0);
    // Through the estimator: hypotheses (refinement off) then depth refinement; the along-ray error does not grow
    // and ends within 5 mm. A detection without depth gets a note.
    let cfg = EstimatorConfig {
        n_hyp: 300,
        refine: false,
        depth_refine: true,
        seed: common::seed("depth_refine_estimator"),
        ..Default::default()
    };
    let object =
        ObjectModel { points_mm: &s.points, normals: &s.normals, diameter_mm: s.diameter_mm, mesh: &s.gpu_mesh };
    let mm = [MemberModel { keys: &s.keys, key_fn: &s.fk }];
    let det = |id| DetectionInput { detection_id: id, k_crop: s.k_crop, outputs: vec![net] };
    let r = estimate_with_depth(ctx(), renderer(), &object, &mm, &[det(0), det(1)], &[Some(depth), None], &cfg)
        .expect("estimate");
    let e = &r.items[0][0];
    let (hyp, dr) = (e.pose.expect("pose"), e.depth_refined.unwrap_or_else(|| panic!("{:?}", e.depth_note)));
    let (before, after) = (along_ray_error_mm(&hyp), along_ray_error_mm(&dr));
    eprintln!("estimator: hypothesis along-ray error {before:.2} mm → depth-refined {after:.2} mm");
    assert!(after.abs() <= before.abs().max(1.0) && after.abs() < 5.0, "{before} → {after}");
    assert!(r.items[1][0].depth_refined.is_none() && r.items[1][0].depth_note.is_some());
    // Wrong depth-crop count is an error.
    assert!(estimate_with_depth(ctx(), renderer(), &object, &mm, &[det(0)], &[None, None], &cfg).is_err());
}

#[test]
fn estimator_accuracy_degrades_from_sigma_zero_to_heavy_noise_and_wrong_correspondences() {
    // The harness behind benches/estimator_accuracy.rs at two points, 3 detections each.
    let mesh = posemble::io::models::load_mesh(common::asset("models/lmo/obj_000005.ply")).expect("model");
    let scene =
        posemble::hypotheses::accuracy::SyntheticScene::new(ctx(), renderer(), &mesh, 3, 2000, common::seed("acc"))
            .expect("scene");
    let cfg =
        EstimatorConfig { n_hyp: 200, refine_logz_samples: 1024, seed: common::seed("acc_est"), ..Default::default() };
    let run = |s, w| posemble::hypotheses::accuracy::accuracy_row(ctx(), renderer(), &scene, s, w, &cfg).expect("row");
    let (clean, bad) = (run(0.0, 0.0), run(8.0, 0.75));
    eprintln!("{}", posemble::hypotheses::accuracy::format_table(&[clean.clone(), bad.clone()]));
    // σ = 0: every refined pose within ADD < 0.1 d; σ = 8 with 75 % wrong: at most one of three.
    assert_eq!(clean.success_add, 1.0, "{clean:?}");
    assert!(bad.success_add <= 1.0 / 3.0 + 1e-9 && bad.rot_deg > clean.rot_deg, "{bad:?}");
}
