//! Ensemble-network benches (benches/README.md). GFLOP/s from counted FLOPs (2 per multiply-add; the query net
//! is 28.9 GFLOP per 224² crop per member):
//! - `conv3x3_320to256_16x16`: one convolution layer (conv_up1 at a 64² crop) with the tiled and the naive kernel, a CPU
//!   f32 im2col + sgemm (nalgebra → matrixmultiply, one core) and the f64 CPU reference, all in the same run;
//! - `query_net_forward`: N members × B crops in one command encoder (criterion on the smallest case; every case
//!   of the table timed once after a warm-up, because one 224² member-crop takes about a minute on lavapipe),
//!   against the f64 CPU reference of one member-crop at 64² in the same run;
//! - `keys`: SIREN keys for 50 000 points against the f64 CPU reference on a tenth of them.
//! - `query_net_forward_cpu`, `keys_cpu`: the same on the CPU inference backend (burn-flex), against this CPU's
//!   SGEMM rate measured through burn-flex in the same run (floor = FLOPs / SGEMM); the printed table adds the
//!   issue-13 goal case, 10 members × one 224² crop (goal: within 3× of the floor).
//!
//! `cargo bench --bench nets` runs the sizes below (about 10 minutes on lavapipe with 2 shared cores);
//! `cargo test --bench nets` (no `--bench` argument: criterion's test mode) runs each once on tiny sizes in
//! seconds. POSEMBLE_BENCH_FULL=1 adds N ∈ {5, 10} at 224² and B = 5 crops (for real GPUs).

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode, Throughput};
use posemble::bench::cpu_nets;
use posemble::gpu::{GpuBuffer, GpuContext};
use posemble::nets::conv::{record_conv, Activation, ConvCall, ConvKernel, GpuConv, OutLayout};
use posemble::nets::cpu::{self, Act};
use posemble::nets::cpu_backend::CpuEnsemble;
use posemble::nets::weights::Conv;
use posemble::nets::{init, Crop, Ensemble};
use posemble::rng::CounterRng;
use std::time::{Duration, Instant};

fn full() -> bool {
    std::env::args().any(|a| a == "--bench")
}

fn big() -> bool {
    std::env::var("POSEMBLE_BENCH_FULL").is_ok_and(|v| v == "1")
}

/// Seconds of one call of `f` (after one untimed call when `warm`).
fn time_once(warm: bool, f: &mut dyn FnMut()) -> f64 {
    if warm {
        f();
    }
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64()
}

fn small_group<'a>(
    c: &'a mut Criterion,
    name: &str,
) -> criterion::BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group(name);
    // Flat sampling: 10 samples of one iteration each (plus a short warm-up) for seconds-long iterations.
    g.sample_size(10).sampling_mode(SamplingMode::Flat);
    g.warm_up_time(Duration::from_millis(10)).measurement_time(Duration::from_secs(1));
    g
}

fn conv_once(ctx: &GpuContext, k: ConvKernel, g: &GpuConv, x: &GpuBuffer<f32>, y: &GpuBuffer<f32>, s: usize, n: usize) {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let call = ConvCall {
        conv: g,
        x: &x.buffer,
        h_in: s,
        w_in: s,
        in_img_stride: g.cin * s * s,
        img_base: 0,
        n_img: n,
        y: &y.buffer,
        layout: OutLayout::Chw { c_offset: 0, img_stride: (g.cout * s * s) as u32 },
        act: Activation::Relu,
        residual: None,
    };
    record_conv(ctx, &mut enc, k, &call).expect("record");
    ctx.submit([enc.finish()]);
    ctx.wait().expect("wait");
}

/// The CPU f32 baseline of a stride-1 convolution: im2col, then one sgemm (nalgebra's, i.e. matrixmultiply), bias
/// and ReLU.
fn cpu_sgemm_conv(conv: &Conv, x: &[f32], s: usize) -> nalgebra::DMatrix<f32> {
    let (k, p) = (conv.k, conv.pad);
    let kdim = conv.cin * k * k;
    let np = s * s;
    let mut cols = vec![0f32; kdim * np]; // column-major kdim × np: one im2col column per pixel
    for oy in 0..s {
        for ox in 0..s {
            let col = &mut cols[(oy * s + ox) * kdim..(oy * s + ox + 1) * kdim];
            for ci in 0..conv.cin {
                for ky in 0..k {
                    let iy = (oy + ky) as isize - p as isize;
                    for kx in 0..k {
                        let ix = (ox + kx) as isize - p as isize;
                        let inside = iy >= 0 && ix >= 0 && (iy as usize) < s && (ix as usize) < s;
                        col[(ci * k + ky) * k + kx] =
                            if inside { x[(ci * s + iy as usize) * s + ix as usize] } else { 0.0 };
                    }
                }
            }
        }
    }
    let cols = nalgebra::DMatrix::<f32>::from_vec(kdim, np, cols);
    let w = nalgebra::DMatrix::<f32>::from_row_slice(conv.cout, kdim, &conv.w);
    let mut y = w * cols;
    for (o, mut row) in y.row_iter_mut().enumerate() {
        row.iter_mut().for_each(|v| *v = (*v + conv.b[o]).max(0.0));
    }
    y
}

