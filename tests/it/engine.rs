//! The Engine API and the dataset runner: the main job on a small synthetic dataset against its GT, resuming,
//! determinism, bad input, the debug view of one detection, and the bench harness's peak kernel.

use crate::common;
use crate::gpu_shared::ctx;
use posemble::engine::runner::{run_dataset, DetectionSource, RunConfig};
use posemble::engine::{Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::ensemble::{align_to, ContinuousMode};
use posemble::geometry::rotation::geodesic_angle_rad;
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use posemble::{Intrinsics, Pose};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// A 1-image synthetic dataset from the shipped T-LESS-like parts, 320×240, written once.
fn dataset() -> &'static PathBuf {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| common::tless_dataset_320x240("engine_dataset", 11))
}

fn small_config(seed: u64) -> EngineConfig {
    let mut c = EngineConfig::quick();
    c.crop.res_px = 72;
    c.surface_samples = 1500;
    c.estimator.n_hyp = 300;
    c.estimator.refine_logz_samples = 512;
    c.estimator.seed = seed;
    c.seed = seed;
    c
}

fn engine(members: usize, sigma: f64, outliers: f64, seed: u64) -> Engine<'static> {
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let sim = SimulatedEnsemble { members, sigma, outlier_fraction: outliers, seed, ..Default::default() };
    Engine::new(ctx(), &models, MemberSource::Simulated(sim), small_config(seed)).expect("engine")
}

fn run(e: &Engine, out: &Path, tag: &str) -> posemble::engine::runner::RunSummary {
    let cfg = RunConfig {
        dataset: dataset().clone(),
        split: "test".into(),
        detections: DetectionSource::GtCrops,
        out: out.to_path_buf(),
        max_images: None,
        use_depth: false,
        fingerprint: serde_json::json!({ "tag": tag }),
    };
    run_dataset(e, &cfg, |_, _, _| {}).expect("run")
}

/// (rotation error °, translation error mm, mean translation std mm) per detection with a mean, symmetry-aware.
fn errors(e: &Engine) -> Vec<(f64, f64, f64, f64)> {
    let ds = BopDataset::open(dataset(), "test").expect("ds");
    let scene = ds.scene(1).expect("scene");
    let (gt, info) = scene.gt_and_info().expect("gt");
    let rgb = scene.read_rgb(1).expect("rgb");
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let dets: Vec<Detection> = gt[&1]
        .iter()
        .zip(&info[&1])
        .filter(|(_, i)| i.bbox_visib[2] > 0)
        .map(|(g, i)| Detection {
            obj_id: g.obj_id,
            bbox_xywh_px: i.bbox_visib.map(|x| x as f64),
            score: 1.0,
            gt_pose: Some(g.pose),
        })
        .collect();
    let visib: Vec<f64> = info[&1].iter().filter(|i| i.bbox_visib[2] > 0).map(|i| i.visib_fract).collect();
    let r = e
        .estimate_frame(posemble::engine::frame_id(1, 1), &rgb, &scene.camera(1).expect("cam").k, &dets, None)
        .expect("estimate");
    r.detections
        .iter()
        .zip(visib)
        .filter_map(|(d, v)| {
            for m in &d.members {
                eprintln!(
                    "  obj {} member {}: score {:.3} {:?} {:?}",
                    d.detection.obj_id, m.member, m.score, m.reason, m.refine_note
                );
            }
            let s = d.ensemble.as_ref()?;
            let syms = &models.get(d.detection.obj_id).expect("model").info.symmetries;
            let gt =
                align_to(&d.detection.gt_pose.expect("gt"), &s.mean_pose, syms, ContinuousMode::Exact).expect("align");
            let st = s.std.translation_mm;
            Some((
                geodesic_angle_rad(&s.mean_pose.r, &gt.r).to_degrees(),
                (s.mean_pose.t_mm - gt.t_mm).norm(),
                (st[0] + st[1] + st[2]) / 3.0,
                v,
            ))
        })
        .collect()
}

