//! Writes one detection's debug view to PNG (feature `debug-ui`), or explains how to get it.

use anyhow::Result;
use posemble::engine::{DetectionResult, Engine};
use std::path::{Path, PathBuf};

/// Renders the view headless on the engine's device and writes it.
#[allow(clippy::too_many_arguments)]
pub fn write(
    engine: &Engine,
    scene_id: u32,
    im_id: u32,
    index: usize,
    det: &DetectionResult,
    curves: Vec<posemble::debug::Curve>,
    curves_note: &str,
    out: &Path,
    size: (u32, u32),
) -> Result<PathBuf> {
    let title = format!("scene {scene_id} · image {im_id} · detection {index} · obj {}", det.detection.obj_id);
    let view = posemble::debug::detection_view(engine, title, det, curves, curves_note)?;
    #[cfg(feature = "debug-ui")]
    {
        let img = posemble::debug::render_view(engine.context(), &view, size.0, size.1)?;
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| posemble::Error::io(dir, e))?;
        }
        posemble::debug::view::write_png(out, &img)?;
        Ok(out.to_path_buf())
    }
    #[cfg(not(feature = "debug-ui"))]
    {
        let _ = (view, size);
        anyhow::bail!("{}: built without the `debug-ui` feature", out.display())
    }
}
