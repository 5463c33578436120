//! `posemble bench`: the stage-by-stage harness of `posemble::bench`, printed as a table, written as JSON.

use anyhow::Result;
use posemble::bench::{run_bench, BenchConfig, MAX_BENCH_MEMBER_COUNTS};
use posemble::engine::limits;
use posemble::gpu::GpuContext;
use posemble::io::models::ModelSet;
use posemble::Error;
use serde_json::{json, Value};
use std::path::PathBuf;

#[derive(clap::Args, Clone, Debug)]
pub struct BenchArgs {
    /// Small sizes, N ∈ {1, 2} (what CI runs so the harness cannot rot).
    #[arg(long)]
    pub quick: bool,
    /// Member counts, comma-separated, at most 16 counts, each 1..=64 (default 1,5,10; quick 1,2).
    #[arg(long, value_delimiter = ',')]
    pub members: Vec<usize>,
    /// Pipeline crop side, px, 1..=1024 (default 224; quick 64).
    #[arg(long)]
    pub res: Option<u32>,
    /// Surface samples m, 4..=262144 (default 50 000; quick 2 000).
    #[arg(long)]
    pub samples: Option<usize>,
    /// Hypotheses per member, 1..=65535 (default 10 000; quick 256).
    #[arg(long)]
    pub hypotheses: Option<usize>,
    /// Network crop side, px, a multiple of 32 in 32..=1024 (default 64; quick 32).
    #[arg(long)]
    pub nets_res: Option<usize>,
    /// Skip the network stage (both backends).
    #[arg(long)]
    pub no_nets: bool,
    /// Skip the CPU-backend rows (burn-flex) and the SGEMM measurement.
    #[arg(long)]
    pub no_cpu_nets: bool,
    /// Points of the key rows, 4..=262144 (default 5 000; quick 1 000).
    #[arg(long)]
    pub key_points: Option<usize>,
    /// Members of the CPU goal row (one 224² crop at w = 1 against 3× the SGEMM floor), 0..=64; 0 skips it
    /// (default 10; quick 0).
    #[arg(long)]
    pub goal_members: Option<usize>,
    /// Detections per image of the transfer rows, comma-separated, each 1..=256 (default 1,4,16; quick 1,4).
    #[arg(long, value_delimiter = ',')]
    pub detections: Vec<usize>,
    /// A models folder (its first object is benchmarked; default: the shipped LM-O object 5).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// JSON report.
    #[arg(long, default_value = "out/bench.json")]
    pub out: PathBuf,
}

pub fn bench(a: &BenchArgs) -> Result<Value> {
    let mut cfg = if a.quick { BenchConfig::quick() } else { BenchConfig::full() };
    if !a.members.is_empty() {
        if a.members.len() > MAX_BENCH_MEMBER_COUNTS {
            anyhow::bail!("--members: {} counts, at most {MAX_BENCH_MEMBER_COUNTS}", a.members.len());
        }
        for &n in &a.members {
            limits::check_members("--members", n)?;
        }
        cfg.members = a.members.clone();
    }
    if let Some(r) = a.res {
        limits::check_res_px("--res", r, false)?;
        cfg.res_px = r;
    }
    if let Some(m) = a.samples {
        limits::check_surface_samples("--samples", m)?;
        cfg.surface_samples = m;
    }
    if let Some(h) = a.hypotheses {
        limits::check_hypotheses("--hypotheses", h)?;
        cfg.n_hyp = h;
    }
    if let Some(r) = a.nets_res {
        limits::check_res_px("--nets-res", u32::try_from(r).unwrap_or(u32::MAX), true)?;
        cfg.nets_res_px = r;
    }
    if let Some(m) = a.key_points {
        limits::check_surface_samples("--key-points", m)?;
        cfg.key_points = m;
    }
    if let Some(g) = a.goal_members {
        if g > 0 {
            limits::check_members("--goal-members", g)?;
        }
        cfg.goal_members = g;
    }
    if !a.detections.is_empty() {
        cfg.detections = a.detections.clone();
    }
    cfg.nets = !a.no_nets;
    cfg.cpu_nets = !a.no_cpu_nets;
    cfg.validate()?;
    let models_dir =
        a.models.clone().unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/models/lmo"));
    let models = ModelSet::load(&models_dir)?;
    let ctx = GpuContext::shared()?;
    let t0 = std::time::Instant::now();
    let report = run_bench(ctx, &models, &cfg, |s| eprintln!("bench: {s} ({:.0} s)", t0.elapsed().as_secs_f64()))?;
    eprint!("{}", report.table());
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)?).map_err(|e| Error::io(&a.out, e))?;
    Ok(json!({ "json": a.out, "seconds": t0.elapsed().as_secs_f64(), "table": report.table(), "report": report }))
}
