//! P3P: Lambda Twist in f64 (CPU) and f32 (GPU) on 100 000 random well-conditioned problems (true pose among the
//! solutions, CPU–GPU agreement), a hand-made problem, agreement with a second formulation (the solutions satisfy
//! the original distance equations and reproject), degenerate triplets and points behind the camera (0
//! solutions, never NaN), and an ignored diagnostic that dumps and classifies the GPU misses.

use crate::common;
use crate::gpu_shared::ctx;
use nalgebra::{Matrix3, Vector3};
use posemble::hypotheses::p3p::{best_error, p3p, random_problem, solve_gpu, solve_gpu_raw, GpuProblem};
use posemble::rng::CounterRng;
use posemble::Pose;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Runs `n` CPU problems; returns (share with the truth among the solutions, median rotation error).
pub fn cpu_accuracy(seed: u64, n: usize) -> (f64, f64, usize) {
    let mut rng = CounterRng::new(seed, [1, 0, 0]);
    let mut out = Vec::new();
    let (mut hit, mut errs, mut total_sols) = (0usize, Vec::with_capacity(n), 0usize);
    for _ in 0..n {
        let p = random_problem(&mut rng, 100.0);
        let k = p3p(&p.bearings, &p.points, &mut out);
        assert_eq!(k, out.len());
        assert!(k <= 4);
        total_sols += k;
        for s in &out {
            assert!(s.r.iter().chain(s.t_mm.iter()).all(|v| v.is_finite()));
        }
        let (rot, tr) = best_error(&out, &p.truth);
        if rot < 1e-6 && tr < 1e-6 {
            hit += 1;
        }
        errs.push(rot);
    }
    (hit as f64 / n as f64, median(errs), total_sols)
}

#[test]
fn cpu_true_pose_among_solutions_100k() {
    // 100 000 problems, about a second in the (optimised) test profile.
    let (share, med, sols) = cpu_accuracy(common::seed("p3p_cpu_random_100k"), 100_000);
    eprintln!("cpu f64 100k: truth among solutions {share:.6}, median rotation error {med:.3e} rad, {sols} solutions");
    assert!(share >= 0.9999, "share {share}");
    assert!(med < 1e-10, "median rotation error {med}");
}

/// "True pose among the solutions" for the f32 GPU path: some solution within 1e-3 rad of the true rotation and
/// 1e-3 relative translation error. f32 carries ~7 digits, and on the worst-conditioned ~0.01 % of random triplets
/// the exact f64 solver, fed the same f32-rounded input, already misses this tolerance: that is the floor.
const GPU_ROT_TOL_RAD: f64 = 1e-3;
const GPU_REL_T_TOL: f64 = 1e-3;

