//! `posemble calibration-stages`: where calibration is lost along the pipeline (issue 17, part 4), a thin layer
//! over [`posemble::calibration::stage_sweep`] that writes OUT/stages.json, OUT/stages.md and the PNGs.

use crate::infer::{networks_source, NetsBackendArg};
use anyhow::Result;
use clap::Args;
use posemble::calibration::stage_plots::{plot_stages, stage_tables_markdown};
use posemble::calibration::stage_sweep::{progress_line, stage_sweep};
use posemble::calibration::stages::StageSweepConfig;
use posemble::engine::EngineConfig;
use posemble::gpu::GpuContext;
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use posemble::Error;
use serde_json::{json, Value};
use std::path::PathBuf;

/// `posemble calibration-stages` arguments.
#[derive(Args)]
pub struct StagesArgs {
    /// BOP dataset with GT (the simulated source fakes the networks from it; `--weights` runs real ones on it too).
    #[arg(long)]
    dataset: PathBuf,
    /// Split folder.
    #[arg(long, default_value = "test")]
    split: String,
    /// Models folder (default: DATASET/models).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Output folder (stages.json, stages.md, stages_ucs_*.png).
    #[arg(long)]
    out: PathBuf,
    /// Query noise σ_q of the members, comma-separated (keys have amplitude 2.5).
    #[arg(long, value_delimiter = ',', default_value = "0.3,1.0")]
    sigma_q: Vec<f64>,
    /// Wrong-correspondence fractions, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,0.2")]
    wrong: Vec<f64>,
    /// Members N, 2..=64.
    #[arg(long, default_value_t = 10)]
    members: usize,
    /// Most GT crops per setting.
    #[arg(long, default_value_t = 24)]
    max_detections: usize,
    /// Stop after this many images.
    #[arg(long)]
    max_images: Option<usize>,
    /// Most pixels per crop scored at the correspondence stage.
    #[arg(long, default_value_t = 64)]
    pixels_per_crop: usize,
    /// Crop side, px (default: the quick configuration's 96).
    #[arg(long)]
    res: Option<u32>,
    /// Hypotheses per member (default: the quick configuration's 600).
    #[arg(long)]
    hypotheses: Option<usize>,
    /// Surface samples per object (default: the quick configuration's 3 000).
    #[arg(long)]
    surface_samples: Option<usize>,
    /// Delta degrees of freedom of every std.
    #[arg(long, default_value_t = 0)]
    ddof: usize,
    /// Δp of UCS.
    #[arg(long, default_value_t = 0.1)]
    ucs_step: f64,
    /// Seed of the simulated source and the PIT draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also score trained members (SurfEmb .ckpt / .safetensors files or a folder, such as assets/members) on the
    /// same crops, as one more setting.
    #[arg(long)]
    weights: Vec<PathBuf>,
    /// obj_ids in the checkpoints' object order, comma-separated (default: the models' ids, sorted).
    #[arg(long, value_delimiter = ',')]
    object_ids: Vec<u32>,
    /// Where the networks run (`auto`, `wgsl`, `cpu`).
    #[arg(long, value_enum, default_value_t = NetsBackendArg::Auto)]
    nets_backend: NetsBackendArg,
}

/// Runs the sweep and writes its files; gives a summary.
pub fn calibration_stages(a: &StagesArgs) -> Result<Value> {
    let ds = BopDataset::open(&a.dataset, &a.split)?;
    let models = ModelSet::load(a.models.clone().unwrap_or_else(|| a.dataset.join("models")))?;
    let mut ec = EngineConfig::quick();
    if let Some(r) = a.res {
        ec.crop.res_px = r;
    }
    if let Some(h) = a.hypotheses {
        ec.estimator.n_hyp = h;
    }
    if let Some(m) = a.surface_samples {
        ec.surface_samples = m;
    }
    ec.stats.ddof = a.ddof;
    ec.validate()?;
    let cfg = StageSweepConfig {
        sigma_q: a.sigma_q.clone(),
        wrong_fraction: a.wrong.clone(),
        members: a.members,
        max_detections: a.max_detections,
        max_images: a.max_images,
        pixels_per_crop: a.pixels_per_crop,
        ucs_step: a.ucs_step,
        seed: a.seed,
    };
    let ctx = GpuContext::shared()?;
    let mut report = stage_sweep(ctx, &models, &ds, &ec, &cfg, &mut |line| eprintln!("posemble: {line}"))?;
    if !a.weights.is_empty() {
        let source = networks_source(ctx, &models, &a.weights, &a.object_ids, a.nets_backend, false)?;
        let names: Vec<String> = a.weights.iter().map(|p| p.display().to_string()).collect();
        let s = report.add_networks(ctx, &models, &ds, &ec, &cfg, source)?;
        s.label = format!("{}: {}", s.label.trim_end_matches(')'), names.join(", ")) + ")";
        eprintln!("posemble: {}", progress_line(s));
    }
    posemble::report::finite::check_finite("calibration stages", &report)?;
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let jp = a.out.join("stages.json");
    std::fs::write(&jp, serde_json::to_string_pretty(&report)?).map_err(|e| Error::io(&jp, e))?;
    let md = stage_tables_markdown(&report);
    let mp = a.out.join("stages.md");
    std::fs::write(&mp, &md).map_err(|e| Error::io(&mp, e))?;
    let pngs = plot_stages(&a.out, &report)?;
    Ok(json!({ "json": jp, "markdown": mp, "png": pngs, "settings": report.settings.len(), "table": md }))
}
