//! The BOP19 part of a run's reports: each member CSV, the ensemble-mean CSV and its in-domain and out-of-domain
//! parts through [`crate::bop::eval::evaluate`], the full reports written as `bop/NAME.json`, and the average
//! recalls as typed summaries (with the members' mean and std, the paper's Baseline column).

use crate::bop::eval::{evaluate, DomainFilter, EvalConfig, EvalReport};
use crate::bop::score::AverageRecalls;
use crate::bop::vsd::VsdParams;
use crate::gpu::GpuContext;
use crate::io::results_csv::{read_results_csv, PoseResult};
use crate::render::Renderer;
use crate::{Error, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The average recalls of one evaluation (fractions in [0, 1]). Fields in the JSON's sorted key order.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ArSummary {
    /// (AR_VSD + AR_MSSD + AR_MSPD) / 3; None without VSD.
    #[serde(rename = "AR")]
    pub ar: Option<f64>,
    /// Mean of the 10 MSPD recalls.
    #[serde(rename = "AR_MSPD")]
    pub ar_mspd: f64,
    /// Mean of the 10 MSSD recalls.
    #[serde(rename = "AR_MSSD")]
    pub ar_mssd: f64,
    /// Mean of the 100 VSD recalls; None without VSD.
    #[serde(rename = "AR_VSD")]
    pub ar_vsd: Option<f64>,
}

impl From<AverageRecalls> for ArSummary {
    fn from(a: AverageRecalls) -> Self {
        ArSummary { ar: a.ar, ar_mspd: a.ar_mspd, ar_mssd: a.ar_mssd, ar_vsd: a.ar_vsd }
    }
}

/// Mean and population standard deviation (÷ n, not n − 1 as `paper-table`'s Baseline) over the members.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
}

/// Per average recall, [`MeanStd`] over the members that have a finite value; None (and absent from the JSON)
/// when none has, as AR and AR_VSD without VSD.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MembersMeanStd {
    /// Over the members' AR.
    #[serde(rename = "AR", skip_serializing_if = "Option::is_none")]
    pub ar: Option<MeanStd>,
    /// Over the members' AR_MSPD.
    #[serde(rename = "AR_MSPD", skip_serializing_if = "Option::is_none")]
    pub ar_mspd: Option<MeanStd>,
    /// Over the members' AR_MSSD.
    #[serde(rename = "AR_MSSD", skip_serializing_if = "Option::is_none")]
    pub ar_mssd: Option<MeanStd>,
    /// Over the members' AR_VSD.
    #[serde(rename = "AR_VSD", skip_serializing_if = "Option::is_none")]
    pub ar_vsd: Option<MeanStd>,
}

impl MembersMeanStd {
    /// From the members' summaries.
    pub(crate) fn of(members: &[ArSummary]) -> Self {
        let over = |f: fn(&ArSummary) -> Option<f64>| {
            let xs: Vec<f64> = members.iter().filter_map(f).filter(|x| x.is_finite()).collect();
            population_mean_std(&xs)
        };
        MembersMeanStd {
            ar: over(|m| m.ar),
            ar_mspd: over(|m| Some(m.ar_mspd)),
            ar_mssd: over(|m| Some(m.ar_mssd)),
            ar_vsd: over(|m| m.ar_vsd),
        }
    }
}

/// None for no values.
fn population_mean_std(xs: &[f64]) -> Option<MeanStd> {
    if xs.is_empty() {
        return None;
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    Some(MeanStd { mean, std })
}

/// The ensemble mean's average recalls on the paper's two domains (only GT instances of that domain count).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DomainArs {
    /// visib_fract ≥ 0.1 and ≥ 1024 visible px.
    #[serde(rename = "in-domain")]
    pub in_domain: ArSummary,
    /// Every other GT instance.
    #[serde(rename = "out-of-domain")]
    pub out_of_domain: ArSummary,
}

/// The BOP19 average recalls of a run. Fields in the JSON's sorted key order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BopRunReport {
    /// The ensemble mean, every valid GT instance.
    pub ensemble_mean: ArSummary,
    /// The ensemble mean per domain.
    pub ensemble_mean_by_domain: DomainArs,
    /// Each member, in member order.
    pub members: Vec<ArSummary>,
    /// Mean and std over the members.
    pub members_mean_std: MembersMeanStd,
}