/// Image 1 of scene 1 of the test set with its first GT instance as a detection (box = visible box, score 1,
/// with the GT pose), the scene's K and the image.
fn first_gt_detection() -> (Detection, Intrinsics, image::RgbImage) {
    let ds = BopDataset::open(dataset(), "test").expect("ds");
    let scene = ds.scene(1).expect("scene");
    let (gt, info) = scene.gt_and_info().expect("gt");
    let g = &gt[&1][0];
    let det = Detection {
        obj_id: g.obj_id,
        bbox_xywh_px: info[&1][0].bbox_visib.map(|x| x as f64),
        score: 1.0,
        gt_pose: Some(g.pose),
    };
    (det, scene.camera(1).expect("cam").k, scene.read_rgb(1).expect("rgb"))
}

#[test]
fn main_job_recovers_the_gt_at_low_noise_and_sigma_grows_with_noise() {
    let low = errors(&engine(3, 0.05, 0.0, 5));
    eprintln!("σ=0.05: {low:?}");
    let visible: Vec<_> = low.iter().filter(|x| x.3 > 0.5).collect();
    assert!(!visible.is_empty(), "no well-visible detection: {low:?}");
    // Tolerance for well-visible objects (visib_fract > 0.5), 72-px crops, 300 hypotheses, refined: 5° and
    // 10 mm (the parts are 38–76 mm across).
    for (rot, t, _, v) in &visible {
        assert!(*rot < 5.0 && *t < 10.0, "visib {v}: {rot}° {t} mm");
    }
    let high = errors(&engine(3, 1.5, 0.3, 5));
    eprintln!("σ=1.5, 30 % wrong: {high:?}");
    let mean_std = |v: &[(f64, f64, f64, f64)]| v.iter().map(|x| x.2).sum::<f64>() / v.len().max(1) as f64;
    assert!(!high.is_empty());
    assert!(mean_std(&high) > mean_std(&low), "std {} (σ=1.5) vs {} (σ=0.05)", mean_std(&high), mean_std(&low));
}

#[test]
fn runner_writes_member_and_ensemble_csvs_and_resumes() {
    let out = common::tmp_dir("engine_runner");
    let e = engine(2, 0.1, 0.0, 9);
    let first = run(&e, &out, "a");
    assert_eq!((first.images, first.images_resumed, first.images_run_now), (1, 0, 1));
    assert_eq!(first.member_csvs.len(), 2);
    let rows = posemble::io::results_csv::read_results_csv(&first.ensemble_csv).expect("csv");
    assert_eq!(rows.len(), first.detections_with_mean);
    let csv1 = std::fs::read_to_string(&first.ensemble_csv).expect("read");
    // An interrupted run: a truncated last line is dropped; finished images are kept, not rerun.
    let jsonl = std::fs::read_to_string(&first.images_jsonl).expect("jsonl");
    std::fs::write(&first.images_jsonl, format!("{jsonl}{{\"scene_id\": 1, \"im_")).expect("truncate");
    let again = run(&e, &out, "a");
    assert_eq!((again.images_resumed, again.images_run_now), (1, 0));
    assert_eq!(std::fs::read_to_string(&again.ensemble_csv).expect("read"), csv1);
    // Another configuration in the same folder is refused, naming run.json.
    let cfg = RunConfig {
        dataset: dataset().clone(),
        split: "test".into(),
        detections: DetectionSource::GtCrops,
        out: out.clone(),
        max_images: None,
        use_depth: false,
        fingerprint: serde_json::json!({ "tag": "b" }),
    };
    let err = run_dataset(&e, &cfg, |_, _, _| {}).expect_err("different config");
    assert!(err.to_string().contains("run.json"), "{err}");
}

