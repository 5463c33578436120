//! `posemble.calibration.metrics` and `.reliability`: the library's calibration of Gaussian predictions
//! N(y_pred, y_std²) against targets y_true (CPU, f64), on NumPy arrays of any real dtype.

use crate::arrays::{cast_f64, new_array, Arr};
use crate::convert::serde_to_py;
use crate::errors::IntoPy;
use posemble::calibration::{all_metrics, reliability_diagram, uniform_levels, MetricsConfig, ProportionType};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The three 1-D arrays of one prediction set (the library checks lengths, finiteness and σ > 0).
fn triples<'py>(
    y_pred: &Bound<'py, PyAny>,
    y_std: &Bound<'py, PyAny>,
    y_true: &Bound<'py, PyAny>,
) -> PyResult<[Arr<'py, f64>; 3]> {
    let arrays = [cast_f64(y_pred, "y_pred")?, cast_f64(y_std, "y_std")?, cast_f64(y_true, "y_true")?];
    for a in &arrays {
        a.expect_shape(&[None], "(n,)")?;
    }
    Ok(arrays)
}

/// uncertainty-toolbox's metrics and the paper's UCS of predictions N(y_pred, y_std²) against y_true.
///
/// y_pred, y_std, y_true: (n,) arrays. num_bins: expected proportions of the calibration errors (toolbox default
/// 100); prop_type: "interval" (toolbox default) or "quantile"; ucs_step: Δp of the UCS grid (paper: 0.1).
/// Returns dict(count, ucs, ucs_area, rms_cal, ma_cal, miscal_area, sharpness, nll, crps, check, interval,
/// kuleshov_cal). Raises ValueError naming the array and index for empty, mismatched, non-finite or σ ≤ 0 input.
#[pyfunction]
#[pyo3(signature = (y_pred, y_std, y_true, *, num_bins=100, prop_type="interval", ucs_step=0.1))]
pub fn calibration_metrics<'py>(
    py: Python<'py>,
    y_pred: &Bound<'py, PyAny>,
    y_std: &Bound<'py, PyAny>,
    y_true: &Bound<'py, PyAny>,
    num_bins: usize,
    prop_type: &str,
    ucs_step: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let [p, s, t] = triples(y_pred, y_std, y_true)?;
    let cfg = MetricsConfig { num_bins, prop_type: ProportionType::parse(prop_type).py_err()?, ucs_step };
    let (p, s, t) = (p.slice(), s.slice(), t.slice());
    let m = py.detach(|| all_metrics(p, s, t, &cfg)).py_err()?;
    serde_to_py(py, &m)
}

/// The reliability diagram of predictions N(y_pred, y_std²) against y_true.
///
/// levels: expected levels p_j, strictly increasing in [0, 1] (default: 0, step, 2·step, ..., 1);
/// prop_type: "quantile" (the paper's: F(y_true) ≤ p) or "interval" (y_true in the central interval of
/// probability p). Returns dict(kind, expected (M,), observed (M,), count).
#[pyfunction]
#[pyo3(signature = (y_pred, y_std, y_true, *, step=0.1, levels=None, prop_type="quantile"))]
pub fn calibration_reliability<'py>(
    py: Python<'py>,
    y_pred: &Bound<'py, PyAny>,
    y_std: &Bound<'py, PyAny>,
    y_true: &Bound<'py, PyAny>,
    step: f64,
    levels: Option<&Bound<'py, PyAny>>,
    prop_type: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let [p, s, t] = triples(y_pred, y_std, y_true)?;
    let kind = ProportionType::parse(prop_type).py_err()?;
    let levels: Vec<f64> = match levels {
        Some(l) => {
            let a = cast_f64(l, "levels")?;
            a.expect_shape(&[None], "(M,)")?;
            a.slice().to_vec()
        }
        None => uniform_levels(step).map_err(|e| e.context("step")).py_err()?,
    };
    let (p, s, t) = (p.slice(), s.slice(), t.slice());
    let diag = py.detach(|| reliability_diagram(p, s, t, &levels, kind)).py_err()?;
    let d = PyDict::new(py);
    d.set_item("kind", prop_type)?;
    let m = diag.expected.len();
    d.set_item("expected", new_array(py, diag.expected, &[m])?)?;
    d.set_item("observed", new_array(py, diag.observed, &[m])?)?;
    d.set_item("count", diag.count)?;
    Ok(d)
}
