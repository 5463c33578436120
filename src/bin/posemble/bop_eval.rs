//! `posemble bop-eval`, `posemble pose-error`, `posemble paper-table`: BOP19 evaluation of results CSVs, batch pose
//! errors for scripting, and the seed paper's Table 1 for an ensemble's members.

use anyhow::Result;
use posemble::bop::eval::{DomainFilter, EvalConfig, EvalReport};
use posemble::bop::json::Json;
use posemble::bop::pose_error::{re_deg, te, ErrorModel};
use posemble::bop::vsd::{depth_to_distance_mm, vsd, VsdParams};
use posemble::ensemble::{ensemble_mean_results, StatsConfig};
use posemble::gpu::GpuContext;
use posemble::io::models_info::read_models_info;
use posemble::io::results_csv::{read_results_csv, write_results_csv};
use posemble::render::{GpuMesh, Renderer};
use posemble::report::run::evaluate_results_csv;
use posemble::{Error, Intrinsics, Pose};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Options shared by bop-eval and paper-table.
#[derive(Clone)]
pub struct EvalArgs {
    pub dataset: PathBuf,
    pub targets: Option<PathBuf>,
    pub split: String,
    pub test_split: String,
    pub models: Option<PathBuf>,
    pub no_vsd: bool,
    pub vsd_delta_mm: f64,
}

impl EvalArgs {
    fn config(&self) -> Result<EvalConfig> {
        let domain: DomainFilter = self.split.parse()?;
        if !(self.vsd_delta_mm.is_finite() && self.vsd_delta_mm >= 0.0) {
            anyhow::bail!("--vsd-delta must be a length ≥ 0 in mm, got {}", self.vsd_delta_mm);
        }
        Ok(EvalConfig {
            split: self.test_split.clone(),
            domain,
            compute_vsd: !self.no_vsd,
            vsd: VsdParams { delta_mm: self.vsd_delta_mm, ..Default::default() },
            targets_path: self.targets.clone(),
            models_dir: self.models.clone(),
        })
    }
}

/// A progress bar over the estimates of one evaluation, labelled `what`.
pub(crate) fn progress_bar(total: u64, what: &str) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{what} {{bar:30}} {{pos}}/{{len}} estimates  {{per_sec}}  eta {{eta}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

/// [`evaluate_results_csv`] with `args`' settings and a progress bar.
pub fn run_eval(
    args: &EvalArgs,
    results_csv: &Path,
    gpu: Option<(&GpuContext, &Renderer)>,
    label: &str,
) -> Result<EvalReport> {
    let cfg = args.config()?;
    let pb = progress_bar(0, label);
    let rep = evaluate_results_csv(gpu, &args.dataset, results_csv, &cfg, |done, total| {
        pb.set_length(total);
        pb.set_position(done);
    })?;
    pb.finish_and_clear();
    Ok(rep)
}

fn gpu_if(needed: bool) -> Result<Option<(GpuContext, Renderer)>> {
    if !needed {
        return Ok(None);
    }
    let ctx = GpuContext::new()?;
    let r = Renderer::new(&ctx)?;
    Ok(Some((ctx, r)))
}

/// `bop-eval`: writes OUT/bop_eval.json (full report, `Infinity` for gated errors) and prints the summary.
pub fn bop_eval(args: &EvalArgs, results: &Path, out: &Path) -> Result<Value> {
    let gpu = gpu_if(!args.no_vsd)?;
    let t0 = std::time::Instant::now();
    let rep = run_eval(args, results, gpu.as_ref().map(|(c, r)| (c, r)), "bop-eval")?;
    let secs = t0.elapsed().as_secs_f64();
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let path = out.join("bop_eval.json");
    std::fs::write(&path, rep.to_json().to_pretty()).map_err(|e| Error::io(&path, e))?;
    let mut v = rep.summary();
    v["report"] = json!(path);
    v["seconds"] = json!(secs);
    v["estimates_per_second"] = json!(rep.counts.evaluated as f64 / secs.max(1e-9));
    Ok(v)
}

fn member_csvs(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("csv")))
        .collect();
    v.sort();
    if v.is_empty() {
        anyhow::bail!("{}: no member results (*.csv) found", dir.display());
    }
    Ok(v)
}

