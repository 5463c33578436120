//! Every WGSL source of the crate, embedded with `include_str!` so a missing file is a compile error. The
//! naga validation test walks src/ and demands that each file there is listed here.

/// (path relative to src/, source).
pub const ALL: &[(&str, &str)] = &[
    ("gpu/fill.wgsl", FILL),
    ("render/mesh.wgsl", RENDER_MESH),
    ("nets/conv.wgsl", NETS_CONV),
    ("nets/resample.wgsl", NETS_RESAMPLE),
    ("nets/rotate.wgsl", NETS_ROTATE),
    ("rng.wgsl", RNG),
    ("rng_check.wgsl", RNG_CHECK),
    ("hypotheses/lambda_twist.wgsl", HYPOTHESES_LAMBDA_TWIST),
    ("hypotheses/p3p.wgsl", HYPOTHESES_P3P),
    ("hypotheses/generate.wgsl", HYPOTHESES_GENERATE),
    ("hypotheses/score.wgsl", HYPOTHESES_SCORE),
    ("hypotheses/refine/gpu.wgsl", HYPOTHESES_REFINE),
    ("hypotheses/refine/depth_weights.wgsl", HYPOTHESES_DEPTH_WEIGHTS),
    ("correspondence/batch.wgsl", CORRESPONDENCE_BATCH),
    ("correspondence/logz.wgsl", CORRESPONDENCE_LOGZ),
    ("correspondence/sample.wgsl", CORRESPONDENCE_SAMPLE),
    ("correspondence/pool.wgsl", CORRESPONDENCE_POOL),
    ("bench/peak.wgsl", BENCH_PEAK),
];

/// Fills a u32 range with one value (clearing, poisoning).
pub const FILL: &str = include_str!("../gpu/fill.wgsl");
/// The rasteriser's vertex and fragment stages.
pub const RENDER_MESH: &str = include_str!("../render/mesh.wgsl");
/// Implicit-GEMM convolution (tiled and naive entries) with fused bias, residual and activation.
pub const NETS_CONV: &str = include_str!("../nets/conv.wgsl");
/// Max-pool 3×3/2 and bilinear ×2 upsampling.
pub const NETS_RESAMPLE: &str = include_str!("../nets/resample.wgsl");
/// The 4-rotation test-time ensemble: input rotations and the back-rotated average of the outputs.
pub const NETS_ROTATE: &str = include_str!("../nets/rotate.wgsl");
/// Counter-based RNG functions (twin of `rng::CounterRng`), prepended to kernels that require it.
pub const RNG: &str = include_str!("../rng.wgsl");
/// Writes a range of RNG draws (tests hold it against `CounterRng`).
pub const RNG_CHECK: &str = include_str!("../rng_check.wgsl");
/// Lambda Twist P3P in f32 (functions only).
pub const HYPOTHESES_LAMBDA_TWIST: &str = include_str!("../hypotheses/lambda_twist.wgsl");
/// Batch P3P over independent problems.
pub const HYPOTHESES_P3P: &str = include_str!("../hypotheses/p3p.wgsl");
/// Hypotheses from sampled correspondences: P3P, 4th-point selection, pruning.
pub const HYPOTHESES_GENERATE: &str = include_str!("../hypotheses/generate.wgsl");
/// Hypothesis scoring with a per-cell z-buffer of projected surface samples.
pub const HYPOTHESES_SCORE: &str = include_str!("../hypotheses/score.wgsl");
/// Refinement objective and gradient for a batch of (item, θ) evaluations (partial sums, then across workgroups).
pub const HYPOTHESES_REFINE: &str = include_str!("../hypotheses/refine/gpu.wgsl");
/// Depth refinement's pixel weights.
pub const HYPOTHESES_DEPTH_WEIGHTS: &str = include_str!("../hypotheses/refine/depth_weights.wgsl");
/// Batch layouts (Item, Cell, Hyp) shared by the correspondence and hypothesis kernels.
pub const CORRESPONDENCE_BATCH: &str = include_str!("../correspondence/batch.wgsl");
/// Fused tiled online log-sum-exp of query·key over all keys, per cell.
pub const CORRESPONDENCE_LOGZ: &str = include_str!("../correspondence/logz.wgsl");
/// Sampling of (cell, surface sample) correspondences.
pub const CORRESPONDENCE_SAMPLE: &str = include_str!("../correspondence/sample.wgsl");
/// The 3×3 pooling of network outputs into the hypothesis grid.
pub const CORRESPONDENCE_POOL: &str = include_str!("../correspondence/pool.wgsl");

/// Device peaks (FMA chain, copy) for the benchmark's floors.
pub const BENCH_PEAK: &str = include_str!("../bench/peak.wgsl");

/// The full source of a kernel: the files named on its first `// requires: a.wgsl, b.wgsl` line (paths relative to
/// src/, looked up in [`ALL`]) prepended in order, then the kernel itself. WGSL has no include; this is it.
pub fn resolve(src: &str) -> String {
    let mut out = String::new();
    if let Some(line) = src.lines().find(|l| l.starts_with("// requires:")) {
        for dep in line.trim_start_matches("// requires:").split(',').map(str::trim).filter(|d| !d.is_empty()) {
            if let Some((_, s)) = ALL.iter().find(|(p, _)| *p == dep) {
                out.push_str(s);
                out.push('\n');
            }
        }
    }
    out.push_str(src);
    out
}