/// What every BOP evaluation of a run shares.
pub(super) struct BopInputs<'a> {
    pub(super) gpu: (&'a GpuContext, &'a Renderer),
    pub(super) dataset: &'a Path,
    pub(super) test_split: &'a str,
    pub(super) models: Option<&'a Path>,
    pub(super) compute_vsd: bool,
    /// The `bop/` folder.
    pub(super) out: &'a Path,
}

impl BopInputs<'_> {
    fn config(&self, domain: DomainFilter) -> EvalConfig {
        EvalConfig {
            split: self.test_split.to_string(),
            domain,
            compute_vsd: self.compute_vsd,
            vsd: VsdParams::default(),
            targets_path: None,
            models_dir: self.models.map(Path::to_path_buf),
        }
    }
}

/// Reads `results_csv` and evaluates it on the dataset at `dataset` (what `posemble bop-eval` does);
/// `progress(done, total)` after each evaluated estimate. `gpu` is needed when `cfg.compute_vsd`.
pub fn evaluate_results_csv(
    gpu: Option<(&GpuContext, &Renderer)>,
    dataset: &Path,
    results_csv: &Path,
    cfg: &EvalConfig,
    progress: impl FnMut(u64, u64),
) -> Result<EvalReport> {
    let results = read_results_csv(results_csv)?;
    evaluate_rows(gpu, dataset, results_csv, &results, cfg, progress)
}

/// [`evaluate`] with an error that names the CSV the rows came from.
fn evaluate_rows(
    gpu: Option<(&GpuContext, &Renderer)>,
    dataset: &Path,
    results_csv: &Path,
    results: &[PoseResult],
    cfg: &EvalConfig,
    progress: impl FnMut(u64, u64),
) -> Result<EvalReport> {
    evaluate(gpu, dataset, results, cfg, progress)
        .map_err(|e| e.context(format!("evaluating {}", results_csv.display())))
}

/// Every member (`bop/member_NN.json`), the ensemble mean (`ensemble_mean.json`) and its two domains
/// (`ensemble_mean_in_domain.json`, `ensemble_mean_out_of_domain.json`), in that order; `members` and `ensemble`
/// are (CSV path, its rows).
pub(super) fn bop_reports(
    inp: &BopInputs,
    members: &[(&Path, &[PoseResult])],
    ensemble: (&Path, &[PoseResult]),
    progress: &mut impl FnMut(&str, u64, u64),
) -> Result<(BopRunReport, Vec<PathBuf>)> {
    std::fs::create_dir_all(inp.out).map_err(|e| Error::io(inp.out, e))?;
    let mut files = Vec::new();
    // One evaluation: run, write bop/NAME.json, give its average recalls.
    let mut eval_to = |(csv, rows): (&Path, &[PoseResult]), domain: DomainFilter, label: &str, name: &str| {
        let rep = evaluate_rows(Some(inp.gpu), inp.dataset, csv, rows, &inp.config(domain), |done, total| {
            progress(label, done, total)
        })?;
        let p = inp.out.join(format!("{name}.json"));
        std::fs::write(&p, rep.to_json().to_pretty()).map_err(|e| Error::io(&p, e))?;
        files.push(p);
        Ok::<_, Error>(ArSummary::from(rep.ar))
    };
    let mut member_ars = Vec::with_capacity(members.len());
    for (i, &m) in members.iter().enumerate() {
        member_ars.push(eval_to(m, DomainFilter::All, &format!("bop member {i:02}"), &format!("member_{i:02}"))?);
    }
    let ensemble_mean = eval_to(ensemble, DomainFilter::All, "bop ensemble", "ensemble_mean")?;
    let in_domain = eval_to(ensemble, DomainFilter::InDomain, "bop ensemble in-domain", "ensemble_mean_in_domain")?;
    let out_of_domain =
        eval_to(ensemble, DomainFilter::OutOfDomain, "bop ensemble out-of-domain", "ensemble_mean_out_of_domain")?;
    let report = BopRunReport {
        ensemble_mean,
        ensemble_mean_by_domain: DomainArs { in_domain, out_of_domain },
        members_mean_std: MembersMeanStd::of(&member_ars),
        members: member_ars,
    };
    Ok((report, files))
}
