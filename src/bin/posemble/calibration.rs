//! `posemble calibrate`, `ensemble-stats`, `uncertainty` and `ucs-sim`: thin layers over
//! `posemble::{calibration, ensemble, report}`.

use anyhow::Result;
use clap::Args;
use posemble::calibration::acts_plots::{plot_failure, plot_so3};
use posemble::calibration::detections::{
    collect_detections, load_error_models, DetectionRecord, CORRECT_MSSD_FRACTION,
};
use posemble::calibration::evaluation::{evaluate_dataset, match_members, EvalConfig};
use posemble::calibration::failure::{failure_reports, REPORT_COVERAGES};
use posemble::calibration::metrics::MAX_BINS;
use posemble::calibration::recalibrate::{evaluate_recalibration, Recalibration, Selection};
use posemble::calibration::simulation::MAX_TARGETS;
use posemble::calibration::simulation::{expected_ucs_calibrated, simulate, SigmaSimConfig};
use posemble::calibration::so3_report::so3_reports;
use posemble::calibration::{all_metrics_rows, reliability_diagram, ucs_levels, MetricsConfig, ProportionType};
use posemble::ensemble::{ensemble_stats, ContinuousMode, EnsembleStats, MemberPose, RotationMean, StatsConfig};
use posemble::io::bop::BopDataset;
use posemble::io::models_info::read_models_info;
use posemble::io::models_info::ModelInfo;
use posemble::io::results_csv::{read_results_csv, PoseResult};
use posemble::report::domain_plots::plots_for_domain;
use posemble::report::finite::check_finite;
use posemble::report::plots::{plot_reliability, plot_ucs_vs_sigma, Curve};
use posemble::{Error, Pose};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `posemble calibrate` arguments.
#[derive(Args)]
pub struct CalibrateArgs {
    /// CSV with a header naming the columns y_pred, y_std, y_true (any order; other columns ignored).
    #[arg(long)]
    input: PathBuf,
    /// Expected proportions linspace(0, 1, bins) of the toolbox calibration errors, 2..=10⁶.
    #[arg(long, default_value_t = 100)]
    bins: usize,
    /// Δp of UCS.
    #[arg(long, default_value_t = 0.1)]
    ucs_step: f64,
    /// "interval" (toolbox default) or "quantile", for rms_cal / ma_cal / miscal_area.
    #[arg(long, default_value = "interval")]
    prop_type: String,
    /// Draw the reliability diagram (PNG).
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// `posemble ensemble-stats` arguments.
#[derive(Args)]
pub struct EnsembleStatsArgs {
    /// {"detections": [{"obj_id": N, "members": [{"R": [9 row-major], "t": [3 mm], "score": s}, …]}, …]}.
    #[arg(long)]
    members: PathBuf,
    /// BOP models_info.json (symmetries).
    #[arg(long)]
    models_info: PathBuf,
    /// Also write the result here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Mean rotation of the mean pose: "chordal" or "markley".
    #[arg(long, default_value = "chordal")]
    rotation_mean: String,
    /// Delta degrees of freedom of the std (0 = population std).
    #[arg(long, default_value_t = 0)]
    ddof: usize,
    /// Use BOP's discretised continuous symmetries with this step instead of the exact closed form.
    #[arg(long)]
    sym_disc_step: Option<f64>,
}

/// `posemble uncertainty` arguments.
#[derive(Args)]
pub struct UncertaintyArgs {
    /// Folder of BOP19 result CSVs, one per ensemble member (*.csv, sorted by name).
    #[arg(long)]
    poses: PathBuf,
    /// BOP dataset root with GT (scene_gt.json, scene_gt_info.json).
    #[arg(long)]
    dataset: PathBuf,
    /// Output folder (uncertainty.json and PNGs).
    #[arg(long)]
    out: PathBuf,
    /// Split folder.
    #[arg(long, default_value = "test")]
    split: String,
    /// models_info.json (default: DATASET/models/models_info.json, else DATASET/models_eval/models_info.json).
    #[arg(long)]
    models_info: Option<PathBuf>,
    /// Δp of UCS.
    #[arg(long, default_value_t = 0.1)]
    ucs_step: f64,
    /// Expected proportions of the toolbox calibration errors, 2..=10⁶.
    #[arg(long, default_value_t = 100)]
    bins: usize,
    /// Delta degrees of freedom of the ensemble std.
    #[arg(long, default_value_t = 0)]
    ddof: usize,
    /// Failure and out-of-domain detection from the spread: AUROC, risk–coverage, AURC and AR at 50/80/100 %
    /// coverage (failure.json, failure_*.png).
    #[arg(long)]
    failure: bool,
    /// SO(3)-aware calibration: χ²(3) CDF values of the so(3) rotation and 3-D translation Gaussians (so3.json,
    /// reliability_so3_*.png).
    #[arg(long)]
    so3: bool,
    /// Fit σ' = s·σ per representation on this split ("half", "all" or "scenes:A,B,…") and report UCS and NLL
    /// before and after on the rest (recalibration.json: the scales file; recalibration_report.json).
    #[arg(long)]
    recalibrate_on: Option<String>,
    /// With --recalibrate-on: also fit Kuleshov's isotonic maps of the CDF values.
    #[arg(long)]
    isotonic: bool,
    /// A scales file (recalibration.json) applied before --failure / --so3; calibrated.json has UCS and NLL
    /// before and after on every detection.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Models folder of the BOP errors (MSSD, MSPD) (default: DATASET/models_eval/, else DATASET/models/).
    #[arg(long)]
    models: Option<PathBuf>,
}

/// Most `ucs-sim --repeats`: 1000 seeds put the standard error of the mean UCS at ~3 % of its spread.
const MAX_REPEATS: u64 = 1000;

/// Most points over all `ucs-sim` repeats (--repeats × --t): 10⁹, minutes of sorting, never more memory than
/// one simulation of --t.
const MAX_REPEAT_POINTS: u64 = 1_000_000_000;

/// `posemble ucs-sim` arguments.
#[derive(Args)]
pub struct UcsSimArgs {
    /// Number of targets T, 1..=10⁷.
    #[arg(long, default_value_t = 10_000)]
    t: usize,
    /// σ_true.
    #[arg(long, default_value_t = 0.3)]
    sigma_true: f64,
    /// Share of outliers.
    #[arg(long, default_value_t = 1e-4)]
    outlier_fraction: f64,
    /// Δp of UCS.
    #[arg(long, default_value_t = 0.1)]
    ucs_step: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also run this many seeds (seed, seed+1, …) and report the mean and std of UCS at σ_pred = σ_true;
    /// 1..=1000, and repeats × t at most 10⁹ points.
    #[arg(long, default_value_t = 1)]
    repeats: u64,
    /// Draw UCS vs σ_pred (PNG).
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// The three columns and, per row, the 1-based line it came from.
struct Columns {
    y_pred: Vec<f64>,
    y_std: Vec<f64>,
    y_true: Vec<f64>,
    lines: Vec<usize>,
}

/// Reads y_pred, y_std, y_true; every value must be a finite number and every y_std > 0, else the error names
/// the file, the line and the column.
fn read_calibration_csv(path: &Path) -> Result<Columns, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or_else(|| Error::parse(path, "header", "empty file"))?;
    let cols: Vec<String> = header.trim_start_matches('\u{feff}').split(',').map(|s| s.trim().to_string()).collect();
    let find = |name: &str| {
        cols.iter().position(|c| c == name).ok_or_else(|| {
            Error::parse(path, "header", format!("no column \"{name}\" (need y_pred, y_std, y_true; got {cols:?})"))
        })
    };
    let idx = [find("y_pred")?, find("y_std")?, find("y_true")?];
    let mut out = Columns { y_pred: Vec::new(), y_std: Vec::new(), y_true: Vec::new(), lines: Vec::new() };
    for (i, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != cols.len() {
            return Err(Error::parse(
                path,
                format!("line {}", i + 1),
                format!("{} fields, header has {}", f.len(), cols.len()),
            ));
        }
        let mut v = [0.0; 3];
        for (k, &c) in idx.iter().enumerate() {
            let field = || format!("line {}, column \"{}\"", i + 1, cols[c]);
            v[k] =
                f[c].parse::<f64>().map_err(|_| Error::parse(path, field(), format!("not a number: \"{}\"", f[c])))?;
            if !v[k].is_finite() {
                return Err(Error::parse(path, field(), format!("not a finite number: \"{}\"", f[c])));
            }
        }
        if v[1] <= 0.0 {
            let field = format!("line {}, column \"y_std\"", i + 1);
            return Err(Error::parse(path, field, format!("a standard deviation must be > 0, got {}", v[1])));
        }
        out.y_pred.push(v[0]);
        out.y_std.push(v[1]);
        out.y_true.push(v[2]);
        out.lines.push(i + 1);
    }
    if out.lines.is_empty() {
        return Err(Error::parse(path, "rows", "no data rows after the header"));
    }
    Ok(out)
}

/// `--bins`: 2..=[`MAX_BINS`] expected proportions.
fn check_bins(bins: usize) -> Result<(), Error> {
    if !(2..=MAX_BINS).contains(&bins) {
        return Err(Error::invalid("--bins", format!("{bins} is not in 2..={MAX_BINS}")));
    }
    Ok(())
}

/// A library error about a metric of `path`'s rows, as a parse error of that file.
fn in_file(path: &Path, e: Error) -> Error {
    match e {
        Error::Invalid { what, msg } => Error::parse(path, what, msg),
        other => other,
    }
}

/// `posemble calibrate`.
pub fn calibrate(a: &CalibrateArgs) -> Result<Value> {
    check_bins(a.bins)?;
    let c = read_calibration_csv(&a.input)?;
    let (p, s, y) = (&c.y_pred, &c.y_std, &c.y_true);
    let cfg = MetricsConfig { num_bins: a.bins, prop_type: ProportionType::parse(&a.prop_type)?, ucs_step: a.ucs_step };
    let row = |i: usize| format!("line {} (y_pred = {:e}, y_std = {:e}, y_true = {:e})", c.lines[i], p[i], s[i], y[i]);
    let m = all_metrics_rows(p, s, y, &cfg, &row).map_err(|e| in_file(&a.input, e))?;
    let d = reliability_diagram(p, s, y, &ucs_levels(a.ucs_step)?, ProportionType::Quantile)?;
    check_finite("calibrate", &m)?;
    check_finite("calibrate.reliability", &d)?;
    if let Some(plot) = &a.plot {
        let c = Curve {
            label: format!(
                "{} (T = {})",
                a.input.file_name().map_or("input".into(), |f| f.to_string_lossy().into_owned()),
                p.len()
            ),
            diagram: &d,
            ucs: m.ucs,
        };
        plot_reliability(plot, "Reliability diagram", "expected confidence level p", &[c])?;
    }
    let mut v = serde_json::to_value(m)?;
    v["reliability"] = json!({ "kind": "quantile", "expected": d.expected, "observed": d.observed });
    v["input"] = json!(a.input);
    v["bins"] = json!(a.bins);
    v["ucs_step"] = json!(a.ucs_step);
    v["prop_type"] = json!(a.prop_type);
    v["plot"] = json!(a.plot);
    Ok(v)
}

fn nums(path: &Path, v: &Value, field: &str, n: usize) -> Result<Vec<f64>, Error> {
    let arr =
        v.get(field).and_then(Value::as_array).ok_or_else(|| Error::parse(path, field, "missing or not an array"))?;
    if arr.len() != n {
        return Err(Error::parse(path, field, format!("expected {n} numbers, got {}", arr.len())));
    }
    arr.iter()
        .enumerate()
        .map(|(i, x)| x.as_f64().ok_or_else(|| Error::parse(path, format!("{field}[{i}]"), "expected a number")))
        .collect()
}

fn pose_json(p: &Pose) -> Value {
    json!({ "R": p.r_row_major(), "t": [p.t_mm.x, p.t_mm.y, p.t_mm.z] })
}

fn stats_json(s: &EnsembleStats) -> Value {
    let members: Vec<Value> = s
        .aligned
        .members
        .iter()
        .enumerate()
        .map(|(i, m)| {
            json!({
                "R": m.pose.r_row_major(), "t": [m.pose.t_mm.x, m.pose.t_mm.y, m.pose.t_mm.z], "score": m.score,
                "symmetry_applied": pose_json(&s.aligned.applied[i]),
                "angle_to_reference_deg": s.aligned.angle_to_reference_rad[i].to_degrees(),
            })
        })
        .collect();
    let rm = |r: &nalgebra::Matrix3<f64>| Pose::new(*r, nalgebra::Vector3::zeros()).r_row_major();
    json!({
        "reference": s.aligned.reference,
        "aligned_members": members,
        "mean_pose": pose_json(&s.mean_pose),
        "rotation_mean": s.config.rotation_mean,
        "mean_rotation_chordal": rm(&s.mean_rotation_chordal),
        "mean_rotation_markley": rm(&s.mean_rotation_markley),
        "mean": s.mean,
        "std": s.std,
        "ddof": s.config.ddof,
    })
}

/// `posemble ensemble-stats`.
pub fn ensemble_stats_cmd(a: &EnsembleStatsArgs) -> Result<Value> {
    let path = a.members.as_path();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let root: Value = serde_json::from_str(&text).map_err(|e| Error::parse(path, "json", e.to_string()))?;
    let dets = root
        .get("detections")
        .or(if root.is_array() { Some(&root) } else { None })
        .and_then(Value::as_array)
        .ok_or_else(|| Error::parse(path, "detections", "expected an array of detections"))?;
    let models = read_models_info(&a.models_info)?;
    let rotation_mean = match a.rotation_mean.as_str() {
        "chordal" => RotationMean::Chordal,
        "markley" => RotationMean::Markley,
        o => anyhow::bail!("--rotation-mean: expected \"chordal\" or \"markley\", got \"{o}\""),
    };
    let continuous = a.sym_disc_step.map_or(ContinuousMode::Exact, ContinuousMode::Discretised);
    let cfg = StatsConfig { rotation_mean, ddof: a.ddof, continuous };
    let mut out = Vec::new();
    for (d, det) in dets.iter().enumerate() {
        let f = |s: &str| format!("detections[{d}].{s}");
        let obj_id = det
            .get("obj_id")
            .and_then(Value::as_u64)
            .filter(|&x| x <= u32::MAX as u64)
            .ok_or_else(|| Error::parse(path, f("obj_id"), "missing or not a non-negative integer"))?
            as u32;
        let info = models.get(&obj_id).ok_or_else(|| {
            Error::parse(path, f("obj_id"), format!("object {obj_id} is not in {}", a.models_info.display()))
        })?;
        let ms = det
            .get("members")
            .and_then(Value::as_array)
            .ok_or_else(|| Error::parse(path, f("members"), "missing or not an array"))?;
        let mut members = Vec::with_capacity(ms.len());
        for (k, m) in ms.iter().enumerate() {
            let fk = f(&format!("members[{k}]"));
            let r = nums(path, m, "R", 9).map_err(|e| Error::parse(path, format!("{fk}.R"), e.to_string()))?;
            let t = nums(path, m, "t", 3).map_err(|e| Error::parse(path, format!("{fk}.t"), e.to_string()))?;
            let score = m
                .get("score")
                .and_then(Value::as_f64)
                .ok_or_else(|| Error::parse(path, format!("{fk}.score"), "missing or not a number"))?;
            let pose = Pose::from_bop(&r, &t).map_err(|e| Error::parse(path, format!("{fk}.R"), e.to_string()))?;
            members.push(MemberPose { pose, score });
        }
        let s = ensemble_stats(&members, &info.symmetries, &cfg)
            .map_err(|e| Error::parse(path, f("members"), e.to_string()))?;
        check_finite(&format!("{}: {}", path.display(), f("mean")), &s.mean)?;
        check_finite(&format!("{}: {}", path.display(), f("std")), &s.std)?;
        let mut v = stats_json(&s);
        v["obj_id"] = json!(obj_id);
        out.push(v);
    }
    let result = json!({ "members_file": path, "models_info": a.models_info, "detections": out });
    if let Some(o) = &a.out {
        if let Some(dir) = o.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        std::fs::write(o, serde_json::to_string_pretty(&result)?).map_err(|e| Error::io(o, e))?;
    }
    Ok(result)
}

/// `posemble uncertainty`.
pub fn uncertainty(a: &UncertaintyArgs) -> Result<Value> {
    check_bins(a.bins)?;
    let mut csvs: Vec<PathBuf> = std::fs::read_dir(&a.poses)
        .map_err(|e| Error::io(&a.poses, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    csvs.sort();
    if csvs.len() < 2 {
        anyhow::bail!("{}: found {} member CSV file(s), an ensemble needs at least 2", a.poses.display(), csvs.len());
    }
    let members = csvs.iter().map(read_results_csv).collect::<Result<Vec<_>, _>>()?;
    let dataset = BopDataset::open(&a.dataset, &a.split)?;
    let info_path = a.models_info.clone().unwrap_or_else(|| {
        let p = a.dataset.join("models/models_info.json");
        if p.is_file() {
            p
        } else {
            a.dataset.join("models_eval/models_info.json")
        }
    });
    let models = read_models_info(&info_path)?;
    let cfg = EvalConfig {
        stats: StatsConfig { ddof: a.ddof, ..Default::default() },
        metrics: MetricsConfig { num_bins: a.bins, ucs_step: a.ucs_step, ..Default::default() },
        min_members: 2,
    };
    let (reports, unmatched) = evaluate_dataset(&dataset, &members, &models, &cfg)?;
    check_finite("uncertainty.domains", &reports)?;
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let mut files = Vec::new();
    for d in &reports {
        files.extend(plots_for_domain(&a.out, d)?);
    }
    let full = json!({
        "members": csvs, "dataset": a.dataset, "models_info": info_path, "unmatched_gt_instances": unmatched,
        "ucs_step": a.ucs_step, "bins": a.bins, "ddof": a.ddof, "domains": reports,
    });
    let json_path = a.out.join("uncertainty.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&full)?).map_err(|e| Error::io(&json_path, e))?;
    let summary: Vec<Value> = reports
        .iter()
        .map(|d| {
            let reps: serde_json::Map<String, Value> = d
                .representations
                .iter()
                .filter_map(|r| r.pooled.as_ref().map(|p| (r.representation.clone(), json!({ "ucs": p.metrics.ucs, "count": p.metrics.count, "nll": p.metrics.nll, "crps": p.metrics.crps }))))
                .collect();
            json!({ "domain": d.domain, "instances": d.instances, "zero_sigma_dropped": d.zero_sigma_dropped, "pooled": reps })
        })
        .collect();
    let mut out = json!({ "members": csvs.len(), "unmatched_gt_instances": unmatched, "domains": summary, "json": json_path, "plots": files });
    if a.failure || a.so3 || a.recalibrate_on.is_some() || a.calibration.is_some() {
        out["acts"] = uncertainty_acts(a, &dataset, &members, &models, &cfg.stats)?;
    }
    Ok(out)
}

fn write_json(path: &Path, v: &Value) -> Result<PathBuf> {
    check_finite(&path.display().to_string(), v)?;
    std::fs::write(path, serde_json::to_string_pretty(v)?).map_err(|e| Error::io(path, e))?;
    Ok(path.to_path_buf())
}

/// The `--failure`, `--so3`, `--recalibrate-on` and `--calibration` parts of `posemble uncertainty`.
fn uncertainty_acts(
    a: &UncertaintyArgs,
    dataset: &BopDataset,
    members: &[Vec<PoseResult>],
    models: &BTreeMap<u32, ModelInfo>,
    stats: &StatsConfig,
) -> Result<Value> {
    let error_models = load_error_models(&a.dataset, a.models.as_deref())?;
    let (instances, _) = match_members(dataset, members)?;
    let (raw, skipped) = collect_detections(dataset, &instances, models, &error_models, stats, 2)?;
    let mut v = json!({ "detections": raw.len(), "skipped_single_member": skipped });
    let mut files = Vec::new();
    let mut records = raw.clone();
    if let Some(path) = &a.calibration {
        let recal = Recalibration::read(path)?;
        records = raw.iter().map(|r| recal.scales.apply(r)).collect();
        let all: Vec<&DetectionRecord> = raw.iter().collect();
        let rep = evaluate_recalibration(&all, &recal, a.ucs_step)?;
        let doc = json!({ "calibration": path, "in_sample": false, "domains": rep });
        files.push(write_json(&a.out.join("calibrated.json"), &doc)?);
        v["calibrated"] = json!(rep.iter().find(|d| d.domain == "all").map(|d| &d.targets));
    }
    if a.failure {
        let reps = failure_reports(&records)?;
        let rows = records.iter().map(|r| r.row()).collect::<Result<Vec<_>, _>>()?;
        let doc = json!({ "correct_mssd_fraction": CORRECT_MSSD_FRACTION, "coverages": REPORT_COVERAGES,
                          "domains": reps, "detections": rows });
        files.push(write_json(&a.out.join("failure.json"), &doc)?);
        for r in &reps {
            files.extend(plot_failure(&a.out, r)?);
        }
        let short: Vec<Value> = reps
            .iter()
            .map(|d| {
                let scores: Vec<Value> = d
                    .scores
                    .iter()
                    .map(|s| {
                        json!({ "score": s.score, "auroc_wrong": s.auroc_wrong,
                    "auroc_out_of_domain": s.auroc_out_of_domain, "aurc": s.aurc, "ar_at_coverage": s.ar_at_coverage })
                    })
                    .collect();
                json!({ "domain": d.domain, "detections": d.detections, "wrong": d.wrong, "oracle_aurc": d.oracle_aurc,
                        "random_aurc": d.random_aurc, "scores": scores })
            })
            .collect();
        v["failure"] = json!(short);
    }
    if a.so3 {
        let reps = so3_reports(&records, a.ucs_step)?;
        files.push(write_json(&a.out.join("so3.json"), &json!({ "domains": reps }))?);
        for r in &reps {
            files.push(plot_so3(&a.out, r)?);
        }
        let short: Vec<Value> = reps
            .iter()
            .map(|d| {
                let g = |c: &posemble::calibration::so3_report::GaussianCalibration| {
                    json!({ "ucs": c.ucs, "count": c.count,
                    "regularised": c.regularised, "mean_d2": c.mean_d2, "ks": c.ks, "nll": c.nll,
                    "ucs_exchangeable": c.exchangeable.as_ref().map(|e| e.ucs) })
                };
                json!({ "domain": d.domain, "so3_rotation": g(&d.so3_rotation), "translation_3d": g(&d.translation_3d),
                        "per_component_pooled_ucs": d.per_component_pooled_ucs })
            })
            .collect();
        v["so3"] = json!(short);
    }
    if let Some(split) = &a.recalibrate_on {
        let sel = Selection::parse("--recalibrate-on", split)?;
        let (cal, held) = sel.partition(&raw);
        let recal = Recalibration::fit(&cal, &sel.text(), a.isotonic)?;
        let mut doc = recal.to_json();
        doc["poses"] = json!(a.poses);
        doc["dataset"] = json!(a.dataset);
        let scales_file = write_json(&a.out.join("recalibration.json"), &doc)?;
        let rep = evaluate_recalibration(&held, &recal, a.ucs_step)?;
        let in_sample = sel == Selection::All;
        let report = json!({ "selection": sel.text(), "in_sample": in_sample, "calibration_detections": cal.len(),
                             "held_out_detections": held.len(), "domains": rep });
        files.push(write_json(&a.out.join("recalibration_report.json"), &report)?);
        v["recalibration"] = json!({ "scales_file": scales_file, "scales": doc["scales"], "in_sample": in_sample,
            "calibration_detections": cal.len(), "held_out_detections": held.len(),
            "held_out_all": rep.iter().find(|d| d.domain == "all").map(|d| &d.targets) });
        files.push(scales_file);
    }
    v["files"] = json!(files);
    Ok(v)
}

/// `posemble ucs-sim`.
pub fn ucs_sim(a: &UcsSimArgs) -> Result<Value> {
    if !(1..=MAX_TARGETS).contains(&a.t) {
        return Err(Error::invalid("--t", format!("{} is not in 1..={MAX_TARGETS} targets", a.t)).into());
    }
    if !(1..=MAX_REPEATS).contains(&a.repeats) || a.repeats.saturating_mul(a.t as u64) > MAX_REPEAT_POINTS {
        return Err(Error::invalid(
            "--repeats",
            format!(
                "{} is not in 1..={MAX_REPEATS}, or --repeats × --t = {} exceeds {MAX_REPEAT_POINTS} points",
                a.repeats,
                a.repeats.saturating_mul(a.t as u64)
            ),
        )
        .into());
    }
    let cfg = SigmaSimConfig {
        t: a.t,
        sigma_true: a.sigma_true,
        outlier_fraction: a.outlier_fraction,
        ucs_step: a.ucs_step,
        seed: a.seed,
        ..Default::default()
    };
    let mut cfg = cfg;
    if !cfg.sigma_pred.contains(&a.sigma_true) {
        cfg.sigma_pred.push(a.sigma_true);
        cfg.sigma_pred.sort_by(f64::total_cmp);
    }
    let rows = simulate(&cfg)?;
    let mut at_true = Vec::new();
    for k in 0..a.repeats {
        let c = SigmaSimConfig { sigma_pred: vec![a.sigma_true], seed: a.seed.wrapping_add(k), ..cfg.clone() };
        at_true.push(simulate(&c)?[0].ucs);
    }
    let n = at_true.len() as f64;
    let mean = at_true.iter().sum::<f64>() / n;
    let sd = (at_true.iter().map(|u| (u - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    check_finite("ucs-sim.rows", &rows)?;
    check_finite("ucs-sim.at_sigma_true", &[mean, sd])?;
    if let Some(p) = &a.plot {
        plot_ucs_vs_sigma(p, &rows, a.sigma_true, a.t)?;
    }
    Ok(json!({
        "t": a.t, "sigma_true": a.sigma_true, "outlier_fraction": a.outlier_fraction, "ucs_step": a.ucs_step,
        "seed": a.seed, "rows": rows,
        "at_sigma_true": { "repeats": at_true.len(), "mean_ucs": mean, "std_ucs": sd,
                           "expected_ucs_calibrated": expected_ucs_calibrated(a.t, a.ucs_step)?, "paper_ucs": 0.990 },
        "plot": a.plot,
    }))
}
