//! BOP evaluation (spec: shared/spec/bop.md §3–5): takes pose estimates (BOP19 results CSV), a BOP dataset (GT,
//! GT info, cameras, depth, models) and its targets, and gives the toolkit's pose errors (MSSD, MSPD, VSD, ADD,
//! ADI, re, te), the per-target matching, the recalls at the exact thresholds and the average recalls AR_VSD,
//! AR_MSSD, AR_MSPD and AR, per dataset and per object, as `eval_bop19_pose.py` computes them.
//!
//! * [`pose_error`] — MSSD/MSPD/ADD/ADI/re/te on the CPU in f64 over the model's vertices, minimised over the
//!   expanded symmetry set, with the eval script's gating ([`pose_error::ErrorModel`]).
//! * [`vsd`] — Visible Surface Discrepancy from three distance maps (CPU), with the depth renders of the estimate
//!   and the GT from [`crate::render::Renderer`] (the runner renders each GT once per image, and the estimates and
//!   GTs of one image and object that need a render in one depth batch).
//! * [`matching`] — valid GTs (the `inst_count` most visible), top-`inst_count` estimates, greedy matching.
//! * [`score`] — thresholds, recall, numpy-exact means, AR.
//! * [`eval`] — the dataset runner behind `posemble bop-eval` and `posemble paper-table`.
//! * [`json`] — JSON text with `Infinity`, as Python's json writes the toolkit's error files.
//!
//! Only [`vsd`] touches the GPU (through `render`); everything else is plain f64 CPU code.

pub mod eval;
pub mod json;
pub mod matching;
pub mod pose_error;
pub mod score;
pub mod vsd;

/// `max_sym_disc_step` of the BOP19 evaluation (→ 315 rotations per continuous symmetry).
pub const MAX_SYM_DISC_STEP: f64 = 0.01;

/// VSD's visibility tolerance δ in mm for every BOP-classic dataset except ITODD (5 mm).
pub const VSD_DELTA_MM: f64 = 15.0;

/// VSD's misalignment tolerances τ (× diameter), exactly `list(np.arange(0.05, 0.51, 0.05))` as the toolkit builds
/// them (note 0.15000000000000002 and 0.35000000000000003). The same floats are the VSD and MSSD correctness
/// thresholds θ.
pub const VSD_TAUS: [f64; 10] = [0.05, 0.1, 0.15000000000000002, 0.2, 0.25, 0.3, 0.35000000000000003, 0.4, 0.45, 0.5];

/// MSSD correctness thresholds θ (fraction of the diameter): `np.arange(0.05, 0.51, 0.05)`.
pub const MSSD_THRESHOLDS: [f64; 10] = VSD_TAUS;

/// VSD correctness thresholds θ (VSD is already a fraction): `np.arange(0.05, 0.51, 0.05)`.
pub const VSD_THRESHOLDS: [f64; 10] = VSD_TAUS;

/// MSPD correctness thresholds θ in px at 640 px image width: `np.arange(5, 51, 5)`.
pub const MSPD_THRESHOLDS_PX: [f64; 10] = [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0];

/// The image width (px) the toolkit normalises MSPD by for a dataset (`dataset_params.py`'s `im_size` of the
/// test split, spec bop.md §5): `dataset` is the BOP folder name (lm, lmo, tless, …; case-insensitive) and
/// `split_type` the part of the split folder's name after `_` (`primesense` in `test_primesense`), if any.
/// 640: LM, LM-O, YCB-V, TUD-L, IC-BIN, HB; 720: T-LESS (primesense and kinect); 1280: ITODD; 1920: HOPE, HOPEv2,
/// HANDAL. None for any other dataset or split type (synthetic datasets, T-LESS canon, HB kinect …): the caller
/// then uses the image's own width.
pub fn toolkit_image_width_px(dataset: &str, split_type: Option<&str>) -> Option<u32> {
    let st = split_type.map(str::to_ascii_lowercase);
    let st = st.as_deref();
    match (dataset.to_ascii_lowercase().as_str(), st) {
        ("lm" | "lmo" | "ycbv" | "tudl" | "icbin" | "hb", None | Some("primesense")) => Some(640),
        ("tless", None | Some("primesense") | Some("kinect")) => Some(720),
        ("itodd", None) => Some(1280),
        ("hope" | "hopev2" | "handal", None) => Some(1920),
        _ => None,
    }
}