#[test]
fn gpu_true_pose_among_solutions_and_agrees_with_cpu() {
    // All 100 000 problems: well under a second on lavapipe.
    let n = 100_000;
    let mut rng = CounterRng::new(common::seed("p3p_gpu_random_100k"), [2, 0, 0]);
    let probs: Vec<_> = (0..n).map(|_| random_problem(&mut rng, 100.0)).collect();
    let gpu_in: Vec<GpuProblem> = probs.iter().map(|p| GpuProblem::new(&p.bearings, &p.points)).collect();
    let sols = solve_gpu(ctx(), &gpu_in).expect("gpu p3p");
    assert_eq!(sols.len(), n);
    let (mut hit, mut errs, mut cpu, mut same_count, mut matched, mut gpu_total) =
        (0usize, Vec::new(), Vec::new(), 0usize, 0usize, 0usize);
    for (p, s) in probs.iter().zip(&sols) {
        for pose in s {
            assert!(pose.r.iter().chain(pose.t_mm.iter()).all(|v| v.is_finite()));
        }
        let (rot, tr) = best_error(s, &p.truth);
        if rot < GPU_ROT_TOL_RAD && tr < GPU_REL_T_TOL {
            hit += 1;
            errs.push(rot);
        }
        // Agreement with the f64 reference (same algorithm): same count, and each GPU solution near a CPU one.
        p3p(&p.bearings, &p.points, &mut cpu);
        same_count += (cpu.len() == s.len()) as usize;
        gpu_total += s.len();
        matched += s.iter().filter(|g| best_error(&cpu, g).0 < GPU_ROT_TOL_RAD).count();
    }
    let share = hit as f64 / n as f64;
    errs.sort_by(|a, b| a.total_cmp(b));
    let (med, p95, max) = (errs[errs.len() / 2], errs[errs.len() * 95 / 100], errs[errs.len() - 1]);
    // The floor: the exact f64 solver on the f32-rounded input the GPU saw.
    let r32 = |v: &Vector3<f64>| v.map(|c| c as f32 as f64);
    let floor_hits = probs
        .iter()
        .filter(|p| {
            p3p(&p.bearings.map(|v| r32(&v)), &p.points.map(|v| r32(&v)), &mut cpu);
            let (rot, tr) = best_error(&cpu, &p.truth);
            rot < GPU_ROT_TOL_RAD && tr < GPU_REL_T_TOL
        })
        .count();
    eprintln!(
        "gpu f32 100k: truth among solutions {share:.6} (f64 on the same f32 input: {:.6}); rotation error median \
         {med:.3e}, p95 {p95:.3e}, max {max:.3e} rad; same count as cpu {same_count}/{n}, gpu solutions near a cpu one \
         {matched}/{gpu_total}",
        floor_hits as f64 / n as f64
    );
    assert!(share >= 0.9999, "share {share}");
    assert!(med <= 1e-5, "median rotation error {med}");
    assert!(same_count as f64 >= 0.998 * n as f64, "count agreement {same_count}/{n}");
    assert!(matched as f64 >= 0.999 * gpu_total as f64, "solution agreement {matched}/{gpu_total}");
}

