//! The benchmark harness behind `posemble bench`: measures the device's peaks (FMA throughput and copy
//! bandwidth, src/bench/peak.wgsl), then each pipeline stage for N members — networks, correspondence (log Z),
//! sampling, P3P, scoring, refinement, ensemble statistics, the whole pipeline per detection — and sets every
//! measured time against its floor: max(FLOPs / peak FLOP/s, bytes / peak B/s), FLOPs and bytes counted from the
//! stage's sizes (formulas in [`floors`]). The networks run on both backends: WGSL rows against the device's
//! peaks, CPU-backend rows (burn-flex) against this CPU's SGEMM rate measured in the same run ([`cpu_nets`]), with
//! the issue-13 goal row (10 members, one 224² crop, w = 1, within 3× of that floor) in the full run.

pub mod cpu_nets;
pub mod pipeline;

use crate::engine::Detection;
use crate::gpu::launch::{Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::split::workgroup_grid;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::io::models::ModelSet;
use crate::render::{RenderItem, RenderOptions, Renderer};
use crate::{Error, Intrinsics, Pose, Result};
use nalgebra::Vector3;
use std::time::Instant;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PeakParams {
    len: u32,
    iters: u32,
    _pad0: u32,
    _pad1: u32,
}

/// The Rust twin of peak.wgsl's uniform.
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    vec![crate::gpu::layout::gpu_twin!(PeakParams, "bench/peak.wgsl", "Params", [len, iters, _pad0, _pad1])]
}

/// FLOP per thread and round of `fma_chain` (two vec4 fmas).
pub const FLOP_PER_ROUND: u64 = 16;

fn peak_kernel(ctx: &GpuContext, entry: &'static str) -> std::sync::Arc<crate::gpu::pipeline::Kernel> {
    let name = if entry == "copy" { "bench/peak copy" } else { "bench/peak fma" };
    ctx.pipelines.kernel(
        &ctx.device,
        name,
        crate::gpu::shaders::BENCH_PEAK,
        entry,
        &[Binding::StorageRead, Binding::StorageReadWrite, Binding::Uniform],
    )
}

/// Runs `fma_chain` (`iters` rounds) or `copy` (`iters` ignored) over `src` into `dst`; waits for the queue.
pub fn peak_gpu(
    ctx: &GpuContext,
    src: &GpuBuffer<[f32; 4]>,
    dst: &GpuBuffer<[f32; 4]>,
    iters: u32,
    copy: bool,
) -> Result<()> {
    if src.len() != dst.len() || src.is_empty() {
        return Err(Error::shape("peak buffers", &[src.len()], &[dst.len()]));
    }
    let groups = (src.len() as u32).div_ceil(64);
    let grid = workgroup_grid(groups, &ctx.work_limits);
    let k = peak_kernel(ctx, if copy { "copy" } else { "fma_chain" });
    let p = PeakParams { len: src.len() as u32, iters, _pad0: 0, _pad1: 0 };
    let bufs = [Bind::whole(&src.buffer), Bind::whole(&dst.buffer)];
    crate::gpu::launch::dispatch(ctx, &k, "bench peak", &bufs, &p, Groups::Xy(grid.0, grid.1))?;
    ctx.wait()
}

/// The CPU twin of `fma_chain` (f32 `mul_add`, as WGSL's fma).
pub fn fma_chain_cpu(src: &[[f32; 4]], iters: u32) -> Vec<[f32; 4]> {
    let m = [0.999f32, 0.998, 0.997, 0.996];
    let c = [0.001f32, 0.002, 0.003, 0.004];
    src.iter()
        .map(|s| {
            let mut a = *s;
            let mut b = [s[3], s[2], s[1], s[0]];
            for _ in 0..iters {
                for j in 0..4 {
                    a[j] = a[j].mul_add(m[j], c[j]);
                    b[j] = b[j].mul_add(m[j], c[j]);
                }
            }
            [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
        })
        .collect()
}

/// Measured device peaks.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Peaks {
    /// f32 FMA throughput, GFLOP/s.
    pub gflops: f64,
    /// Copy bandwidth (read + write), GB/s.
    pub gbytes_per_s: f64,
}

