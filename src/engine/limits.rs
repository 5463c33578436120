//! The engine's size bounds, stated once: each caps something that sizes an allocation (members × crops ×
//! samples × hypotheses). The CLI checks its arguments with the same functions, passing the argument's name.

use crate::{Error, Result};

/// Most ensemble members: 6.4 × the paper's 10. Every member holds its own keys of the surface samples and its
/// own res² outputs per detection.
pub const MAX_MEMBERS: usize = 64;

/// Most surface samples per object (2¹⁸ = 262 144, 5 × SurfEmb's 50 000): 48 B of keys each per member, so
/// 12 MiB per member and 768 MiB for [`MAX_MEMBERS`].
pub const MAX_SURFACE_SAMPLES: usize = 1 << 18;

/// Fewest surface samples per object (one P3P sample takes 4).
pub const MIN_SURFACE_SAMPLES: usize = 4;

/// Most hypotheses per member and detection: the hypothesis kernels' per-item limit.
pub const MAX_HYPOTHESES: usize = crate::correspondence::batch::MAX_HYPOTHESES_PER_ITEM;

pub use crate::geometry::crop::MAX_CROP_RES_PX;

/// Errors unless `lo ≤ value ≤ hi`; `what` names the value (a config field, or a CLI argument such as `--res`).
pub fn check_range(what: &str, value: u64, lo: u64, hi: u64) -> Result<()> {
    if value < lo || value > hi {
        return Err(Error::invalid(what, format!("{value} is not in {lo}..={hi}")));
    }
    Ok(())
}

/// The crop side: 1..=[`MAX_CROP_RES_PX`]; with `networks`, also a multiple of 32 (the U-Net halves it 5 times).
pub fn check_res_px(what: &str, res_px: u32, networks: bool) -> Result<()> {
    check_range(what, res_px as u64, 1, MAX_CROP_RES_PX as u64)?;
    if networks && res_px % 32 != 0 {
        return Err(Error::invalid(what, format!("{res_px} px: the networks need a multiple of 32")));
    }
    Ok(())
}

/// Surface samples per object: [`MIN_SURFACE_SAMPLES`]..=[`MAX_SURFACE_SAMPLES`].
pub fn check_surface_samples(what: &str, m: usize) -> Result<()> {
    check_range(what, m as u64, MIN_SURFACE_SAMPLES as u64, MAX_SURFACE_SAMPLES as u64)
}

/// Hypotheses per member and detection: 1..=[`MAX_HYPOTHESES`].
pub fn check_hypotheses(what: &str, n: usize) -> Result<()> {
    check_range(what, n as u64, 1, MAX_HYPOTHESES as u64)
}

/// Ensemble members: 1..=[`MAX_MEMBERS`] (a simulated ensemble needs 2 for statistics; the caller says so).
pub fn check_members(what: &str, n: usize) -> Result<()> {
    check_range(what, n as u64, 1, MAX_MEMBERS as u64)
}

/// Most detections per image the bench's transfer rows run (the engine itself takes any number).
pub const MAX_BENCH_DETECTIONS: usize = 256;

/// Detections per image of a bench row: 1..=[`MAX_BENCH_DETECTIONS`].
pub fn check_detections(what: &str, n: usize) -> Result<()> {
    check_range(what, n as u64, 1, MAX_BENCH_DETECTIONS as u64)
}