#[test]
fn same_seed_same_poses_and_bad_detections_get_reasons() {
    let (good, k, rgb) = first_gt_detection();
    let dets = [
        good,
        Detection { obj_id: 99, ..good },
        Detection { bbox_xywh_px: [5000.0, 5000.0, 10.0, 10.0], ..good },
        Detection { gt_pose: None, ..good },
    ];
    let e = engine(2, 0.1, 0.0, 3);
    let a = e.estimate(&rgb, &k, &dets, None).expect("a");
    let b = e.estimate(&rgb, &k, &dets, None).expect("b");
    let poses =
        |r: &posemble::engine::ImageResult| -> Vec<Option<Pose>> { r.detections.iter().map(|d| d.pose()).collect() };
    assert_eq!(poses(&a), poses(&b), "same seed, same poses");
    assert!(a.detections[0].pose().is_some());
    for (i, what) in [(1, "obj_id 99"), (2, "no crop"), (3, "true pose")] {
        let r = a.detections[i].reason.as_ref().map(|r| r.to_string()).unwrap_or_default();
        assert!(r.contains(what), "detection {i}: {r}");
        assert!(a.detections[i].pose().is_none());
    }
    let bad_k = Intrinsics { fx: f64::NAN, ..k };
    assert!(e.estimate(&rgb, &bad_k, &dets, None).is_err());
    let depth = posemble::io::bop::DepthImage::new(2, 2, vec![0.0; 4]).expect("depth");
    let err = e.estimate(&rgb, &k, &dets, Some(&depth)).expect_err("depth size");
    assert!(err.to_string().contains("depth"), "{err}");
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let zero = SimulatedEnsemble { members: 0, ..Default::default() };
    assert!(Engine::new(ctx(), &models, MemberSource::Simulated(zero), small_config(0)).is_err());
}

#[test]
fn debug_view_of_one_detection_has_every_panel() {
    let (det, k, rgb) = first_gt_detection();
    let mut e = engine(2, 0.1, 0.0, 4);
    e.set_keep_debug(true);
    let r = e.estimate(&rgb, &k, &[det], None).expect("run");
    let d = &r.detections[0];
    let view = posemble::debug::detection_view(&e, "test".into(), d, Vec::new(), "no curves").expect("view");
    let captions: Vec<&str> = view.panels.iter().map(|(c, _)| c.as_str()).collect();
    assert_eq!(view.panels.len(), 5, "{captions:?}");
    assert!(captions.iter().any(|c| c.starts_with("hypothesis scores")), "{captions:?}");
    assert_eq!(view.std_table.len(), 5);
    assert!(view.subtitle.contains("SIMULATED"));
    // The heat map: every scored hypothesis lands somewhere; the best score is the maximum of the image.
    let hyps = &d.debug.as_ref().expect("debug").hypotheses[0];
    let crop = d.crop.expect("crop");
    let (img, _, hi) = posemble::debug::detection::hypothesis_heatmap(hyps, &crop.k_crop, 72);
    let max = img.iter().copied().filter(|v| v.is_finite()).fold(f32::NEG_INFINITY, f32::max);
    let best = hyps.iter().map(|h| h.1).fold(f64::NEG_INFINITY, f64::max) as f32;
    assert!(hi == best || max <= best, "max {max} best {best}");
    #[cfg(feature = "debug-ui")]
    {
        let img = posemble::debug::render_view(ctx(), &view, 900, 600).expect("render");
        assert_eq!((img.width, img.height), (900, 600));
    }
}

#[test]
fn peak_kernel_matches_its_cpu_twin() {
    let mut rng = posemble::rng::CounterRng::new(common::seed("peak_kernel"), [0, 0, 0]);
    let n = 64 * 37 + 5;
    let src: Vec<[f32; 4]> = (0..n).map(|_| [0; 4].map(|_: i32| rng.next_f64() as f32 * 2.0 - 1.0)).collect();
    let s = posemble::gpu::GpuBuffer::from_slice(ctx(), "peak src", &src).expect("src");
    let d = posemble::gpu::GpuBuffer::<[f32; 4]>::filled(ctx(), "peak dst", n, [f32::NAN; 4]).expect("dst");
    posemble::bench::peak_gpu(ctx(), &s, &d, 50, false).expect("fma");
    let got = d.read(ctx()).expect("read");
    let want = posemble::bench::fma_chain_cpu(&src, 50);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        for c in 0..4 {
            // fma may or may not be fused on the device: 1e-5 absolute on values of order 1.
            assert!((g[c] - w[c]).abs() <= 1e-5, "element {i}.{c}: {} vs {}", g[c], w[c]);
        }
    }
    posemble::gpu::fill::fill_u32(ctx(), &d, 0x7fc0_0000).expect("poison");
    posemble::bench::peak_gpu(ctx(), &s, &d, 0, true).expect("copy");
    assert_eq!(d.read(ctx()).expect("read"), src);
    let peaks = posemble::bench::measure_peaks(ctx(), 4096, 16).expect("peaks");
    assert!(peaks.gflops > 0.0 && peaks.gbytes_per_s > 0.0);
}