/// Best of three runs of each peak kernel over `n` vec4 elements.
pub fn measure_peaks(ctx: &GpuContext, n: usize, iters: u32) -> Result<Peaks> {
    let src = GpuBuffer::from_slice(ctx, "peak src", &vec![[0.5f32; 4]; n])?;
    let dst = GpuBuffer::<[f32; 4]>::zeroed(ctx, "peak dst", n)?;
    let best = |copy: bool| -> Result<f64> {
        peak_gpu(ctx, &src, &dst, iters, copy)?;
        let mut b = f64::INFINITY;
        for _ in 0..3 {
            let t = Instant::now();
            peak_gpu(ctx, &src, &dst, iters, copy)?;
            b = b.min(t.elapsed().as_secs_f64());
        }
        Ok(b)
    };
    let t_fma = best(false)?;
    let t_copy = best(true)?;
    Ok(Peaks {
        gflops: (n as u64 * iters as u64 * FLOP_PER_ROUND) as f64 / t_fma / 1e9,
        gbytes_per_s: (n * 32) as f64 / t_copy / 1e9,
    })
}

/// Sizes of one benchmark run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchConfig {
    /// Member counts.
    pub members: Vec<usize>,
    /// Crop side of the network forward, px.
    pub nets_res_px: usize,
    /// Crop side of the pipeline (correspondence grid = res/3), px.
    pub res_px: u32,
    /// Surface samples m.
    pub surface_samples: usize,
    /// Hypotheses per member.
    pub n_hyp: usize,
    /// Run the networks stage (WGSL forward and keys; with `cpu_nets`, the CPU backend's too).
    pub nets: bool,
    /// Run the CPU backend's rows (and the SGEMM measurement) next to the WGSL ones.
    pub cpu_nets: bool,
    /// Points of the key rows (surface samples in the unit ball); kept below m because WGSL keys on a CPU
    /// driver cost seconds per thousand points.
    pub key_points: usize,
    /// Members of the goal row (10 in the full run; 0 skips it): one 224² crop at w = 1 on the CPU backend.
    pub goal_members: usize,
    /// Detections per image B of the transfer rows (each N runs every B).
    pub detections: Vec<usize>,
    /// Seed.
    pub seed: u64,
}

/// Most member counts one bench run measures.
pub const MAX_BENCH_MEMBER_COUNTS: usize = 16;

impl BenchConfig {
    /// Checks every size against the engine's bounds ([`crate::engine::limits`]): 1..=16 member counts, each
    /// 1..=64; crop sides 1..=1024 px (the network's a multiple of 32); surface samples and key points 4..=2¹⁸;
    /// goal members 0 (off) or 1..=64; hypotheses 1..=65 535.
    pub fn validate(&self) -> Result<()> {
        use crate::engine::limits;
        if self.members.is_empty() || self.members.len() > MAX_BENCH_MEMBER_COUNTS {
            return Err(Error::invalid(
                "bench members",
                format!("{} member counts: need 1..={MAX_BENCH_MEMBER_COUNTS}", self.members.len()),
            ));
        }
        for &n in &self.members {
            limits::check_members("bench members", n)?;
        }
        let nets_res = u32::try_from(self.nets_res_px).unwrap_or(u32::MAX);
        limits::check_res_px("bench network crop side (nets_res_px)", nets_res, true)?;
        limits::check_res_px("bench crop side (res_px)", self.res_px, false)?;
        limits::check_surface_samples("bench surface samples", self.surface_samples)?;
        limits::check_surface_samples("bench key points", self.key_points)?;
        if self.goal_members > 0 {
            limits::check_members("bench goal members", self.goal_members)?;
        }
        if self.detections.is_empty() || self.detections.len() > MAX_BENCH_MEMBER_COUNTS {
            return Err(Error::invalid("bench detections", format!("{} counts: need 1..=16", self.detections.len())));
        }
        for &b in &self.detections {
            limits::check_detections("bench detections per image", b)?;
        }
        limits::check_hypotheses("bench hypotheses (n_hyp)", self.n_hyp)
    }