/// The compensated arithmetic the f32 polish stands on (src/hypotheses/lambda_twist.wgsl: two-sum, Dekker's two-product,
/// double-f32 add and multiply), run on the device on fresh random inputs spanning 12 decades and checked against
/// f64: two-sum and two-product must be exact (hi + lo equals the exact result, which f64 holds), the double-f32
/// add and multiply within 2⁻⁴⁴ relative. Slots are poisoned with NaN first. Without the `p3p_opaque` guards
/// lavapipe's compiler breaks these identities (measured: fma unfused, two-sum wrong half the time).
#[test]
fn compensated_arithmetic_is_exact_on_the_device() {
    const KERNEL: &str = r#"// requires: hypotheses/lambda_twist.wgsl
struct Problem { bearings: array<vec4<f32>, 3>, points: array<vec4<f32>, 3>, }
struct Solution { rt: array<vec4<f32>, 3>, }
struct Params { n: u32, groups_x: u32, opaque_zero: u32, _pad1: u32, }
@group(0) @binding(0) var<storage, read> problems: array<Problem>;
@group(0) @binding(1) var<storage, read_write> solutions: array<Solution>;
@group(0) @binding(2) var<storage, read_write> counts: array<u32>;
@group(0) @binding(3) var<uniform> params: Params;
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    p3p_opaque_bits = params.opaque_zero;
    let i = (wg.y * params.groups_x + wg.x) * 64u + lid;
    if i >= params.n { return; }
    let a = problems[i].bearings[0].xyz;
    let b = problems[i].bearings[1].xyz;
    let alo = problems[i].bearings[2].xyz;
    let s = p3p_two_sum(a, b);
    let p = p3p_two_prod(a, b);
    let sum = p3p_df_add(P3pDf3(a, alo), P3pDf3(b, vec3<f32>(0.0)));
    let prod = p3p_df_mul(P3pDf3(a, alo), P3pDf3(b, vec3<f32>(0.0)));
    var o: Solution;
    o.rt[0] = vec4<f32>(s.hi, 0.0);
    o.rt[1] = vec4<f32>(s.lo, 0.0);
    o.rt[2] = vec4<f32>(p.hi, 0.0);
    solutions[i * 4u] = o;
    o.rt[0] = vec4<f32>(p.lo, 0.0);
    o.rt[1] = vec4<f32>(sum.hi, 0.0);
    o.rt[2] = vec4<f32>(sum.lo, 0.0);
    solutions[i * 4u + 1u] = o;
    o.rt[0] = vec4<f32>(prod.hi, 0.0);
    o.rt[1] = vec4<f32>(prod.lo, 0.0);
    solutions[i * 4u + 2u] = o;
    counts[i] = 3u;
}
"#;
    let mut rng = CounterRng::new(common::seed("p3p_compensated_arithmetic"), [4, 0, 0]);
    let n = 4096;
    let val = |rng: &mut CounterRng| {
        let m = rng.next_f64() * 2.0 - 1.0;
        (m * 10f64.powf(rng.next_f64() * 12.0 - 6.0)) as f32
    };
    let probs: Vec<GpuProblem> = (0..n)
        .map(|_| {
            let a = [val(&mut rng), val(&mut rng), val(&mut rng)];
            // A low part below half an ulp of the high part, as a double-f32 value has.
            let lo = a.map(|x| x * (rng.next_f64() as f32 - 0.5) * f32::EPSILON);
            let b = [val(&mut rng), val(&mut rng), val(&mut rng)];
            GpuProblem {
                bearings: [[a[0], a[1], a[2], 0.0], [b[0], b[1], b[2], 0.0], [lo[0], lo[1], lo[2], 0.0]],
                points: [[0.0; 4]; 3],
            }
        })
        .collect();
    let (raw, counts) =
        posemble::hypotheses::p3p::solve_gpu_raw_with(ctx(), "p3p compensated arithmetic test", KERNEL, &probs)
            .expect("gpu");
    let mut worst = [0.0f64; 2];
    for i in 0..n {
        assert_eq!(counts[i], 3, "problem {i} not written");
        let (s0, s1, s2) = (raw[i * 4].rt, raw[i * 4 + 1].rt, raw[i * 4 + 2].rt);
        for c in 0..3 {
            let (a, b, alo) =
                (probs[i].bearings[0][c] as f64, probs[i].bearings[1][c] as f64, probs[i].bearings[2][c] as f64);
            // f64 holds a + b and a·b of two f32 exactly.
            assert_eq!(s0[0][c] as f64 + s0[1][c] as f64, a + b, "two-sum {i}.{c}: {a} + {b}");
            assert_eq!(s0[2][c] as f64 + s1[0][c] as f64, a * b, "two-product {i}.{c}: {a} · {b}");
            let (sum, prod) = (s1[1][c] as f64 + s1[2][c] as f64, s2[0][c] as f64 + s2[1][c] as f64);
            let (sum_ref, prod_ref) = (a + alo + b, (a + alo) * b);
            worst[0] = worst[0].max((sum - sum_ref).abs() / (a.abs() + b.abs()));
            worst[1] = worst[1].max((prod - prod_ref).abs() / prod_ref.abs().max(f64::MIN_POSITIVE));
        }
    }
    eprintln!("double-f32 on the device: add rel. error ≤ {:.2e}, mul ≤ {:.2e}", worst[0], worst[1]);
    assert!(worst[0] <= 2f64.powi(-44) && worst[1] <= 2f64.powi(-44), "double-f32 error {worst:?}");
}

#[test]
fn hand_made_problem_has_the_known_pose() {
    // Hand-made: R = rotation of 90° about z, t = (10, −20, 500) mm; X = unit-ish points in mm.
    let r = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let t = Vector3::new(10.0, -20.0, 500.0);
    let pts = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(50.0, 0.0, 0.0), Vector3::new(0.0, 40.0, 30.0)];
    let bearings = pts.map(|x| (r * x + t).normalize());
    let mut out = vec![Pose::identity(); 7]; // must be cleared
    let k = p3p(&bearings, &pts, &mut out);
    assert!((1..=4).contains(&k));
    let (rot, tr) = best_error(&out, &Pose::new(r, t));
    assert!(rot < 1e-9 && tr < 1e-9, "{rot} {tr}");
    // Every solution is a rotation and reprojects the three points exactly (a second check of the algebra).
    for s in &out {
        assert!((s.r.transpose() * s.r - Matrix3::identity()).amax() < 1e-9);
        assert!((s.r.determinant() - 1.0).abs() < 1e-9);
        for (x, y) in pts.iter().zip(&bearings) {
            let c = s.r * x + s.t_mm;
            assert!(c.z > 0.0);
            assert!((c.normalize() - y).norm() < 1e-9);
        }
    }
    let gpu = solve_gpu(ctx(), &[GpuProblem::new(&bearings, &pts)]).expect("gpu");
    let (rot, tr) = best_error(&gpu[0], &Pose::new(r, t));
    assert!(rot < 1e-4 && tr < 1e-4, "gpu {rot} {tr}");
}

