//! The object-coordinate render against an f64 ray-cast through K_crop⁻¹ and reprojected through K_crop;
//! positives in the amodal mask; negatives on the surface, area-uniform.

use super::tless_like;
use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::{Matrix3, Vector3};
use posemble::geometry::rotation::matrix_from_euler_xyz;
use posemble::io::bop::Mask;
use posemble::render::{RenderItem, RenderOptions};
use posemble::rng::CounterRng;
use posemble::train::crop::{define_crop, CropDraw, TrainCropConfig};
use posemble::train::targets::{render_intrinsics, render_obj_coords, sample_positives, SurfaceSampler, TrainObjects};
use posemble::{Intrinsics, Mesh, Pose};
/// For each crop pixel, the model point (mm) of the nearest hit of the ray K_crop⁻¹·(x, y, 1) with the mesh at
/// `pose` (f64 Möller–Trumbore), or None.
fn raycast_k_crop(mesh: &Mesh, pose: &Pose, k_crop: &[[f64; 3]; 3], res: u32) -> Vec<Option<Vector3<f64>>> {
    let kc = Matrix3::from_fn(|i, j| k_crop[i][j]);
    let kinv = kc.try_inverse().expect("K_crop invertible");
    let model: Vec<Vector3<f64>> = (0..mesh.positions_mm.len()).map(|i| mesh.vertex(i).expect("vertex")).collect();
    let cam: Vec<Vector3<f64>> = model.iter().map(|p| pose.transform_vec(p)).collect();
    let mut out = vec![None; (res * res) as usize];
    let mut best = vec![f64::INFINITY; (res * res) as usize];
    for (y, x) in (0..res).flat_map(|y| (0..res).map(move |x| (y, x))) {
        let dir = kinv * Vector3::new(x as f64, y as f64, 1.0);
        let i = (y * res + x) as usize;
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|k| k as usize);
            let (e1, e2) = (cam[b] - cam[a], cam[c] - cam[a]);
            let p = dir.cross(&e2);
            let det = e1.dot(&p);
            if det.abs() < 1e-14 {
                continue;
            }
            let tv = -cam[a];
            let u = tv.dot(&p) / det;
            let q = tv.cross(&e1);
            let v = dir.dot(&q) / det;
            let lambda = e2.dot(&q) / det;
            if (0.0..=1.0).contains(&u) && v >= 0.0 && u + v <= 1.0 && lambda > 0.0 && lambda < best[i] {
                best[i] = lambda;
                out[i] = Some(model[a] + (model[b] - model[a]) * u + (model[c] - model[a]) * v);
            }
        }
    }
    out
}