fn bench_conv(c: &mut Criterion) {
    let ctx = GpuContext::shared().expect("GPU");
    // conv_up1 (320→256, 3×3) at 16² (its size for a 64² crop; the naive kernel takes seconds there); 8² in test
    // mode.
    let (cin, cout, s, n) = (320, 256, if full() { 16 } else { 8 }, 1);
    let mut rng = CounterRng::new(1, [0; 3]);
    let w: Vec<f32> = (0..cout * cin * 9).map(|_| rng.next_f32() - 0.5).collect();
    let conv = Conv { cout, cin, k: 3, stride: 1, pad: 1, w, b: vec![0.1; cout] };
    let x: Vec<f32> = (0..n * cin * s * s).map(|_| rng.next_f32()).collect();
    let g = GpuConv::upload(ctx, &conv, "bench conv").expect("upload");
    let xb = GpuBuffer::from_slice(ctx, "x", &x).expect("x");
    let yb = GpuBuffer::<f32>::zeroed(ctx, "y", n * cout * s * s).expect("y");
    let flop = 2 * g.macs(s, s) * n as u64;
    let act = Act::from_f32(cin, s, s, &x);
    let mut grp = small_group(c, &format!("conv3x3_{cin}to{cout}_{s}x{s}"));
    grp.throughput(Throughput::Elements(flop));
    grp.bench_function("gpu_tiled", |b| b.iter(|| conv_once(ctx, ConvKernel::Tiled, &g, &xb, &yb, s, n)));
    grp.bench_function("gpu_naive", |b| b.iter(|| conv_once(ctx, ConvKernel::Naive, &g, &xb, &yb, s, n)));
    grp.bench_function("cpu_f32_sgemm", |b| b.iter(|| cpu_sgemm_conv(&conv, &x, s)));
    grp.bench_function("cpu_f64_reference", |b| b.iter(|| cpu::conv2d(&act, &conv)));
    grp.finish();
    let tt = time_once(true, &mut || conv_once(ctx, ConvKernel::Tiled, &g, &xb, &yb, s, n));
    let tn = time_once(true, &mut || conv_once(ctx, ConvKernel::Naive, &g, &xb, &yb, s, n));
    let ts = time_once(true, &mut || {
        cpu_sgemm_conv(&conv, &x, s);
    });
    let tc = time_once(false, &mut || {
        cpu::conv2d(&act, &conv);
    });
    let gf = |t: f64| flop as f64 / t / 1e9;
    println!(
        "conv {cin}→{cout} 3×3 at {s}² on {}: {:.3} GFLOP; GPU tiled {:.2} GFLOP/s, GPU naive {:.2} GFLOP/s \
         (tiled/naive {:.2}×); CPU f32 sgemm {:.2} GFLOP/s (tiled/sgemm {:.2}×), CPU f64 reference {:.2} GFLOP/s \
         (tiled/f64 {:.2}×)",
        ctx.info.name,
        flop as f64 / 1e9,
        gf(tt),
        gf(tn),
        tn / tt,
        gf(ts),
        ts / tt,
        gf(tc),
        tc / tt
    );
}

