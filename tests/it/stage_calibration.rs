//! Where calibration is lost (issue 17 part 4): the finite-N and categorical references against closed forms and
//! against samples drawn from the models themselves, and the stage sweep through the engine and the CLI.

use crate::common;
use crate::gpu_shared::ctx;
use posemble::calibration::so3::ks_uniform;
use posemble::calibration::stage_plots::stage_tables_markdown;
use posemble::calibration::stage_sweep::stage_sweep;
use posemble::calibration::stages::StageSweepConfig;
use posemble::calibration::stages::{
    categorical_pit, exchangeable_scalar_cdf, exchangeable_z2_mean, score_scalar, student_t_cdf, EnsembleTriple,
};
use posemble::engine::{EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use posemble::rng::CounterRng;
use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

/// KS critical value at α = 0.01, ≈ 1.628/√n.
fn ks_bound(n: usize) -> f64 {
    1.628 / (n as f64).sqrt()
}

#[test]
fn student_t_cdf_matches_its_closed_forms() {
    for t in [-30.0, -2.5, -1.0, -0.1, 0.0, 0.3, 1.0, 4.0, 100.0] {
        // ν = 1 is Cauchy; ν = 2 has F(t) = ½ + t / (2√(2 + t²)).
        let cauchy = 0.5 + f64::atan(t) / std::f64::consts::PI;
        let nu2 = 0.5 + t / (2.0 * (2.0 + t * t).sqrt());
        assert!((student_t_cdf(t, 1.0).unwrap() - cauchy).abs() < 1e-9, "ν=1 t={t}");
        assert!((student_t_cdf(t, 2.0).unwrap() - nu2).abs() < 1e-9, "ν=2 t={t}");
    }
    // Large ν tends to Φ.
    let phi1 = posemble::calibration::std_normal_cdf(1.0);
    assert!((student_t_cdf(1.0, 1e6).unwrap() - phi1).abs() < 1e-6);
    assert!(student_t_cdf(1.0, 0.0).is_err());
    assert_eq!(exchangeable_scalar_cdf(0.0, 10, 0), Some(0.5));
    assert_eq!(exchangeable_scalar_cdf(1.0, 1, 0), None, "one member has no spread");
    assert_eq!(exchangeable_scalar_cdf(1.0, 3, 3), None, "N ≤ ddof");
    assert_eq!(exchangeable_z2_mean(3, 0), None, "t_2 has no variance");
    // (N − ddof)(N + 1)/(N(N − 3)) by hand: N = 10, ddof 0 → 110/70; ddof 1 → 99/70.
    assert!((exchangeable_z2_mean(10, 0).unwrap() - 110.0 / 70.0).abs() < 1e-15);
    assert!((exchangeable_z2_mean(10, 1).unwrap() - 99.0 / 70.0).abs() < 1e-15);
}

/// N members and one more draw from the same Gaussian; returns (μ, σ with ddof, truth at the draw, truth at
/// the centre).
fn draw(rng: &mut CounterRng, n: usize, ddof: usize) -> (f64, f64, f64, f64) {
    let centre = 40.0 * (rng.next_f64() - 0.5);
    let scale = 0.1 + 3.0 * rng.next_f64();
    let xs: Vec<f64> = (0..n).map(|_| centre + scale * rng.next_normal()).collect();
    let truth = centre + scale * rng.next_normal();
    let (mu, sd) = posemble::ensemble::statistics::mean_std(&xs, ddof);
    (mu, sd, truth, centre)
}

#[test]
fn finite_n_values_are_uniform_for_an_exchangeable_truth_and_the_spread_ratio_tells_independent_errors() {
    let mut rng = CounterRng::new(common::seed("stages_finite_n"), [0, 0, 0]);
    let trials = 4000;
    for (n, ddof) in [(4, 0), (10, 0), (10, 1), (25, 1)] {
        let mut exch = Vec::new();
        let mut centred = Vec::new();
        for _ in 0..trials {
            let (mu, sd, truth, centre) = draw(&mut rng, n, ddof);
            exch.push(EnsembleTriple { mean: mu, std: sd, truth, members: n });
            centred.push(EnsembleTriple { mean: mu, std: sd, truth: centre, members: n });
        }
        let u: Vec<f64> =
            exch.iter().map(|t| exchangeable_scalar_cdf((t.truth - t.mean) / t.std, n, ddof).unwrap()).collect();
        let ks = ks_uniform(&u);
        assert!(ks < ks_bound(trials), "N={n} ddof={ddof}: KS {ks:.4} ≥ {:.4}", ks_bound(trials));
        let s = score_scalar("exchangeable", &exch, ddof, 0.1).unwrap();
        assert!(s.ucs_finite_n.unwrap() > 0.9, "N={n}: finite-N UCS {:?}", s.ucs_finite_n);
        // An exchangeable truth: the members scatter as much as they err (the spread ratio's E is 1; with t's
        // tails at N = 4 its sample spread is wide, so that case gets a looser bound).
        let tol = if n == 4 { 0.25 } else { 0.06 };
        assert!((s.spread_ratio.unwrap() - 1.0).abs() < tol, "N={n}: spread ratio {:?}", s.spread_ratio);
        // Members centred on the truth (independent errors the mean averages away): E z² shrinks by N + 1, so
        // the ratio is 1/√(N + 1), and from N = 10 on the paper's UCS is far below its value for an exchangeable
        // truth (at N = 4 the exchangeable truth's t₃ tails cost the paper's Gaussian about as much).
        let c = score_scalar("centred", &centred, ddof, 0.1).unwrap();
        let want = 1.0 / ((n + 1) as f64).sqrt();
        assert!((c.spread_ratio.unwrap() / want - 1.0).abs() < tol, "N={n}: {:?} vs {want:.4}", c.spread_ratio);
        assert!(n < 10 || c.ucs < s.ucs - 0.2, "N={n}: centred UCS {:.3} vs exchangeable {:.3}", c.ucs, s.ucs);
    }
    // One triple by hand: N = 10, ddof 0, z = 1 → spread ratio √(70/110).
    let one = [EnsembleTriple { mean: 1.0, std: 2.0, truth: 3.0, members: 10 }];
    let s = score_scalar("one", &one, 0, 0.1).unwrap();
    assert!((s.spread_ratio.unwrap() - (70.0f64 / 110.0).sqrt()).abs() < 1e-12);
    let bad = [EnsembleTriple { mean: 1.0, std: 0.0, truth: 3.0, members: 10 }];
    let e = score_scalar("bad stage", &bad, 0, 0.1).unwrap_err().to_string();
    assert!(e.contains("bad stage") && e.contains("y_std[0]"), "{e}");
}

#[test]
fn categorical_pit_by_hand_and_uniform_for_truths_drawn_from_the_distribution() {
    let p = [0.5, 0.3, 0.2];
    assert_eq!(categorical_pit(&p, 0, 0.0).unwrap(), 0.0);
    assert!((categorical_pit(&p, 1, 0.0).unwrap() - 0.5).abs() < 1e-15);
    assert!((categorical_pit(&p, 1, 0.5).unwrap() - 0.65).abs() < 1e-15);
    assert!((categorical_pit(&p, 2, 0.999).unwrap() - (0.8 + 0.999 * 0.2)).abs() < 1e-12);
    // Ties share one interval; unnormalised weights are normalised.
    assert!((categorical_pit(&[1.0; 4], 2, 0.25).unwrap() - 0.25).abs() < 1e-15);
    assert!((categorical_pit(&[5.0, 3.0, 2.0], 1, 0.5).unwrap() - 0.65).abs() < 1e-12);
    assert!(categorical_pit(&p, 3, 0.5).unwrap_err().to_string().contains("true category"));
    assert!(categorical_pit(&[0.5, -0.1], 0, 0.5).unwrap_err().to_string().contains("probabilities[1]"));
    assert!(categorical_pit(&[0.0, 0.0], 0, 0.5).is_err());

    // Truths drawn from random peaked distributions over 50 categories: the PIT is uniform.
    let mut rng = CounterRng::new(common::seed("stages_pit"), [0, 0, 0]);
    let trials = 3000;
    let mut u = Vec::new();
    for _ in 0..trials {
        let temp = 0.2 + 3.0 * rng.next_f64();
        let w: Vec<f64> = (0..50).map(|_| (rng.next_normal() * temp).exp()).collect();
        let total: f64 = w.iter().sum();
        let mut r = rng.next_f64() * total;
        let truth = w.iter().position(|&x| {
            r -= x;
            r < 0.0
        });
        u.push(categorical_pit(&w, truth.unwrap_or(49), rng.next_f64()).unwrap());
    }
    assert!(ks_uniform(&u) < ks_bound(trials), "KS {:.4}", ks_uniform(&u));
    // A truth always at the least likely category: every PIT near 1, far from uniform.
    let w = [0.4, 0.3, 0.2, 0.1];
    let far: Vec<f64> = (0..100).map(|i| categorical_pit(&w, 3, i as f64 / 100.0).unwrap()).collect();
    assert!(far.iter().all(|&v| v >= 0.9) && ks_uniform(&far) > 0.8);
}

fn dataset() -> &'static PathBuf {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| common::tless_dataset_320x240("stages_dataset", 29))
}