#[test]
fn degenerate_triplets_give_no_solution_and_never_nan() {
    let y = |x: f64, yy: f64| Vector3::new(x, yy, 1.0).normalize();
    let good_b = [y(0.0, 0.0), y(0.1, 0.0), y(0.0, 0.1)];
    type Case = (&'static str, [Vector3<f64>; 3], [Vector3<f64>; 3]);
    let cases: Vec<Case> = vec![
        ("collinear points", good_b, [Vector3::zeros(), Vector3::new(1.0, 1.0, 1.0), Vector3::new(2.0, 2.0, 2.0)]),
        ("coincident points", good_b, [Vector3::zeros(), Vector3::zeros(), Vector3::new(0.0, 1.0, 0.0)]),
        (
            "coincident bearings",
            [y(0.0, 0.0), y(0.0, 0.0), y(0.1, 0.0)],
            [Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0)],
        ),
        (
            "zero bearing",
            [Vector3::zeros(), y(0.1, 0.0), y(0.0, 0.1)],
            [Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0)],
        ),
        ("nan point", good_b, [Vector3::new(f64::NAN, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0), Vector3::zeros()]),
        ("all zero", [Vector3::zeros(); 3], [Vector3::zeros(); 3]),
        (
            "nan bearing",
            [Vector3::new(f64::NAN, 0.0, 1.0), y(0.1, 0.0), y(0.0, 0.1)],
            [Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0)],
        ),
        (
            "infinite point",
            good_b,
            [Vector3::zeros(), Vector3::new(f64::INFINITY, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0)],
        ),
    ];
    let mut out = Vec::new();
    let mut gpu_in = Vec::new();
    for (name, b, x) in &cases {
        assert_eq!(p3p(b, x, &mut out), 0, "{name}");
        assert!(out.is_empty());
        gpu_in.push(GpuProblem::new(b, x));
    }
    // Fewer than three correspondences.
    assert_eq!(p3p(&good_b[..2], &cases[0].2, &mut out), 0);
    let (raw, counts) = solve_gpu_raw(ctx(), &gpu_in).expect("gpu");
    for (i, (name, _, _)) in cases.iter().enumerate() {
        assert_eq!(counts[i], 0, "gpu {name}");
        assert!(raw[i * 4].rt[0][0].is_nan(), "unwritten slots stay poisoned");
    }
}

#[test]
fn solutions_never_put_a_point_behind_the_camera() {
    // Bearings reversed (the generating points are behind the camera). Three points cannot tell: the mirrored
    // triangle is congruent by a proper rotation, so poses along the reversed rays exist; every solution returned
    // must be a rotation with all three points in front along the given bearings (λ > 0), on both paths.
    let mut rng = CounterRng::new(common::seed("p3p_behind"), [5, 0, 0]);
    let mut out = Vec::new();
    let (mut gpu_in, mut bs) = (Vec::new(), Vec::new());
    let check = |s: &Pose, b: &[Vector3<f64>; 3], x: &[Vector3<f64>; 3], tol: f64| {
        assert!((s.r.transpose() * s.r - Matrix3::identity()).amax() < tol);
        assert!(s.r.determinant() > 0.0);
        for (xi, yi) in x.iter().zip(b) {
            let c = s.r * xi + s.t_mm;
            assert!(c.dot(yi) > 0.0 && (c.normalize() - yi).norm() < tol, "point behind or off its ray");
        }
    };
    for _ in 0..500 {
        let p = random_problem(&mut rng, 100.0);
        let b = p.bearings.map(|v| -v);
        p3p(&b, &p.points, &mut out);
        out.iter().for_each(|s| check(s, &b, &p.points, 1e-6));
        gpu_in.push(GpuProblem::new(&b, &p.points));
        bs.push((b, p.points));
    }
    for (s, (b, x)) in solve_gpu(ctx(), &gpu_in).expect("gpu").iter().zip(&bs) {
        s.iter().for_each(|s| check(s, b, x, 1e-2));
    }
}

