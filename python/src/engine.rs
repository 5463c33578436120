//! `posemble.Engine`: the library's `Engine` over the process's shared GPU context, built from a BOP models folder
//! and trained members (`weights=`) or the simulated source (`simulated=`). Every call releases the GIL while the
//! engine works; calls on one engine from several threads take turns.

use crate::arrays::{array, intrinsics, new_array, poses, stacked};
use crate::config::{self, KEYS};
use crate::convert::{fill_estimate, serde_to_py};
use crate::errors::{bad_arg, IntoPy};
use posemble::engine::{DetectionResult, Engine, MemberSource, SimulatedEnsemble};
use posemble::gpu::GpuContext;
use posemble::io::bop::DepthImage;
use posemble::io::models::ModelSet;
use posemble::nets::{NetsBackend, Networks};
use posemble::{Detection, Pose};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;

/// The keys of `simulated=dict(...)`.
const SIMULATED_KEYS: [&str; 6] = ["members", "sigma", "outliers", "seed", "key_amplitude", "key_freq_scale"];
/// The keys of one detection dict.
const DETECTION_KEYS: [&str; 5] = ["obj_id", "bbox_xywh", "score", "R_gt", "t_gt"];

fn simulated_source(d: &Bound<'_, PyDict>, default_seed: u64) -> PyResult<SimulatedEnsemble> {
    for k in d.keys() {
        let k: String = k.extract().map_err(|_| bad_arg("simulated", "keys must be strings"))?;
        if !SIMULATED_KEYS.contains(&k.as_str()) {
            return Err(bad_arg(
                &format!("simulated[\"{k}\"]"),
                format!("unknown key (known: {})", SIMULATED_KEYS.join(", ")),
            ));
        }
    }
    let num = |k: &str| -> PyResult<Option<f64>> {
        d.get_item(k)?
            .map(|v| v.extract::<f64>().map_err(|_| bad_arg(&format!("simulated[\"{k}\"]"), "expected a number")))
            .transpose()
    };
    let int = |k: &str| -> PyResult<Option<u64>> {
        d.get_item(k)?
            .map(|v| v.extract::<u64>().map_err(|_| bad_arg(&format!("simulated[\"{k}\"]"), "expected an int ≥ 0")))
            .transpose()
    };
    let mut s = SimulatedEnsemble { seed: default_seed, ..Default::default() };
    if let Some(v) = int("members")? {
        s.members = usize::try_from(v).unwrap_or(usize::MAX);
    }
    if let Some(v) = num("sigma")? {
        s.sigma = v;
    }
    if let Some(v) = num("outliers")? {
        s.outlier_fraction = v;
    }
    if let Some(v) = int("seed")? {
        s.seed = v;
    }
    if let Some(v) = num("key_amplitude")? {
        s.key_amplitude = v;
    }
    if let Some(v) = num("key_freq_scale")? {
        s.key_freq_scale = v;
    }
    Ok(s)
}

fn nets_backend(name: &str) -> PyResult<NetsBackend> {
    match name {
        "auto" => Ok(NetsBackend::Auto),
        "wgsl" => Ok(NetsBackend::Wgsl),
        "cpu" => Ok(NetsBackend::Cpu),
        _ => Err(bad_arg("nets_backend", format!("\"{name}\": expected auto, wgsl or cpu"))),
    }
}