fn small_engine() -> EngineConfig {
    let mut c = EngineConfig::quick();
    c.crop.res_px = 40;
    c.surface_samples = 500;
    c.estimator.n_hyp = 60;
    c
}

fn sweep(sigma_q: Vec<f64>, wrong_fraction: Vec<f64>) -> posemble::calibration::stages::StageSweepReport {
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let ds = BopDataset::open(dataset(), "test").expect("ds");
    let cfg = StageSweepConfig {
        sigma_q,
        wrong_fraction,
        members: 4,
        max_detections: 3,
        pixels_per_crop: 12,
        seed: 5,
        ..Default::default()
    };
    stage_sweep(ctx(), &models, &ds, &small_engine(), &cfg, &mut |l| eprintln!("{l}")).expect("sweep")
}

#[test]
fn stage_sweep_scores_every_stage_and_is_deterministic() {
    let r = sweep(vec![0.2, 1.5], vec![0.0]);
    assert_eq!(r.settings.len(), 2);
    assert_eq!((r.source.as_str(), r.members, r.ddof), ("SIMULATED", 4, 0));
    for s in &r.settings {
        assert!(s.detections >= 2, "{} crops", s.detections);
        assert!(s.absent.is_empty(), "{:?}", s.absent);
        let c = s.correspondences.as_ref().expect("correspondences");
        assert_eq!(c.member.values, 4 * c.ensemble.values, "one PIT per member and pixel");
        assert!(c.ensemble.values <= 12 * s.detections && c.surface_samples == 500);
        assert!(c.mean_label_distance_mm > 0.0 && c.mean_label_distance_mm < 20.0, "{}", c.mean_label_distance_mm);
        for p in [&s.hypotheses, &s.refined, &s.ensemble_mean] {
            let p = p.as_ref().expect("pose stage");
            assert_eq!(p.detections + p.skipped, s.detections);
            assert!(p.rotation_matrix.values <= 9 * p.detections && p.translation.values <= 3 * p.detections);
            assert!(p.rotation_matrix.spread_ratio.is_some(), "N = 4 > 3");
            assert!((-1.0..=1.0).contains(&p.so3_rotation.ucs));
        }
        let q = s.queries.as_ref().expect("queries");
        assert!(q.values > 0 && q.ucs_finite_n.is_some());
    }
    // More query noise: the true surface sample gets less probability.
    let (a, b) = (&r.settings[0], &r.settings[1]);
    let pa = a.correspondences.as_ref().unwrap().ensemble.mean_p_true;
    let pb = b.correspondences.as_ref().unwrap().ensemble.mean_p_true;
    assert!(pa > pb, "mean p_true {pa} at σ_q 0.2 vs {pb} at 1.5");
    // The same seed gives the same setting, run alone.
    let again = sweep(vec![0.2], vec![0.0]);
    assert_eq!(again.settings[0], r.settings[0]);
    let md = stage_tables_markdown(&r);
    assert!(md.contains("| σ_q = 0.2, wrong = 0 |") && md.contains("| σ_q = 1.5, wrong = 0 |"), "{md}");

    // Bad settings name the field.
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let ds = BopDataset::open(dataset(), "test").expect("ds");
    for (cfg, field) in [
        (StageSweepConfig { members: 1, ..Default::default() }, "members"),
        (StageSweepConfig { sigma_q: vec![-1.0], ..Default::default() }, "sigma_q"),
        (StageSweepConfig { wrong_fraction: vec![1.5], ..Default::default() }, "wrong_fraction"),
        (StageSweepConfig { sigma_q: vec![], ..Default::default() }, "sigma_q"),
    ] {
        let e = stage_sweep(ctx(), &models, &ds, &small_engine(), &cfg, &mut |_| {}).unwrap_err().to_string();
        assert!(e.contains(field), "{field}: {e}");
    }
    // Networks only: the simulated source is the sweep's own.
    let mut r = r;
    let sim = MemberSource::Simulated(SimulatedEnsemble::default());
    let cfg = StageSweepConfig::default();
    let e = r.add_networks(ctx(), &models, &ds, &small_engine(), &cfg, sim).unwrap_err().to_string();
    assert!(e.contains("source"), "{e}");
}

