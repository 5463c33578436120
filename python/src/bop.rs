//! `posemble.bop_eval` (the BOP19 evaluation of a results CSV on a dataset, as `posemble bop-eval`) and
//! `posemble.pose_error` (bop_toolkit's pose errors of given poses, as `posemble pose-error`).

use crate::arrays::{array, intrinsics, new_array, poses};
use crate::convert::json_to_py;
use crate::errors::{bad_arg, IntoPy};
use posemble::bop::eval::{evaluate, DomainFilter, EvalConfig};
use posemble::bop::pose_error::{re_deg, te, ErrorModel};
use posemble::bop::vsd::{depth_to_distance_mm, vsd, VsdParams};
use posemble::io::models_info::read_models_info;
use posemble::io::results_csv::read_results_csv;
use posemble::render::GpuMesh;
use posemble::Error;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// What `bop_eval` returns: the summary, or the whole report as JSON text with `Infinity`.
enum Report {
    Summary(serde_json::Value),
    Full(String),
}

/// BOP19 evaluation of a results CSV (scene_id, im_id, obj_id, score, R, t, time) on a BOP dataset.
///
/// dataset: the dataset folder (with test_targets_bop19.json); results_csv: the estimates; split: the split
/// folder (test, test_primesense, ...); domain: "all", "in-domain" or "out-of-domain" (the paper's split);
/// vsd: compute VSD (renders on the GPU; without it AR_VSD and AR are None); vsd_delta_mm: VSD's δ;
/// targets: another targets file; models: the models folder (default models_eval/, else models/);
/// full: return the whole report (per-estimate errors with inf for gated ones, recalls per threshold) instead of
/// the summary (AR, AR_VSD, AR_MSSD, AR_MSPD, counts, per-object AR).
#[pyfunction]
#[pyo3(signature = (
    dataset, results_csv, *, split="test", domain="all", vsd=true, vsd_delta_mm=15.0, targets=None, models=None,
    full=false
))]
#[allow(clippy::too_many_arguments)]
pub fn bop_eval<'py>(
    py: Python<'py>,
    dataset: PathBuf,
    results_csv: PathBuf,
    split: &str,
    domain: &str,
    vsd: bool,
    vsd_delta_mm: f64,
    targets: Option<PathBuf>,
    models: Option<PathBuf>,
    full: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let domain: DomainFilter = domain.parse().py_err()?;
    if !(vsd_delta_mm.is_finite() && vsd_delta_mm >= 0.0) {
        return Err(bad_arg("vsd_delta_mm", format!("must be a length ≥ 0 in mm, got {vsd_delta_mm}")));
    }
    let cfg = EvalConfig {
        split: split.to_string(),
        domain,
        compute_vsd: vsd,
        vsd: VsdParams { delta_mm: vsd_delta_mm, ..Default::default() },
        targets_path: targets,
        models_dir: models,
    };
    let report = py
        .detach(|| -> posemble::Result<_> {
            let results = read_results_csv(&results_csv)?;
            let gpu = if vsd { Some(crate::gpu()?) } else { None };
            let rep = evaluate(gpu, &dataset, &results, &cfg, |_, _| {})
                .map_err(|e| e.context(format!("evaluating {}", results_csv.display())))?;
            Ok(if full { Report::Full(rep.to_json().to_pretty()) } else { Report::Summary(rep.summary()) })
        })
        .py_err()?;
    match report {
        Report::Summary(summary) => json_to_py(py, &summary),
        // The full report has inf for gated errors, which standard JSON cannot carry: Python's json reads it.
        Report::Full(text) => py.import("json")?.call_method1("loads", (text,)),
    }
}