#[test]
fn engine_runs_real_networks_end_to_end() {
    // Freshly initialised (untrained) members: the poses mean nothing, but every stage runs on network outputs,
    // keys come from the SIREN key nets (cached on the device) and the same seed gives the same poses.
    let (det, k, rgb) = first_gt_detection();
    let det = Detection { gt_pose: None, ..det };
    let models = ModelSet::load_ids(dataset().join("models"), &[det.obj_id]).expect("models");
    let weights: Vec<_> =
        (0..2).map(|m| posemble::nets::init::init_member(common::seed("engine_nets"), m, 1)).collect();
    let ensemble = posemble::nets::Ensemble::new(ctx(), &weights).expect("ensemble");
    let source = MemberSource::Networks {
        ensemble: ensemble.into(),
        object_index: [(det.obj_id, 0)].into(),
        rotation_ensemble: false,
    };
    let mut cfg = small_config(1);
    cfg.crop.res_px = 32;
    cfg.surface_samples = 500;
    cfg.estimator.n_hyp = 64;
    cfg.estimator.refine = false;
    let e = Engine::new(ctx(), &models, source, cfg).expect("engine");
    assert_eq!(e.source().label(), "networks");
    let a = e.estimate(&rgb, &k, &[det], None).expect("a");
    let b = e.estimate(&rgb, &k, &[det], None).expect("b");
    let d = &a.detections[0];
    assert_eq!(d.members.len(), 2, "{:?}", d.reason);
    for m in &d.members {
        assert!(m.pose.is_some() || m.reason.is_some(), "member {}: neither pose nor reason", m.member);
        assert_eq!(m.counts.sampled, 64);
    }
    let poses =
        |r: &posemble::engine::ImageResult| -> Vec<Option<Pose>> { r.detections.iter().map(|d| d.pose()).collect() };
    assert_eq!(poses(&a), poses(&b));
    assert!(a.timings.members_s > 0.0);
}

/// The hypothesis stages are one submission and one readback per image, whatever B and N: with refinement off, an
/// image costs the simulated source's renders (one submission and four readbacks per detection) plus exactly one
/// submission and one readback, for B = 1 and 3 detections at N = 2 and 3 members.
#[test]
fn hypothesis_batch_is_one_submission_and_one_readback_per_image() {
    let (good, k, rgb) = first_gt_detection();
    // A context of its own: the counters are per context, and other tests submit on the shared one meanwhile.
    let own = posemble::gpu::GpuContext::new().expect("GPU");
    let models = ModelSet::load(dataset().join("models")).expect("models");
    for n in [2usize, 3] {
        let sim =
            SimulatedEnsemble { members: n, sigma: 0.3, seed: common::seed("counted_batch"), ..Default::default() };
        let mut e = Engine::new(&own, &models, MemberSource::Simulated(sim), small_config(1)).expect("engine");
        e.estimator_config_mut().refine = false;
        for b in [1usize, 3] {
            let dets = vec![good; b];
            e.estimate_frame(1, &rgb, &k, &dets, None).expect("warm-up");
            let r = e.estimate_frame(2, &rgb, &k, &dets, None).expect("estimate");
            assert!(r.detections.iter().all(|d| d.members.len() == n), "N = {n}, B = {b}: every item ran");
            let g = r.timings.gpu;
            assert_eq!(g.submissions as usize, b + 1, "N = {n}, B = {b}: {g:?}");
            assert_eq!(g.readbacks as usize, 4 * b + 1, "N = {n}, B = {b}: {g:?}");
            // Uploads: at least every item's output block (13 f32 per pixel); read back: every hypothesis + score.
            let res = e.config().crop.res_px as u64;
            assert!(g.uploaded_bytes >= (b * n) as u64 * res * res * 13 * 4, "{g:?}");
            let hyp = e.config().estimator.n_hyp as u64;
            assert!(g.readback_bytes >= (b * n) as u64 * hyp * (64 + 16), "{g:?}");
        }
    }
}

