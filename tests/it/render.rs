//! Renderer against independent values: an analytic cube (depth, coordinates, mask, shading), and the f64
//! CPU ray-caster on a rotated cube, two occluding cubes and a real BOP model (LM-O obj 5 at its GT pose).

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::{Matrix3, Vector3};
use posemble::render::{cpu::raycast, GpuMesh, RenderItem, RenderOptions, RenderOutput};
use posemble::rng::CounterRng;
use posemble::{Intrinsics, Mesh, Pose};

/// An axis-aligned cube of side `s` mm centred at the origin, outward CCW faces.
pub fn cube(s: f32) -> Mesh {
    let h = s / 2.0;
    let mut positions_mm = Vec::new();
    for i in 0..8 {
        positions_mm.push([
            if i & 1 == 0 { -h } else { h },
            if i & 2 == 0 { -h } else { h },
            if i & 4 == 0 { -h } else { h },
        ]);
    }
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    Mesh { positions_mm, triangles, ..Default::default() }
}

fn k_small() -> Intrinsics {
    Intrinsics::new(500.0, 510.0, 31.7, 23.3).expect("K")
}

fn render_gpu(items: &[(&GpuMesh, Pose, u32)], k: &Intrinsics, w: u32, h: u32, opts: &RenderOptions) -> RenderOutput {
    let items: Vec<RenderItem> = items
        .iter()
        .map(|(m, p, id)| RenderItem { mesh: m, pose: *p, instance_id: *id, albedo: [0.5, 0.5, 0.5] })
        .collect();
    renderer().render(ctx(), &items, k, w, h, opts).expect("render")
}

/// Pixels where exactly one of the two is foreground, and the worst depth/xyz gap where both are.
struct Agreement {
    mask_mismatch: usize,
    foreground: usize,
    depth_over_tol: usize,
    max_depth_err: f32,
    max_xyz_err: f32,
    id_mismatch: usize,
}

fn compare(a: &RenderOutput, b: &RenderOutput, tol_mm: f32) -> Agreement {
    let mut g = Agreement {
        mask_mismatch: 0,
        foreground: 0,
        depth_over_tol: 0,
        max_depth_err: 0.0,
        max_xyz_err: 0.0,
        id_mismatch: 0,
    };
    for i in 0..a.depth_mm.len() {
        let (fa, fb) = (a.instance[i] != 0, b.instance[i] != 0);
        g.foreground += fb as usize;
        if fa != fb {
            g.mask_mismatch += 1;
            continue;
        }
        if !fa {
            continue;
        }
        if a.instance[i] != b.instance[i] {
            g.id_mismatch += 1;
            continue;
        }
        let d = (a.depth_mm[i] - b.depth_mm[i]).abs();
        if d > tol_mm {
            g.depth_over_tol += 1;
            continue;
        }
        g.max_depth_err = g.max_depth_err.max(d);
        let x = (0..3).map(|c| (a.xyz_mm[i][c] - b.xyz_mm[i][c]).abs()).fold(0.0, f32::max);
        g.max_xyz_err = g.max_xyz_err.max(x);
    }
    g
}

#[test]
fn cube_front_face_matches_the_analytic_render() {
    let k = k_small();
    let mesh = cube(40.0);
    let gm = GpuMesh::new(ctx(), &mesh, "cube").expect("upload");
    let pose = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 600.0));
    let opts = RenderOptions { light_dir_cam: [0.0, 0.0, -1.0], ambient: 0.2, background_rgb: [10, 20, 30] };
    let out = render_gpu(&[(&gm, pose, 7)], &k, 64, 48, &opts);
    // Front face z = 580 mm; a pixel centre (u, v) is inside iff |u − cx|·580/fx < 20 and |v − cy|·580/fy < 20.
    let mut inside_count = 0;
    for v in 0..48 {
        for u in 0..64 {
            let i = v * 64 + u;
            let x = (u as f64 - k.cx) / k.fx * 580.0;
            let y = (v as f64 - k.cy) / k.fy * 580.0;
            let inside = x.abs() < 20.0 && y.abs() < 20.0;
            assert_eq!(out.instance[i] == 7, inside, "pixel ({u},{v}) x={x:.3} y={y:.3}");
            if inside {
                inside_count += 1;
                assert!((out.depth_mm[i] - 580.0).abs() < 1e-3, "depth {} at ({u},{v})", out.depth_mm[i]);
                let xyz = out.xyz_mm[i];
                assert!((xyz[0] as f64 - x).abs() < 1e-3 && (xyz[1] as f64 - y).abs() < 1e-3, "xyz {xyz:?}");
                assert!((xyz[2] + 20.0).abs() < 1e-3, "front face is model z = −20: {xyz:?}");
                // Lit head-on: shade = ambient + (1 − ambient)·1 = 1, so rgb = albedo 0.5 → 127 or 128.
                assert!(out.rgb[i].iter().all(|&c| (127..=128).contains(&c)), "rgb {:?}", out.rgb[i]);
            } else {
                assert_eq!(out.depth_mm[i], 0.0);
                assert_eq!(out.rgb[i], [10, 20, 30]);
            }
        }
    }
    // Width 2·20·500/580 = 34.5 px, height 2·20·510/580 = 35.2 px: 34 or 35 columns × 35 or 36 rows.
    assert!((34 * 35..=35 * 36).contains(&inside_count), "{inside_count}");
}