#[test]
fn object_coordinates_reproject_through_k_crop_and_match_a_ray_cast() {
    let models = tless_like();
    let objects = TrainObjects::new(ctx(), &models).expect("objects");
    let obj = &objects.objects[0]; // the 60 × 40 × 25 mm box
    let mesh = &models.models[0].mesh;
    let pose = Pose::new(matrix_from_euler_xyz([0.4, -0.3, 1.1]), Vector3::new(15.0, -10.0, 350.0));
    // fx ≠ fy, so a rotated K_crop has a non-zero skew after the RQ decomposition.
    let k = Intrinsics::new(520.0, 610.0, 330.2, 250.7).expect("K");
    let item = RenderItem { mesh: &obj.mesh, pose, instance_id: 1, albedo: [1.0; 3] };
    let full = renderer().render(ctx(), &[item], &k, 640, 480, &RenderOptions::default()).expect("render");
    let mask = Mask::new(640, 480, full.visible_mask(1)).expect("mask");
    let cfg = TrainCropConfig { res_px: 64, ..Default::default() };
    let res = 64u32;
    let draws = [
        CropDraw::rotation_only(0.0),
        CropDraw { theta_rad: 0.9, scale_factor: 1.04, shift_px: [3.0, -4.5] },
        CropDraw { theta_rad: -2.6, scale_factor: 0.96, shift_px: [-5.0, 2.0] },
    ];
    for draw in draws {
        let d = define_crop(&mask, &k, &cfg, &draw).expect("crop");
        let (kr, qz) = render_intrinsics(&d.k_crop).expect("rq");
        if draw.theta_rad != 0.0 {
            assert!(kr.skew.abs() > 1.0, "a rotated crop with fx ≠ fy has skew: {kr:?}");
        } else {
            assert!(kr.skew.abs() < 1e-9 && (qz - Matrix3::identity()).abs().max() < 1e-12);
        }
        let oc = render_obj_coords(ctx(), renderer(), obj, &pose, &d.k_crop, res).expect("obj coords");
        let kc = Matrix3::from_fn(|i, j| d.k_crop[i][j]);
        let (mut covered, mut worst_px) = (0usize, 0f64);
        for (i, v) in oc.iter().enumerate() {
            if v[3] == 0.0 {
                assert_eq!(v, &[0.0; 4], "background is all zeros");
                continue;
            }
            assert_eq!(v[3], 1.0);
            covered += 1;
            let p_mm = Vector3::from_fn(|a, _| obj.center_mm[a] + obj.radius_mm * v[a] as f64);
            let uvw = kc * pose.transform_vec(&p_mm);
            let (u, w) = (uvw.x / uvw.z, uvw.y / uvw.z);
            let (x, y) = ((i as u32 % res) as f64, (i as u32 / res) as f64);
            worst_px = worst_px.max((u - x).hypot(w - y));
        }
        eprintln!("θ = {}: {covered} px covered, worst reprojection {worst_px:.2e} px", draw.theta_rad);
        assert!(covered > 1000, "the object fills the crop: {covered} px");
        assert!(worst_px < 0.05, "reprojection through K_crop: worst {worst_px} px");
        // Independent: the f64 ray-cast through K_crop⁻¹ covers the same pixels with the same coordinates.
        let rays = raycast_k_crop(mesh, &pose, &d.k_crop, res);
        let (mut mismatched, mut worst_norm) = (0usize, 0f64);
        for (v, r) in oc.iter().zip(&rays) {
            match (v[3] == 1.0, r) {
                (true, Some(p)) => {
                    let n = (p - Vector3::from(obj.center_mm)) / obj.radius_mm;
                    worst_norm = worst_norm.max((0..3).map(|a| (n[a] - v[a] as f64).abs()).fold(0.0, f64::max));
                }
                (false, None) => {}
                _ => mismatched += 1,
            }
        }
        assert!(mismatched <= 3, "θ = {}: {mismatched} px differ in coverage from the ray-cast", draw.theta_rad);
        assert!(worst_norm < 1e-4, "θ = {}: coordinates differ by {worst_norm} (normalised)", draw.theta_rad);
    }
}

#[test]
fn positives_lie_in_the_mask_without_then_with_replacement() {
    let res = 16u32;
    let mask_px: Vec<usize> = (0..256).filter(|i| (i % 3 == 0) && (i / 16) % 2 == 0).collect(); // 43 px
    let oc: Vec<[f32; 4]> =
        (0..256).map(|i| if mask_px.contains(&i) { [0.1, 0.2, 0.3, 1.0] } else { [0.0; 4] }).collect();
    let mut rng = CounterRng::new(common::seed("positives"), [1, 2, 3]);
    let p = sample_positives(&oc, res, 40, &mut rng).expect("positives");
    assert_eq!(p.len(), 40);
    let idx: Vec<usize> = p.iter().map(|&[y, x]| (y * res + x) as usize).collect();
    assert!(idx.iter().all(|i| mask_px.contains(i)), "(y, x) order and mask membership");
    let mut u = idx.clone();
    u.sort_unstable();
    u.dedup();
    assert_eq!(u.len(), 40, "without replacement while the mask has ≥ n pixels");
    let p = sample_positives(&oc, res, 200, &mut rng).expect("positives");
    assert_eq!(p.len(), 200);
    assert!(p.iter().all(|&[y, x]| mask_px.contains(&((y * res + x) as usize))));
    // Uniform: 2000 draws of 20 from 43 hit each pixel 2000·20/43 = 930 times (sd ≈ 23).
    let mut hits = vec![0usize; 256];
    for k in 0..2000 {
        for [y, x] in sample_positives(&oc, res, 20, &mut CounterRng::new(5, [k, 0, 0])).expect("positives") {
            hits[(y * res + x) as usize] += 1;
        }
    }
    for &i in &mask_px {
        assert!((hits[i] as f64 - 930.2).abs() < 150.0, "pixel {i}: {} hits", hits[i]);
    }
    assert!(sample_positives(&[[0.0; 4]; 256], res, 10, &mut rng).is_err(), "an empty mask is an error");
}

