//! What the engine takes and gives per detection and per image (detections, results, debug data, stage timings):
//! plain data, shared by the engine, the runner and the debug view.

use crate::ensemble::{EnsembleStats, MemberPose};
use crate::geometry::crop::SquareCrop;
use crate::hypotheses::{self, MemberEstimate};
use crate::Pose;

/// One 2D detection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// BOP object id.
    pub obj_id: u32,
    /// Box (x, y, w, h) in image pixels, as BOP writes boxes.
    pub bbox_xywh_px: [f64; 4],
    /// Detector confidence.
    pub score: f64,
    /// The true pose, when known: only the simulated source uses it (it fakes network outputs from a render at
    /// that pose); trained networks ignore it.
    pub gt_pose: Option<Pose>,
}

impl Detection {
    /// Why this detection's box cannot be cropped (non-finite numbers, or a width or height ≤ 0, e.g. the
    /// `bbox_visib` [-1, -1, -1, -1] of an instance that is not visible); None for a usable box. The engine gives
    /// such a detection this reason, so every caller (dataset runner, library, Python) gets the same one.
    pub fn degenerate_box_reason(&self) -> Option<String> {
        let b = self.bbox_xywh_px;
        if b.iter().any(|x| !x.is_finite()) {
            return Some(format!("the box [x, y, w, h] = {b:?} px has a non-finite number: nothing to crop"));
        }
        if b[2] <= 0.0 || b[3] <= 0.0 {
            return Some(format!(
                "the box [x, y, w, h] = {b:?} px has a width or height <= 0 (for a GT crop: the instance is not \
                 visible): nothing to crop"
            ));
        }
        None
    }
}

/// What the ensemble saw for one detection (kept when [`EngineConfig::keep_debug`](super::EngineConfig::keep_debug)).
#[derive(Clone, Debug)]
pub struct DetectionDebug {
    /// The crop, res×res×3 RGB.
    pub crop_rgb: Vec<u8>,
    /// Crop side, px.
    pub res_px: usize,
    /// Per member: res² mask logits.
    pub mask_logits: Vec<Vec<f32>>,
    /// Per member: res²×12 queries.
    pub queries: Vec<Vec<f32>>,
    /// Per member: every scored hypothesis (pose, score).
    pub hypotheses: Vec<Vec<(Pose, f64)>>,
}

/// The result for one detection.
#[derive(Clone, Debug)]
pub struct DetectionResult {
    /// The input detection.
    pub detection: Detection,
    /// The crop it was run on (K_crop = M·K).
    pub crop: Option<SquareCrop>,
    /// Per member, in member order (empty when the detection could not be cropped).
    pub members: Vec<MemberEstimate>,
    /// The members' final poses (refined where refinement succeeded), with scores; members without a pose are
    /// left out.
    pub member_poses: Vec<(usize, MemberPose)>,
    /// Symmetry-aligned mean and standard deviations (None with fewer poses than the statistics need).
    pub ensemble: Option<EnsembleStats>,
    /// Why something is missing (no crop, too few member poses…).
    pub reason: Option<super::DetectionSkip>,
    /// Debug data, when asked for.
    pub debug: Option<DetectionDebug>,
}

impl DetectionResult {
    /// The pose to report: the ensemble mean, else the best member's pose.
    pub fn pose(&self) -> Option<Pose> {
        self.ensemble
            .as_ref()
            .map(|e| e.mean_pose)
            .or_else(|| self.member_poses.iter().max_by(|a, b| a.1.score.total_cmp(&b.1.score)).map(|(_, m)| m.pose))
    }

    /// Mean of the member scores (−∞ without poses).
    pub fn score(&self) -> f64 {
        if self.member_poses.is_empty() {
            return f64::NEG_INFINITY;
        }
        self.member_poses.iter().map(|(_, m)| m.score).sum::<f64>() / self.member_poses.len() as f64
    }
}

/// Wall-clock time per stage of one call, seconds, and what the call cost the GPU queue (counted by the context:
/// submissions, bytes up and down, readbacks). The per-kernel times (`pool_s` … `score_s`) are measured only
/// with `EstimatorConfig::profile_stages`; otherwise the kernels run as one submission timed by `gpu_batch_s`.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTimings {
    /// Crops (image resampling and K_crop).
    pub crop_s: f64,
    /// Member outputs: network forward passes, or the simulated source's renders.
    pub members_s: f64,
    /// The hypothesis batch (pooling to scoring) from its submission to the end of its one readback.
    pub gpu_batch_s: f64,
    /// Pooling of the outputs into the hypothesis grid (profiled runs).
    pub pool_s: f64,
    /// log Z (correspondence distribution).
    pub logz_s: f64,
    /// Sampling of 4-point sets.
    pub sample_s: f64,
    /// P3P + pruning.
    pub p3p_s: f64,
    /// Scoring of every hypothesis.
    pub score_s: f64,
    /// Batch preparation, read-back and selection.
    pub select_s: f64,
    /// Refinement (and depth refinement, when on).
    pub refine_s: f64,
    /// Of which the batched set-up (visible surfaces, keys, log-partition images).
    pub refine_setup_s: f64,
    /// Of which the BFGS runs.
    pub refine_bfgs_s: f64,
    /// Ensemble statistics.
    pub stats_s: f64,
    /// The whole call.
    pub total_s: f64,
    /// Queue submissions, uploads and readbacks of the call (another thread's work on the same context in the
    /// meantime is included).
    pub gpu: crate::gpu::GpuCounters,
}

impl StageTimings {
    pub(super) fn add_estimator(&mut self, t: &hypotheses::estimator::Timings) {
        self.logz_s += t.logz_s;
        self.sample_s += t.sample_s;
        self.p3p_s += t.generate_s;
        self.score_s += t.score_s;
        self.select_s += t.select_s + t.prepare_s;
        self.refine_s += t.refine_s + t.depth_refine_s;
        self.gpu_batch_s += t.batch_s;
        self.pool_s += t.pool_s;
        self.refine_setup_s += t.refine_setup_s;
        self.refine_bfgs_s += t.refine_bfgs_s;
    }

    /// Sums another call's timings into this one.
    pub fn accumulate(&mut self, o: &StageTimings) {
        self.crop_s += o.crop_s;
        self.members_s += o.members_s;
        self.logz_s += o.logz_s;
        self.sample_s += o.sample_s;
        self.p3p_s += o.p3p_s;
        self.score_s += o.score_s;
        self.select_s += o.select_s;
        self.refine_s += o.refine_s;
        self.stats_s += o.stats_s;
        self.total_s += o.total_s;
        self.gpu_batch_s += o.gpu_batch_s;
        self.pool_s += o.pool_s;
        self.refine_setup_s += o.refine_setup_s;
        self.refine_bfgs_s += o.refine_bfgs_s;
        self.gpu.accumulate(&o.gpu);
    }
}

/// Everything one image gives.
#[derive(Clone, Debug)]
pub struct ImageResult {
    /// One per input detection, in input order.
    pub detections: Vec<DetectionResult>,
    /// Stage timings.
    pub timings: StageTimings,
}
