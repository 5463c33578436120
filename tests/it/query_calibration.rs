//! The query-model calibration (ensemble::query_calibration): the accumulator against a hand-computed case and
//! an independent f64 computation, the stride subsample, bad input, and the whole path through the engine with
//! the simulated source (at σ = 0 its queries are the keys, so μ = y exactly and the diagram is a known step).

use crate::common;
use crate::gpu_shared::ctx;
use posemble::engine::{Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::ensemble::{
    query_calibration_run, query_calibration_set, QueryCalibration, QueryCalibrationConfig, QueryCalibrationRun,
};
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use std::path::PathBuf;
use std::sync::OnceLock;

fn cfg(members: usize, dims: usize) -> QueryCalibrationConfig {
    QueryCalibrationConfig { dims, ..QueryCalibrationConfig::new(members) }
}

/// Two members, two dimensions, two crops; every number below is worked out by hand in the comments.
#[test]
fn hand_computed_two_crops() {
    let mut acc = QueryCalibration::new(cfg(2, 2)).expect("acc");
    // Crop A: 3 pixels, pixel 1 is background (its NaN must be ignored).
    let qa = [vec![0.0f32, 10.0, f32::NAN, 99.0, 2.0, 30.0], vec![2.0, 20.0, 99.0, f32::NAN, 4.0, 10.0]];
    let ka = [vec![1.0f32, 0.0, 3.0, 4.0], vec![3.0, 2.0, 5.0, 0.0]];
    assert_eq!(acc.add_crop(&qa, &[true, false, true], &ka).expect("A"), 2);
    // Crop B: 1 pixel.
    let qb = [vec![6.0f32, 0.0], vec![8.0, 40.0]];
    let kb = [vec![7.0f32, 8.0], vec![-1.0, 6.0]];
    assert_eq!(acc.add_crop(&qb, &[true], &kb).expect("B"), 1);
    // Query ranges: dim 0 {0,2,2,4,6,8} → [0, 8]; dim 1 {10,20,30,10,0,40} → [0, 40].
    // Key ranges: dim 0 {1,3,3,5,7,-1} → [-1, 7]; dim 1 {0,2,4,0,8,6} → [0, 8].
    // Pixel A0: μ = (1/8, 15/40), σ = (1/8, 5/40), y = ((2+1)/8, 1/8).
    // Pixel A2: μ = (3/8, 20/40), σ = (1/8, 10/40), y = ((4+1)/8, 2/8).
    // Pixel B0: μ = (7/8, 20/40), σ = (1/8, 20/40), y = ((3+1)/8, 7/8).
    let (mu, sd, y) = acc.triples().expect("triples");
    let want_mu = [0.125, 0.375, 0.375, 0.5, 0.875, 0.5];
    let want_sd = [0.125, 0.125, 0.125, 0.25, 0.125, 0.5];
    let want_y = [0.375, 0.125, 0.625, 0.25, 0.5, 0.875];
    for i in 0..6 {
        assert!((mu[i] - want_mu[i]).abs() < 1e-12, "mu[{i}] {} vs {}", mu[i], want_mu[i]);
        assert!((sd[i] - want_sd[i]).abs() < 1e-12, "sd[{i}] {} vs {}", sd[i], want_sd[i]);
        assert!((y[i] - want_y[i]).abs() < 1e-12, "y[{i}] {} vs {}", y[i], want_y[i]);
    }
    // z = (y − μ)/σ = 2, −2, 2, −1, −3, 0.75 → Φ(z) ≈ .977, .023, .977, .159, .0013, .773.
    // F ≤ p at p = 0, .1, …, 1: 0, 2, 3, 3, 3, 3, 3, 3, 4, 4, 6 of 6.
    // |p̂ − p| inside: .2333 .3 .2 .1 0 .1 .2 .1333 .2333 (sum 1.5), ends 0 → A = 0.15, UCS = 1 − 0.15/0.25 = 0.4.
    let r = acc.finish().expect("finish");
    let want_obs: Vec<f64> = [0, 2, 3, 3, 3, 3, 3, 3, 4, 4, 6].iter().map(|&c| c as f64 / 6.0).collect();
    for (j, (o, w)) in r.reliability.observed.iter().zip(&want_obs).enumerate() {
        assert!((o - w).abs() < 1e-12, "observed[{j}] {o} vs {w}");
    }
    assert!((r.area - 0.15).abs() < 1e-12, "area {}", r.area);
    assert!((r.ucs - 0.4).abs() < 1e-12, "ucs {}", r.ucs);
    assert_eq!((r.detections, r.pixels_seen, r.pixels_used, r.values, r.values_zero_std), (2, 3, 3, 6, 0));
    assert_eq!((r.query_min.clone(), r.query_max.clone()), (vec![0.0, 0.0], vec![8.0, 40.0]));
    assert_eq!((r.key_min.clone(), r.key_max.clone()), (vec![-1.0, 0.0], vec![7.0, 8.0]));
}

/// One crop with random values: μ and σ equal `query_calibration_set`'s (same query normalisation); y equals an
/// independent f64 mean of min–max normalised keys; σ with ddof = 1 is √(N/(N−1)) times the ddof = 0 one.
#[test]
fn one_crop_matches_query_calibration_set_and_an_f64_reference() {
    let mut rng = posemble::rng::CounterRng::new(common::seed("querycal_one_crop"), [0, 0, 0]);
    let (n, p, d) = (3usize, 40usize, 12usize);
    let q: Vec<Vec<f32>> = (0..n).map(|_| (0..p * d).map(|_| rng.next_normal() as f32 * 2.0).collect()).collect();
    let k: Vec<Vec<f32>> = (0..n).map(|_| (0..p * d).map(|_| rng.next_f64() as f32 * 5.0 - 1.0).collect()).collect();
    let mask = vec![true; p];
    let mut acc = QueryCalibration::new(cfg(n, d)).expect("acc");
    acc.add_crop(&q, &mask, &k).expect("add");
    let (mu, sd, y) = acc.triples().expect("triples");
    let qs: Vec<&[f32]> = q.iter().map(|v| v.as_slice()).collect();
    let (mu_ref, sd_ref, _) = query_calibration_set(&qs, &k[0], d, 0).expect("reference");
    for i in 0..p * d {
        assert!((mu[i] - mu_ref[i]).abs() < 1e-12 && (sd[i] - sd_ref[i]).abs() < 1e-12, "entry {i}");
        let j = i % d;
        let col: Vec<f64> =
            (0..n).flat_map(|m| (0..p).map(move |px| (m, px))).map(|(m, px)| k[m][px * d + j] as f64).collect();
        let lo = col.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = col.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let want = (0..n).map(|m| (k[m][i] as f64 - lo) / (hi - lo)).sum::<f64>() / n as f64;
        assert!((y[i] - want).abs() < 1e-12, "y[{i}] {} vs {want}", y[i]);
    }
    let mut acc1 = QueryCalibration::new(QueryCalibrationConfig { ddof: 1, ..cfg(n, d) }).expect("acc1");
    acc1.add_crop(&q, &mask, &k).expect("add");
    let (_, sd1, _) = acc1.triples().expect("triples");
    let f = (n as f64 / (n as f64 - 1.0)).sqrt();
    assert!(sd1.iter().zip(&sd).all(|(a, b)| (a - b * f).abs() < 1e-12));
    let r = acc.finish().expect("finish");
    assert!(r.ucs.is_finite() && (-1.0..=1.0).contains(&r.ucs), "ucs {}", r.ucs);
}

/// The stride subsample: cap 4, 10 visible pixels → stride 1 → 2 (at the 5th kept) → 4; kept pixels 0, 4, 8.
#[test]
fn subsample_keeps_every_stride_th_pixel_within_the_cap() {
    let mut acc = QueryCalibration::new(QueryCalibrationConfig { max_pixels: 4, ..cfg(2, 1) }).expect("acc");
    // Member queries p and p + 1 at pixel p (μ = p + 0.5), keys 0 and 1 except pixel 9 (keys 0 and 2).
    let q = [(0..10).map(|p| p as f32).collect::<Vec<_>>(), (0..10).map(|p| p as f32 + 1.0).collect()];
    let k = [vec![0.0f32; 10], (0..10).map(|p| if p == 9 { 2.0 } else { 1.0 }).collect::<Vec<f32>>()];
    acc.add_crop(&q, &[true; 10], &k).expect("add");
    assert_eq!(acc.pixels_used(), 3);
    let (mu, _, _) = acc.triples().expect("triples");
    // Query range [0, 10] over all 10 pixels, kept or not.
    let want: Vec<f64> = [0.5, 4.5, 8.5].iter().map(|v| v / 10.0).collect();
    assert!(mu.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-12), "{mu:?}");
    let r = acc.finish().expect("finish");
    assert_eq!((r.pixels_seen, r.pixels_used, r.pixel_stride), (10, 3, 4));
    // Key range [0, 2] comes from pixel 9, which is not kept: the min–max runs over every pixel.
    assert_eq!(r.key_max, vec![2.0]);
}