#[test]
fn calibration_stages_cli_writes_json_markdown_and_plots() {
    let out = common::tmp_dir("stages_cli");
    let run = Command::new(env!("CARGO_BIN_EXE_posemble"))
        .args(["calibration-stages", "--dataset"])
        .arg(dataset())
        .arg("--out")
        .arg(&out)
        .args(["--sigma-q", "0.5", "--wrong", "0.1", "--members", "3", "--max-detections", "2"])
        .args(["--pixels-per-crop", "8", "--res", "40", "--hypotheses", "40"])
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(0), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(v["settings"], 1);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stages.json")).unwrap()).unwrap();
    assert_eq!(json["settings"][0]["sigma_q"], 0.5);
    assert!(json["settings"][0]["correspondences"]["ensemble"]["ucs"].is_number());
    assert!(std::fs::read_to_string(out.join("stages.md")).unwrap().contains("| σ_q = 0.5, wrong = 0.1 |"));
    for png in ["stages_ucs_rotation.png", "stages_ucs_translation.png"] {
        let img = image::open(out.join(png)).unwrap();
        assert_eq!((img.width(), img.height()), (900, 800), "{png}");
    }
    let bad = Command::new(env!("CARGO_BIN_EXE_posemble"))
        .args(["calibration-stages", "--dataset"])
        .arg(dataset())
        .arg("--out")
        .arg(&out)
        .args(["--wrong", "2"])
        .output()
        .unwrap();
    assert_ne!(bad.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("wrong_fraction"));
}