#[test]
fn points_behind_and_near_degenerate_never_nan() {
    // Bearings pointing backwards (points behind the camera in the generator) and nearly collinear points: any
    // solution returned must be finite and have positive depths.
    let mut rng = CounterRng::new(common::seed("p3p_near_degenerate"), [3, 0, 0]);
    let mut out = Vec::new();
    let mut gpu_in = Vec::new();
    for i in 0..2000 {
        let mut p = random_problem(&mut rng, 10.0);
        if i % 2 == 0 {
            p.bearings[1] = -p.bearings[1];
        } else {
            let e = 1e-9 * (i as f64);
            p.points[2] = p.points[0] + (p.points[1] - p.points[0]) * 0.5 + Vector3::new(e, -e, e);
        }
        p3p(&p.bearings, &p.points, &mut out);
        for s in &out {
            assert!(s.r.iter().chain(s.t_mm.iter()).all(|v| v.is_finite()));
            for x in &p.points {
                assert!((s.r * x + s.t_mm).z.is_finite());
            }
        }
        gpu_in.push(GpuProblem::new(&p.bearings, &p.points));
    }
    for s in solve_gpu(ctx(), &gpu_in).expect("gpu").iter().flatten() {
        assert!(s.r.iter().chain(s.t_mm.iter()).all(|v| v.is_finite()));
    }
}

#[test]
fn cli_p3p_gpu_and_cpu_agree_and_bad_input_names_the_field() {
    let dir = common::tmp_dir("cli_p3p");
    let mut rng = CounterRng::new(common::seed("cli_p3p"), [4, 0, 0]);
    let probs: Vec<_> = (0..100).map(|_| random_problem(&mut rng, 50.0)).collect();
    let v3 = |v: &Vector3<f64>| serde_json::json!([v.x, v.y, v.z]);
    let doc = serde_json::json!({"problems": probs.iter().map(|p| serde_json::json!({
        "bearings": p.bearings.iter().map(v3).collect::<Vec<_>>(),
        "points": p.points.iter().map(v3).collect::<Vec<_>>()})).collect::<Vec<_>>()});
    let input = dir.join("P.json");
    std::fs::write(&input, doc.to_string()).expect("write");
    for cpu in [false, true] {
        let out = dir.join(if cpu { "S_cpu.json" } else { "S_gpu.json" });
        let mut args = vec!["p3p", "--input", input.to_str().expect("utf8"), "--out", out.to_str().expect("utf8")];
        if cpu {
            args.push("--cpu");
        }
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_posemble")).args(&args).output().expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
        let sols = s["solutions"].as_array().expect("solutions");
        assert_eq!(sols.len(), 100);
        let mut hit = 0;
        for (p, list) in probs.iter().zip(sols) {
            let poses: Vec<Pose> = list
                .as_array()
                .expect("list")
                .iter()
                .map(|x| {
                    let r: Vec<f64> = serde_json::from_value(x["R"].clone()).expect("R");
                    let t: Vec<f64> = serde_json::from_value(x["t"].clone()).expect("t");
                    Pose::new(Matrix3::from_row_slice(&r), Vector3::new(t[0], t[1], t[2]))
                })
                .collect();
            let (rot, _) = best_error(&poses, &p.truth);
            hit += (rot < 1e-3) as usize;
        }
        assert!(hit >= 98, "{hit}/100 with cpu={cpu}");
    }
    std::fs::write(&input, r#"{"problems": [{"bearings": [[0,0,1],[0,1]], "points": []}]}"#).expect("write");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_posemble"))
        .args(["p3p", "--input", input.to_str().expect("utf8"), "--out", dir.join("x.json").to_str().expect("utf8")])
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("problems[0].bearings") && err.contains("P.json"), "{err}");
}