/// One detection dict → a library detection (`R_gt`, `t_gt`: the true pose, which only the simulated source uses).
fn detection(d: &Bound<'_, PyAny>, i: usize) -> PyResult<Detection> {
    let what = format!("detections[{i}]");
    let d = d.cast::<PyDict>().map_err(|_| PyTypeError::new_err(format!("{what}: expected a dict")))?;
    for k in d.keys() {
        let k: String = k.extract().map_err(|_| bad_arg(&what, "keys must be strings"))?;
        if !DETECTION_KEYS.contains(&k.as_str()) {
            return Err(bad_arg(
                &format!("{what}[\"{k}\"]"),
                format!("unknown key (known: {})", DETECTION_KEYS.join(", ")),
            ));
        }
    }
    let field = |k: &str| -> PyResult<Bound<'_, PyAny>> {
        d.get_item(k)?.ok_or_else(|| bad_arg(&format!("{what}[\"{k}\"]"), "missing"))
    };
    let obj_id: u32 =
        field("obj_id")?.extract().map_err(|_| bad_arg(&format!("{what}[\"obj_id\"]"), "expected an int ≥ 0"))?;
    let bbox = crate::arrays::cast_f64(&field("bbox_xywh")?, &format!("{what}[\"bbox_xywh\"]"))?;
    bbox.expect_shape(&[Some(4)], "(4,): x, y, w, h in px")?;
    let score = match d.get_item("score")? {
        Some(v) => v.extract::<f64>().map_err(|_| bad_arg(&format!("{what}[\"score\"]"), "expected a number"))?,
        None => 1.0,
    };
    let gt_pose: Option<Pose> = match (d.get_item("R_gt")?, d.get_item("t_gt")?) {
        (Some(r), Some(t)) => {
            let (p, single) = poses(&r, &t, &format!("{what}[\"R_gt\"]"), &format!("{what}[\"t_gt\"]"))?;
            if !single {
                return Err(bad_arg(&format!("{what}[\"R_gt\"]"), "expected one pose: R (3, 3) and t (3,)"));
            }
            p.first().copied()
        }
        (None, None) => None,
        _ => return Err(bad_arg(&what, "give both R_gt and t_gt, or neither")),
    };
    let b = bbox.slice();
    Ok(Detection { obj_id, bbox_xywh_px: [b[0], b[1], b[2], b[3]], score, gt_pose })
}

/// One detection's result as a dict (see `Engine.estimate`).
fn result_dict<'py>(py: Python<'py>, r: &DetectionResult, timings: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("obj_id", r.detection.obj_id)?;
    d.set_item("bbox_xywh", new_array(py, r.detection.bbox_xywh_px.to_vec(), &[4])?)?;
    d.set_item("score", r.detection.score)?;
    fill_estimate(&d, &r.members, &r.member_poses, r.ensemble.as_ref(), r.reason.as_ref())?;
    match &r.crop {
        Some(c) => d.set_item("K_crop", new_array(py, c.k_crop.to_row_major().to_vec(), &[3, 3])?)?,
        None => d.set_item("K_crop", py.None())?,
    }
    d.set_item("detection_id", r.members.first().map(|m| m.detection_id))?;
    d.set_item("timings", timings)?;
    match &r.debug {
        Some(dbg) => {
            let res = dbg.res_px;
            let n = dbg.queries.len();
            let g = PyDict::new(py);
            g.set_item("crop_rgb", new_array(py, dbg.crop_rgb.clone(), &[res, res, 3])?)?;
            g.set_item("queries", new_array(py, dbg.queries.concat(), &[n, res, res, 12])?)?;
            g.set_item("mask_logits", new_array(py, dbg.mask_logits.concat(), &[n, res, res])?)?;
            let hyps = dbg
                .hypotheses
                .iter()
                .map(|h| {
                    let (r, t) = stacked(py, &h.iter().map(|(p, _)| *p).collect::<Vec<_>>())?;
                    let s: Vec<f64> = h.iter().map(|(_, s)| *s).collect();
                    let e = PyDict::new(py);
                    e.set_item("R", r)?;
                    e.set_item("t", t)?;
                    e.set_item("scores", new_array(py, s, &[h.len()])?)?;
                    Ok(e)
                })
                .collect::<PyResult<Vec<_>>>()?;
            g.set_item("hypotheses", PyList::new(py, hyps)?)?;
            d.set_item("debug", g)?;
        }
        None => d.set_item("debug", py.None())?,
    }
    Ok(d)
}

/// The ensemble engine: crops, member outputs (trained SurfEmb networks or the simulated source), hypotheses,
/// refinement and ensemble statistics for RGB(-D) images.
///
/// Engine(models_dir, weights=None, simulated=None, config=None, object_ids=None, nets_backend="auto",
///        rotation_ensemble=False)
///
/// models_dir: a BOP models folder (obj_XXXXXX.ply + models_info.json). Exactly one of
/// weights: SurfEmb .ckpt / .safetensors member files, or folders of them (one member each), and
/// simulated: dict(members=10, sigma=0.3, outliers=0.1, seed=config seed, key_amplitude=2.5, key_freq_scale=0.8),
///   the SIMULATED stand-in for trained networks that fakes their outputs from each detection's true pose.
/// config: dict with any of quick (the small CPU-driver sizes), res_px, surface_samples, keep_debug, seed,
///   hypotheses, refine, refine_logz_samples, refine_backend ("gpu"/"cpu"), depth_refine, alpha, down_sample,
///   ddof, rotation_mean ("chordal"/"markley").
/// object_ids: obj_ids in the checkpoints' object order (default: the models' ids, sorted).
/// Raises ValueError (bad settings), OSError (unreadable files), GpuError (no GPU adapter).
#[pyclass(module = "posemble", name = "Engine", frozen)]
pub struct PyEngine {
    engine: Mutex<Engine<'static>>,
    members: usize,
    object_ids: Vec<u32>,
    source: &'static str,
}

