//! BOP evaluation speed: per-estimate errors as `bop::eval::evaluate` computes them for LM-O obj 5 (22 831 vertices,
//! no symmetry) on the real LM-O test image, without VSD (MSSD, MSPD, ADD, ADI, re, te on the CPU in f64) and with
//! VSD (depth renders of the estimates and the GT at 640×480 plus the 307 200-pixel comparison per estimate), the
//! VSD renders two ways, measured in the same run:
//! * `vsd_one_render_per_pose`: the path before depth batches, one full `Renderer::render` per pose (four targets,
//!   28 B/px read back, one submission each) via `vsd::render_distance_mm`;
//! * `vsd_batched`: what the runner does now, the estimates and the GT of one image and object in one depth-only
//!   batch (`Renderer::render_depth_batch`: one encoder, one submission, 4 B/px read back) via
//!   `vsd::render_distances_mm`.
//!
//! Both render the GT once per batch of estimates, as the runner does per image. Batch sizes: 1 estimate (LM-O's
//! usual target, inst_count 1) and 8 estimates (multi-instance targets). The criterion groups time the errors
//! without VSD and VSD alone; the summary prints estimates per second without VSD, VSD alone and all errors with
//! VSD, both ways, and the batched/old ratios. Per estimate without VSD: ≈ 4 passes over 22 831 vertices (~30
//! flops each) plus ADI's grid queries.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nalgebra::Vector3;
use posemble::bop::pose_error::{re_deg, te, ErrorModel};
use posemble::bop::vsd::{
    depth_to_distance_mm, render_distance_mm, render_distances_mm, vsd_from_distances, VsdParams,
};
use posemble::gpu::GpuContext;
use posemble::io::bop::Scene;
use posemble::io::models::ModelSet;
use posemble::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use posemble::rng::CounterRng;
use posemble::Pose;
use std::path::PathBuf;
use std::time::Instant;