/// f64 conditioning figures of a triplet: (smallest angle between bearings rad, smallest triangle angle rad).
fn conditioning(b: &[Vector3<f64>; 3], x: &[Vector3<f64>; 3]) -> (f64, f64) {
    let ang = |u: Vector3<f64>, v: Vector3<f64>| u.angle(&v);
    let ray = ang(b[0], b[1]).min(ang(b[0], b[2])).min(ang(b[1], b[2]));
    let tri = ang(x[1] - x[0], x[2] - x[0]).min(ang(x[0] - x[1], x[2] - x[1])).min(ang(x[0] - x[2], x[1] - x[2]));
    (ray, tri)
}

/// f64 Lambda Twist internals of a triplet, for the diagnostic: every real root γ of det(D1 + γ D2) with the
/// eigenvalue ratio −σ2/σ1 of D1 + γ D2 (σ1 the largest in magnitude; > 0 means a real pair of lines).
fn cubic_roots_and_ratios(b: &[Vector3<f64>; 3], x: &[Vector3<f64>; 3]) -> Vec<(f64, f64)> {
    let (a12, a13, a23) = ((x[0] - x[1]).norm_squared(), (x[0] - x[2]).norm_squared(), (x[1] - x[2]).norm_squared());
    let (b12, b13, b23) = (b[0].dot(&b[1]), b[0].dot(&b[2]), b[1].dot(&b[2]));
    let d1 = Matrix3::new(a23, -a23 * b12, 0.0, -a23 * b12, a23 - a12, a12 * b23, 0.0, a12 * b23, -a12);
    let d2 = Matrix3::new(a23, 0.0, -a23 * b13, 0.0, -a13, a13 * b23, -a23 * b13, a13 * b23, a23 - a13);
    let det = |g: f64| (d1 + d2 * g).determinant();
    // Coefficients by interpolation at four points, roots from the companion matrix.
    let v: Vec<f64> = (0..4).map(|i| det(i as f64 - 1.5)).collect();
    let m = nalgebra::Matrix4::from_fn(|i, j| (i as f64 - 1.5).powi(j as i32));
    let c = m.lu().solve(&nalgebra::Vector4::from_vec(v)).expect("vandermonde");
    let comp = Matrix3::new(0.0, 0.0, -c[0] / c[3], 1.0, 0.0, -c[1] / c[3], 0.0, 1.0, -c[2] / c[3]);
    comp.complex_eigenvalues()
        .iter()
        .filter(|z| z.im.abs() < 1e-9 * (1.0 + z.re.abs()))
        .map(|z| {
            let e = (d1 + d2 * z.re).symmetric_eigenvalues();
            let mut e: Vec<f64> = e.iter().copied().collect();
            e.sort_by(|p, q| q.abs().total_cmp(&p.abs()));
            (z.re, -e[1] / e[0])
        })
        .collect()
}

