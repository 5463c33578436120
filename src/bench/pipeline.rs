//! The pipeline rows of the bench: for each member count N and detections-per-image B, one image through the
//! engine (simulated source) — the stage rows from a profiled run (each kernel submitted and timed on its own),
//! the whole-pipeline row and the transfer counts from an unprofiled one (the normal path: one batch per image).

use super::{floors, row, BenchConfig, Peaks, StageRow};
use crate::engine::{Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use crate::gpu::GpuContext;
use crate::io::models::ModelSet;
use crate::{Intrinsics, Result};

/// What one image of B detections and N members cost the GPU queue.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TransferRow {
    /// Members N.
    pub members: usize,
    /// Detections per image B.
    pub detections: usize,
    /// Queue submissions of the image.
    pub submissions: u64,
    /// Readbacks (buffer maps waited for) of the image.
    pub readbacks: u64,
    /// Bytes uploaded.
    pub uploaded_bytes: u64,
    /// Bytes read back.
    pub readback_bytes: u64,
    /// Whole image, seconds.
    pub image_s: f64,
    /// Per detection, seconds.
    pub per_detection_s: f64,
    /// The hypothesis batch (pooling → scoring, one submission), seconds.
    pub gpu_batch_s: f64,
    /// Refinement (set-up + BFGS), seconds.
    pub refine_s: f64,
    /// Of which the batched set-up, seconds.
    pub refine_setup_s: f64,
}

fn engine_config(cfg: &BenchConfig) -> EngineConfig {
    let mut ec = EngineConfig::default();
    ec.crop.res_px = cfg.res_px;
    ec.surface_samples = cfg.surface_samples;
    ec.estimator.n_hyp = cfg.n_hyp;
    ec.estimator.refine_logz_samples = cfg.surface_samples.min(4096);
    ec.seed = cfg.seed;
    ec
}

/// The stage rows and whole-pipeline row for N = `n` (B = 1), and one transfer row per B of `cfg.detections`.
#[allow(clippy::too_many_arguments)]
pub(super) fn pipeline_rows(
    ctx: &GpuContext,
    models: &ModelSet,
    cfg: &BenchConfig,
    peaks: &Peaks,
    (rgb, k, det): (&image::RgbImage, &Intrinsics, &Detection),
    n: usize,
    rows: &mut Vec<StageRow>,
    transfers: &mut Vec<TransferRow>,
) -> Result<()> {
    let sim = SimulatedEnsemble { members: n, seed: cfg.seed, ..Default::default() };
    let ec = engine_config(cfg);
    let mut engine = Engine::new(ctx, models, MemberSource::Simulated(sim), ec)?;
    engine.estimate(rgb, k, &[*det], None)?; // warm-up: pipelines compiled, not measured
                                             // Stage rows: each kernel on its own.
    engine.estimator_config_mut().profile_stages = true;
    let p = engine.estimate_frame(1, rgb, k, &[*det], None)?.timings;
    engine.estimator_config_mut().profile_stages = false;
    // Whole pipeline, the normal path.
    let r = engine.estimate_frame(1, rgb, k, &[*det], None)?;
    let t = r.timings;
    let grid = (cfg.res_px as f64 / ec.estimator.down_sample as f64).floor();
    let (cells, m, h, nf) = (grid * grid, cfg.surface_samples as f64, cfg.n_hyp as f64, n as f64);
    let scored: usize = r.detections[0].members.iter().map(|e| e.counts.scored).sum();
    rows.push(row("pooling", n, p.pool_s, cells * nf / 1e3, "k cells/s", (0.0, cells * nf * 9.0 * 52.0), peaks));
    let fl = floors::logz(cells * nf, m);
    rows.push(row("correspondence (log Z)", n, p.logz_s, cells * m * nf / 1e6, "M cell·samples/s", fl, peaks));
    let fs = floors::sample(h * nf, m);
    rows.push(row("sampling", n, p.sample_s, h * nf / 1e3, "k sets/s", fs, peaks));
    rows.push(row("P3P + pruning", n, p.p3p_s, h * nf / 1e6, "M solves/s", floors::p3p(h * nf), peaks));
    let fsc = floors::score(scored as f64, m);
    rows.push(row("scoring", n, p.score_s, scored as f64 / 1e3, "k hypotheses/s", fsc, peaks));
    rows.push(row("refinement set-up", n, t.refine_setup_s, nf, "members/s", (0.0, 0.0), peaks));
    rows.push(row("refinement (BFGS)", n, t.refine_bfgs_s, nf, "members/s", (0.0, 0.0), peaks));
    rows.push(row("ensemble statistics", n, t.stats_s, 1.0, "detections/s", (0.0, 0.0), peaks));
    let all = (fl.0 + fs.0 + floors::p3p(h * nf).0 + fsc.0, fl.1 + fs.1 + floors::p3p(h * nf).1 + fsc.1);
    rows.push(row("whole pipeline (per detection)", n, t.total_s, 1.0, "detections/s", all, peaks));
    for &b in &cfg.detections {
        let dets = vec![*det; b];
        engine.estimate_frame(2, rgb, k, &dets, None)?; // warm-up of this size
        let r = engine.estimate_frame(3, rgb, k, &dets, None)?.timings;
        transfers.push(TransferRow {
            members: n,
            detections: b,
            submissions: r.gpu.submissions,
            readbacks: r.gpu.readbacks,
            uploaded_bytes: r.gpu.uploaded_bytes,
            readback_bytes: r.gpu.readback_bytes,
            image_s: r.total_s,
            per_detection_s: r.total_s / b as f64,
            gpu_batch_s: r.gpu_batch_s,
            refine_s: r.refine_s,
            refine_setup_s: r.refine_setup_s,
        });
    }
    Ok(())
}

/// The transfer table as fixed-width text.
pub fn transfer_table(rows: &[TransferRow]) -> String {
    let mut s = format!(
        "{:>3} {:>3} {:>6} {:>9} {:>12} {:>12} {:>10} {:>10} {:>10} {:>10}\n",
        "N",
        "B",
        "subm.",
        "readbacks",
        "upload (B)",
        "readback (B)",
        "image (ms)",
        "/det (ms)",
        "batch (ms)",
        "refine (ms)"
    );
    for r in rows {
        s += &format!(
            "{:>3} {:>3} {:>6} {:>9} {:>12} {:>12} {:>10.1} {:>10.1} {:>10.1} {:>10.1}\n",
            r.members,
            r.detections,
            r.submissions,
            r.readbacks,
            r.uploaded_bytes,
            r.readback_bytes,
            r.image_s * 1e3,
            r.per_detection_s * 1e3,
            r.gpu_batch_s * 1e3,
            r.refine_s * 1e3
        );
    }
    s
}
