//! `posemble merge` (shard folders → the whole run's folder) and `posemble report` (the reports of a finished run
//! folder, merged or not): thin layers over `engine::runner::merge_runs`/`finished_run` and `report::run_reports`.

use anyhow::Result;
use posemble::engine::runner::{finished_run, merge_runs};
use posemble::gpu::GpuContext;
use posemble::report::RunReportsConfig;
use posemble::Error;
use serde_json::{json, Value};
use std::path::PathBuf;

/// `posemble merge` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct MergeArgs {
    /// The shards' run folders (`posemble infer --shard I/N --out DIR`), in any order.
    #[arg(required = true, value_name = "RUN_DIRS")]
    pub runs: Vec<PathBuf>,
    /// The merged run folder (created): what a single-process run writes to its --out.
    #[arg(long)]
    pub out: PathBuf,
}

/// `posemble merge`.
pub fn merge(a: &MergeArgs) -> Result<Value> {
    let s = merge_runs(&a.runs, &a.out)?;
    Ok(json!({
        "out": a.out,
        "run": s.run,
        "shards": s.shards,
        "lines_left_out": s.lines_left_out,
        "next": "posemble report --run OUT (or posemble infer with the run's arguments and --out OUT)",
    }))
}
/// `posemble report` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct ReportArgs {
    /// A finished run folder (`posemble infer`/`estimate`, or `posemble merge`); the reports go into it.
    #[arg(long)]
    pub run: PathBuf,
    /// BOP dataset folder with the GT (default: the run's, from its run.json).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Split folder name (default: the run's).
    #[arg(long)]
    pub test_split: Option<String>,
    /// Models folder (default: DATASET/models_eval if present, else DATASET/models; the calibration reads
    /// DATASET/models/models_info.json).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Skip VSD in the BOP evaluation (faster; AR_VSD and AR are then null).
    #[arg(long)]
    pub no_vsd: bool,
}

/// `posemble report`: the reports `infer` writes (RUN/bop/, RUN/calibration/), from a finished run's CSVs, and
/// RUN/report.json with what is printed. The query calibration needs the engine: `posemble infer` with the run's
/// arguments on the folder runs no image and writes every report, that one included.
pub fn report(a: &ReportArgs) -> Result<Value> {
    let run = finished_run(&a.run)?;
    let cfg = RunReportsConfig {
        dataset: a.dataset.clone().unwrap_or(run.dataset),
        test_split: a.test_split.clone().unwrap_or(run.split),
        models: a.models.clone(),
        out: a.run.clone(),
        compute_vsd: !a.no_vsd,
    };
    let ctx = GpuContext::shared()?;
    let renderer = posemble::render::Renderer::new(ctx)?;
    let r = crate::infer::reports(ctx, &renderer, &cfg, &run.summary)?;
    let mut v = json!({ "run": run.summary, "dataset": cfg.dataset, "test_split": cfg.test_split });
    if let Value::Object(m) = serde_json::to_value(&r)? {
        for (k, x) in m {
            v[k] = x;
        }
    }
    let path = a.run.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v)?).map_err(|e| Error::io(&path, e))?;
    v["report_json"] = json!(path);
    Ok(v)
}