/// Diagnostic: runs the GPU solver (or a modified one from `P3P_WGSL_DIR`, holding p3p.wgsl and p3p_solve.wgsl,
/// read at run time so shader experiments need no rebuild) on `P3P_DIAG_N` problems (default 100 000) of the GPU
/// test's generator and prints every miss with its classification: `none` (0 solutions), `lost` (solutions, none
/// within 0.1 rad: a root was lost before refinement), `coarse` (nearest within 0.1 rad but above the 1e-3
/// tolerance: accuracy, not a lost root), with the f64 CPU count and the triplet's conditioning.
#[test]
#[ignore = "diagnostic; run with --ignored --nocapture"]
fn gpu_failure_dump() {
    let n: usize = std::env::var("P3P_DIAG_N").ok().and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let mut rng = CounterRng::new(common::seed("p3p_gpu_random_100k"), [2, 0, 0]);
    let probs: Vec<_> = (0..n).map(|_| random_problem(&mut rng, 100.0)).collect();
    let gpu_in: Vec<GpuProblem> = probs.iter().map(|p| GpuProblem::new(&p.bearings, &p.points)).collect();
    let (raw, counts) = match std::env::var("P3P_WGSL_DIR") {
        Ok(dir) => {
            let rd = |f: &str| std::fs::read_to_string(format!("{dir}/{f}")).expect("read wgsl");
            // The modified p3p.wgsl inlined: the kernel's `// requires:` line would pull in the embedded one.
            let src = format!("{}\n{}", rd("p3p.wgsl"), rd("p3p_solve.wgsl").replace("// requires:", "// inlined:"));
            let name: &'static str = Box::leak(format!("p3p diag {dir}").into_boxed_str());
            posemble::hypotheses::p3p::solve_gpu_raw_with(ctx(), name, &src, &gpu_in).expect("gpu")
        }
        Err(_) => solve_gpu_raw(ctx(), &gpu_in).expect("gpu"),
    };
    let (mut classes, mut errs, mut cpu_out, mut rounding_limited) = ([0usize; 3], Vec::new(), Vec::new(), 0usize);
    for (i, p) in probs.iter().enumerate() {
        let k = counts[i] as usize;
        let sols: Vec<Pose> =
            (0..k).map(|s| posemble::hypotheses::p3p::GpuSolution { rt: raw[i * 4 + s].rt }.pose()).collect();
        let (rot, tr) = best_error(&sols, &p.truth);
        if rot < 1e-3 && tr < 1e-3 {
            errs.push(rot);
            continue;
        }
        let class = if k == 0 {
            0
        } else if rot > 0.1 {
            1
        } else {
            2
        };
        classes[class] += 1;
        let kc = p3p(&p.bearings, &p.points, &mut cpu_out);
        let (ray, tri) = conditioning(&p.bearings, &p.points);
        // Rotation distance from the truth to the nearest other f64 solution: small means two solutions nearly
        // coincide (a near-double root, ill-conditioned whatever the solver).
        let sep = cpu_out
            .iter()
            .map(|s| posemble::geometry::rotation::geodesic_angle_rad(&s.r, &p.truth.r))
            .filter(|&a| a > 1e-6)
            .fold(f64::INFINITY, f64::min);
        // The f64 solver on the f32-rounded input the GPU saw: its error is what rounding alone costs.
        let r32 = |v: &Vector3<f64>| v.map(|c| c as f32 as f64);
        p3p(&p.bearings.map(|v| r32(&v)), &p.points.map(|v| r32(&v)), &mut cpu_out);
        let (rot32, _) = best_error(&cpu_out, &p.truth);
        p3p(&p.bearings, &p.points, &mut cpu_out);
        // Within 30× of what rounding the input to f32 costs the exact solver: limited by conditioning.
        rounding_limited += (class == 2 && rot <= 30.0 * rot32) as usize;
        let roots: Vec<String> =
            cubic_roots_and_ratios(&p.bearings, &p.points).iter().map(|(g, r)| format!("{g:.5}:{r:.2e}")).collect();
        // A modified solver may leave a note in the first unused slot.
        let note = if k < 4 { format!(" slot{k} {:?}", raw[i * 4 + k].rt[0]) } else { String::new() };
        eprintln!(
            "miss {i}: {} gpu {k} sols (rot {rot:.2e}, tr {tr:.2e}), cpu {kc} (on f32 input: rot {rot32:.2e}); min ray angle {ray:.3e} rad, min \
             triangle angle {tri:.3e} rad; nearest other solution {sep:.2e} rad; f64 roots:ratios {roots:?};{note} b={:?} x={:?}",
            ["none", "lost", "coarse"][class],
            p.bearings,
            p.points
        );
    }
    errs.sort_by(|a, b| a.total_cmp(b));
    let q = |f: f64| errs.get(((errs.len() as f64 * f) as usize).min(errs.len().saturating_sub(1))).copied();
    eprintln!(
        "{n} problems: found {} ({:.6}); none {}, lost {}, coarse {} ({rounding_limited} within 30x of the f64 \
         error on f32-rounded input); rotation error median {:?}, p95 {:?}, max {:?}",
        errs.len(),
        errs.len() as f64 / n as f64,
        classes[0],
        classes[1],
        classes[2],
        q(0.5),
        q(0.95),
        errs.last()
    );
}
