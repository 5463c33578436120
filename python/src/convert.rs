//! Library results → Python dicts of NumPy arrays: the per-detection estimate (member poses, ensemble mean and
//! standard deviations per representation, reasons) that `Engine.estimate` and `estimate_from_outputs` share, and
//! serde values (timings, reports) → plain dicts.

use crate::arrays::{mat3, new_array, stacked, vec3};
use posemble::engine::DetectionSkip;
use posemble::ensemble::{Components, EnsembleStats, MemberPose, Representation};
use posemble::hypotheses::MemberEstimate;
use posemble::Pose;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde_json::Value;

/// A JSON value as Python objects (objects → dict in their order, numbers → int or float).
pub fn json_to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => match (n.as_i64(), n.as_u64()) {
            (Some(i), _) => i.into_pyobject(py)?.into_any(),
            (None, Some(u)) => u.into_pyobject(py)?.into_any(),
            _ => n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any(),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(a) => {
            PyList::new(py, a.iter().map(|x| json_to_py(py, x)).collect::<PyResult<Vec<_>>>()?)?.into_any()
        }
        Value::Object(o) => {
            let d = PyDict::new(py);
            for (k, x) in o {
                d.set_item(k, json_to_py(py, x)?)?;
            }
            d.into_any()
        }
    })
}

/// A serialisable library value (timings, counts, metrics) as a dict.
pub fn serde_to_py<'py>(py: Python<'py>, v: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let value = serde_json::to_value(v).map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    json_to_py(py, &value)
}

/// {"R": (3, 3), "t": (3,)} of a pose, or None.
fn pose_dict<'py>(py: Python<'py>, p: Option<&Pose>) -> PyResult<Bound<'py, PyAny>> {
    let Some(p) = p else { return Ok(py.None().into_bound(py)) };
    let d = PyDict::new(py);
    d.set_item("R", mat3(py, &p.r)?)?;
    d.set_item("t", vec3(py, &p.t_mm)?)?;
    Ok(d.into_any())
}

/// Components per representation name, each a float64 array.
fn components<'py>(py: Python<'py>, c: &Components) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for rep in Representation::ALL {
        let v = c.get(rep).to_vec();
        let n = v.len();
        d.set_item(rep.name(), new_array(py, v, &[n])?)?;
    }
    Ok(d)
}

/// One member's estimate: the best hypothesis, its score and counts, the refined poses, and the reasons.
fn member_dict<'py>(py: Python<'py>, e: &MemberEstimate) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("member", e.member)?;
    d.set_item("pose", pose_dict(py, e.pose.as_ref())?)?;
    d.set_item("score", e.score)?;
    d.set_item("refined", pose_dict(py, e.refined.as_ref())?)?;
    d.set_item("depth_refined", pose_dict(py, e.depth_refined.as_ref())?)?;
    d.set_item("counts", serde_to_py(py, &e.counts)?)?;
    d.set_item("reason", e.reason.as_ref().map(|r| r.to_string()))?;
    d.set_item("refine_note", e.refine_note.as_ref().map(|r| r.to_string()))?;
    d.set_item("depth_note", e.depth_note.as_ref().map(|r| r.to_string()))?;
    d.set_item("refine_report", serde_to_py(py, &e.refine_report)?)?;
    Ok(d)
}

/// Fills `d` with one detection's estimate: `R` (n, 3, 3) and `t` (n, 3) of the n members with a pose (their final
/// poses), `member_ids`, `scores`, `members` (every member's estimate), `mean` ({R, t} or None), `std` and
/// `mean_components` (per representation, or None), `reference_member` and `reason`.
pub fn fill_estimate(
    d: &Bound<'_, PyDict>,
    members: &[MemberEstimate],
    member_poses: &[(usize, MemberPose)],
    ensemble: Option<&EnsembleStats>,
    reason: Option<&DetectionSkip>,
) -> PyResult<()> {
    let py = d.py();
    let poses: Vec<Pose> = member_poses.iter().map(|(_, m)| m.pose).collect();
    let (r, t) = stacked(py, &poses)?;
    d.set_item("R", r)?;
    d.set_item("t", t)?;
    let ids: Vec<i64> = member_poses.iter().map(|(i, _)| *i as i64).collect();
    d.set_item("member_ids", new_array(py, ids, &[member_poses.len()])?)?;
    let scores: Vec<f64> = member_poses.iter().map(|(_, m)| m.score).collect();
    d.set_item("scores", new_array(py, scores, &[member_poses.len()])?)?;
    let list = PyList::new(py, members.iter().map(|e| member_dict(py, e)).collect::<PyResult<Vec<_>>>()?)?;
    d.set_item("members", list)?;
    match ensemble {
        Some(s) => {
            d.set_item("mean", pose_dict(py, Some(&s.mean_pose))?)?;
            d.set_item("std", components(py, &s.std)?)?;
            d.set_item("mean_components", components(py, &s.mean)?)?;
            // The member (id) the others were aligned to: the best-scoring one.
            d.set_item("reference_member", member_poses.get(s.aligned.reference).map(|(i, _)| *i))?;
        }
        None => {
            for k in ["mean", "std", "mean_components", "reference_member"] {
                d.set_item(k, py.None())?;
            }
        }
    }
    d.set_item("reason", reason.map(|r| r.to_string()))?;
    Ok(())
}
