//! The calibration part of a run's reports: the member CSVs against the GT per domain and representation
//! ([`crate::calibration::evaluation::evaluate_dataset`]), written as `calibration/uncertainty.json` with the
//! reliability diagrams, and the pooled UCS per domain and representation as the run's summary.

use crate::calibration::evaluation::{evaluate_dataset, DomainReport, EvalConfig};
use crate::io::bop::BopDataset;
use crate::io::models_info::ModelInfo;
use crate::io::results_csv::PoseResult;
use crate::report::domain_plots::plots_for_domain;
use crate::{Error, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One domain's pooled UCS per representation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DomainUcs {
    /// "in_domain", "out_of_domain" or "all".
    pub domain: String,
    /// GT instances evaluated.
    pub instances: usize,
    /// Representation name (`rotation_matrix`, …, `translation`) → UCS of all its components pooled; only
    /// representations with a pooled report (none when the domain has no instance).
    pub ucs_pooled: BTreeMap<String, f64>,
}

impl DomainUcs {
    fn of(d: &DomainReport) -> Self {
        let ucs_pooled = d
            .representations
            .iter()
            .filter_map(|r| r.pooled.as_ref().map(|p| (r.representation.clone(), p.metrics.ucs)))
            .collect();
        DomainUcs { domain: d.domain.clone(), instances: d.instances, ucs_pooled }
    }
}

/// The calibration files of a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationFiles {
    /// `calibration/uncertainty.json`: every domain's full report and the unmatched GT instances.
    pub json: PathBuf,
    /// The reliability diagrams (PNG), domain by domain.
    pub plots: Vec<PathBuf>,
}

/// What [`calibration_reports`] gives.
pub(super) struct Calibration {
    pub(super) domains: Vec<DomainReport>,
    pub(super) unmatched_gt_instances: usize,
    pub(super) ucs: Vec<DomainUcs>,
    pub(super) files: CalibrationFiles,
}

/// Evaluates the members' calibration and writes its files into `dir` (created).
pub(super) fn calibration_reports(
    ds: &BopDataset,
    info: &BTreeMap<u32, ModelInfo>,
    members: &[Vec<PoseResult>],
    dir: &Path,
) -> Result<Calibration> {
    let (domains, unmatched) = evaluate_dataset(ds, members, info, &EvalConfig::default())?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut plots = Vec::new();
    for d in &domains {
        plots.extend(plots_for_domain(dir, d)?);
    }
    let json = dir.join("uncertainty.json");
    // Through a Value, so every map (the reports' fields included) is written in sorted key order.
    let doc = serde_json::to_value(&domains)
        .map(|d| serde_json::json!({ "unmatched_gt_instances": unmatched, "domains": d }))
        .and_then(|v| serde_json::to_string_pretty(&v))
        .map_err(|e| Error::invalid(json.display().to_string(), e.to_string()))?;
    std::fs::write(&json, doc).map_err(|e| Error::io(&json, e))?;
    let ucs = domains.iter().map(DomainUcs::of).collect();
    Ok(Calibration { domains, unmatched_gt_instances: unmatched, ucs, files: CalibrationFiles { json, plots } })
}
