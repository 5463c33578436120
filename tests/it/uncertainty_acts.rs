//! Issue 17 parts 1–3: failure / out-of-domain detection (AUROC, AURC, selective AR), SO(3)-aware calibration
//! (χ²(3) of the so(3) and translation Gaussians) and recalibration (σ' = s·σ, isotonic). Every formula against
//! an independent value: hand cases, scikit-learn / SciPy numbers in tests/data/uncertainty_acts (written once by
//! scripts/make_ranking_reference.py), χ²(3) uniformity on samples drawn from the model itself (a KS bound at a
//! fixed seed), recalibration recovering a known factor, and the CLI end to end on a synthetic dataset.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::{DMatrix, Matrix3, Vector3};
use posemble::calibration::detections::{DetectionRecord, ScaleSet};
use posemble::calibration::ranking::{aurc, auroc, kept_at_coverage, oracle_aurc, roc_curve, selective_means};
use posemble::calibration::recalibrate::{
    evaluate_recalibration, recalibrate_images_jsonl, IsotonicMap, Recalibration, Selection,
};
use posemble::calibration::so3::{
    chi2_3_cdf, chi2_cdf, exchangeable_cdf, ks_uniform, pit_ucs, tangent_at, Gaussian3, REGULARISER_SHARE,
    ROTATION_VARIANCE_FLOOR_RAD2, TRANSLATION_VARIANCE_FLOOR_MM2,
};
use posemble::calibration::so3_report::so3_reports;
use posemble::calibration::ucs;
use posemble::ensemble::{ensemble_stats, MemberPose, StatsConfig};
use posemble::geometry::rotation::{matrix_from_rotvec, random_rotation};
use posemble::geometry::symmetry::Symmetries;
use posemble::io::bop::{BopDataset, Domain, GtInstance};
use posemble::io::models_info::read_models_info;
use posemble::io::results_csv::{write_results_csv, PoseResult};
use posemble::rng::CounterRng;
use posemble::Pose;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn g3(rng: &mut CounterRng) -> Vector3<f64> {
    Vector3::new(rng.next_normal(), rng.next_normal(), rng.next_normal())
}

// ---------------------------------------------------------------------------------------------------------------
// Ranking: hand cases and scikit-learn

#[test]
fn auroc_and_roc_of_hand_cases() {
    // scikit-learn's documented example: roc_auc_score([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8]) = 0.75.
    let a = auroc(&[0.1, 0.4, 0.35, 0.8], &[false, false, true, true]).unwrap().unwrap();
    assert!((a - 0.75).abs() < 1e-15, "{a}");
    // Ties: positives {0.5, 0.9}, negatives {0.5, 0.2}; pairs (0.5, 0.5) = ½, the other three 1 → 3.5/4.
    let t = auroc(&[0.5, 0.5, 0.2, 0.9], &[true, false, false, true]).unwrap().unwrap();
    assert!((t - 0.875).abs() < 1e-15, "{t}");
    assert_eq!(auroc(&[0.1, 0.2], &[true, true]).unwrap(), None, "one class: no AUROC, never NaN");
    assert!(auroc(&[f64::NAN, 0.2], &[true, false]).unwrap_err().to_string().contains("auroc.score[0]"));
    assert!(auroc(&[0.1], &[true, false]).is_err(), "mismatched lengths");
    // ROC of the sklearn example, thresholds 0.8, 0.4, 0.35, 0.1: (0, ½), (½, ½), (½, 1), (1, 1).
    let roc = roc_curve(&[0.1, 0.4, 0.35, 0.8], &[false, false, true, true]).unwrap().unwrap();
    assert_eq!(roc, vec![[0.0, 0.0], [0.0, 0.5], [0.5, 0.5], [0.5, 1.0], [1.0, 1.0]]);
}

#[test]
fn aurc_and_selective_means_of_hand_cases() {
    // Sorted certain-first: losses 0, 1, 0, 1 → risks 0, ½, ⅓, ½ → AURC = (0 + ½ + ⅓ + ½)/4 = 1/3.
    let a = aurc(&[0.1, 0.2, 0.3, 0.4], &[false, true, false, true]).unwrap();
    assert!((a - 1.0 / 3.0).abs() < 1e-15, "{a}");
    // A tie between the second and third (losses 1 and 0): risk(2) = (0 + ½)/2 = ¼, risk(3) = ⅓, risk(4) = ½.
    let r = selective_means(&[0.1, 0.2, 0.2, 0.3], &[0.0, 1.0, 0.0, 1.0]).unwrap();
    let want = [0.0, 0.25, 1.0 / 3.0, 0.5];
    for (x, w) in r.iter().zip(want) {
        assert!((x - w).abs() < 1e-15, "{r:?}");
    }
    let a = aurc(&[0.1, 0.2, 0.2, 0.3], &[false, true, false, true]).unwrap();
    assert!((a - (0.25 + 1.0 / 3.0 + 0.5) / 4.0).abs() < 1e-15, "{a}");
    // Perfect ranking of two right and two wrong: risks 0, 0, ⅓, ½.
    assert!((oracle_aurc(&[false, true, false, true]) - (1.0 / 3.0 + 0.5) / 4.0).abs() < 1e-15);
    assert_eq!(kept_at_coverage(0.8, 10).unwrap(), 8);
    assert_eq!(kept_at_coverage(0.5, 12).unwrap(), 6);
    assert_eq!(kept_at_coverage(0.5, 5).unwrap(), 3);
    assert_eq!(kept_at_coverage(1.0, 7).unwrap(), 7);
    assert!(kept_at_coverage(0.0, 7).is_err());
}