    /// The full sizes: SurfEmb's (224 px crops, m = 50 000, 10 000 hypotheses), networks at 64 px.
    pub fn full() -> Self {
        BenchConfig {
            members: vec![1, 5, 10],
            nets_res_px: 64,
            res_px: 224,
            surface_samples: 50_000,
            n_hyp: 10_000,
            nets: true,
            cpu_nets: true,
            key_points: 5000,
            goal_members: 10,
            detections: vec![1, 4, 16],
            seed: 0,
        }
    }

    /// Small sizes that finish in about a minute on a CPU driver (what CI runs so the harness cannot rot).
    pub fn quick() -> Self {
        BenchConfig {
            members: vec![1, 2],
            nets_res_px: 32,
            res_px: 64,
            surface_samples: 2000,
            n_hyp: 256,
            nets: true,
            cpu_nets: true,
            key_points: 1000,
            goal_members: 0,
            detections: vec![1, 4],
            seed: 0,
        }
    }
}

/// One line of the table.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StageRow {
    /// Stage name.
    pub stage: String,
    /// Members N.
    pub members: usize,
    /// Measured seconds (per detection for pipeline stages).
    pub seconds: f64,
    /// Work items per second in `unit`.
    pub throughput: f64,
    /// What `throughput` counts.
    pub unit: String,
    /// Counted FLOPs (0 when not counted).
    pub flops: f64,
    /// Counted bytes moved (0 when not counted).
    pub bytes: f64,
    /// max(FLOPs / peak, bytes / bandwidth), seconds (None for host stages).
    pub floor_s: Option<f64>,
    /// seconds / floor.
    pub ratio_to_floor: Option<f64>,
    /// What the floor divides by: "device" (the measured FMA and copy peaks), "cpu sgemm" (the CPU's SGEMM rate,
    /// FLOPs only) or "" (no floor).
    pub floor_basis: String,
}

/// The whole report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchReport {
    /// Adapter name.
    pub adapter: String,
    /// Peaks measured first.
    pub peaks: Peaks,
    /// Sizes.
    pub config: BenchConfig,
    /// One row per stage and N.
    pub rows: Vec<StageRow>,
    /// The CPU backend's SGEMM rate and goal row (None without `cpu_nets`).
    pub cpu: Option<cpu_nets::CpuReport>,
    /// Per N and B: one image's submissions, readbacks, bytes and times.
    pub transfers: Vec<pipeline::TransferRow>,
}

/// FLOP and byte counts of each stage (the floors' numerators).
pub mod floors {
    /// log Z over n cells × m keys: one 12-D dot (24 FLOP) + exp/accumulate (~2) per pair; keys and queries read
    /// once.
    pub fn logz(cells: f64, m: f64) -> (f64, f64) {
        (cells * m * 26.0, (m * 12.0 + cells * 14.0) * 4.0)
    }
    /// Sampling as implemented: each of the 4 draws of a hypothesis evaluates its cell's m weights (26 FLOP).
    pub fn sample(n_hyp: f64, m: f64) -> (f64, f64) {
        (n_hyp * 4.0 * m * 26.0, n_hyp * 4.0 * 8.0)
    }
    /// Lambda Twist + 4th-point check: ~1 000 FLOP per 4-point set (counted from the solver's operations, rounded);
    /// 4 (cell, sample) pairs in, one 12-float pose out.
    pub fn p3p(n_hyp: f64) -> (f64, f64) {
        (n_hyp * 1000.0, n_hyp * (32.0 + 64.0))
    }
    /// Scoring: per hypothesis and surface sample a rigid transform (18), projection (6), normal test (6) and the
    /// 12-D dot of the covered cell (24); points, normals and keys read once per batch.
    pub fn score(n_hyp: f64, m: f64) -> (f64, f64) {
        (n_hyp * m * 54.0, m * 18.0 * 4.0)
    }
}