#[test]
fn bad_input_is_an_error_naming_the_field() {
    let err = |r: posemble::Result<usize>| r.expect_err("must fail").to_string();
    let e = QueryCalibration::new(cfg(1, 12)).expect_err("one member").to_string();
    assert!(e.contains("members"), "{e}");
    let e = QueryCalibration::new(QueryCalibrationConfig { ddof: 2, ..cfg(2, 12) }).expect_err("ddof").to_string();
    assert!(e.contains("members"), "{e}");
    let mut acc = QueryCalibration::new(cfg(2, 2)).expect("acc");
    let good = vec![0.0f32; 4];
    let e = err(acc.add_crop(std::slice::from_ref(&good), &[true, true], &[good.clone(), good.clone()]));
    assert!(e.contains("queries"), "{e}");
    let e = err(acc.add_crop(&[good.clone(), vec![0.0; 3]], &[true, true], &[good.clone(), good.clone()]));
    assert!(e.contains("queries[1]"), "{e}");
    let e = err(acc.add_crop(&[good.clone(), good.clone()], &[true, true], &[vec![0.0; 2], good.clone()]));
    assert!(e.contains("keys[0]"), "{e}");
    let e = err(acc.add_crop(&[good.clone(), vec![0.0, 0.0, f32::NAN, 0.0]], &[true, true], &[good.clone(), good]));
    assert!(e.contains("queries[1][pixel 1, dim 0]"), "{e}");
    assert_eq!(acc.pixels_used(), 0, "a refused crop adds nothing");
    assert!(acc.finish().expect_err("empty").to_string().contains("no visible pixel"));
    // Constant queries in a dimension: nothing to normalise by.
    let q = [vec![1.0f32, 0.0, 1.0, 1.0], vec![1.0, 2.0, 1.0, 3.0]];
    acc.add_crop(&q, &[true, true], &[vec![0.0f32, 1.0, 2.0, 3.0], vec![1.0, 0.0, 3.0, 2.0]]).expect("add");
    let e = acc.finish().expect_err("constant").to_string();
    assert!(e.contains("queries dimension 0"), "{e}");
}