#[test]
fn rotated_cube_and_occlusion_match_the_ray_caster() {
    let mut rng = CounterRng::new(common::seed("rotated_cube_raycast"), [0; 3]);
    let k = k_small();
    let mesh = cube(40.0);
    let gm = GpuMesh::new(ctx(), &mesh, "cube").expect("upload");
    for case in 0..4 {
        let r1 = posemble::geometry::rotation::random_rotation(&mut rng);
        let r2 = posemble::geometry::rotation::random_rotation(&mut rng);
        let front = Pose::new(r1, Vector3::new(rng.next_f64() * 20.0 - 10.0, rng.next_f64() * 10.0 - 5.0, 500.0));
        let back = Pose::new(r2, Vector3::new(rng.next_f64() * 40.0 - 20.0, rng.next_f64() * 20.0 - 10.0, 560.0));
        let gpu = render_gpu(&[(&gm, front, 1), (&gm, back, 2)], &k, 64, 48, &RenderOptions::default());
        let cpu = raycast(&[(&mesh, front, 1), (&mesh, back, 2)], &k, 64, 48);
        let g = compare(&gpu, &cpu, 0.05);
        // Rasteriser and ray-caster may disagree only on pixel centres within f32 rounding of an edge.
        assert!(g.mask_mismatch <= 2, "case {case}: {} mask mismatches of {}", g.mask_mismatch, g.foreground);
        assert!(g.id_mismatch <= 2, "case {case}: {} id mismatches", g.id_mismatch);
        assert_eq!(g.depth_over_tol, 0, "case {case}");
        assert!(g.max_xyz_err < 0.05, "case {case}: xyz error {}", g.max_xyz_err);
        assert!(gpu.count(1) > 100 && gpu.count(2) > 0, "both cubes visible, one occluding the other");
        // Full silhouettes: each cube alone, against the ray-caster alone; they contain the visible parts.
        let items: Vec<RenderItem> = [(front, 1), (back, 2)]
            .iter()
            .map(|&(pose, id)| RenderItem { mesh: &gm, pose, instance_id: id, albedo: [0.5; 3] })
            .collect();
        let sil = renderer().silhouettes(ctx(), &items, &k, 64, 48).expect("silhouettes");
        for (j, (pose, id)) in [(front, 1u32), (back, 2u32)].into_iter().enumerate() {
            let alone = raycast(&[(&mesh, pose, 1)], &k, 64, 48);
            let mismatch = (0..64 * 48).filter(|&i| sil[j][i] != (alone.instance[i] == 1)).count();
            assert!(mismatch <= 2, "case {case} silhouette {id}: {mismatch} mismatches");
            assert!((0..64 * 48).all(|i| gpu.instance[i] != id || sil[j][i]), "visible ⊆ silhouette");
        }
        assert!(sil[1].iter().filter(|&&b| b).count() as u64 > gpu.count(2), "the back cube is partly hidden");
    }
}