#[test]
fn auroc_and_aurc_match_the_scikit_learn_reference() {
    let text = std::fs::read_to_string(common::data("uncertainty_acts/ranking_reference.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let nums = |x: &Value| x.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<f64>>();
    for s in v["samples"].as_array().unwrap() {
        let name = s["name"].as_str().unwrap();
        let scores = nums(&s["scores"]);
        let wrong: Vec<bool> = s["wrong"].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect();
        let a = auroc(&scores, &wrong).unwrap().unwrap();
        let want = s["auroc_sklearn"].as_f64().unwrap();
        assert!((a - want).abs() < 1e-12, "{name}: AUROC {a} vs sklearn {want}");
        let r = aurc(&scores, &wrong).unwrap();
        let want = s["aurc"].as_f64().unwrap();
        assert!((r - want).abs() < 1e-12, "{name}: AURC {r} vs {want}");
        let loss: Vec<f64> = wrong.iter().map(|&w| w as u8 as f64).collect();
        let risk = selective_means(&scores, &loss).unwrap();
        for (k, x) in s["risk_at_k"].as_object().unwrap() {
            let k: usize = k.parse().unwrap();
            assert!((risk[k - 1] - x.as_f64().unwrap()).abs() < 1e-12, "{name}: risk at k = {k}");
        }
        let sel = selective_means(&scores, &nums(&s["ar"])).unwrap();
        for (k, x) in s["ar_at_k"].as_object().unwrap() {
            let k: usize = k.parse().unwrap();
            assert!((sel[k - 1] - x.as_f64().unwrap()).abs() < 1e-12, "{name}: AR at k = {k}");
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// SO(3)-aware calibration

#[test]
fn chi2_and_f_cdfs_match_scipy() {
    let text = std::fs::read_to_string(common::data("uncertainty_acts/ranking_reference.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    for c in v["chi2_3_cdf"].as_array().unwrap() {
        let (x, want) = (c["x"].as_f64().unwrap(), c["cdf"].as_f64().unwrap());
        // 1e-10: statrs' erf, which the closed form uses, is accurate to ~3e-11 absolute (2.7e-11 at x = 1).
        assert!((chi2_3_cdf(x) - want).abs() < 1e-10, "χ²(3) CDF at {x}: {} vs scipy {want}", chi2_3_cdf(x));
    }
    // Table values: the 5 %, 50 % and 95 % quantiles of χ²(3).
    for (x, p) in [(0.3518463, 0.05), (2.365973884, 0.5), (7.814727903, 0.95)] {
        assert!((chi2_3_cdf(x) - p).abs() < 1e-7);
    }
    assert_eq!(chi2_3_cdf(0.0), 0.0);
    assert_eq!(chi2_3_cdf(f64::INFINITY), 1.0);
    for c in v["f_3_cdf"].as_array().unwrap() {
        let (x, dfd, want) =
            (c["x"].as_f64().unwrap(), c["dfd"].as_u64().unwrap() as usize, c["cdf"].as_f64().unwrap());
        // exchangeable_cdf with ddof 1 evaluates F(3, N − 3) at (N − 3)/(3(N − 1))·N/(N + 1)·d²: invert for d².
        let n = dfd + 3;
        let nf = n as f64;
        let d2 = x * 3.0 * (nf - 1.0) * (nf + 1.0) / ((nf - 3.0) * nf);
        let got = exchangeable_cdf(d2, n, 1, 3).unwrap();
        assert!((got - want).abs() < 1e-10, "F(3, {dfd}) CDF at {x}: {got} vs scipy {want}");
    }
    assert_eq!(exchangeable_cdf(1.0, 3, 0, 3), None, "N < 4 has no F(3, N − 3)");
    // χ²(2) and χ²(1) in closed form against the gamma-function route (k = 4 goes through gamma_lr).
    for x in [0.1, 1.0, 2.5, 9.0] {
        assert!((chi2_cdf(2, x) - (1.0 - (-x / 2.0f64).exp())).abs() < 1e-15);
        assert!((chi2_cdf(1, x) - statrs::function::gamma::gamma_lr(0.5, x / 2.0)).abs() < 1e-10);
        assert!((chi2_cdf(3, x) - statrs::function::gamma::gamma_lr(1.5, x / 2.0)).abs() < 1e-10);
    }
}

#[test]
fn so3_gaussian_of_a_hand_case() {
    // Members R̄·exp(±a·e_x), R̄·exp(±b·e_y), R̄·exp(±c·e_z): their chordal mean is R̄ exactly (each ± pair sums to
    // R̄ times a symmetric positive matrix), ξ̄ = 0 and Σ (ddof 0) = diag(2a², 2b², 2c²)/6.
    let mut rng = CounterRng::new(common::seed("so3_hand"), [1, 0, 0]);
    let rbar = random_rotation(&mut rng);
    let (a, b, c) = (0.05, 0.1, 0.2);
    let mut rots = Vec::new();
    for v in [Vector3::new(a, 0.0, 0.0), Vector3::new(0.0, b, 0.0), Vector3::new(0.0, 0.0, c)] {
        rots.push(rbar * matrix_from_rotvec(&v));
        rots.push(rbar * matrix_from_rotvec(&-v));
    }
    let members: Vec<MemberPose> = rots
        .iter()
        .enumerate()
        .map(|(i, r)| MemberPose { pose: Pose::new(*r, Vector3::zeros()), score: i as f64 })
        .collect();
    let s = ensemble_stats(&members, &Symmetries::default(), &StatsConfig::default()).unwrap();
    assert!((s.mean_pose.r - rbar).abs().max() < 1e-12, "chordal mean is R̄");
    let xi = tangent_at(&s.mean_pose.r, &rots);
    let g = Gaussian3::from_samples("hand", &xi, 0, ROTATION_VARIANCE_FLOOR_RAD2, &[]).unwrap();
    assert!(!g.regularised());
    assert!(g.mean.norm() < 1e-12);
    let want = Matrix3::from_diagonal(&Vector3::new(a * a, b * b, c * c)) / 3.0;
    assert!((m3(&g.cov) - want).abs().max() < 1e-14, "{}", g.cov);
    // GT = R̄·exp(g): d² = 3·(g_x²/a² + g_y²/b² + g_z²/c²).
    let gv = Vector3::new(0.02, -0.05, 0.3);
    let gt = rbar * matrix_from_rotvec(&gv);
    let d2 = g.mahalanobis2(&tangent_at(&rbar, &[gt])[0]).unwrap();
    let want = 3.0 * ((gv.x / a).powi(2) + (gv.y / b).powi(2) + (gv.z / c).powi(2));
    assert!((d2 - want).abs() < 1e-9 * want, "{d2} vs {want}");
    // NLL = ½(3 ln 2π + ln det Σ + d²).
    let det = (a * a / 3.0) * (b * b / 3.0) * (c * c / 3.0);
    let nll = 0.5 * (3.0 * (2.0 * std::f64::consts::PI).ln() + det.ln() + want);
    assert!((g.nll(&tangent_at(&rbar, &[gt])[0]).unwrap() - nll).abs() < 1e-9);
}

fn m3(d: &DMatrix<f64>) -> Matrix3<f64> {
    Matrix3::from_iterator(d.iter().copied())
}

#[test]
fn a_continuous_symmetry_leaves_two_dimensions() {
    // Tangent samples ±a·e_x, ±b·e_y plus arbitrary components along the symmetry axis z (which the alignment
    // would have removed): the Gaussian lives on (x, y), d² ignores z and follows χ²(2).
    let (a, b) = (0.1, 0.2);
    let xi: Vec<Vector3<f64>> = [(a, 0.0, 0.3), (-a, 0.0, -0.1), (0.0, b, 0.05), (0.0, -b, 0.2)]
        .iter()
        .map(|&(x, y, z)| Vector3::new(x, y, z))
        .collect();
    let g =
        Gaussian3::from_samples("sym", &xi, 0, ROTATION_VARIANCE_FLOOR_RAD2, &[Vector3::new(0.0, 0.0, 2.0)]).unwrap();
    assert_eq!(g.dims(), 2);
    assert!(!g.regularised(), "4 samples in 2 dimensions are full rank");
    let x = Vector3::new(0.05, -0.1, 1.0);
    let d2 = g.mahalanobis2(&x).unwrap();
    // Σ = diag(a²/2, b²/2) about the mean (0, 0): d² = 2·(0.05²/a² + 0.1²/b²) = 1.0.
    assert!((d2 - 1.0).abs() < 1e-12, "{d2}");
    assert!((g.cdf(d2) - (1.0 - (-0.5f64).exp())).abs() < 1e-15);
    assert!(Gaussian3::from_samples("s", &xi, 0, 1e-6, &[Vector3::x(), Vector3::y(), Vector3::z()]).is_err());
}

/// A record whose only content is its two Gaussians and the GT in them (and the translation triples).
fn record(
    i: usize,
    rotation: Gaussian3,
    rotation_gt: Vector3<f64>,
    translation: Gaussian3,
    t_gt: Vector3<f64>,
) -> DetectionRecord {
    let comps: Vec<[f64; 3]> = (0..3).map(|k| [translation.mean[k], translation.cov[(k, k)].sqrt(), t_gt[k]]).collect(); // basis = e_x, e_y, e_z
    DetectionRecord {
        instance: GtInstance { scene_id: 1, im_id: i as u32, gt_id: 0, obj_id: 1 },
        domain: if i % 3 == 0 { Domain::Out } else { Domain::In },
        members: rotation.samples,
        diameter_mm: 100.0,
        rotation_spread_rad: 0.0,
        translation_spread_mm2: 0.0,
        member_agreement: 1.0,
        mean_mssd_mm: Some(0.0),
        mean_mspd_px: 0.0,
        mspd_factor: 1.0,
        mean_wrong: false,
        ar_mssd: 1.0,
        ar_mspd: 1.0,
        rotation,
        rotation_gt,
        translation,
        translation_gt: t_gt,
        components: vec![vec![], vec![], vec![], vec![], comps],
        zero_sigma: 0,
    }
}

#[test]
fn degenerate_covariances_are_regularised_and_counted() {
    // Identical members: Σ = 0 → Σ + floor·I; d² = |x|²/floor, finite.
    let same = vec![Vector3::new(0.1, 0.2, 0.3); 6];
    let g = Gaussian3::from_samples("same", &same, 0, ROTATION_VARIANCE_FLOOR_RAD2, &[]).unwrap();
    assert_eq!(g.regulariser, ROTATION_VARIANCE_FLOOR_RAD2);
    let x = Vector3::new(0.1, 0.2, 0.31);
    let d2 = g.mahalanobis2(&x).unwrap();
    assert!((d2 - 0.01f64.powi(2) / ROTATION_VARIANCE_FLOOR_RAD2).abs() < 1e-6, "{d2}");
    // Three members span a plane: λ = max(floor, 1 % of tr Σ / 3).
    let three = vec![Vector3::new(1.0, 0.0, 0.0), Vector3::new(-1.0, 0.0, 0.0), Vector3::new(0.0, 2.0, 0.0)];
    let g3m = Gaussian3::from_samples("three", &three, 0, TRANSLATION_VARIANCE_FLOOR_MM2, &[]).unwrap();
    let mut raw = Matrix3::zeros();
    let m = three.iter().sum::<Vector3<f64>>() / 3.0;
    for s in &three {
        raw += (s - m) * (s - m).transpose() / 3.0;
    }
    assert!((g3m.regulariser - REGULARISER_SHARE * raw.trace() / 3.0).abs() < 1e-15);
    assert!(g3m.mahalanobis2(&Vector3::new(0.0, 0.0, 1.0)).unwrap().is_finite());
    // A full-rank set is left alone.
    let mut rng = CounterRng::new(common::seed("degenerate"), [2, 0, 0]);
    let full: Vec<Vector3<f64>> = (0..8).map(|_| g3(&mut rng)).collect();
    assert!(!Gaussian3::from_samples("full", &full, 0, TRANSLATION_VARIANCE_FLOOR_MM2, &[]).unwrap().regularised());
    // Counted in the report, never NaN.
    let recs = vec![
        record(1, g, x, g3m, Vector3::new(0.0, 0.0, 1.0)),
        record(
            2,
            Gaussian3::from_samples("f", &full, 0, 1e-6, &[]).unwrap(),
            Vector3::zeros(),
            Gaussian3::from_samples("f", &full, 0, 1e-4, &[]).unwrap(),
            Vector3::zeros(),
        ),
    ];
    let rep = so3_reports(&recs, 0.1).unwrap();
    let all = rep.iter().find(|d| d.domain == "all").unwrap();
    assert_eq!(all.so3_rotation.regularised, 1);
    assert_eq!(all.translation_3d.regularised, 1);
    assert!(all.so3_rotation.ucs.is_finite() && all.translation_3d.nll.is_finite());
    assert_eq!(all.so3_rotation.exchangeable.as_ref().unwrap().count, 1, "only the full-rank one");
}

/// A fixed anisotropic ensemble of `n` members (rotations about `rbar`, translations about `t0`).
fn fixed_ensemble(rng: &mut CounterRng, n: usize) -> (Matrix3<f64>, Gaussian3, Gaussian3) {
    let rbar = random_rotation(rng);
    let scale = Vector3::new(0.02, 0.05, 0.1);
    let rots: Vec<Matrix3<f64>> = (0..n).map(|_| rbar * matrix_from_rotvec(&g3(rng).component_mul(&scale))).collect();
    let mean = posemble::ensemble::statistics::chordal_mean(&rots).unwrap();
    let rot = Gaussian3::from_samples("rot", &tangent_at(&mean, &rots), 0, ROTATION_VARIANCE_FLOOR_RAD2, &[]).unwrap();
    let ts: Vec<Vector3<f64>> =
        (0..n).map(|_| Vector3::new(0.0, 0.0, 500.0) + g3(rng).component_mul(&Vector3::new(2.0, 3.0, 15.0))).collect();
    let tr = Gaussian3::from_samples("t", &ts, 0, TRANSLATION_VARIANCE_FLOOR_MM2, &[]).unwrap();
    (mean, rot, tr)
}

#[test]
fn chi2_cdf_values_are_uniform_on_samples_drawn_from_the_model() {
    let mut rng = CounterRng::new(common::seed("chi2_uniform"), [3, 0, 0]);
    let (mean, rot, tr) = fixed_ensemble(&mut rng, 10);
    let n = 4000;
    let crit = 1.628 / (n as f64).sqrt(); // KS at α = 0.01
    for (k_scale, expect_uniform) in [(1.0, true), (1.5, false)] {
        let (lr, lt) = (m3(&rot.cov.clone().cholesky().unwrap().l()), m3(&tr.cov.clone().cholesky().unwrap().l()));
        let (mut ur, mut ut) = (Vec::new(), Vec::new());
        for _ in 0..n {
            // GT on SO(3): mean·exp(ξ̄ + k·L·z), read back through the log map.
            let xi = rot.mean + lr * g3(&mut rng) * k_scale;
            let gt = mean * matrix_from_rotvec(&xi);
            ur.push(chi2_3_cdf(rot.mahalanobis2(&tangent_at(&mean, &[gt])[0]).unwrap()));
            let t = tr.mean + lt * g3(&mut rng) * k_scale;
            ut.push(chi2_3_cdf(tr.mahalanobis2(&t).unwrap()));
        }
        let (dr, dt) = (ks_uniform(&ur), ks_uniform(&ut));
        eprintln!("scale {k_scale}: KS rotation {dr:.4}, translation {dt:.4} (critical {crit:.4})");
        if expect_uniform {
            assert!(dr < crit && dt < crit, "calibrated samples must pass KS: {dr}, {dt} vs {crit}");
            assert!(pit_ucs(&ur, 0.1).unwrap().ucs > 0.95);
        } else {
            assert!(dr > crit && dt > crit, "1.5× wider GT must fail KS: {dr}, {dt} vs {crit}");
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Recalibration

/// The paper's σ-simulation per detection (targets U[0, 1), means N(target, σ_true²), σ_pred = k·σ_true) for the
/// three translation components, and for the two 3-D Gaussians a GT drawn from N(μ, σ_true²·I) while the ensemble
/// claims (k·σ_true)²·I.
fn simulated_records(seed: u64, t: usize, k: f64) -> Vec<DetectionRecord> {
    let sigma_true = 0.3;
    let mut rng = CounterRng::new(seed, [0x5167_0001, 0, 0]);
    (0..t)
        .map(|i| {
            let cov = DMatrix::identity(3, 3) * (k * sigma_true).powi(2);
            let basis = vec![Vector3::x(), Vector3::y(), Vector3::z()];
            let g = Gaussian3 { mean: Vector3::zeros(), basis, cov, samples: 10, ddof: 0, regulariser: 0.0 };
            let rot_gt = g3(&mut rng) * sigma_true;
            let y = Vector3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
            let mu = y + g3(&mut rng) * sigma_true;
            let tg = Gaussian3 { mean: mu, ..g.clone() };
            record(i, g, rot_gt, tg, y)
        })
        .collect()
}

#[test]
fn recalibration_recovers_a_known_sigma_factor() {
    let seed = common::seed("recal_factor");
    let k = 2.5;
    let over = simulated_records(seed, 20_000, k);
    let calibrated = simulated_records(seed, 20_000, 1.0);
    let sel = Selection::parse("--recalibrate-on", "half").unwrap();
    let (cal, held) = sel.partition(&over);
    assert_eq!(cal.len() + held.len(), over.len());
    let recal = Recalibration::fit(&cal, "half", true).unwrap();
    for (name, s) in [
        ("translation", recal.scales.components[4]),
        ("so3", recal.scales.so3_rotation),
        ("t3", recal.scales.translation_3d),
    ] {
        assert!((s * k - 1.0).abs() < 0.02, "{name}: fitted scale {s}, expected 1/{k}");
    }
    let after = evaluate_recalibration(&held, &recal, 0.1).unwrap();
    let (_, held_cal) = sel.partition(&calibrated);
    let ident = Recalibration { scales: ScaleSet::IDENTITY, ..recal.clone() };
    let reference = evaluate_recalibration(&held_cal, &ident, 0.1).unwrap();
    let all = |r: &[posemble::calibration::recalibrate::HeldOutReport]| {
        r.iter().find(|d| d.domain == "all").unwrap().targets.clone()
    };
    for (a, c) in all(&after).iter().zip(all(&reference)) {
        assert_eq!(a.target, c.target);
        eprintln!("{}: UCS before {:.4}, scaled {:.4}, isotonic {:?}, calibrated case {:.4}; NLL {:.4} → {:.4} (calibrated {:.4})",
            a.target, a.ucs_before, a.ucs_scaled, a.ucs_isotonic, c.ucs_before, a.nll_before, a.nll_scaled, c.nll_before);
        assert!(a.ucs_before < 0.6, "{}: {k}× too wide must score low: {}", a.target, a.ucs_before);
        assert!(
            (a.ucs_scaled - c.ucs_before).abs() < 0.01,
            "{}: recalibrated {} vs calibrated {}",
            a.target,
            a.ucs_scaled,
            c.ucs_before
        );
        assert!(a.nll_scaled < a.nll_before && (a.nll_scaled - c.nll_before).abs() < 0.02);
        assert!(a.ucs_isotonic.unwrap() > 0.97, "{}: isotonic {:?}", a.target, a.ucs_isotonic);
    }
    // Per-component UCS of the raw held-out triples through the paper's own function: the same number.
    let (p, s, y): (Vec<f64>, Vec<f64>, Vec<f64>) = {
        let mut v = (vec![], vec![], vec![]);
        for r in &held {
            for t in &r.components[4] {
                v.0.push(t[0]);
                v.1.push(t[1]);
                v.2.push(t[2]);
            }
        }
        v
    };
    let t = all(&after).into_iter().find(|t| t.target == "translation").unwrap();
    assert!((ucs(&p, &s, &y, 0.1).unwrap().ucs - t.ucs_before).abs() < 1e-12);
}

#[test]
fn isotonic_map_is_the_calibration_ecdf() {
    let m = IsotonicMap::fit("u", &[0.2, 0.2, 0.5, 0.9]).unwrap();
    assert_eq!(m.u, vec![0.0, 0.2, 0.5, 0.9, 1.0]);
    assert_eq!(m.p, vec![0.0, 0.5, 0.75, 1.0, 1.0]);
    assert!((m.apply(0.35) - 0.625).abs() < 1e-15);
    assert_eq!(m.apply(0.0), 0.0);
    assert_eq!(m.apply(1.0), 1.0);
    let z = IsotonicMap::fit("u", &[0.0, 0.0, 1.0]).unwrap();
    assert_eq!((z.u.clone(), z.p.clone()), (vec![0.0, 1.0], vec![2.0 / 3.0, 1.0]));
    assert!(IsotonicMap::fit("u", &[1.5]).unwrap_err().to_string().contains("u[0]"));
    // Many values: at most 1001 knots, monotone.
    let mut rng = CounterRng::new(7, [0; 3]);
    let u: Vec<f64> = (0..50_000).map(|_| rng.next_f64().powi(3)).collect();
    let big = IsotonicMap::fit("u", &u).unwrap();
    assert!(big.u.len() <= 1001 && big.u.windows(2).all(|w| w[1] > w[0]) && big.p.windows(2).all(|w| w[1] >= w[0]));
    let v: Vec<f64> = (0..20_000).map(|_| rng.next_f64().powi(3)).collect();
    let after: Vec<f64> = v.iter().map(|&x| big.apply(x)).collect();
    assert!(pit_ucs(&v, 0.1).unwrap().ucs < 0.5 && pit_ucs(&after, 0.1).unwrap().ucs > 0.98);
}

#[test]
fn recalibration_files_round_trip_and_bad_files_name_the_field() {
    let dir = common::tmp_dir("recal_file");
    let recs = simulated_records(3, 200, 2.0);
    let all: Vec<&DetectionRecord> = recs.iter().collect();
    let r = Recalibration::fit(&all, "all", true).unwrap();
    let p = dir.join("recalibration.json");
    std::fs::write(&p, serde_json::to_string_pretty(&r.to_json()).unwrap()).unwrap();
    assert_eq!(Recalibration::read(&p).unwrap(), r);
    let mut v = r.to_json();
    v["scales"]["translation"] = serde_json::json!(-1.0);
    std::fs::write(&p, v.to_string()).unwrap();
    let e = Recalibration::read(&p).unwrap_err().to_string();
    assert!(e.contains("recalibration.json") && e.contains("scales.translation"), "{e}");
    let mut v = r.to_json();
    v["scales"].as_object_mut().unwrap().remove("so3_rotation");
    std::fs::write(&p, v.to_string()).unwrap();
    assert!(Recalibration::read(&p).unwrap_err().to_string().contains("scales.so3_rotation"));
    let mut v = r.to_json();
    v["isotonic"]["rotvec"] = serde_json::json!({ "u": [0.0, 0.5, 0.4, 1.0], "p": [0.0, 0.1, 0.2, 1.0] });
    std::fs::write(&p, v.to_string()).unwrap();
    assert!(Recalibration::read(&p).unwrap_err().to_string().contains("isotonic.rotvec"));
    assert!(Selection::parse("--recalibrate-on", "scenes:1,x").unwrap_err().to_string().contains("--recalibrate-on"));
    assert_eq!(Selection::parse("o", "scenes:3,1").unwrap().text(), "scenes:1,3");
}

#[test]
fn recalibrate_images_jsonl_scales_std_and_keeps_the_raw_values() {
    let dir = common::tmp_dir("recal_jsonl");
    let recs = simulated_records(4, 100, 2.0);
    let all: Vec<&DetectionRecord> = recs.iter().collect();
    let mut r = Recalibration::fit(&all, "all", false).unwrap();
    r.scales.components = [2.0, 3.0, 4.0, 5.0, 0.5];
    // The library form for an EnsembleStats' std.
    let c = posemble::ensemble::Components::of(&Pose::new(Matrix3::identity(), Vector3::new(4.0, 6.0, 8.0)), None);
    let sc = r.scaled_std(&c);
    assert_eq!(sc.translation_mm, [2.0, 3.0, 4.0]);
    assert_eq!(sc.rotation_matrix[0], 2.0);
    assert_eq!(sc.quaternion[0], 3.0);
    let std = r#"{"euler_xyz":[1,1,1],"quaternion":[1,1,1,1],"rotation_matrix":[1,1,1,1,1,1,1,1,1],"rotvec":[0.1,0.2,0.3],"translation":[4,6,8]}"#;
    let line =
        format!(r#"{{"scene_id":1,"im_id":2,"detections":[{{"ensemble":{{"std":{std}}}}},{{"ensemble":null}}]}}"#);
    let input = dir.join("images.jsonl");
    std::fs::write(&input, format!("{line}\n\n{line}\n")).unwrap();
    let out = dir.join("calibrated/images.jsonl");
    assert_eq!(recalibrate_images_jsonl(&r, &input, &out).unwrap(), 2);
    let text = std::fs::read_to_string(&out).unwrap();
    let v: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let e = &v["detections"][0]["ensemble"];
    assert_eq!(e["std"]["translation"], serde_json::json!([2.0, 3.0, 4.0]));
    assert_eq!(e["std"]["rotvec"][2].as_f64().unwrap(), 0.3 * 5.0);
    assert_eq!(e["std_uncalibrated"]["translation"], serde_json::json!([4, 6, 8]));
    assert_eq!(e["std_scales"]["quaternion"], 3.0);
    std::fs::write(&input, format!("{line}\n{}\n", line.replace("\"rotvec\"", "\"rotv\""))).unwrap();
    let err = recalibrate_images_jsonl(&r, &input, &out).unwrap_err().to_string();
    assert!(err.contains("images.jsonl") && err.contains("line 2") && err.contains("std.rotvec"), "{err}");
}

// ---------------------------------------------------------------------------------------------------------------
// The CLI end to end

const MEMBERS: usize = 12;

/// One CSV per member: centre = GT + e (std κ·σ·√(1 − 1/N)), members = centre + ε (std σ), each moved by a random
/// symmetry of its object (as tests/it/uncertainty.rs does).
fn write_members(ds: &Path, dir: &Path, kappa: f64, seed: u64) {
    let dataset = BopDataset::open(ds, "test").unwrap();
    let models = read_models_info(ds.join("models/models_info.json")).unwrap();
    let mut rng = CounterRng::new(seed, [0; 3]);
    let mut per_member: Vec<Vec<PoseResult>> = vec![Vec::new(); MEMBERS];
    let c = kappa * (1.0 - 1.0 / MEMBERS as f64).sqrt();
    let (sr, st) = (0.03, 3.0);
    for &sid in &dataset.scene_ids {
        let scene = dataset.scene(sid).unwrap();
        let (gt, _) = scene.gt_and_info().unwrap();
        for (&im_id, list) in gt {
            for g in list {
                let syms = models[&g.obj_id].symmetries.expand(0.01);
                let cr = g.pose.r * matrix_from_rotvec(&(g3(&mut rng) * (c * sr)));
                let ct = g.pose.t_mm + g3(&mut rng) * (c * st);
                for m in per_member.iter_mut() {
                    let pose = Pose::new(cr * matrix_from_rotvec(&(g3(&mut rng) * sr)), ct + g3(&mut rng) * st);
                    let s = syms[rng.below(syms.len() as u32) as usize];
                    m.push(PoseResult {
                        scene_id: sid,
                        im_id,
                        obj_id: g.obj_id,
                        score: rng.next_f64(),
                        pose: pose.compose(&s),
                        time_s: 1.0,
                    });
                }
            }
        }
    }
    std::fs::create_dir_all(dir).unwrap();
    for (k, m) in per_member.iter().enumerate() {
        write_results_csv(dir.join(format!("member_{k:02}.csv")), m).unwrap();
    }
}

fn run_uncertainty(args: &[&str]) -> Value {
    let run = Command::new(env!("CARGO_BIN_EXE_posemble")).arg("uncertainty").args(args).output().unwrap();
    assert_eq!(run.status.code(), Some(0), "{}", String::from_utf8_lossy(&run.stderr));
    serde_json::from_slice(&run.stdout).unwrap()
}

#[test]
fn uncertainty_acts_cli_on_a_synthetic_dataset() {
    let seed = common::seed("uncertainty_acts_cli");
    let root = common::tmp_dir("uncertainty_acts_cli");
    let ds = root.join("ds");
    let mut cfg = posemble::synth::SynthConfig { scenes: 1, images_per_scene: 10, seed, ..Default::default() };
    cfg.scene.width = 160;
    cfg.scene.height = 120;
    cfg.scene.k = posemble::Intrinsics::new(143.1, 143.4, 81.2, 60.3).unwrap();
    cfg.scene.objects_per_image = (4, 5);
    let models = posemble::io::models::ModelSet::load(common::asset("models/tless_like")).unwrap();
    posemble::synth::synthesize(ctx(), renderer(), &models, &cfg, &ds, |_, _| {}).unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let mut scales = Vec::new();
    for kappa in [1.0, 3.0] {
        let poses = root.join(format!("poses_{kappa}"));
        write_members(&ds, &poses, kappa, seed ^ 5);
        let out = root.join(format!("out_{kappa}"));
        let v = run_uncertainty(&[
            "--poses",
            &s(&poses),
            "--dataset",
            &s(&ds),
            "--out",
            &s(&out),
            "--failure",
            "--so3",
            "--recalibrate-on",
            "half",
            "--isotonic",
        ]);
        let acts = &v["acts"];
        for f in acts["files"].as_array().unwrap() {
            let f = f.as_str().unwrap();
            assert!(Path::new(f).is_file(), "{f}");
            if f.ends_with(".png") {
                assert_eq!(image::open(f).unwrap().to_rgb8().dimensions(), (900, 800), "{f}");
            }
        }
        for name in [
            "failure.json",
            "so3.json",
            "recalibration.json",
            "recalibration_report.json",
            "failure_risk_coverage_all.png",
            "reliability_so3_all.png",
        ] {
            assert!(out.join(name).is_file(), "{name}");
        }
        let all = acts["failure"].as_array().unwrap().iter().find(|d| d["domain"] == "all").unwrap();
        for sc in all["scores"].as_array().unwrap() {
            let aurc = sc["aurc"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&aurc), "{sc}");
            assert!(aurc + 1e-12 >= all["oracle_aurc"].as_f64().unwrap(), "no score beats the oracle");
        }
        let so3 = acts["so3"].as_array().unwrap().iter().find(|d| d["domain"] == "all").unwrap().clone();
        let rec = &acts["recalibration"];
        eprintln!("κ = {kappa}: so3 {}; scales {}", so3, rec["scales"]);
        scales.push((so3, rec["scales"].clone(), out));
    }
    // κ = 1: the GT is distributed like a member → UCS high, scales near √(N/(N − 1)); κ = 3: about 3× too narrow.
    let (cal, over) = (&scales[0], &scales[1]);
    for key in ["so3_rotation", "translation_3d"] {
        let (a, b) = (cal.0[key]["ucs"].as_f64().unwrap(), over.0[key]["ucs"].as_f64().unwrap());
        assert!(b < a - 0.3, "{key}: UCS κ=1 {a}, κ=3 {b}");
        // κ = 1 is calibrated for a GT exchangeable with N = 12 members: the finite-N (F) reference scores high.
        let ex = cal.0[key]["ucs_exchangeable"].as_f64().unwrap();
        assert!(ex > 0.6, "{key}: finite-N UCS at κ = 1: {ex}");
        // GT − mean has covariance σ²·(κ²(N − 1) + 1)/N; with the ddof-0 covariance of N = 12 members (E[S₀⁻¹] =
        // Σ⁻¹·N/(N − k − 2)), E[d²] = k·N/(N − k − 2): 5.14 for k = 3 at κ = 1 (s ≈ 1.31), 8.33× that at κ = 3
        // (s ≈ 3.8); objects with a continuous symmetry have k = 2 (s ≈ 1.22 and 3.5).
        let (sa, sb) = (cal.1[key].as_f64().unwrap(), over.1[key].as_f64().unwrap());
        assert!((0.9..1.9).contains(&sa) && (2.5..6.5).contains(&sb), "{key}: scales {sa}, {sb}");
    }
    // Applying κ = 3's own scales file to κ = 3 brings the translation UCS up.
    let out = &over.2;
    let v = run_uncertainty(&[
        "--poses",
        &s(&root.join("poses_3")),
        "--dataset",
        &s(&ds),
        "--out",
        &s(&out.join("applied")),
        "--so3",
        "--calibration",
        &s(&out.join("recalibration.json")),
    ]);
    let t = v["acts"]["calibrated"].as_array().unwrap().iter().find(|t| t["target"] == "translation").unwrap();
    assert!(t["ucs_scaled"].as_f64().unwrap() > t["ucs_before"].as_f64().unwrap() + 0.3, "{t}");
    let so3 = v["acts"]["so3"].as_array().unwrap().iter().find(|d| d["domain"] == "all").unwrap();
    assert!(so3["translation_3d"]["ucs"].as_f64().unwrap() > over.0["translation_3d"]["ucs"].as_f64().unwrap() + 0.3);
}