/// A 1-image synthetic BOP set (3 T-LESS-like parts, 320×240), written once.
fn dataset() -> &'static PathBuf {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| common::tless_dataset_320x240("querycal_dataset", 23))
}

fn sim_engine(models: &ModelSet, members: usize, sigma: f64, outliers: f64) -> Engine<'static> {
    let mut c = EngineConfig::quick();
    c.crop.res_px = 40;
    c.surface_samples = 500;
    c.estimator.n_hyp = 50;
    let sim = SimulatedEnsemble { members, sigma, outlier_fraction: outliers, seed: 3, ..Default::default() };
    Engine::new(ctx(), models, MemberSource::Simulated(sim), c).expect("engine")
}

/// Crops of the set with a visible box.
fn visible_crops(ds: &BopDataset) -> usize {
    let scene = ds.scene(1).expect("scene");
    let (_, info) = scene.gt_and_info().expect("gt");
    info.values().flatten().filter(|i| i.bbox_visib[2] > 0 && i.bbox_visib[3] > 0).count()
}

#[test]
fn through_the_engine_with_the_simulated_source() {
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let ds = BopDataset::open(dataset(), "test").expect("ds");
    let crops = visible_crops(&ds);
    assert!(crops >= 2, "the synthetic image should show at least 2 parts, got {crops}");
    let all = QueryCalibrationRun { max_detections: 100, max_pixels: 100_000, max_images: None };

    // σ = 0, no outliers: each member's query is its key at the GT point, so μ = y bit for bit, F = ½ everywhere,
    // p̂ = 0 below ½ and 1 from ½ on, A = 0.25, UCS = 0. This holds only if the keys and the visible pixels
    // rebuilt here are exactly the engine's.
    let mut e = sim_engine(&models, 3, 0.0, 0.0);
    let before = (e.config().keep_debug, e.config().estimator.n_hyp, e.config().estimator.refine);
    let r = query_calibration_run(&mut e, &models, &ds, &all).expect("run");
    assert_eq!(before, (e.config().keep_debug, e.config().estimator.n_hyp, e.config().estimator.refine), "restored");
    assert_eq!(r.detections + r.detections_skipped, crops, "{:?}", r.skip_examples);
    assert!(r.detections >= 2 && r.pixels_seen > 0);
    assert_eq!(r.pixels_used as u64, r.pixels_seen, "under the cap every pixel is kept");
    assert_eq!(r.values + r.values_zero_std, r.pixels_used * 12);
    let step: Vec<f64> = (0..=10).map(|j| if j >= 5 { 1.0 } else { 0.0 }).collect();
    assert_eq!(r.reliability.observed, step);
    assert!(r.ucs.abs() < 1e-12, "ucs {}", r.ucs);

    // Noise and outliers, a small cap and one crop in two: finite UCS, counts consistent, cap held.
    let mut e = sim_engine(&models, 3, 0.3, 0.1);
    let some = QueryCalibrationRun { max_detections: crops.div_ceil(2), max_pixels: 300, max_images: Some(1) };
    let r = query_calibration_run(&mut e, &models, &ds, &some).expect("run");
    eprintln!("querycal simulated σ=0.3: UCS {:.4}, {} px of {} crops", r.ucs, r.pixels_used, r.detections);
    assert!(r.ucs.is_finite() && (-3.0..=1.0).contains(&r.ucs), "ucs {}", r.ucs);
    assert_eq!(r.detections + r.detections_skipped, crops.div_ceil(2));
    assert!(r.pixels_used <= 300 && r.pixel_stride > 1, "{} px, stride {}", r.pixels_used, r.pixel_stride);
    assert_eq!(r.values + r.values_zero_std, r.pixels_used * 12);
    let again = query_calibration_run(&mut e, &models, &ds, &some).expect("rerun");
    assert_eq!(again.reliability.observed, r.reliability.observed, "deterministic");

    // One member: an error naming `members`, nothing run.
    let mut e1 = sim_engine(&models, 1, 0.3, 0.0);
    let err = query_calibration_run(&mut e1, &models, &ds, &all).expect_err("one member").to_string();
    assert!(err.contains("members"), "{err}");
}