fn bench_forward(c: &mut Criterion) {
    let ctx = GpuContext::shared().expect("GPU");
    // (members N, crops B, side) of the table.
    let mut cases: Vec<(usize, usize, usize)> =
        if full() { vec![(1, 1, 64), (5, 1, 64), (10, 1, 64), (1, 4, 64), (1, 1, 224)] } else { vec![(1, 1, 32)] };
    if full() && big() {
        cases.extend([(10, 5, 64), (5, 1, 224), (10, 1, 224), (1, 5, 224)]);
    }
    let max_n = cases.iter().map(|c| c.0).max().unwrap_or(1);
    let members: Vec<_> = (0..max_n as u32).map(|m| init::init_member(7, m, 1)).collect();
    let pixels: Vec<f32> = {
        let mut rng = CounterRng::new(5, [0; 3]);
        (0..3 * 224 * 224).map(|_| rng.next_f32() * 4.0 - 2.0).collect()
    };
    let run = |ens: &Ensemble, crops: &[Crop]| {
        ens.forward(ctx, crops).expect("forward");
        ctx.wait().expect("wait");
    };
    // Criterion on the smallest case (N = 1, B = 1).
    let (res0, ens1) = (cases[0].2, Ensemble::new(ctx, &members[..1]).expect("upload"));
    let crop0 = [Crop { object: 0, input: &pixels[..3 * res0 * res0] }];
    let mut grp = small_group(c, "query_net_forward");
    grp.throughput(Throughput::Elements(ens1.flops_per_crop(res0)));
    grp.bench_function(format!("N1_B1_{res0}px"), |b| b.iter(|| run(&ens1, &crop0)));
    grp.finish();
    // The CPU baseline: the f64 reference, one member on one crop at the smallest side.
    let t_cpu = time_once(false, &mut || {
        cpu::query_net(&members[0], 0, &Act::from_f32(3, res0, res0, crop0[0].input));
    });
    let cpu_gflops = ens1.flops_per_crop(res0) as f64 / t_cpu / 1e9;
    println!(
        "CPU f64 reference, 1 member × 1 crop at {res0}²: {:.2} GFLOP in {t_cpu:.2} s = {cpu_gflops:.2} GFLOP/s",
        ens1.flops_per_crop(res0) as f64 / 1e9
    );
    println!("| N members | B crops | side | GFLOP | seconds | GFLOP/s | ratio to CPU f64 | chunks | workspace MB |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (n, b, res) in cases {
        let ens = Ensemble::new(ctx, &members[..n]).expect("upload");
        let crops: Vec<Crop> = (0..b).map(|_| Crop { object: 0, input: &pixels[..3 * res * res] }).collect();
        let flop = ens.flops_per_crop(res) * (n * b) as u64;
        // Warm-up on a 32² crop (first use of the members' buffers), then one timed call.
        if full() {
            run(&ens, &[Crop { object: 0, input: &pixels[..3 * 32 * 32] }]);
        }
        let s = time_once(false, &mut || run(&ens, &crops));
        let est = ens.memory_estimate(ctx, res, b).expect("estimate");
        let gflops = flop as f64 / s / 1e9;
        println!(
            "| {n} | {b} | {res}² | {:.1} | {s:.2} | {gflops:.2} | {:.2}× | {} | {:.1} |",
            flop as f64 / 1e9,
            gflops / cpu_gflops,
            est.chunks,
            est.workspace_bytes as f64 / 1e6
        );
    }
    for res in [64, 224] {
        let est = ens1.memory_estimate(ctx, res, 1).expect("estimate");
        println!(
            "memory per member at {res}²: weights {:.1} MB (1 object), workspace {:.1} MB per crop, outputs {:.2} MB \
             per crop; {:.1} GFLOP per crop",
            est.weights_bytes as f64 / 1e6,
            est.workspace_bytes_per_crop as f64 / 1e6,
            (13 * res * res * 4) as f64 / 1e6,
            ens1.flops_per_crop(res) as f64 / 1e9
        );
    }
}

fn bench_keys(c: &mut Criterion) {
    let ctx = GpuContext::shared().expect("GPU");
    let m = if full() { 50_000 } else { 1_000 };
    let member = init::init_member(7, 0, 1);
    let ens = Ensemble::new(ctx, std::slice::from_ref(&member)).expect("upload");
    let mut rng = CounterRng::new(3, [0; 3]);
    let pts: Vec<f32> = (0..3 * m).map(|_| rng.next_f32() * 1.1 - 0.55).collect();
    let flop_per_point = 2 * ens.keys[0][0].macs_per_point();
    // Criterion on a tenth of the points (the 50k run is timed once below).
    let sub = &pts[..3 * (m / 10)];
    let mut grp = small_group(c, format!("keys_{}_points", m / 10).as_str());
    grp.throughput(Throughput::Elements(flop_per_point * (m / 10) as u64));
    grp.bench_function("gpu_tiled", |b| {
        b.iter(|| {
            ens.keys(ctx, 0, sub).expect("keys");
            ctx.wait().expect("wait")
        })
    });
    grp.bench_function("cpu_f64_reference", |b| b.iter(|| cpu::siren(&member.sirens[0], sub)));
    grp.finish();
    let tg = time_once(false, &mut || {
        ens.keys(ctx, 0, &pts).expect("keys");
        ctx.wait().expect("wait");
    });
    let tc = time_once(false, &mut || {
        cpu::siren(&member.sirens[0], sub);
    }) * 10.0;
    let flop = flop_per_point * m as u64;
    println!(
        "keys for {m} points: {:.2} GFLOP ({:.3} MFLOP per point); GPU {tg:.2} s ({:.2} GFLOP/s), CPU f64 reference \
         {tc:.2} s (extrapolated from a tenth; {:.2} GFLOP/s), GPU/CPU {:.2}×",
        flop as f64 / 1e9,
        flop_per_point as f64 / 1e6,
        flop as f64 / tg / 1e9,
        flop as f64 / tc / 1e9,
        tc / tg
    );
}