#[test]
fn real_bop_model_matches_the_ray_caster() {
    let mesh = posemble::io::ply::read_ply(common::asset("models/lmo/obj_000005.ply")).expect("ply");
    let gm = GpuMesh::new(ctx(), &mesh, "lmo obj 5").expect("upload");
    // K at half of 640×480.
    let pose = lmo_obj5_gt_pose();
    let k =
        Intrinsics::new(572.4114 / 2.0, 573.57043 / 2.0, (325.2611 + 0.5) / 2.0 - 0.5, (242.04899 + 0.5) / 2.0 - 0.5)
            .expect("K");
    let gpu = render_gpu(&[(&gm, pose, 5)], &k, 320, 240, &RenderOptions::default());
    let cpu = raycast(&[(&mesh, pose, 5)], &k, 320, 240);
    let g = compare(&gpu, &cpu, 0.1);
    eprintln!(
        "LM-O obj 5 at 320×240: {} fg px, {} mask mismatches, {} depth > 0.1 mm, max depth err {:.4} mm, max xyz err {:.4} mm",
        g.foreground, g.mask_mismatch, g.depth_over_tol, g.max_depth_err, g.max_xyz_err
    );
    assert!(g.foreground > 800, "model covers {} px", g.foreground);
    // Thin parts (the spout) and silhouette pixels may flip; self-occlusion edges may pick another triangle.
    assert!((g.mask_mismatch as f64) < 0.01 * g.foreground as f64, "{} of {}", g.mask_mismatch, g.foreground);
    assert!((g.depth_over_tol as f64) < 0.01 * g.foreground as f64, "{} of {}", g.depth_over_tol, g.foreground);
    assert!(g.max_xyz_err < 0.2, "xyz error {}", g.max_xyz_err);
}

#[test]
fn render_rejects_bad_input() {
    let mesh = cube(40.0);
    let gm = GpuMesh::new(ctx(), &mesh, "cube").expect("upload");
    let k = k_small();
    let item = |pose, id| RenderItem { mesh: &gm, pose, instance_id: id, albedo: [1.0; 3] };
    let behind = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, -500.0));
    let e = renderer().render(ctx(), &[item(behind, 1)], &k, 64, 48, &RenderOptions::default()).unwrap_err();
    assert!(e.to_string().contains("behind the camera"), "{e}");
    let ok = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0));
    let e = renderer().render(ctx(), &[item(ok, 0)], &k, 64, 48, &RenderOptions::default()).unwrap_err();
    assert!(e.to_string().contains("instance id 0"), "{e}");
    let skewed = Pose::new(Matrix3::new(1.0, 0.2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), Vector3::new(0.0, 0.0, 500.0));
    let e = renderer().render(ctx(), &[item(skewed, 1)], &k, 64, 48, &RenderOptions::default()).unwrap_err();
    assert!(e.to_string().contains("orthonormal"), "{e}");
    assert!(renderer().render(ctx(), &[item(ok, 1)], &k, 0, 48, &RenderOptions::default()).is_err());
    assert!(renderer().render(ctx(), &[], &k, 64, 48, &RenderOptions::default()).is_err());
    assert!(GpuMesh::new(ctx(), &Mesh::default(), "empty").is_err(), "empty mesh");
    assert!(Intrinsics::new(0.0, 500.0, 32.0, 24.0).is_err(), "K with fx = 0");
}

// ------------------------------------------------------------------------------------------------ depth batches

fn lmo_obj5_gt_pose() -> Pose {
    // GT pose of obj 5 in LM-O scene 2 image 3 (tests/data/lmo/test/000002/scene_gt.json).
    Pose::from_bop(
        &[
            0.94893088,
            0.30725587,
            -0.07208124,
            0.24200515,
            -0.85502122,
            -0.45872652,
            -0.20257109,
            0.41784038,
            -0.88568011,
        ],
        &[134.36598053, 45.77287271, 964.78389285],
    )
    .expect("GT pose")
}