/// `--weights` scores trained members on the same crops as one more setting (two shipped members, CPU backend).
#[test]
fn calibration_stages_cli_scores_trained_members_too() {
    let out = common::tmp_dir("stages_cli_networks");
    let run = Command::new(env!("CARGO_BIN_EXE_posemble"))
        .args(["calibration-stages", "--dataset"])
        .arg(dataset())
        .arg("--out")
        .arg(&out)
        .args(["--sigma-q", "0.5", "--wrong", "0", "--members", "3", "--max-detections", "2"])
        .args(["--pixels-per-crop", "8", "--res", "64", "--hypotheses", "40", "--nets-backend", "cpu"])
        .arg("--weights")
        .arg(common::asset("members/member_s0.safetensors"))
        .arg("--weights")
        .arg(common::asset("members/member_s1.safetensors"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(0), "{}", String::from_utf8_lossy(&run.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stages.json")).unwrap()).unwrap();
    assert_eq!(json["source"], "SIMULATED + networks");
    let n = &json["settings"][1];
    assert!(n["label"].as_str().unwrap().starts_with("networks (2 members"), "{}", n["label"]);
    assert!(n["sigma_q"].is_null() && n["wrong_fraction"].is_null());
    assert_eq!(n["detections"], json["settings"][0]["detections"], "the same crops");
    assert!(n["correspondences"]["member"]["ucs"].is_number(), "{n}");
    assert!(n["queries"]["ucs"].is_number(), "{n}");
    assert!(std::fs::read_to_string(out.join("stages.md")).unwrap().contains("| networks (2 members"));
}