fn bench_cpu(c: &mut Criterion) {
    let sgemm = cpu_nets::measure_sgemm(if full() { 1024 } else { 128 }, if full() { 10 } else { 2 }).expect("sgemm");
    println!(
        "CPU SGEMM through burn-flex, {n}×{n} f32, best of {}: {:.1} GFLOP/s ({} threads)",
        sgemm.reps,
        sgemm.gflops,
        sgemm.threads,
        n = sgemm.n
    );
    // (members N, crops B, side): the WGSL table's cases, and the goal case 10 × 1 at 224² (seconds on a CPU).
    let cases: Vec<(usize, usize, usize)> = if full() {
        vec![(1, 1, 64), (5, 1, 64), (10, 1, 64), (1, 4, 64), (1, 1, 224), (10, 1, 224)]
    } else {
        vec![(1, 1, 32), (2, 1, 32)]
    };
    let max_n = cases.iter().map(|c| c.0).max().unwrap_or(1);
    let members: Vec<_> = (0..max_n as u32).map(|m| init::init_member(7, m, 1)).collect();
    let pixels = cpu_nets::bench_input(224);
    let (res0, ens1) = (cases[0].2, CpuEnsemble::new(&members[..1]).expect("cpu ensemble"));
    let crop0 = [Crop { object: 0, input: &pixels[..3 * res0 * res0] }];
    let mut grp = small_group(c, "query_net_forward_cpu");
    grp.throughput(Throughput::Elements(cpu_nets::query_net_flops(&members[0], res0)));
    grp.bench_function(format!("N1_B1_{res0}px"), |b| b.iter(|| ens1.forward(&crop0).expect("forward")));
    grp.finish();
    println!("| N members | B crops | side | GFLOP | seconds | GFLOP/s | of SGEMM | floor (s) | ×floor |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (n, b, res) in cases {
        let ens = CpuEnsemble::new(&members[..n]).expect("cpu ensemble");
        let crops: Vec<Crop> = (0..b).map(|_| Crop { object: 0, input: &pixels[..3 * res * res] }).collect();
        let flop = (cpu_nets::query_net_flops(&members[0], res) * (n * b) as u64) as f64;
        let s = cpu_nets::time_forward(&ens, &crops, if full() { 2 } else { 1 }).expect("forward");
        let floor = flop / (sgemm.gflops * 1e9);
        println!(
            "| {n} | {b} | {res}² | {:.1} | {s:.3} | {:.1} | {:.0} % | {floor:.3} | {:.2} |",
            flop / 1e9,
            flop / s / 1e9,
            100.0 * floor / s,
            s / floor
        );
    }
    let m = if full() { 50_000 } else { 1_000 };
    let mut rng = CounterRng::new(3, [0; 3]);
    let pts: Vec<f32> = (0..3 * m).map(|_| rng.next_f32() * 1.1 - 0.55).collect();
    let mut grp = small_group(c, format!("keys_cpu_{m}_points").as_str());
    let flop = cpu_nets::key_flops_per_point(&members[0].sirens[0]) * m as u64;
    grp.throughput(Throughput::Elements(flop));
    grp.bench_function("burn_flex", |b| b.iter(|| ens1.keys(0, 0, &pts).expect("keys")));
    grp.finish();
    let s = cpu_nets::time_keys(&ens1, &pts, 2).expect("keys");
    println!(
        "CPU keys for {m} points: {:.2} GFLOP in {s:.3} s = {:.1} GFLOP/s ({:.0} % of SGEMM)",
        flop as f64 / 1e9,
        flop as f64 / s / 1e9,
        100.0 * flop as f64 / s / 1e9 / sgemm.gflops
    );
}

criterion_group!(benches, bench_conv, bench_forward, bench_keys, bench_cpu);
criterion_main!(benches);