pub(crate) fn row(
    stage: &str,
    members: usize,
    seconds: f64,
    work: f64,
    unit: &str,
    fb: (f64, f64),
    peaks: &Peaks,
) -> StageRow {
    let floor = if fb.0 > 0.0 || fb.1 > 0.0 {
        Some((fb.0 / (peaks.gflops * 1e9)).max(fb.1 / (peaks.gbytes_per_s * 1e9)))
    } else {
        None
    };
    StageRow {
        stage: stage.into(),
        members,
        seconds,
        throughput: work / seconds.max(1e-12),
        unit: unit.into(),
        flops: fb.0,
        bytes: fb.1,
        floor_s: floor,
        ratio_to_floor: floor.map(|f| seconds / f.max(1e-15)),
        floor_basis: if floor.is_some() { "device".into() } else { String::new() },
    }
}

/// A CPU-backend row: floor = FLOPs / the SGEMM rate; throughput in GFLOP/s.
fn cpu_row(stage: &str, members: usize, seconds: f64, flops: f64, sgemm: &cpu_nets::SgemmPeak) -> StageRow {
    let floor = flops / (sgemm.gflops * 1e9);
    StageRow {
        stage: stage.into(),
        members,
        seconds,
        throughput: flops / 1e9 / seconds.max(1e-12),
        unit: "GFLOP/s".into(),
        flops,
        bytes: 0.0,
        floor_s: Some(floor),
        ratio_to_floor: Some(seconds / floor.max(1e-15)),
        floor_basis: "cpu sgemm".into(),
    }
}

/// A fixed test image: the shipped LM-O object 5 rendered at 700 mm in a 640×480 LM-O camera.
fn scene(ctx: &GpuContext, renderer: &Renderer, models: &ModelSet) -> Result<(image::RgbImage, Intrinsics, Detection)> {
    let model = models.models.first().ok_or_else(|| Error::invalid("bench models", "no model"))?;
    let mesh = crate::render::GpuMesh::new(ctx, &model.mesh, "bench")?;
    let k = Intrinsics::new(572.4114, 573.57043, 325.2611, 242.04899)?;
    let pose =
        Pose::new(crate::geometry::rotation::matrix_from_euler_xyz([2.2, -0.4, 0.9]), Vector3::new(8.0, -5.0, 700.0));
    let out = renderer.render(
        ctx,
        &[RenderItem { mesh: &mesh, pose, instance_id: 1, albedo: [0.7; 3] }],
        &k,
        640,
        480,
        &RenderOptions::default(),
    )?;
    let mask = out.visible_mask(1);
    let b = crate::synth::scene::bbox_of(
        mask.iter().enumerate().filter(|(_, &m)| m).map(|(i, _)| ((i % 640) as i64, (i / 640) as i64)),
    );
    let rgb = image::RgbImage::from_raw(640, 480, out.rgb.iter().flatten().copied().collect())
        .ok_or_else(|| Error::invalid("bench image", "size"))?;
    let det = Detection { obj_id: model.id, bbox_xywh_px: b.map(|x| x as f64), score: 1.0, gt_pose: Some(pose) };
    Ok((rgb, k, det))
}

