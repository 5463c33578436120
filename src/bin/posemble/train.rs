//! `posemble train`: one SurfEmb member from a BOP `train_pbr`-style set (the library's [`posemble::train`]).

use anyhow::Result;
use posemble::gpu::GpuContext;
use posemble::train::optim::OptimConfig;
use posemble::train::trainer::{train, BnTraining, DatasetConfigSer, TrainConfig};
use serde_json::{json, Value};
use std::io::IsTerminal;
use std::path::PathBuf;

/// BatchNorm handling values.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum BnArg {
    /// SurfEmb: batch statistics, running statistics updated.
    Batch,
    /// Running statistics only (a deviation for tiny batches).
    Frozen,
}

/// `train` arguments. Defaults are SurfEmb's; every deviation is printed in the run's config.json and stored in
/// the checkpoint metadata.
#[derive(clap::Args, Clone, Debug)]
pub struct TrainArgs {
    /// BOP dataset folder with a train_pbr split and models/.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Models folder (default: DATASET/models).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Output folder (created): config.json, log.jsonl, val.jsonl, loss.png, checkpoint.safetensors,
    /// member.safetensors.
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the initialisation and of every data draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Width multiplier: 1 (SurfEmb), 0.5, 0.25 or 0.125.
    #[arg(long, default_value_t = 1.0)]
    pub width: f64,
    /// SIREN hidden width (SurfEmb: 256).
    #[arg(long, default_value_t = 256)]
    pub siren_hidden: usize,
    /// Crop side, px, a multiple of 32 (SurfEmb: 224).
    #[arg(long, default_value_t = 224)]
    pub res: u32,
    /// Crops per step (SurfEmb: 16).
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Optimizer steps (SurfEmb: 500000).
    #[arg(long, default_value_t = 500_000)]
    pub steps: u64,
    /// Positive pixels per crop (SurfEmb: 1024).
    #[arg(long, default_value_t = 1024)]
    pub n_pos: usize,
    /// Negative surface points per crop (SurfEmb: 1024).
    #[arg(long, default_value_t = 1024)]
    pub n_neg: usize,
    /// Key noise σ, normalised units (SurfEmb: 1e-3).
    #[arg(long, default_value_t = 1e-3)]
    pub key_noise: f64,
    /// lr of encoder and decoders (SurfEmb: 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    pub lr_cnn: f64,
    /// lr of the key nets (SurfEmb: 3e-5).
    #[arg(long, default_value_t = 3e-5)]
    pub lr_mlp: f64,
    /// Linear warm-up steps (SurfEmb: 2000).
    #[arg(long, default_value_t = 2000)]
    pub warmup: u64,
    /// BatchNorm: batch statistics (SurfEmb) or frozen.
    #[arg(long, value_enum, default_value_t = BnArg::Batch)]
    pub bn: BnArg,
    /// Turn the photometric augmentation off.
    #[arg(long)]
    pub no_augment: bool,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 625)]
    pub checkpoint_every: u64,
    /// Steps between validations (0: only at the end).
    #[arg(long, default_value_t = 625)]
    pub val_every: u64,
    /// Held-out crops per validation.
    #[arg(long, default_value_t = 16)]
    pub val_items: usize,
    /// Held-out instances (SurfEmb: 200; at most 10 % of the set).
    #[arg(long, default_value_t = 200)]
    pub val_instances: usize,
    /// visib_fract filter (SurfEmb: 0.1).
    #[arg(long, default_value_t = 0.1)]
    pub min_visib_fract: f64,
    /// px_count_visib filter (SurfEmb: 1024).
    #[arg(long, default_value_t = 1024)]
    pub min_px_visib: u64,
    /// Continue from OUT/checkpoint.safetensors (the same settings; --steps may grow).
    #[arg(long)]
    pub resume: bool,
}

impl TrainArgs {
    /// The library configuration.
    pub fn config(&self) -> TrainConfig {
        TrainConfig {
            seed: self.seed,
            width: self.width,
            siren_hidden: self.siren_hidden,
            res_px: self.res,
            batch: self.batch,
            steps: self.steps,
            n_pos: self.n_pos,
            n_neg: self.n_neg,
            key_noise: self.key_noise,
            optim: OptimConfig { lr_cnn: self.lr_cnn, lr_mlp: self.lr_mlp, warmup_steps: self.warmup },
            bn: match self.bn {
                BnArg::Batch => BnTraining::Batch,
                BnArg::Frozen => BnTraining::Frozen,
            },
            augment: !self.no_augment,
            checkpoint_every: self.checkpoint_every,
            val_every: self.val_every,
            val_items: self.val_items,
            dataset: DatasetConfigSer {
                split: "train_pbr".into(),
                min_visib_fract: self.min_visib_fract,
                min_px_count_visib: self.min_px_visib,
                val_instances: self.val_instances,
            },
        }
    }
}