/// bop_toolkit's pose errors of estimated against true poses of one object.
///
/// R_est, R_gt: (3, 3) or (n, 3, 3); t_est, t_gt: (3,) or (n, 3), mm; K: (3, 3). model: the object's mesh
/// (models_eval); models_info: its models_info.json; obj_id: the object. With width and height (px), also VSD
/// (10 values, bop19's τ) against depth_mm, float32 (height, width) mm (default: no depth, which bop19 counts as
/// visible). Gating as the eval script: mssd, add, adi are inf when the centres are a diameter apart.
///
/// Returns dict(mssd, mspd, add, adi, re_deg, te[, vsd]): floats (vsd a (10,) array) for one pose, arrays
/// (n,) (vsd (n, 10)) for n poses.
#[pyfunction]
#[pyo3(signature = (
    R_est, t_est, R_gt, t_gt, K, *, model, models_info, obj_id, width=None, height=None, depth_mm=None
))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn pose_error<'py>(
    py: Python<'py>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    model: PathBuf,
    models_info: PathBuf,
    obj_id: u32,
    width: Option<u32>,
    height: Option<u32>,
    depth_mm: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (est, single) = poses(R_est, t_est, "R_est", "t_est")?;
    let (gt, single_gt) = poses(R_gt, t_gt, "R_gt", "t_gt")?;
    if single != single_gt || est.len() != gt.len() {
        return Err(bad_arg("R_gt", format!("{} true poses for {} estimates", gt.len(), est.len())));
    }
    let k = intrinsics(K, "K")?;
    let size = match (width, height) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Some((w, h)),
        (None, None) => None,
        _ => return Err(bad_arg("width", "give width and height (both > 0) for VSD, or neither")),
    };
    let depth = match (depth_mm, size) {
        (Some(d), Some((w, h))) => {
            let a = array::<f32>(d, "depth_mm")?;
            a.expect_shape(&[Some(h as usize), Some(w as usize)], &format!("({h}, {w}), height × width"))?;
            Some(a.slice().to_vec())
        }
        (Some(_), None) => return Err(bad_arg("depth_mm", "VSD needs width and height too")),
        (None, _) => None,
    };
    type Rows = (Vec<[f64; 6]>, Vec<Vec<f64>>);
    let (rows, vsds): Rows = py
        .detach(|| -> posemble::Result<Rows> {
            let infos = read_models_info(&models_info)?;
            let info = infos
                .get(&obj_id)
                .ok_or_else(|| Error::parse(&models_info, format!("obj {obj_id}"), "object id not listed"))?;
            let mesh = posemble::io::models::load_mesh(&model)?;
            let em = ErrorModel::new(&mesh, info).map_err(|e| e.context(model.display().to_string()))?;
            let rows = est
                .iter()
                .zip(&gt)
                .map(|(e, g)| {
                    [
                        em.mssd_gated(e, g),
                        em.mspd(e, g, &k),
                        em.add_gated(e, g),
                        em.adi_gated(e, g),
                        re_deg(e, g),
                        te(e, g),
                    ]
                })
                .collect();
            let Some((w, h)) = size else { return Ok((rows, Vec::new())) };
            let (ctx, renderer) = crate::gpu()?;
            let gm = GpuMesh::new(ctx, &mesh, "pose_error model")?;
            let depth = depth.unwrap_or_else(|| vec![0.0; w as usize * h as usize]);
            let dist = depth_to_distance_mm(&depth, w, &k);
            let vsds = est
                .iter()
                .zip(&gt)
                .map(|(e, g)| vsd(ctx, renderer, &gm, e, g, &dist, &k, w, h, em.diameter_mm, &VsdParams::default()))
                .collect::<posemble::Result<_>>()?;
            Ok((rows, vsds))
        })
        .py_err()?;
    let d = PyDict::new(py);
    for (c, name) in ["mssd", "mspd", "add", "adi", "re_deg", "te"].iter().enumerate() {
        let col: Vec<f64> = rows.iter().map(|r| r[c]).collect();
        if single {
            d.set_item(*name, col[0])?;
        } else {
            d.set_item(*name, new_array(py, col, &[rows.len()])?)?;
        }
    }
    if size.is_some() {
        let n_tau = vsds.first().map_or(10, Vec::len);
        let flat: Vec<f64> = vsds.concat();
        let shape: Vec<usize> = if single { vec![n_tau] } else { vec![vsds.len(), n_tau] };
        d.set_item("vsd", new_array(py, flat, &shape)?)?;
    }
    Ok(d)
}