/// Runs the harness. `models` must hold at least one object (the first is used). `log` gets progress lines.
pub fn run_bench(
    ctx: &GpuContext,
    models: &ModelSet,
    cfg: &BenchConfig,
    mut log: impl FnMut(&str),
) -> Result<BenchReport> {
    cfg.validate()?;
    log("peaks");
    let peaks = measure_peaks(ctx, 1 << 16, 256)?;
    let renderer = Renderer::new(ctx)?;
    let (rgb, k, det) = scene(ctx, &renderer, models)?;
    let mut rows = Vec::new();
    let mut transfers = Vec::new();
    let cpu = if cfg.nets && cfg.cpu_nets {
        log("cpu sgemm");
        let reps = if cfg.goal_members > 0 { 10 } else { 3 };
        Some(cpu_nets::CpuReport { sgemm: cpu_nets::measure_sgemm(1024, reps)?, goal: None })
    } else {
        None
    };
    // Every N shares the first members (SurfEmb's widths, one object); the goal row uses them too.
    let max_n = cfg.members.iter().copied().max().unwrap_or(0).max(if cpu.is_some() { cfg.goal_members } else { 0 });
    let weights: Vec<_> = if cfg.nets {
        (0..max_n).map(|m| crate::nets::init::init_member(cfg.seed, m as u32, 1)).collect()
    } else {
        Vec::new()
    };
    for &n in &cfg.members {
        if cfg.nets {
            log(&format!("nets N={n}"));
            nets_rows(ctx, cfg, &weights[..n], &peaks, cpu.as_ref().map(|c| &c.sgemm), &mut rows)?;
        }
        log(&format!("pipeline N={n}"));
        pipeline::pipeline_rows(ctx, models, cfg, &peaks, (&rgb, &k, &det), n, &mut rows, &mut transfers)?;
    }
    let mut cpu = cpu;
    if let Some(c) = cpu.as_mut().filter(|_| cfg.goal_members > 0) {
        log(&format!("cpu goal: {} members, one 224² crop, w = 1", cfg.goal_members));
        let g = cpu_nets::goal_row(&weights[..cfg.goal_members], 224, 2, &c.sgemm)?;
        rows.push(cpu_row("nets forward 224² cpu (goal)", g.members, g.seconds, g.flops, &c.sgemm));
        c.goal = Some(g);
    }
    Ok(BenchReport { adapter: ctx.info.name.clone(), peaks, config: cfg.clone(), rows, cpu, transfers })
}

/// The network rows for the members `weights`: the forward of one `nets_res_px`² crop and the keys of
/// `key_points` points, on WGSL (floors from the device peaks) and, given the SGEMM rate, on the CPU backend.
fn nets_rows(
    ctx: &GpuContext,
    cfg: &BenchConfig,
    weights: &[crate::nets::MemberWeights],
    peaks: &Peaks,
    sgemm: Option<&cpu_nets::SgemmPeak>,
    rows: &mut Vec<StageRow>,
) -> Result<()> {
    let n = weights.len();
    let ens = crate::nets::Ensemble::new(ctx, weights)?;
    let r = cfg.nets_res_px;
    let input = cpu_nets::bench_input(r);
    let crops = [crate::nets::Crop { object: 0, input: &input }];
    ens.forward(ctx, &crops)?.read(ctx)?;
    let t = Instant::now();
    ens.forward(ctx, &crops)?.read(ctx)?;
    let s = t.elapsed().as_secs_f64();
    let flops = ens.flops_per_crop(r) as f64 * n as f64;
    let bytes: f64 = ens.memory(ctx).weights_bytes_per_member.iter().sum::<u64>() as f64;
    rows.push(row(&format!("nets forward {r}² wgsl"), n, s, flops / 1e9, "GFLOP/s", (flops, bytes), peaks));
    // Keys of the surface samples (points in the unit ball, as normalised samples are).
    let m = cfg.key_points;
    let mut rng = crate::rng::CounterRng::new(cfg.seed, [0xe5, m as u32, 0]);
    let points: Vec<f32> = (0..3 * m).map(|_| rng.next_f32() * 1.2 - 0.6).collect();
    let key_flops: f64 = weights.iter().map(|w| (cpu_nets::key_flops_per_point(&w.sirens[0]) * m as u64) as f64).sum();
    let run_keys = |pts: &[f32]| -> Result<()> {
        ens.keys(ctx, 0, pts)?;
        ctx.wait()
    };
    run_keys(&points[..3 * m.min(64)])?; // warm-up: the pipelines, not the work
    let t = Instant::now();
    run_keys(&points)?;
    let s = t.elapsed().as_secs_f64();
    let key_bytes = (n * m * (3 + crate::nets::weights::EMB_DIM) * 4) as f64;
    rows.push(row(&format!("keys {m} pts wgsl"), n, s, key_flops / 1e9, "GFLOP/s", (key_flops, key_bytes), peaks));
    if let Some(sg) = sgemm {
        let cpu = crate::nets::cpu_backend::CpuEnsemble::new(weights)?;
        let s = cpu_nets::time_forward(&cpu, &crops, 3)?;
        let cpu_flops: f64 = weights.iter().map(|w| cpu_nets::query_net_flops(w, r) as f64).sum();
        rows.push(cpu_row(&format!("nets forward {r}² cpu"), n, s, cpu_flops, sg));
        let s = cpu_nets::time_keys(&cpu, &points, 3)?;
        rows.push(cpu_row(&format!("keys {m} pts cpu"), n, s, key_flops, sg));
    }
    Ok(())
}