/// Sample standard deviation (n − 1), 0 for a single member.
fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 { xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// `paper-table`: AR_MSPD, AR_MSSD, AR_VSD, AR per member, Baseline (mean ± sample std over the members) and
/// Ensemble (the members' symmetry-aligned mean poses, written to OUT/ensemble_mean.csv, or `--ensemble CSV`), as
/// OUT/paper_table.md and OUT/paper_table.json.
pub fn paper_table(args: &EvalArgs, members: &Path, ensemble: Option<&Path>, out: &Path) -> Result<Value> {
    let csvs = member_csvs(members)?;
    let gpu = gpu_if(!args.no_vsd)?;
    let g = gpu.as_ref().map(|(c, r)| (c, r));
    let rows = ["AR_MSPD", "AR_MSSD", "AR_VSD", "AR"];
    let pick = |r: &EvalReport| -> [Option<f64>; 4] { [Some(r.ar.ar_mspd), Some(r.ar.ar_mssd), r.ar.ar_vsd, r.ar.ar] };
    let mut cols: Vec<(String, [Option<f64>; 4])> = Vec::new();
    for (i, c) in csvs.iter().enumerate() {
        let rep = run_eval(args, c, g, &format!("member {}/{}", i + 1, csvs.len()))?;
        let name = c.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        cols.push((name, pick(&rep)));
    }
    let baseline: Vec<Option<(f64, f64)>> = (0..4)
        .map(|k| {
            let xs: Option<Vec<f64>> = cols.iter().map(|(_, v)| v[k]).collect();
            xs.map(|x| mean_std(&x))
        })
        .collect();
    // The Ensemble column: the given CSV of mean poses, or the members' symmetry-aligned mean computed here.
    let ensemble_csv = match ensemble {
        Some(p) => p.to_path_buf(),
        None => {
            let cfg = args.config()?;
            let models_dir = cfg.models_dir.clone().unwrap_or_else(|| {
                let eval = args.dataset.join("models_eval");
                if eval.is_dir() {
                    eval
                } else {
                    args.dataset.join("models")
                }
            });
            let infos = read_models_info(models_dir.join("models_info.json"))?;
            let syms: BTreeMap<u32, _> = infos.into_iter().map(|(id, i)| (id, i.symmetries)).collect();
            let member_rows: Vec<_> = csvs.iter().map(read_results_csv).collect::<posemble::Result<_>>()?;
            let mean = ensemble_mean_results(&member_rows, &syms, &StatsConfig::default())?;
            std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
            let p = out.join("ensemble_mean.csv");
            write_results_csv(&p, &mean.results)?;
            for (obj, n) in &mean.skipped_unknown_obj {
                eprintln!("paper-table: {n} member estimates of obj {obj} skipped (no models_info entry)");
            }
            p
        }
    };
    let ens = Some(pick(&run_eval(args, &ensemble_csv, g, "ensemble")?));
    let f = |x: Option<f64>| x.map_or("–".to_string(), |v| format!("{v:.3}"));
    let mut md = String::new();
    md.push_str(&format!("Dataset: {}\n\n| Scores |", args.dataset.display()));
    for (n, _) in &cols {
        md.push_str(&format!(" {n} |"));
    }
    md.push_str(" Baseline | Ensemble |\n|---|");
    md.push_str(&"---|".repeat(cols.len() + 2));
    md.push('\n');
    for (k, row) in rows.iter().enumerate() {
        md.push_str(&format!("| {row} |"));
        for (_, v) in &cols {
            md.push_str(&format!(" {} |", f(v[k])));
        }
        let b = baseline[k].map_or("–".to_string(), |(m, s)| format!("{m:.3} ± {s:.3}"));
        md.push_str(&format!(" {b} | {} |\n", ens.map_or("–".to_string(), |e| f(e[k]))));
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let md_path = out.join("paper_table.md");
    std::fs::write(&md_path, &md).map_err(|e| Error::io(&md_path, e))?;
    let table = json!({
        "dataset": args.dataset,
        "rows": rows,
        "members": cols.iter().map(|(n, v)| json!({"name": n, "scores": v})).collect::<Vec<_>>(),
        "baseline": baseline.iter().map(|b| b.map(|(m, s)| json!({"mean": m, "std": s}))).collect::<Vec<_>>(),
        "ensemble": ens,
        "std": "sample standard deviation over the members (n − 1)",
    });
    let json_path = out.join("paper_table.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&table)? + "\n").map_err(|e| Error::io(&json_path, e))?;
    Ok(json!({ "table": table, "markdown": md_path, "json": json_path }))
}

fn field<'v>(path: &Path, case: usize, v: &'v Value, key: &str) -> Result<&'v Value, Error> {
    v.get(key).ok_or_else(|| Error::parse(path, format!("case {case}, field \"{key}\""), "missing"))
}

fn nums(path: &Path, case: usize, v: &Value, key: &str, n: usize) -> Result<Vec<f64>, Error> {
    let err = |m: String| Error::parse(path, format!("case {case}, field \"{key}\""), m);
    let arr = field(path, case, v, key)?.as_array().ok_or_else(|| err(format!("expected {n} numbers")))?;
    if arr.len() != n {
        return Err(err(format!("expected {n} numbers, got {}", arr.len())));
    }
    arr.iter()
        .enumerate()
        .map(|(i, x)| {
            x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| err(format!("element {i}: expected a number")))
        })
        .collect()
}

