//! The reports of one engine run over a BOP split with GT, as `posemble infer` writes them beside its CSVs: the
//! BOP19 average recalls of every member and of the ensemble mean (also per domain, the paper's split), and the
//! calibration of the ensemble's spread per domain and representation, with the files behind them.
//!
//! The results are typed so a library caller reads fields, not JSON keys; the CLI's summary.json is their
//! serialisation ([`RunReports`] serialises to its `bop`, `bop_files`, `calibration` and `calibration_files`).
//! Takes the run's CSVs ([`RunSummary`]); the only GPU work is VSD's depth renders inside [`crate::bop::eval`],
//! on the caller's context.

mod bop;
mod calibration;

pub use bop::{evaluate_results_csv, ArSummary, BopRunReport, DomainArs, MeanStd, MembersMeanStd};
pub use calibration::{CalibrationFiles, DomainUcs};

use crate::calibration::evaluation::DomainReport;
use crate::engine::runner::RunSummary;
use crate::gpu::GpuContext;
use crate::io::bop::BopDataset;
use crate::io::models_info::read_models_info;
use crate::io::results_csv::read_results_csv;
use crate::render::Renderer;
use crate::Result;
use serde::Serialize;
use std::path::PathBuf;

/// What the reports read and where they go.
#[derive(Clone, Debug, PartialEq)]
pub struct RunReportsConfig {
    /// BOP dataset folder (with scene_gt.json, scene_gt_info.json and the targets file).
    pub dataset: PathBuf,
    /// Split folder name (`test`, `test_primesense` …).
    pub test_split: String,
    /// Models folder. None: the BOP evaluation takes `models_eval/` if present, else `models/` (as the toolkit
    /// does), and the calibration reads `DATASET/models/models_info.json` (the models the engine ran on).
    pub models: Option<PathBuf>,
    /// Output folder: the reports go to `OUT/bop/` and `OUT/calibration/`.
    pub out: PathBuf,
    /// Compute VSD (depth renders on the GPU); without it AR_VSD and AR are None.
    pub compute_vsd: bool,
}

impl RunReportsConfig {
    /// The models_info.json the calibration reads (symmetries for aligning the members).
    fn calibration_models_info(&self) -> PathBuf {
        self.models.clone().unwrap_or_else(|| self.dataset.join("models")).join("models_info.json")
    }
}

/// Everything the reports of a run found, and the files they wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunReports {
    /// BOP19 average recalls.
    pub bop: BopRunReport,
    /// The full BOP reports (`Infinity` for gated errors): `bop/member_NN.json` per member, then
    /// `ensemble_mean.json`, `ensemble_mean_in_domain.json` and `ensemble_mean_out_of_domain.json`.
    pub bop_files: Vec<PathBuf>,
    /// Pooled UCS per domain and representation.
    pub calibration: Vec<DomainUcs>,
    /// `calibration/uncertainty.json` and the reliability diagrams.
    pub calibration_files: CalibrationFiles,
    /// The full calibration reports (also in `calibration/uncertainty.json`; not in summary.json).
    #[serde(skip)]
    pub domains: Vec<DomainReport>,
    /// GT instances no member matched (also in `calibration/uncertainty.json`).
    #[serde(skip)]
    pub unmatched_gt_instances: usize,
}

/// Evaluates a finished run: BOP19 for each member CSV, the ensemble-mean CSV and its in-domain and
/// out-of-domain parts, then the calibration over the member CSVs. `progress(label, done, total)` follows each BOP
/// evaluation (labels `bop member NN`, `bop ensemble`, `bop ensemble in-domain` …). The dataset, the
/// models_info.json and every CSV are read before the first evaluation, so bad input fails at once, naming its
/// file.
pub fn run_reports(
    ctx: &GpuContext,
    renderer: &Renderer,
    cfg: &RunReportsConfig,
    summary: &RunSummary,
    mut progress: impl FnMut(&str, u64, u64),
) -> Result<RunReports> {
    let ds = BopDataset::open(&cfg.dataset, &cfg.test_split)?;
    let info = read_models_info(cfg.calibration_models_info())?;
    let members = summary.member_csvs.iter().map(read_results_csv).collect::<Result<Vec<_>>>()?;
    let ensemble = read_results_csv(&summary.ensemble_csv)?;
    let bop_inputs = bop::BopInputs {
        gpu: (ctx, renderer),
        dataset: &cfg.dataset,
        test_split: &cfg.test_split,
        models: cfg.models.as_deref(),
        compute_vsd: cfg.compute_vsd,
        out: &cfg.out.join("bop"),
    };
    let members_in: Vec<_> =
        summary.member_csvs.iter().zip(&members).map(|(p, r)| (p.as_path(), r.as_slice())).collect();
    let (bop, bop_files) =
        bop::bop_reports(&bop_inputs, &members_in, (&summary.ensemble_csv, &ensemble), &mut progress)?;
    let cal = calibration::calibration_reports(&ds, &info, &members, &cfg.out.join("calibration"))?;
    Ok(RunReports {
        bop,
        bop_files,
        calibration: cal.ucs,
        calibration_files: cal.files,
        domains: cal.domains,
        unmatched_gt_instances: cal.unmatched_gt_instances,
    })
}