impl BenchReport {
    /// The table as fixed-width text.
    pub fn table(&self) -> String {
        let mut s = format!(
            "adapter: {}\npeaks: {:.2} GFLOP/s (fma), {:.2} GB/s (copy)\n",
            self.adapter, self.peaks.gflops, self.peaks.gbytes_per_s
        );
        if let Some(c) = &self.cpu {
            s += &format!(
                "cpu: SGEMM {:.1} GFLOP/s (burn-flex, {n}×{n}·{n}×{n} f32, best of {}, {} threads); rows marked cpu: \
                 floor = FLOPs / SGEMM, their ×floor is the inverse of their share of the SGEMM rate\n",
                c.sgemm.gflops,
                c.sgemm.reps,
                c.sgemm.threads,
                n = c.sgemm.n
            );
        }
        s += &format!(
            "{:<32} {:>3} {:>11} {:>14} {:<18} {:>11} {:>9}\n",
            "stage", "N", "time (ms)", "throughput", "unit", "floor (ms)", "×floor"
        );
        for r in &self.rows {
            s += &format!(
                "{:<32} {:>3} {:>11.2} {:>14.3} {:<18} {:>11} {:>9}\n",
                r.stage,
                r.members,
                r.seconds * 1e3,
                r.throughput,
                r.unit,
                r.floor_s.map_or("-".into(), |f| format!("{:.3}", f * 1e3)),
                r.ratio_to_floor.map_or("-".into(), |x| format!("{x:.1}")),
            );
        }
        s += "per image (N members, B detections; the normal path, one hypothesis batch per image):\n";
        s += &pipeline::transfer_table(&self.transfers);
        if let Some(g) = self.cpu.as_ref().and_then(|c| c.goal.as_ref()) {
            s += &format!(
                "goal: {}-member forward of one {}² crop at w = {} on the CPU backend: {:.2} s (runs {:?} s) vs \
                 floor {:.2} s ({:.1} GFLOP / SGEMM) = {:.2}× floor; goal ≤ {}×: {}\n",
                g.members,
                g.res_px,
                g.width,
                g.seconds,
                g.runs_s.iter().map(|x| (x * 100.0).round() / 100.0).collect::<Vec<_>>(),
                g.floor_s,
                g.flops / 1e9,
                g.ratio_to_floor,
                cpu_nets::GOAL_RATIO,
                if g.met { "met" } else { "NOT met" }
            );
        }
        s
    }
}