fn rel(base: &Path, p: &str) -> PathBuf {
    let p = PathBuf::from(p);
    if p.is_absolute() {
        p
    } else {
        base.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// `pose-error`: per case mssd, mspd, vsd (10 values, τ order of bop.md), add, adi, re_deg, te; gating as the
/// eval script. The cases file is a list of cases or `{"cases": [...]}` (output fields ignored). Relative paths
/// are relative to the cases file. `depth: null` means an image without depth
/// (bop19 counts missing depth as visible).
pub fn pose_error(cases_path: &Path, out: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(cases_path).map_err(|e| Error::io(cases_path, e))?;
    // A bare list of cases, or `{"cases": [...]}` — the shape this command writes, so its own output (with
    // "vsd_taus" and each case's errors, `Infinity` included) reads back: output fields are ignored.
    let v: Value = serde_json::from_str(&posemble::bop::json::python_literals_to_null(&text))
        .map_err(|e| Error::parse(cases_path, "JSON", e.to_string()))?;
    let cases = match &v {
        Value::Array(a) => a,
        Value::Object(o) => o.get("cases").and_then(Value::as_array).ok_or_else(|| {
            Error::parse(cases_path, "field \"cases\"", "expected a list of cases (the top level is an object)")
        })?,
        _ => return Err(Error::parse(cases_path, "top level", "expected a list of cases or {\"cases\": [...]}").into()),
    };
    let mut gpu: Option<(GpuContext, Renderer)> = None;
    let mut models: BTreeMap<(PathBuf, PathBuf, u32), (ErrorModel, posemble::Mesh)> = BTreeMap::new();
    let mut out_cases = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let s = |k: &str| -> Result<String, Error> {
            field(cases_path, i, c, k)?
                .as_str()
                .map(String::from)
                .ok_or_else(|| Error::parse(cases_path, format!("case {i}, field \"{k}\""), "expected a path string"))
        };
        let model = rel(cases_path, &s("model")?);
        let info_path = rel(cases_path, &s("models_info")?);
        let obj_id = field(cases_path, i, c, "obj_id")?
            .as_u64()
            .and_then(|x| u32::try_from(x).ok())
            .ok_or_else(|| Error::parse(cases_path, format!("case {i}, field \"obj_id\""), "expected an object id"))?;
        let key = (model.clone(), info_path.clone(), obj_id);
        if !models.contains_key(&key) {
            let infos = read_models_info(&info_path)?;
            let info = infos
                .get(&obj_id)
                .ok_or_else(|| Error::parse(&info_path, format!("obj {obj_id}"), "object id not listed"))?;
            let mesh = posemble::io::models::load_mesh(&model)?;
            let em =
                ErrorModel::new(&mesh, info).map_err(|e| Error::invalid(model.display().to_string(), e.to_string()))?;
            models.insert(key.clone(), (em, mesh));
        }
        let (em, mesh) = &models[&key];
        let k = Intrinsics::from_row_major(&nums(cases_path, i, c, "K", 9)?)
            .map_err(|e| Error::parse(cases_path, format!("case {i}, field \"K\""), e.to_string()))?;
        let dim = |f: &str| -> Result<u32, Error> {
            field(cases_path, i, c, f)?.as_u64().filter(|&x| x > 0 && x <= 16384).map(|x| x as u32).ok_or_else(|| {
                Error::parse(cases_path, format!("case {i}, field \"{f}\""), "expected a size 1..=16384 px")
            })
        };
        let (w, h) = (dim("width")?, dim("height")?);
        let pose = |r: &str, t: &str| -> Result<Pose, Error> {
            Pose::from_bop(&nums(cases_path, i, c, r, 9)?, &nums(cases_path, i, c, t, 3)?)
                .map_err(|e| Error::parse(cases_path, format!("case {i}, field \"{r}\""), e.to_string()))
        };
        let (est, gt) = (pose("R_est", "t_est")?, pose("R_gt", "t_gt")?);
        let depth = match c.get("depth") {
            None | Some(Value::Null) => vec![0.0f32; w as usize * h as usize],
            Some(Value::String(p)) => {
                let scale = field(cases_path, i, c, "depth_scale")?.as_f64().filter(|s| *s > 0.0).ok_or_else(|| {
                    Error::parse(cases_path, format!("case {i}, field \"depth_scale\""), "expected a number > 0")
                })?;
                let d = posemble::io::bop::read_depth_mm(rel(cases_path, p), scale)?;
                if d.size_px() != (w, h) {
                    return Err(Error::parse(
                        cases_path,
                        format!("case {i}, field \"depth\""),
                        format!("image is {:?} px but width × height is {w} × {h}", d.size_px()),
                    )
                    .into());
                }
                d.depth_mm
            }
            Some(_) => {
                return Err(
                    Error::parse(cases_path, format!("case {i}, field \"depth\""), "expected a path or null").into()
                )
            }
        };
        if gpu.is_none() {
            let ctx = GpuContext::new()?;
            let r = Renderer::new(&ctx)?;
            gpu = Some((ctx, r));
        }
        let Some((ctx, renderer)) = gpu.as_ref() else { anyhow::bail!("no GPU") };
        let gm = GpuMesh::new(ctx, mesh, "pose-error model")?;
        let dist_test = depth_to_distance_mm(&depth, w, &k);
        let e_vsd = vsd(ctx, renderer, &gm, &est, &gt, &dist_test, &k, w, h, em.diameter_mm, &VsdParams::default())?;
        out_cases.push(Json::obj([
            ("mssd", Json::Num(em.mssd_gated(&est, &gt))),
            ("mspd", Json::Num(em.mspd(&est, &gt, &k))),
            ("vsd", Json::nums(&e_vsd)),
            ("add", Json::Num(em.add_gated(&est, &gt))),
            ("adi", Json::Num(em.adi_gated(&est, &gt))),
            ("re_deg", Json::Num(re_deg(&est, &gt))),
            ("te", Json::Num(te(&est, &gt))),
        ]));
    }
    let doc = Json::obj([("vsd_taus", Json::nums(&posemble::bop::VSD_TAUS)), ("cases", Json::Arr(out_cases))]);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    std::fs::write(out, doc.to_pretty()).map_err(|e| Error::io(out, e))?;
    Ok(json!({ "cases": cases.len(), "out": out }))
}