/// WGSL networks leave their outputs on the device: with refinement off an image is the forward's one submission
/// plus the hypothesis batch's one, and the only readback is the batch's hypotheses and scores (never the
/// 13·res² floats per crop and member). With refinement on, it runs on those buffers (the key nets batched).
#[test]
fn wgsl_network_outputs_stay_on_the_device() {
    let (det, k, rgb) = first_gt_detection();
    let det = Detection { gt_pose: None, ..det };
    let own = posemble::gpu::GpuContext::new().expect("GPU");
    let models = ModelSet::load_ids(dataset().join("models"), &[det.obj_id]).expect("models");
    let shape = posemble::nets::weights::NetShape::from_width(0.125, 32).expect("shape");
    let weights: Vec<_> =
        (0..2).map(|m| posemble::nets::init::init_member_with(common::seed("engine_device"), m, 1, shape)).collect();
    let ensemble = posemble::nets::Ensemble::new(&own, &weights).expect("ensemble");
    let source = MemberSource::Networks {
        ensemble: ensemble.into(),
        object_index: [(det.obj_id, 0)].into(),
        rotation_ensemble: false,
    };
    let mut cfg = small_config(2);
    cfg.crop.res_px = 64;
    cfg.surface_samples = 500;
    cfg.estimator.n_hyp = 64;
    cfg.estimator.refine = false;
    let mut e = Engine::new(&own, &models, source, cfg).expect("engine");
    let dets = [det, det];
    e.estimate_frame(1, &rgb, &k, &dets, None).expect("warm-up");
    let r = e.estimate_frame(2, &rgb, &k, &dets, None).expect("estimate");
    let g = r.timings.gpu;
    assert_eq!((g.submissions, g.readbacks), (2, 1), "{g:?}");
    let items = (dets.len() * 2) as u64;
    assert_eq!(g.readback_bytes, items * 64 * (64 + 16), "hypotheses and scores only: {g:?}");
    // Refinement on the device buffers: every member with a pose is refined or says why, none for want of keys.
    e.estimator_config_mut().refine = true;
    let r = e.estimate_frame(2, &rgb, &k, &dets, None).expect("refined");
    for m in r.detections.iter().flat_map(|d| &d.members).filter(|m| m.pose.is_some()) {
        assert!(m.refine_report.is_some() || m.refine_note.is_some(), "member {}: no refinement outcome", m.member);
        if let Some(n) = &m.refine_note {
            assert!(!n.to_string().contains("non-finite"), "member {}: {n}", m.member);
        }
    }
    assert!(r.detections.iter().flat_map(|d| &d.members).any(|m| m.refine_report.is_some()), "nothing refined");
}

/// Refinement over the estimator's device buffers (GPU backend) and over the same images read back to the host
/// (the f64 backend) start from the same objective value: the buffers (queries after each block's mask plane,
/// the log-partition cells) are addressed right. (The trajectories may part: f32 BFGS on this scene can escape to
/// the objective's E = 0 region with every point behind the camera, which the step bounds then reject.)
#[test]
fn refinement_backends_agree_on_the_engines_own_outputs() {
    let (good, k, rgb) = first_gt_detection();
    let mut e = engine(2, 0.2, 0.05, common::seed("engine_refine_backends"));
    let dets = [good, good];
    let mut starts = Vec::new();
    for backend in [posemble::hypotheses::RefineBackend::Gpu, posemble::hypotheses::RefineBackend::Cpu] {
        e.estimator_config_mut().refine_backend = backend;
        let r = e.estimate_frame(3, &rgb, &k, &dets, None).expect("estimate");
        let f: Vec<f64> = r
            .detections
            .iter()
            .flat_map(|d| &d.members)
            .map(|m| m.refine_report.as_ref().map_or(f64::NAN, |rep| rep.f_start))
            .collect();
        starts.push(f);
    }
    assert_eq!(starts[0].len(), 4);
    for (i, (g, c)) in starts[0].iter().zip(&starts[1]).enumerate() {
        // f32 sums over the visible points against f64: 1e-5 relative (the objective test's bound).
        assert!((g - c).abs() <= 1e-5 * c.abs().max(1.0), "item {i}: E(θ0) {g} on the device vs {c} on the host");
    }
}
