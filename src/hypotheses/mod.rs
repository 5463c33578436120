//! Hypotheses: sampled 2D–3D correspondences → P3P poses (≤ 4 per triplet, the 4th correspondence picks one) →
//! pruning (2D spread, depth range, facing) → scores of every survivor against the correspondence distribution
//! (per-cell z-buffer of projected surface samples) → the best pose per member, then local refinement and an
//! optional depth refinement. GPU kernels in src/hypotheses/, f64 CPU references in [`cpu`].

pub mod accuracy;
pub mod cpu;
pub mod estimator;
pub mod generate;
pub mod p3p;
pub mod refine;
pub mod score;

pub use estimator::{
    estimate, estimate_image, estimate_with_depth, BatchKeyFn, DepthCrop, DetectionInput, Estimates, EstimatorConfig,
    ImageDetection, ImageInputs, ImageObject, KeyFn, MemberEstimate, MemberModel, ObjectModel, RefineBackend,
    VisibleKeyJob,
};

/// The Rust twins of the hypothesis kernels' WGSL structs (tests/it/wgsl_layout.rs checks them against naga).
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    let mut v = p3p::gpu_twins();
    v.extend(refine::gpu::gpu_twins());
    v.extend(refine::depth_weights::gpu_twins());
    v
}
