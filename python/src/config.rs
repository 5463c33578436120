//! The `config=dict(...)` of `Engine` and `estimate_from_outputs` → the library's `EngineConfig`: every key named
//! once here, unknown keys and wrong types refused with the key named. The library checks the values' bounds.

use crate::errors::bad_arg;
use posemble::ensemble::RotationMean;
use posemble::hypotheses::RefineBackend;
use posemble::EngineConfig;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::collections::BTreeSet;

/// The keys only the engine reads (crops and surface sampling happen there).
pub const ENGINE_ONLY: [&str; 3] = ["res_px", "surface_samples", "keep_debug"];

/// Every key, in the order the docs list them.
pub const KEYS: [&str; 14] = [
    "quick",
    "res_px",
    "surface_samples",
    "keep_debug",
    "seed",
    "hypotheses",
    "refine",
    "refine_logz_samples",
    "refine_backend",
    "depth_refine",
    "alpha",
    "down_sample",
    "ddof",
    "rotation_mean",
];

/// The parsed settings and which keys the caller gave.
pub struct Settings {
    /// The configuration (defaults, or `EngineConfig::quick()` with `quick=True`, then the given keys).
    pub config: EngineConfig,
    /// The keys given.
    pub given: BTreeSet<String>,
}

fn get<'py, T: FromPyObjectOwned<'py>>(d: &Bound<'py, PyDict>, key: &str, what: &str, ty: &str) -> PyResult<Option<T>> {
    match d.get_item(key)? {
        None => Ok(None),
        Some(v) if v.is_none() => Ok(None),
        Some(v) => v.extract::<T>().map(Some).map_err(|_| {
            let got = v.get_type().name().map(|n| n.to_string()).unwrap_or_default();
            bad_arg(&format!("{what}[\"{key}\"]"), format!("expected {ty}, got {got}"))
        }),
    }
}

/// Reads `config` (None: defaults); `allowed` are the keys this call accepts, `what` its name in errors.
pub fn parse(config: Option<&Bound<'_, PyDict>>, allowed: &[&str], what: &str) -> PyResult<Settings> {
    let mut given = BTreeSet::new();
    let Some(d) = config else { return Ok(Settings { config: EngineConfig::default(), given }) };
    for k in d.keys() {
        let k: String = k.extract().map_err(|_| bad_arg(what, "keys must be strings"))?;
        if !allowed.contains(&k.as_str()) {
            return Err(bad_arg(&format!("{what}[\"{k}\"]"), format!("unknown key (known: {})", allowed.join(", "))));
        }
        given.insert(k);
    }
    let mut c = if get::<bool>(d, "quick", what, "a bool")?.unwrap_or(false) {
        EngineConfig::quick()
    } else {
        EngineConfig::default()
    };
    if let Some(v) = get::<u32>(d, "res_px", what, "an int ≥ 0")? {
        c.crop.res_px = v;
    }
    if let Some(v) = get::<usize>(d, "surface_samples", what, "an int ≥ 0")? {
        c.surface_samples = v;
    }
    if let Some(v) = get::<bool>(d, "keep_debug", what, "a bool")? {
        c.keep_debug = v;
    }
    if let Some(v) = get::<u64>(d, "seed", what, "an int ≥ 0")? {
        c.seed = v;
        c.estimator.seed = v;
    }
    if let Some(v) = get::<usize>(d, "hypotheses", what, "an int ≥ 0")? {
        c.estimator.n_hyp = v;
    }
    if let Some(v) = get::<bool>(d, "refine", what, "a bool")? {
        c.estimator.refine = v;
    }
    if let Some(v) = get::<usize>(d, "refine_logz_samples", what, "an int ≥ 0")? {
        c.estimator.refine_logz_samples = v;
    }
    if let Some(v) = get::<String>(d, "refine_backend", what, "\"gpu\" or \"cpu\"")? {
        c.estimator.refine_backend = match v.as_str() {
            "gpu" => RefineBackend::Gpu,
            "cpu" => RefineBackend::Cpu,
            _ => return Err(bad_arg(&format!("{what}[\"refine_backend\"]"), format!("\"{v}\": expected gpu or cpu"))),
        };
    }
    if let Some(v) = get::<bool>(d, "depth_refine", what, "a bool")? {
        c.estimator.depth_refine = v;
    }
    if let Some(v) = get::<f64>(d, "alpha", what, "a float")? {
        c.estimator.alpha = v;
    }
    if let Some(v) = get::<usize>(d, "down_sample", what, "an int ≥ 0")? {
        c.estimator.down_sample = v;
    }
    if let Some(v) = get::<usize>(d, "ddof", what, "an int ≥ 0")? {
        c.stats.ddof = v;
    }
    if let Some(v) = get::<String>(d, "rotation_mean", what, "\"chordal\" or \"markley\"")? {
        c.stats.rotation_mean = match v.as_str() {
            "chordal" => RotationMean::Chordal,
            "markley" => RotationMean::Markley,
            _ => {
                return Err(bad_arg(
                    &format!("{what}[\"rotation_mean\"]"),
                    format!("\"{v}\": expected chordal or markley"),
                ))
            }
        };
    }
    Ok(Settings { config: c, given })
}
