//! `posemble._posemble`, the native module of the `posemble` Python package: the library's engine, the estimator
//! on caller-made network outputs, BOP errors and evaluation, calibration, synthetic scenes and rendering, with
//! NumPy arrays in and out. Each function converts and checks its arguments (errors name them), releases the GIL
//! for the library call, and converts the result; no pose, error or statistic is computed here.

mod arrays;
mod bop;
mod calib;
mod config;
mod convert;
mod engine;
mod errors;
mod outputs;
mod scene;

use posemble::gpu::GpuContext;
use posemble::render::Renderer;
use pyo3::prelude::*;
use std::sync::OnceLock;

/// The process's GPU context (`GpuContext::shared`, the first hardware adapter, else lavapipe) and one renderer on
/// it, built on first use.
pub(crate) fn gpu() -> posemble::Result<(&'static GpuContext, &'static Renderer)> {
    static RENDERER: OnceLock<Renderer> = OnceLock::new();
    let ctx = GpuContext::shared()?;
    if let Some(r) = RENDERER.get() {
        return Ok((ctx, r));
    }
    let r = Renderer::new(ctx)?;
    Ok((ctx, RENDERER.get_or_init(|| r)))
}

/// The adapter the package runs on: dict(name, backend, device_type, ...) as the library reports it.
#[pyfunction]
fn adapter(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    let (ctx, _) = py.detach(gpu).map_err(errors::to_py)?;
    let d = pyo3::types::PyDict::new(py);
    d.set_item("name", &ctx.info.name)?;
    d.set_item("backend", format!("{:?}", ctx.info.backend))?;
    d.set_item("device_type", format!("{:?}", ctx.info.device_type))?;
    Ok(d.into_any())
}

#[pymodule]
fn _posemble(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("GpuError", m.py().get_type::<errors::GpuError>())?;
    m.add_class::<engine::PyEngine>()?;
    m.add_function(wrap_pyfunction!(outputs::estimate_from_outputs, m)?)?;
    m.add_function(wrap_pyfunction!(bop::bop_eval, m)?)?;
    m.add_function(wrap_pyfunction!(bop::pose_error, m)?)?;
    m.add_function(wrap_pyfunction!(calib::calibration_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(calib::calibration_reliability, m)?)?;
    m.add_function(wrap_pyfunction!(scene::synth, m)?)?;
    m.add_function(wrap_pyfunction!(scene::synth_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(scene::render, m)?)?;
    m.add_function(wrap_pyfunction!(adapter, m)?)?;
    Ok(())
}