impl PyEngine {
    /// Runs `f` on the engine with the GIL released (calls from other threads wait for the engine there, detached,
    /// so none of them can hold the GIL while waiting). The engine's calls take `&self`, so one that panicked left
    /// nothing half-changed: a poisoned lock is taken over.
    fn with<T: Send>(&self, py: Python<'_>, f: impl FnOnce(&Engine<'static>) -> T + Send) -> T {
        py.detach(|| f(&self.engine.lock().unwrap_or_else(|e| e.into_inner())))
    }
}

#[pymethods]
impl PyEngine {
    #[new]
    #[pyo3(signature = (
    models_dir, weights=None, simulated=None, config=None, object_ids=None, nets_backend="auto",
    rotation_ensemble=false
))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        models_dir: PathBuf,
        weights: Option<Vec<PathBuf>>,
        simulated: Option<&Bound<'_, PyDict>>,
        config: Option<&Bound<'_, PyDict>>,
        object_ids: Option<Vec<u32>>,
        nets_backend: &str,
        rotation_ensemble: bool,
    ) -> PyResult<Self> {
        let settings = config::parse(config, &KEYS, "config")?;
        let cfg = settings.config;
        let backend = self::nets_backend(nets_backend)?;
        let sim = simulated.map(|d| simulated_source(d, cfg.seed)).transpose()?;
        if sim.is_some() == weights.is_some() {
            return Err(bad_arg("Engine", "pass either weights=[...] (trained members) or simulated=dict(...)"));
        }
        let engine = py.detach(move || -> posemble::Result<Engine<'static>> {
            let ctx = GpuContext::shared()?;
            let models = ModelSet::load(&models_dir)?;
            let source = match sim {
                Some(s) => MemberSource::Simulated(s),
                None => {
                    let ensemble = Networks::load(ctx, &weights.unwrap_or_default(), backend)?;
                    let ids = object_ids.unwrap_or_else(|| models.ids());
                    if ids.len() > ensemble.n_objects() {
                        return Err(posemble::Error::invalid(
                            "object_ids",
                            format!(
                                "{} object ids but the checkpoints hold {} objects: pass object_ids",
                                ids.len(),
                                ensemble.n_objects()
                            ),
                        ));
                    }
                    let object_index: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
                    MemberSource::Networks { ensemble, object_index, rotation_ensemble }
                }
            };
            Engine::new(ctx, &models, source, cfg)
        });
        let engine = engine.py_err()?;
        let (members, object_ids, source) = (engine.members(), engine.object_ids(), engine.source().label());
        Ok(PyEngine { engine: Mutex::new(engine), members, object_ids, source })
    }

    /// Runs the ensemble on one image.
    ///
    /// image: uint8 (H, W, 3) RGB. K: (3, 3) camera matrix. detections: list of dicts with obj_id, bbox_xywh
    /// (x, y, w, h in px), score (default 1), and R_gt (3, 3) / t_gt (3,) mm, the true pose the simulated source
    /// needs. depth: optional float32 (H, W) depth in mm (0 = no measurement), for depth refinement.
    /// frame_id: keys the random streams (the same id, seed and input give the same poses).
    ///
    /// Returns one dict per detection, in input order: R (n, 3, 3) and t (n, 3) mm, the final poses of the n
    /// members with a pose, member_ids, scores, members (every member's best hypothesis, score, counts, refined
    /// pose and reasons), mean ({"R", "t"} or None), std and mean_components (per representation: rotation_matrix
    /// (9,), quaternion (4,), euler_xyz (3,), rotvec (3,), translation (3,)), reference_member, reason (why there
    /// is no mean; None when there is one), K_crop, detection_id, timings (the image's stage times in s and GPU
    /// counts; the stages run batched over the image) and debug (crop, member outputs and scored hypotheses with
    /// config keep_debug=True, else None).
    #[pyo3(signature = (image, K, detections, depth=None, frame_id=0))]
    #[allow(non_snake_case)]
    fn estimate<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        K: &Bound<'py, PyAny>,
        detections: &Bound<'py, PyAny>,
        depth: Option<&Bound<'py, PyAny>>,
        frame_id: u64,
    ) -> PyResult<Bound<'py, PyList>> {
        let img = array::<u8>(image, "image")?;
        img.expect_shape(&[None, None, Some(3)], "(H, W, 3)")?;
        let (h, w) = (img.shape[0], img.shape[1]);
        let too_big = || bad_arg("image", format!("{w}×{h} px is too large"));
        let rgb = image::RgbImage::from_raw(
            u32::try_from(w).map_err(|_| too_big())?,
            u32::try_from(h).map_err(|_| too_big())?,
            img.slice().to_vec(),
        )
        .ok_or_else(too_big)?;
        let k = intrinsics(K, "K")?;
        let dets: Vec<Detection> = detections
            .try_iter()
            .map_err(|_| PyTypeError::new_err("detections: expected a list of dicts"))?
            .enumerate()
            .map(|(i, d)| detection(&d?, i))
            .collect::<PyResult<_>>()?;
        let depth = match depth {
            Some(d) => {
                let a = array::<f32>(d, "depth")?;
                a.expect_shape(&[Some(h), Some(w)], &format!("({h}, {w}), the image's size"))?;
                Some(DepthImage::new(w as u32, h as u32, a.slice().to_vec()).py_err()?)
            }
            None => None,
        };
        let result = self.with(py, |e| e.estimate_frame(frame_id, &rgb, &k, &dets, depth.as_ref())).py_err()?;
        let timings = serde_to_py(py, &result.timings)?;
        let items = result.detections.iter().map(|r| result_dict(py, r, &timings)).collect::<PyResult<Vec<_>>>()?;
        PyList::new(py, items)
    }

    /// The engine's surface of one object: dict(points_mm (m, 3) float32, normals (m, 3) float32, keys
    /// (members, m, 12) float32 — each member's keys of the points —, diameter_mm). With the outputs in an
    /// estimate's debug data, it is what `estimate_from_outputs` needs to reproduce the engine.
    fn surface<'py>(&self, py: Python<'py>, obj_id: u32) -> PyResult<Bound<'py, PyDict>> {
        let copied = self.with(py, |e| {
            e.object_surface(obj_id)
                .map(|s| (s.points_mm.concat(), s.normals.concat(), s.keys.concat(), s.keys.len(), s.diameter_mm))
        });
        let (points, normals, keys, n, diameter_mm) =
            copied.ok_or_else(|| bad_arg("obj_id", format!("{obj_id} is not one of the engine's objects")))?;
        let m = points.len() / 3;
        let d = PyDict::new(py);
        d.set_item("points_mm", new_array(py, points, &[m, 3])?)?;
        d.set_item("normals", new_array(py, normals, &[m, 3])?)?;
        d.set_item("keys", new_array(py, keys, &[n, m, 12])?)?;
        d.set_item("diameter_mm", diameter_mm)?;
        Ok(d)
    }

    /// Member `member`'s keys (n, 12) float32 of model-frame points (n, 3) float32 of object `obj_id`: its key
    /// net, or the simulated source's key function. Usable as `estimate_from_outputs(key_fn=...)`.
    fn member_keys<'py>(
        &self,
        py: Python<'py>,
        obj_id: u32,
        member: usize,
        points_mm: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = array::<f32>(points_mm, "points_mm")?;
        p.expect_shape(&[None, Some(3)], "(n, 3)")?;
        let pts = p.rows3();
        let keys = self.with(py, |e| e.member_keys(obj_id, member, &pts)).py_err()?;
        new_array(py, keys, &[pts.len(), 12])
    }

    /// Members in the ensemble.
    #[getter]
    fn members(&self) -> usize {
        self.members
    }

    /// The obj_ids the engine can estimate.
    #[getter]
    fn object_ids(&self) -> Vec<u32> {
        self.object_ids.clone()
    }

    /// "networks" or "SIMULATED".
    #[getter]
    fn source(&self) -> &'static str {
        self.source
    }
}