#[test]
fn depth_batch_equals_single_renders_bit_for_bit_and_the_ray_caster() {
    let mesh = posemble::io::ply::read_ply(common::asset("models/lmo/obj_000005.ply")).expect("ply");
    let gm = GpuMesh::new(ctx(), &mesh, "lmo obj 5").expect("upload");
    let (w, h) = (160u32, 120u32);
    let k = Intrinsics::new(572.4114 / 4.0, 573.57043 / 4.0, 81.2, 60.4).expect("K");
    let gt = lmo_obj5_gt_pose();
    let mut rng = CounterRng::new(common::seed("depth_batch_vs_single"), [0; 3]);
    let mut poses = vec![gt];
    for _ in 0..4 {
        // Fresh random poses around the GT: random rotation, ±60 mm sideways, 700..1300 mm deep.
        let r = posemble::geometry::rotation::random_rotation(&mut rng);
        let t =
            Vector3::new(rng.next_f64() * 120.0 - 60.0, rng.next_f64() * 120.0 - 60.0, 700.0 + rng.next_f64() * 600.0);
        poses.push(Pose::new(r, t));
    }
    // Partly outside the image (centre near the left edge), and behind the camera.
    poses.push(Pose::new(gt.r, Vector3::new(-560.0, 10.0, 1000.0)));
    poses.push(Pose::new(gt.r, Vector3::new(0.0, 0.0, -900.0)));
    let behind = poses.len() - 1;
    // Whole batch in one submission, and split into submissions of 3 (3 + 3 drawn poses, the behind one skipped).
    let one = renderer().render_depth_batch(ctx(), &gm, &poses, &k, w, h).expect("batch");
    let split = renderer().render_depth_batch_chunked(ctx(), &gm, &poses, &k, w, h, 3).expect("batch split");
    assert_eq!(one.len(), poses.len());
    let n_px = (w * h) as usize;
    for (i, pose) in poses.iter().enumerate() {
        assert_eq!(one[i].len(), n_px);
        // The readback is poisoned with NaN before the copy: none may survive.
        assert!(one[i].iter().chain(&split[i]).all(|d| d.is_finite() && *d >= 0.0), "pose {i}: poison or < 0");
        let bits = |v: &[f32]| v.iter().map(|d| d.to_bits()).collect::<Vec<u32>>();
        assert_eq!(bits(&one[i]), bits(&split[i]), "pose {i}: split batch differs");
        if i == behind {
            assert!(one[i].iter().all(|&d| d == 0.0), "behind the camera renders nothing");
            let item = RenderItem { mesh: &gm, pose: *pose, instance_id: 1, albedo: [1.0; 3] };
            assert!(renderer().render(ctx(), &[item], &k, w, h, &RenderOptions::default()).is_err());
            continue;
        }
        let single = render_gpu(&[(&gm, *pose, 1)], &k, w, h, &RenderOptions::default());
        let differ = (0..n_px).filter(|&p| one[i][p].to_bits() != single.depth_mm[p].to_bits()).count();
        let fg = single.depth_mm.iter().filter(|&&d| d > 0.0).count();
        assert_eq!(differ, 0, "pose {i}: {differ} of {fg} foreground px differ from the single render");
        assert!(fg > 50, "pose {i} covers {fg} px");
    }
    // The partly outside pose is cut by the image's left edge.
    let cut = &one[behind - 1];
    assert!((0..h as usize).any(|v| cut[v * w as usize] > 0.0), "touches column 0");
    // Against the f64 ray-caster on the GT pose (same tolerances as the full render's test).
    let cpu = raycast(&[(&mesh, gt, 1)], &k, w, h);
    let (mut mask_mismatch, mut over, mut fg) = (0, 0, 0);
    for ((&d_gpu, &d_cpu), &id) in one[0].iter().zip(&cpu.depth_mm).zip(&cpu.instance) {
        let (a, b) = (d_gpu > 0.0, id != 0);
        fg += b as usize;
        if a != b {
            mask_mismatch += 1;
        } else if a && (d_gpu - d_cpu).abs() > 0.1 {
            over += 1;
        }
    }
    assert!(fg > 200, "{fg}");
    assert!((mask_mismatch as f64) < 0.02 * fg as f64, "{mask_mismatch} of {fg}");
    assert!((over as f64) < 0.02 * fg as f64, "{over} of {fg} over 0.1 mm");
}