/// Lists how `cfg` departs from SurfEmb's settings (printed, and in config.json as the whole config).
fn deviations(cfg: &TrainConfig) -> Vec<String> {
    let s = TrainConfig::default();
    let mut d = Vec::new();
    let mut note = |name: &str, ours: String, theirs: String| {
        if ours != theirs {
            d.push(format!("{name}: {ours} (SurfEmb {theirs})"));
        }
    };
    note("width", cfg.width.to_string(), s.width.to_string());
    note("siren_hidden", cfg.siren_hidden.to_string(), s.siren_hidden.to_string());
    note("res_px", cfg.res_px.to_string(), s.res_px.to_string());
    note("batch", cfg.batch.to_string(), s.batch.to_string());
    note("steps", cfg.steps.to_string(), s.steps.to_string());
    note("n_pos", cfg.n_pos.to_string(), s.n_pos.to_string());
    note("n_neg", cfg.n_neg.to_string(), s.n_neg.to_string());
    note("warmup_steps", cfg.optim.warmup_steps.to_string(), s.optim.warmup_steps.to_string());
    note("bn", format!("{:?}", cfg.bn), format!("{:?}", s.bn));
    note("augment", cfg.augment.to_string(), s.augment.to_string());
    note("init", "He normal encoder/decoder, SIREN uniform (the ensemble paper)".into(), "ImageNet encoder".into());
    d
}

pub fn run(a: &TrainArgs) -> Result<Value> {
    let cfg = a.config();
    cfg.validate()?;
    let dev = deviations(&cfg);
    for line in &dev {
        eprintln!("deviation from SurfEmb: {line}");
    }
    let ctx = GpuContext::new()?;
    let models = a.models.clone().unwrap_or_else(|| a.dataset.join("models"));
    let progress = std::io::stderr().is_terminal();
    let summary = train(&ctx, &a.dataset, &models, &a.out, &cfg, a.resume, progress)?;
    Ok(json!({ "out": a.out, "config": cfg, "deviations": dev, "summary": summary }))
}

/// `loss-plot` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct LossPlotArgs {
    /// Training run folders (each with the log.jsonl `posemble train` writes) or log.jsonl files.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Trailing mean over this many logged steps (1: raw per-step losses).
    #[arg(long, default_value_t = 50)]
    pub smooth: usize,
    /// Title (default: "N training runs").
    #[arg(long)]
    pub title: Option<String>,
}

/// `posemble loss-plot`: the loss curves of several training runs (the members of an ensemble) in one PNG, each
/// labelled "seed S" from its config.json when it has one.
pub fn loss_plot(a: &LossPlotArgs) -> Result<Value> {
    use posemble::report::loss_plot::{plot_loss_curves, read_loss_log, LossSeries};
    const MAX_RUNS: usize = 64;
    posemble::engine::limits::check_range("runs", a.runs.len() as u64, 1, MAX_RUNS as u64)?;
    let mut series: Vec<LossSeries> = Vec::new();
    for run in &a.runs {
        let (dir, log) =
            if run.is_dir() { (run.clone(), run.join("log.jsonl")) } else { (run.with_file_name(""), run.clone()) };
        let seed = std::fs::read_to_string(dir.join("config.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|v| v["seed"].as_u64());
        let label = match seed {
            Some(s) => format!("seed {s}"),
            None => dir.file_name().map_or_else(|| log.display().to_string(), |n| n.to_string_lossy().into_owned()),
        };
        series.push(read_loss_log(&log, &label, a.smooth)?);
    }
    let title = a
        .title
        .clone()
        .unwrap_or_else(|| format!("{} training runs (trailing mean of {} steps)", series.len(), a.smooth));
    plot_loss_curves(&a.out, &title, &series)?;
    let last: Vec<Value> = series
        .iter()
        .map(|s| {
            json!({ "label": s.label, "steps": s.nce.len(), "nce_loss_final": s.nce.last().map(|p| p.1),
                          "mask_loss_final": s.mask.last().map(|p| p.1) })
        })
        .collect();
    Ok(json!({ "png": a.out, "smooth_steps": a.smooth, "runs": last }))
}