#[test]
fn negatives_lie_on_the_surface_and_are_area_uniform() {
    // Two triangles of area 3 (plane z = 0) and 1 (plane x = 10), normalised by centre c and radius r.
    let mesh = Mesh {
        positions_mm: vec![
            [0.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [10.0, 0.0, 0.0],
            [10.0, 2.0, 0.0],
            [10.0, 0.0, 1.0],
        ],
        triangles: vec![[0, 1, 2], [3, 4, 5]],
        ..Default::default()
    };
    let (c, r) = ([2.0, 1.0, 0.5], 5.0);
    let sampler = SurfaceSampler::new(&mesh, c, r).expect("sampler");
    let n = 40_000;
    let pts = sampler.sample(n, &mut CounterRng::new(common::seed("negatives"), [0, 0, 0]));
    let (mut on_a, mut central) = (0usize, 0usize);
    for p in &pts {
        let q = Vector3::from_fn(|a, _| c[a] + r * p[a] as f64);
        let tol = 1e-5;
        if q.x < 5.0 {
            // Barycentric in A: λ1 = x/3, λ2 = y/2.
            let (l1, l2) = (q.x / 3.0, q.y / 2.0);
            assert!(q.z.abs() < tol && l1 >= -tol && l2 >= -tol && l1 + l2 <= 1.0 + tol, "{q:?} off triangle A");
            on_a += 1;
            central += (l1 <= 0.5 && l2 <= 0.5 && 1.0 - l1 - l2 <= 0.5) as usize;
        } else {
            assert!((q.x - 10.0).abs() < tol && q.y >= -tol && q.z >= -tol && q.y / 2.0 + q.z <= 1.0 + tol, "{q:?}");
        }
    }
    // 3 : 1 by area (sd of the count ≈ 87), and uniform within A: the midpoint triangle holds ¼ (sd ≈ 0.0025).
    assert!((on_a as f64 - 30_000.0).abs() < 500.0, "{on_a} of {n} on the area-3 face");
    let f = central as f64 / on_a as f64;
    assert!((f - 0.25).abs() < 0.015, "{f} of face A's samples in its central quarter");
    // The shipped box (60 × 40 × 25 mm, its own bounding sphere): every sample on a face.
    let models = tless_like();
    let bx = &models.models[0].mesh;
    let s = bx.bounding_sphere().expect("sphere");
    let sampler = SurfaceSampler::new(bx, [s.center_mm.x, s.center_mm.y, s.center_mm.z], s.radius_mm).expect("sampler");
    for p in sampler.sample(2000, &mut CounterRng::new(9, [0, 0, 0])) {
        let q = Vector3::from_fn(|a, _| s.center_mm[a] + s.radius_mm * p[a] as f64);
        let d = (q.x.abs() / 30.0).max(q.y.abs() / 20.0).max(q.z.abs() / 12.5);
        assert!((d - 1.0).abs() < 1e-5, "{q:?} is not on the box surface");
    }
}