fn root(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn bench_errors(c: &mut Criterion) {
    let ctx = GpuContext::shared().expect("GPU");
    let renderer = Renderer::new(ctx).expect("renderer");
    let models = ModelSet::load(root("assets/models/lmo")).expect("models");
    let m = models.get(5).expect("obj 5");
    let em = ErrorModel::new(&m.mesh, &m.info).expect("error model");
    let gm = GpuMesh::new(ctx, &m.mesh, "obj 5").expect("upload");
    let scene = Scene::open(root("tests/data/lmo/test/000002"), 2).expect("scene");
    let cam = *scene.camera(3).expect("camera");
    let gt = scene.gt.as_ref().expect("gt")[&3].iter().find(|g| g.obj_id == 5).expect("obj 5").pose;
    let depth = scene.read_depth_mm(3).expect("depth");
    let dist_test = depth_to_distance_mm(&depth.depth_mm, 640, &cam.k);
    let mut rng = CounterRng::new(11, [5, 0, 0]);
    let ests: Vec<Pose> = (0..8)
        .map(|_| {
            let dt = Vector3::new(rng.next_normal(), rng.next_normal(), rng.next_normal()) * 10.0;
            Pose::new(gt.r, gt.t_mm + dt)
        })
        .collect();
    let params = VsdParams::default();
    let no_vsd = |e: &Pose| {
        em.mssd_gated(e, &gt)
            + em.mspd(e, &gt, &cam.k)
            + em.add_gated(e, &gt)
            + em.adi_gated(e, &gt)
            + re_deg(e, &gt)
            + te(e, &gt)
    };
    // VSD alone (renders + per-pixel comparison), the old path: the GT and each estimate by its own full render.
    let vsd_one_per_pose = |ests: &[Pose]| {
        let dg = render_distance_mm(ctx, &renderer, &gm, &gt, &cam.k, 640, 480).expect("gt render");
        ests.iter()
            .map(|e| {
                let de = render_distance_mm(ctx, &renderer, &gm, e, &cam.k, 640, 480).expect("render");
                vsd_from_distances(&dist_test, &de, &dg, em.diameter_mm, &params).expect("vsd")[0]
            })
            .sum::<f64>()
    };
    // VSD alone, the runner's path: the estimates and the GT in one depth batch.
    let vsd_batched = |ests: &[Pose]| {
        let poses: Vec<Pose> = ests.iter().copied().chain([gt]).collect();
        let maps = render_distances_mm(ctx, &renderer, &gm, &poses, &cam.k, 640, 480).expect("batch render");
        let dg = &maps[ests.len()];
        ests.iter()
            .zip(&maps)
            .map(|(_, de)| vsd_from_distances(&dist_test, de, dg, em.diameter_mm, &params).expect("vsd")[0])
            .sum::<f64>()
    };
    // Same numbers both ways (the depth images are bit-equal).
    for n in [1, 8] {
        assert_eq!(vsd_one_per_pose(&ests[..n]), vsd_batched(&ests[..n]), "batched VSD differs from the old path");
    }
    let mut g = c.benchmark_group("bop_errors_lmo_obj5_640x480");
    g.sample_size(10);
    g.throughput(Throughput::Elements(ests.len() as u64));
    g.bench_function("errors_without_vsd_cpu", |b| b.iter(|| ests.iter().map(no_vsd).sum::<f64>()));
    for n in [1usize, 8] {
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("vsd_one_render_per_pose", n), &n, |b, &n| {
            b.iter(|| vsd_one_per_pose(&ests[..n]))
        });
        g.bench_with_input(BenchmarkId::new("vsd_batched", n), &n, |b, &n| b.iter(|| vsd_batched(&ests[..n])));
    }
    g.finish();
    // Estimates per second, measured here in one run (best of 5 to damp the shared machine's noise): the errors
    // without VSD, VSD alone both ways, and all errors with VSD (the sum of the two times) both ways.
    let best = |f: &dyn Fn() -> f64| {
        (0..5)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(f());
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let per_est_no_vsd = best(&|| ests.iter().map(no_vsd).sum::<f64>()) / ests.len() as f64;
    println!("bop errors on {}: without VSD {:.1} estimates/s", ctx.info.name, 1.0 / per_est_no_vsd);
    for n in [1usize, 8] {
        let old = best(&|| vsd_one_per_pose(&ests[..n])) / n as f64;
        let new = best(&|| vsd_batched(&ests[..n])) / n as f64;
        println!(
            "  {n} estimate(s) + GT per batch: VSD alone {:.1} estimates/s one render per pose, {:.1} batched \
             (×{:.2}); all errors with VSD {:.1} estimates/s one render per pose, {:.1} batched (×{:.2})",
            1.0 / old,
            1.0 / new,
            old / new,
            1.0 / (per_est_no_vsd + old),
            1.0 / (per_est_no_vsd + new),
            (per_est_no_vsd + old) / (per_est_no_vsd + new),
        );
    }
    // The renders alone (no distance conversion, no comparison): 8 estimates + GT.
    let poses: Vec<Pose> = ests.iter().copied().chain([gt]).collect();
    let full = best(&|| {
        poses
            .iter()
            .map(|p| {
                let item = RenderItem { mesh: &gm, pose: *p, instance_id: 1, albedo: [1.0; 3] };
                renderer.render(ctx, &[item], &cam.k, 640, 480, &RenderOptions::default()).expect("render").depth_mm[0]
                    as f64
            })
            .sum::<f64>()
    });
    let batch = best(&|| {
        renderer
            .render_depth_batch(ctx, &gm, &poses, &cam.k, 640, 480)
            .expect("batch")
            .iter()
            .map(|d| d[0] as f64)
            .sum()
    });
    println!(
        "  renders alone, {} poses at 640×480: {:.1} ms per pose one full render each, {:.1} ms per pose in one depth \
         batch (×{:.2})",
        poses.len(),
        1e3 * full / poses.len() as f64,
        1e3 * batch / poses.len() as f64,
        full / batch
    );
}

criterion_group!(benches, bench_errors);
criterion_main!(benches);
