//! Hypothesis benches: P3P solves per second (GPU f32 kernel vs the f64 CPU reference, same problems, same run,
//! with the share of problems whose true pose is among the solutions), and hypotheses scored per second against
//! m surface samples (GPU score kernel vs the f64 CPU reference in the same run). Real sizes under
//! `cargo bench` (100 000 problems; 10 000 hypotheses, m = 50 000); small sizes in `cargo test`'s single pass.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use posemble::correspondence::batch::GpuHyp;
use posemble::correspondence::logz::logz_gpu;
use posemble::correspondence::{BatchItem, CellTerms, GpuBatch, Grid, SelectMode};
use posemble::gpu::GpuContext;
use posemble::hypotheses::cpu::score_cpu;
use posemble::hypotheses::p3p::{best_error, p3p, random_problem, solve_gpu, GpuProblem};
use posemble::hypotheses::score::score_gpu;
use posemble::rng::CounterRng;
use posemble::{Intrinsics, Pose};
use std::time::Instant;

fn full() -> bool {
    std::env::args().any(|a| a == "--bench")
}

fn bench_p3p(c: &mut Criterion) {
    let ctx = GpuContext::shared().expect("GPU");
    let n = if full() { 100_000 } else { 5_000 };
    let mut rng = CounterRng::new(42, [1, 0, 0]);
    let probs: Vec<_> = (0..n).map(|_| random_problem(&mut rng, 100.0)).collect();
    let gp: Vec<GpuProblem> = probs.iter().map(|p| GpuProblem::new(&p.bearings, &p.points)).collect();
    // Accuracy and a one-shot timing of both paths on the same problems.
    let t = Instant::now();
    let mut out = Vec::new();
    let mut cpu_hit = 0;
    for p in &probs {
        p3p(&p.bearings, &p.points, &mut out);
        let (r, tr) = best_error(&out, &p.truth);
        cpu_hit += (r < 1e-6 && tr < 1e-6) as usize;
    }
    let cpu_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let sols = solve_gpu(ctx, &gp).expect("gpu");
    let gpu_s = t.elapsed().as_secs_f64();
    let gpu_hit = probs
        .iter()
        .zip(&sols)
        .filter(|(p, s)| {
            let (r, tr) = best_error(s, &p.truth);
            r < 1e-3 && tr < 1e-3
        })
        .count();
    println!(
        "p3p {n} problems: cpu f64 {:.3} M solves/s (truth found {:.5}), gpu f32 {:.3} M solves/s incl. upload+readback \
         (truth found {:.5}); gpu/cpu {:.2}×. PoseLib single-core (DESIGN.md): 1.6–2.9 M/s",
        n as f64 / cpu_s / 1e6,
        cpu_hit as f64 / n as f64,
        n as f64 / gpu_s / 1e6,
        gpu_hit as f64 / n as f64,
        cpu_s / gpu_s
    );
    let mut g = c.benchmark_group("p3p");
    g.throughput(Throughput::Elements(n as u64));
    g.sample_size(10);
    g.bench_function("cpu_f64", |b| {
        b.iter(|| {
            let mut k = 0;
            for p in &probs {
                k += p3p(&p.bearings, &p.points, &mut out);
            }
            k
        })
    });
    g.bench_function("gpu_f32", |b| b.iter(|| solve_gpu(ctx, &gp).expect("gpu").len()));
    g.finish();
}

fn bench_score(c: &mut Criterion) {
    let ctx = GpuContext::shared().expect("GPU");
    let (m, n_hyp) = if full() { (50_000, 10_000) } else { (2_000, 64) };
    let side = 74;
    let mut rng = CounterRng::new(43, [2, 0, 0]);
    let k_s = Intrinsics::new(190.0, 190.0, 36.83, 36.83).expect("K");
    let cells: Vec<CellTerms> = (0..side * side)
        .map(|_| {
            let mut c = CellTerms::default();
            c.q.iter_mut().for_each(|q| *q = rng.next_normal() as f32);
            c.l_plus = -rng.next_f32();
            c.l_minus = -rng.next_f32();
            c.p_mask = rng.next_f32();
            c
        })
        .collect();
    let grid = Grid { side, k_s, cells };
    let keys: Vec<f32> = (0..m * 12).map(|_| rng.next_normal() as f32).collect();
    let pts: Vec<[f32; 3]> = (0..m)
        .map(|_| [(rng.next_f32() - 0.5) * 100.0, (rng.next_f32() - 0.5) * 100.0, (rng.next_f32() - 0.5) * 100.0])
        .collect();
    let item = BatchItem {
        grid: &grid,
        keys: &keys,
        points_mm: &pts,
        normals: &pts,
        diameter_mm: 170.0,
        n_hyp,
        rng_key: [0; 4],
        mode: SelectMode::FourthPoint,
        alpha: 1.5,
        dist_2d_min: 0.1,
    };
    let batch = GpuBatch::new(ctx, &[item]).expect("batch");
    logz_gpu(ctx, &batch).expect("logz");
    let poses: Vec<Pose> = (0..n_hyp)
        .map(|_| {
            let r = posemble::geometry::rotation::random_rotation(&mut rng);
            Pose::new(r, nalgebra::Vector3::new(0.0, 0.0, 700.0))
        })
        .collect();
    let hyps: Vec<GpuHyp> = poses
        .iter()
        .map(|p| {
            let row = |i: usize| [p.r[(i, 0)] as f32, p.r[(i, 1)] as f32, p.r[(i, 2)] as f32, p.t_mm[i] as f32];
            GpuHyp { rt: [row(0), row(1), row(2)], status: 0, n_solutions: 1, _pad0: 0, _pad1: 0 }
        })
        .collect();
    batch.hyps.write(ctx, 0, &hyps).expect("write");
    let lz: Vec<[f64; 2]> = batch.logz.read(ctx).expect("logz").iter().map(|v| [v[0] as f64, v[1] as f64]).collect();
    let n_cpu = n_hyp.min(20);
    let t = Instant::now();
    for p in &poses[..n_cpu] {
        std::hint::black_box(score_cpu(&item, &lz, p));
    }
    let cpu_rate = n_cpu as f64 / t.elapsed().as_secs_f64();
    let t = Instant::now();
    score_gpu(ctx, &batch).expect("score");
    ctx.wait().expect("wait");
    let gpu_rate = n_hyp as f64 / t.elapsed().as_secs_f64();
    println!(
        "score m={m}, 74² cells: gpu {gpu_rate:.0} hypotheses/s ({n_hyp}), cpu f64 {cpu_rate:.0} hypotheses/s ({n_cpu}); \
         gpu/cpu {:.1}×. PoseLib single-core against 1 000 correspondences (DESIGN.md): 52–79 k/s",
        gpu_rate / cpu_rate
    );
    let mut g = c.benchmark_group("score");
    g.throughput(Throughput::Elements(n_hyp as u64));
    g.sample_size(10);
    g.bench_function("gpu", |b| {
        b.iter(|| {
            score_gpu(ctx, &batch).expect("score");
            ctx.wait().expect("wait")
        })
    });
    g.finish();
}

criterion_group!(benches, bench_p3p, bench_score);
criterion_main!(benches);
