//! `posemble.estimate_from_outputs`: the library's `outputs::estimate_outputs` on NumPy arrays — the estimator and
//! the ensemble statistics on network outputs the caller made (a SurfEmb member in PyTorch), with an optional
//! Python key function for refinement.

use crate::arrays::{array, intrinsics, new_array, Arr};
use crate::config::{self, ENGINE_ONLY, KEYS};
use crate::convert::{fill_estimate, serde_to_py};
use crate::errors::{bad_arg, IntoPy};
use posemble::hypotheses::KeyFn;
use posemble::outputs::{estimate_outputs, MemberOutputs, OutputsInput, OutputsObject};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// Per-member arrays: one stacked (N, ...) array, or a list of N arrays.
enum PerMember<'py> {
    Stacked(Arr<'py, f32>),
    List(Vec<Arr<'py, f32>>),
}

impl PerMember<'_> {
    fn len(&self) -> usize {
        match self {
            PerMember::Stacked(a) => a.shape[0],
            PerMember::List(v) => v.len(),
        }
    }

    /// Member i's elements (C order).
    fn member(&self, i: usize) -> &[f32] {
        match self {
            PerMember::Stacked(a) => {
                let per = a.slice().len() / a.shape[0].max(1);
                &a.slice()[i * per..(i + 1) * per]
            }
            PerMember::List(v) => v[i].slice(),
        }
    }

    /// The shape of one member's array.
    fn member_shape(&self, i: usize) -> &[usize] {
        match self {
            PerMember::Stacked(a) => &a.shape[1..],
            PerMember::List(v) => &v[i].shape,
        }
    }
}

/// Argument `name`: a float32 (N, *dims) array or a list/tuple of N float32 arrays of shape `dims`, N ≥ 1.
fn per_member<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dims: &[Option<usize>],
    pattern: &str,
) -> PyResult<PerMember<'py>> {
    let out = if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let v = obj
            .try_iter()?
            .enumerate()
            .map(|(i, x)| {
                let a = array::<f32>(&x?, &format!("{name}[{i}]"))?;
                a.expect_shape(dims, pattern)?;
                Ok(a)
            })
            .collect::<PyResult<Vec<_>>>()?;
        PerMember::List(v)
    } else {
        let a = array::<f32>(obj, name)?;
        let mut all = vec![None];
        all.extend_from_slice(dims);
        a.expect_shape(&all, &format!("(members, {}", pattern.trim_start_matches('(')))?;
        PerMember::Stacked(a)
    };
    if out.len() == 0 {
        return Err(bad_arg(name, "no members"));
    }
    Ok(out)
}

/// A Python callable `key_fn(member, points_mm (n, 3) float32) -> keys (n, 12) float32` as a library key function.
/// Its first exception is kept and raised after the estimate (refinement sees NaN keys and skips that member).
struct PyKeyFn {
    f: Py<PyAny>,
    member: usize,
    error: Arc<Mutex<Option<PyErr>>>,
}

impl KeyFn for PyKeyFn {
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        let n = points_mm.len();
        let got = Python::attach(|py| -> PyResult<Vec<f32>> {
            let pts = new_array(py, points_mm.concat(), &[n, 3])?;
            let out = self.f.bind(py).call1((self.member, pts))?;
            let a = array::<f32>(&out, &format!("key_fn(member={}) result", self.member))?;
            a.expect_shape(&[Some(n), Some(12)], &format!("({n}, 12)"))?;
            Ok(a.slice().to_vec())
        });
        got.unwrap_or_else(|e| {
            let mut slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
            slot.get_or_insert(e);
            vec![f32::NAN; n * 12]
        })
    }
}