#[test]
fn depth_batch_splits_at_device_limits_and_rejects_bad_input() {
    use posemble::render::depth::{depth_poses_per_submission, DEPTH_BATCH_BYTES_BUDGET};
    let limits = wgpu::Limits::default();
    // 640 px rows are 2560 B (already aligned): 1 228 800 B per 640×480 layer.
    let layer = 2560u64 * 480;
    assert_eq!(depth_poses_per_submission(&limits, 640, 480, usize::MAX), (DEPTH_BATCH_BYTES_BUDGET / layer) as usize);
    let l = wgpu::Limits { max_texture_array_layers: 5, ..wgpu::Limits::default() };
    assert_eq!(depth_poses_per_submission(&l, 640, 480, usize::MAX), 5);
    assert_eq!(depth_poses_per_submission(&l, 640, 480, 2), 2);
    let l = wgpu::Limits { max_buffer_size: 3 * layer + 1, ..wgpu::Limits::default() };
    assert_eq!(depth_poses_per_submission(&l, 640, 480, usize::MAX), 3);
    // 100 px rows pad to 512 B.
    let l = wgpu::Limits { max_buffer_size: 512 * 10 - 1, ..wgpu::Limits::default() };
    assert_eq!(depth_poses_per_submission(&l, 100, 10, usize::MAX), 0, "one layer does not fit");

    let gm = GpuMesh::new(ctx(), &cube(40.0), "cube").expect("upload");
    let k = k_small();
    let ok = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0));
    assert!(renderer().render_depth_batch(ctx(), &gm, &[], &k, 64, 48).expect("empty").is_empty());
    assert!(renderer().render_depth_batch(ctx(), &gm, &[ok], &k, 0, 48).is_err());
    assert!(renderer().render_depth_batch(ctx(), &gm, &[ok], &k, 64, 1 << 20).is_err());
    assert!(renderer().render_depth_batch_chunked(ctx(), &gm, &[ok], &k, 64, 48, 0).is_err());
    let skewed = Pose::new(Matrix3::new(1.0, 0.2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), Vector3::new(0.0, 0.0, 500.0));
    let e = renderer().render_depth_batch(ctx(), &gm, &[ok, skewed], &k, 64, 48).unwrap_err();
    assert!(e.to_string().contains("pose 1"), "{e}");
}

#[test]
fn depth_batch_with_a_k_per_pose_equals_one_batch_per_k_bit_for_bit() {
    let mesh = posemble::io::ply::read_ply(common::asset("models/lmo/obj_000005.ply")).expect("ply");
    let gm = GpuMesh::new(ctx(), &mesh, "lmo obj 5").expect("upload");
    let (w, h) = (64u32, 64u32);
    let gt = Pose::new(lmo_obj5_gt_pose().r, Vector3::new(0.0, 0.0, 800.0));
    // Three crops' intrinsics (as three detections' K_crop), two poses each, interleaved.
    let ks = [
        Intrinsics::new(300.0, 301.0, 31.5, 30.0).expect("K"),
        Intrinsics::new(520.0, 515.0, 20.0, 44.0).expect("K"),
        Intrinsics::new(150.0, 150.0, 33.0, 31.0).expect("K"),
    ];
    let shifted = Pose::new(gt.r, gt.t_mm + Vector3::new(15.0, -10.0, 40.0));
    let poses: Vec<Pose> = (0..6).map(|i| if i % 2 == 0 { gt } else { shifted }).collect();
    let per_pose_k: Vec<Intrinsics> = (0..6).map(|i| ks[i / 2]).collect();
    let all = renderer().render_depth_batch_per_pose(ctx(), &gm, &poses, &per_pose_k, w, h).expect("batch");
    let bits = |v: &[f32]| v.iter().map(|d| d.to_bits()).collect::<Vec<u32>>();
    for (c, k) in ks.iter().enumerate() {
        let one = renderer().render_depth_batch(ctx(), &gm, &poses[2 * c..2 * c + 2], k, w, h).expect("one K");
        for j in 0..2 {
            assert_eq!(bits(&all[2 * c + j]), bits(&one[j]), "crop {c} pose {j}");
            assert!(all[2 * c + j].iter().any(|&d| d > 0.0), "crop {c} pose {j}: nothing drawn");
        }
    }
    // The Ks differ, so the images do: the test would not pass by ignoring them.
    assert_ne!(bits(&all[0]), bits(&all[2]));
    let e = renderer().render_depth_batch_per_pose(ctx(), &gm, &poses, &per_pose_k[..5], w, h).unwrap_err();
    assert!(e.to_string().contains("one per pose"), "{e}");
}