/// Runs the pose estimator and the ensemble statistics on your own network outputs for one detection.
///
/// queries: float32 (members, res, res, 12) — or a list of (res, res, 12) — per-pixel query embeddings of the
///   crop (SurfEmb's (12, res, res) outputs transposed to channels-last).
/// mask_logits: float32 (members, res, res) or a list of (res, res).
/// keys: float32 (members, m, 12) or a list of (m, 12): each member's keys of the surface points.
/// points_mm, normals: float32 (m, 3): the surface points (model frame, mm) and their unit normals.
/// K_crop: (3, 3) intrinsics of the crop.
/// mesh: the object's .ply/.obj (needed for refinement); models_info + obj_id: its diameter and symmetries;
/// diameter_mm: overrides both (one of mesh, models_info, diameter_mm is needed).
/// key_fn: callable(member, points_mm (n, 3) float32) -> (n, 12) float32 keys of arbitrary surface points, which
///   refinement needs (e.g. your key net, or Engine.member_keys).
/// depth: float32 (res, res) sensor depth in the crop, mm, 0 = no measurement (with config depth_refine=True).
/// detection_id: keys the random streams (an engine result's detection_id reproduces its draws).
/// config: as Engine's, without res_px, surface_samples and keep_debug; refinement defaults to on exactly when
///   mesh and key_fn are both given.
///
/// Returns a dict: R (n, 3, 3), t (n, 3), member_ids, scores, members, mean, std, mean_components,
/// reference_member and reason as in Engine.estimate, plus detection_id and timings.
#[pyfunction]
#[pyo3(signature = (
    queries, mask_logits, keys, points_mm, normals, K_crop, *, mesh=None, models_info=None, obj_id=None,
    diameter_mm=None, key_fn=None, depth=None, detection_id=0, config=None
))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn estimate_from_outputs<'py>(
    py: Python<'py>,
    queries: &Bound<'py, PyAny>,
    mask_logits: &Bound<'py, PyAny>,
    keys: &Bound<'py, PyAny>,
    points_mm: &Bound<'py, PyAny>,
    normals: &Bound<'py, PyAny>,
    K_crop: &Bound<'py, PyAny>,
    mesh: Option<PathBuf>,
    models_info: Option<PathBuf>,
    obj_id: Option<u32>,
    diameter_mm: Option<f64>,
    key_fn: Option<Bound<'py, PyAny>>,
    depth: Option<&Bound<'py, PyAny>>,
    detection_id: u32,
    config: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let allowed: Vec<&str> = KEYS.iter().copied().filter(|k| !ENGINE_ONLY.contains(k)).collect();
    let settings = config::parse(config, &allowed, "config")?;
    let mut est_cfg = settings.config.estimator;
    if !settings.given.contains("refine") {
        est_cfg.refine = mesh.is_some() && key_fn.is_some();
    }
    let stats_cfg = settings.config.stats;

    let q = per_member(queries, "queries", &[None, None, Some(12)], "(res, res, 12)")?;
    let n = q.len();
    let res = q.member_shape(0)[0];
    for i in 0..n {
        let s = q.member_shape(i);
        if s[0] != res || s[1] != res {
            return Err(bad_arg(
                &format!("queries[{i}]"),
                format!("expected a square ({res}, {res}, 12) crop, got {s:?}"),
            ));
        }
    }
    let l = per_member(mask_logits, "mask_logits", &[Some(res), Some(res)], &format!("({res}, {res})"))?;
    let p = array::<f32>(points_mm, "points_mm")?;
    p.expect_shape(&[None, Some(3)], "(m, 3)")?;
    let m = p.shape[0];
    let nrm = array::<f32>(normals, "normals")?;
    nrm.expect_shape(&[Some(m), Some(3)], &format!("({m}, 3), one normal per point"))?;
    let k = per_member(keys, "keys", &[Some(m), Some(12)], &format!("({m}, 12)"))?;
    for (name, len) in [("mask_logits", l.len()), ("keys", k.len())] {
        if len != n {
            return Err(bad_arg(name, format!("{len} members, but queries has {n}")));
        }
    }
    let k_crop = intrinsics(K_crop, "K_crop")?;
    let depth = depth.map(|d| -> PyResult<_> {
        let a = array::<f32>(d, "depth")?;
        a.expect_shape(&[Some(res), Some(res)], &format!("({res}, {res}), the crop's size"))?;
        Ok(a)
    });
    let depth = depth.transpose()?;
    let info = match (models_info, obj_id) {
        (Some(path), Some(id)) => Some((path, id)),
        (None, None) => None,
        (Some(_), None) => return Err(bad_arg("obj_id", "models_info needs the object's obj_id")),
        (None, Some(_)) => return Err(bad_arg("models_info", "obj_id is given but models_info is not")),
    };
    let error = Arc::new(Mutex::new(None));
    let key_fns: Vec<PyKeyFn> = match &key_fn {
        Some(f) if !f.is_callable() => return Err(PyTypeError::new_err("key_fn: expected a callable")),
        Some(f) => (0..n).map(|member| PyKeyFn { f: f.clone().unbind(), member, error: error.clone() }).collect(),
        None => Vec::new(),
    };
    let (points, normals) = (p.rows3(), nrm.rows3());
    // Slices into the arrays (borrowed, not copied): they cross into the GIL-free section; the arrays do not.
    let members: Vec<MemberOutputs> =
        (0..n).map(|i| MemberOutputs { queries: q.member(i), mask_logits: l.member(i), keys: k.member(i) }).collect();
    let depth_mm: Option<&[f32]> = depth.as_ref().map(|d| d.slice());
    let result = py.detach(|| -> posemble::Result<_> {
        let object = OutputsObject::load(
            points,
            normals,
            mesh.as_deref(),
            info.as_ref().map(|(p, i)| (p.as_path(), *i)),
            diameter_mm,
        )?;
        let (ctx, renderer) = crate::gpu()?;
        let input = OutputsInput {
            object: &object,
            res_px: res,
            k_crop,
            members,
            key_fns: key_fns.iter().map(|f| f as &dyn KeyFn).collect(),
            detection_id,
            depth_mm,
        };
        estimate_outputs(ctx, renderer, &input, &est_cfg, &stats_cfg)
    });
    if let Some(e) = error.lock().unwrap_or_else(|p| p.into_inner()).take() {
        return Err(e);
    }
    let r = result.py_err()?;
    let d = PyDict::new(py);
    fill_estimate(&d, &r.members, &r.member_poses, r.ensemble.as_ref(), r.reason.as_ref())?;
    d.set_item("detection_id", detection_id)?;
    d.set_item("timings", serde_to_py(py, &r.timings)?)?;
    Ok(d)
}
