//! `report::run_reports`: the typed reports of a run (BOP19 AR per member and for the ensemble mean, calibration
//! per representation) on a 1-image synthetic set with a 3-member simulated ensemble, against evaluations run here
//! directly through `bop::eval` and the written files; the JSON keys summary.json promises; bad input.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use posemble::bop::eval::{evaluate, DomainFilter, EvalConfig};
use posemble::engine::runner::{run_dataset, DetectionSource, RunConfig, RunSummary};
use posemble::engine::{Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::ensemble::Representation;
use posemble::io::bop::{BopDataset, Domain};
use posemble::io::models::ModelSet;
use posemble::io::results_csv::read_results_csv;
use posemble::report::run::ArSummary;
use posemble::report::{run_reports, RunReports, RunReportsConfig};
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const MEMBERS: usize = 3;

/// The dataset and one finished run of it, made once for every test here.
fn run() -> &'static (PathBuf, RunSummary) {
    static R: OnceLock<(PathBuf, RunSummary)> = OnceLock::new();
    R.get_or_init(|| {
        let seed = common::seed("run_reports");
        let dataset = common::tless_dataset_320x240("run_reports_dataset", seed);
        let models = ModelSet::load(dataset.join("models")).expect("models");
        let mut c = EngineConfig::quick();
        c.crop.res_px = 48;
        c.surface_samples = 600;
        c.estimator.n_hyp = 100;
        c.estimator.refine_logz_samples = 256;
        c.estimator.seed = seed;
        c.seed = seed;
        let sim = SimulatedEnsemble { members: MEMBERS, sigma: 0.2, seed, ..Default::default() };
        let engine = Engine::new(ctx(), &models, MemberSource::Simulated(sim), c).expect("engine");
        let cfg = RunConfig {
            dataset: dataset.clone(),
            split: "test".into(),
            detections: DetectionSource::GtCrops,
            out: common::tmp_dir("run_reports_run"),
            max_images: None,
            use_depth: false,
            fingerprint: serde_json::json!({ "test": "run_reports" }),
        };
        let summary = run_dataset(&engine, &cfg, |_, _, _| {}).expect("run");
        (dataset, summary)
    })
}

fn config(dataset: &Path, out: PathBuf, compute_vsd: bool) -> RunReportsConfig {
    RunReportsConfig { dataset: dataset.to_path_buf(), test_split: "test".into(), models: None, out, compute_vsd }
}

/// `csv` evaluated here, straight through `bop::eval` (not through the reports).
fn reference(dataset: &Path, csv: &Path, domain: DomainFilter, compute_vsd: bool) -> ArSummary {
    let cfg = EvalConfig { domain, compute_vsd, ..Default::default() };
    let rows = read_results_csv(csv).expect("csv");
    evaluate(Some((ctx(), renderer())), dataset, &rows, &cfg, |_, _| {}).expect("evaluate").ar.into()
}

fn keys(v: &Value) -> BTreeSet<String> {
    v.as_object().expect("an object").keys().cloned().collect()
}

fn set(ks: &[&str]) -> BTreeSet<String> {
    ks.iter().map(|k| k.to_string()).collect()
}

#[test]
fn run_reports_match_direct_evaluations_and_the_written_files() {
    let (dataset, summary) = run();
    assert_eq!(summary.member_csvs.len(), MEMBERS);
    let out = common::tmp_dir("run_reports_vsd");
    let mut labels = Vec::new();
    let r = run_reports(ctx(), renderer(), &config(dataset, out.clone(), true), summary, |l, _, _| {
        if labels.last() != Some(&l.to_string()) {
            labels.push(l.to_string());
        }
    })
    .expect("reports");

    // BOP: each member and the ensemble mean as bop::eval gives them, per domain too.
    assert_eq!(r.bop.members.len(), MEMBERS);
    for (m, csv) in r.bop.members.iter().zip(&summary.member_csvs) {
        assert_eq!(*m, reference(dataset, csv, DomainFilter::All, true), "{}", csv.display());
    }
    assert_eq!(r.bop.ensemble_mean, reference(dataset, &summary.ensemble_csv, DomainFilter::All, true));
    let by = &r.bop.ensemble_mean_by_domain;
    assert_eq!(by.in_domain, reference(dataset, &summary.ensemble_csv, DomainFilter::InDomain, true));
    assert_eq!(by.out_of_domain, reference(dataset, &summary.ensemble_csv, DomainFilter::OutOfDomain, true));
    for a in r.bop.members.iter().chain([&r.bop.ensemble_mean, &by.in_domain, &by.out_of_domain]) {
        let (ar, vsd) = (a.ar.expect("AR with VSD"), a.ar_vsd.expect("AR_VSD with VSD"));
        for x in [ar, vsd, a.ar_mssd, a.ar_mspd] {
            assert!((0.0..=1.0).contains(&x), "{a:?}");
        }
        assert!((ar - (vsd + a.ar_mssd + a.ar_mspd) / 3.0).abs() < 1e-12, "{a:?}");
    }
    // The members' spread: mean and population std, computed here over the members' values.
    let spread = |xs: Vec<f64>| {
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        (mean, xs.iter().map(|x| x * x).sum::<f64>() / n - mean * mean)
    };
    let s = &r.bop.members_mean_std;
    for (name, got, xs) in [
        ("AR", s.ar, r.bop.members.iter().map(|m| m.ar.unwrap_or(f64::NAN)).collect::<Vec<_>>()),
        ("AR_VSD", s.ar_vsd, r.bop.members.iter().map(|m| m.ar_vsd.unwrap_or(f64::NAN)).collect()),
        ("AR_MSSD", s.ar_mssd, r.bop.members.iter().map(|m| m.ar_mssd).collect()),
        ("AR_MSPD", s.ar_mspd, r.bop.members.iter().map(|m| m.ar_mspd).collect()),
    ] {
        let got = got.unwrap_or_else(|| panic!("{name}: no spread"));
        let (mean, var) = spread(xs);
        assert!(
            (got.mean - mean).abs() < 1e-12 && (got.std * got.std - var).abs() < 1e-12,
            "{name}: {got:?} vs {mean}, {var}"
        );
    }
    // One label per evaluation, in order (an evaluation without estimates, as an empty domain, reports none).
    let expected = [
        "bop member 00",
        "bop member 01",
        "bop member 02",
        "bop ensemble",
        "bop ensemble in-domain",
        "bop ensemble out-of-domain",
    ];
    assert_eq!(labels[..4], expected[..4], "{labels:?}");
    let at: Vec<usize> = labels.iter().map(|l| expected.iter().position(|e| e == l).expect("a known label")).collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "{labels:?}");

    // The BOP files, in order, each holding the average recalls reported.
    let names: Vec<String> = r.bop_files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
    assert_eq!(
        names,
        [
            "member_00.json",
            "member_01.json",
            "member_02.json",
            "ensemble_mean.json",
            "ensemble_mean_in_domain.json",
            "ensemble_mean_out_of_domain.json"
        ]
    );
    let expected = r.bop.members.iter().chain([&r.bop.ensemble_mean, &by.in_domain, &by.out_of_domain]);
    for (p, a) in r.bop_files.iter().zip(expected) {
        assert_eq!(p.parent(), Some(out.join("bop").as_path()));
        let text = std::fs::read_to_string(p).expect("bop file");
        let v: Value = serde_json::from_str(&posemble::bop::json::python_literals_to_null(&text)).expect("json");
        assert_eq!(v["AR_MSSD"].as_f64(), Some(a.ar_mssd), "{}", p.display());
        assert_eq!(v["AR_MSPD"].as_f64(), Some(a.ar_mspd), "{}", p.display());
        assert_eq!(v["AR"].as_f64(), a.ar, "{}", p.display());
    }

    check_calibration(dataset, &r, &out);
    check_json_keys(&r, true);
}

/// Calibration: the paper's three domains, instance counts consistent with the GT's split, UCS per representation
/// as in uncertainty.json, and the plots.
fn check_calibration(dataset: &Path, r: &RunReports, out: &Path) {
    let names: Vec<&str> = r.calibration.iter().map(|d| d.domain.as_str()).collect();
    assert_eq!(names, ["in_domain", "out_of_domain", "all"]);
    let ds = BopDataset::open(dataset, "test").expect("ds");
    let scene = ds.scene(1).expect("scene");
    let (gt, info) = scene.gt_and_info().expect("gt");
    let n_in = info[&1].iter().filter(|i| Domain::of(i) == Domain::In).count();
    let n_gt = gt[&1].len();
    let (c_in, c_out, c_all) = (&r.calibration[0], &r.calibration[1], &r.calibration[2]);
    assert!(c_all.instances > 0 && c_all.instances + r.unmatched_gt_instances <= n_gt, "{c_all:?} of {n_gt}");
    assert_eq!(c_in.instances + c_out.instances, c_all.instances);
    assert!(c_in.instances <= n_in && c_out.instances <= n_gt - n_in);
    let reps: BTreeSet<String> = Representation::ALL.iter().map(|r| r.name().to_string()).collect();
    for (d, full) in r.calibration.iter().zip(&r.domains) {
        assert_eq!(d.instances, full.instances);
        let got: BTreeSet<String> = d.ucs_pooled.keys().cloned().collect();
        assert_eq!(got, if d.instances > 0 { reps.clone() } else { BTreeSet::new() }, "{}", d.domain);
        for u in d.ucs_pooled.values() {
            assert!(u.is_finite() && *u <= 1.0, "{d:?}");
        }
    }
    // uncertainty.json holds the same reports.
    assert_eq!(r.calibration_files.json, out.join("calibration/uncertainty.json"));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&r.calibration_files.json).expect("json")).expect("j");
    assert_eq!(v["unmatched_gt_instances"].as_u64(), Some(r.unmatched_gt_instances as u64));
    for (d, jd) in r.calibration.iter().zip(v["domains"].as_array().expect("domains")) {
        assert_eq!(jd["domain"], d.domain.as_str());
        for jr in jd["representations"].as_array().expect("reps") {
            let name = jr["representation"].as_str().expect("name");
            assert_eq!(jr["pooled"]["metrics"]["ucs"].as_f64(), d.ucs_pooled.get(name).copied(), "{name}");
        }
    }
    // One diagram per representation and one of them together, for each domain with instances.
    let n_plots: usize =
        r.domains.iter().filter(|d| !d.representations.is_empty()).map(|d| d.representations.len() + 1).sum();
    assert_eq!(r.calibration_files.plots.len(), n_plots);
    for p in &r.calibration_files.plots {
        let (w, h) = image::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).to_rgb8().dimensions();
        assert!(w > 0 && h > 0);
    }
}

/// The keys summary.json promises: `bop`, `bop_files`, `calibration`, `calibration_files` and inside them.
fn check_json_keys(r: &RunReports, vsd: bool) {
    let v = serde_json::to_value(r).expect("json");
    assert_eq!(keys(&v), set(&["bop", "bop_files", "calibration", "calibration_files"]));
    assert_eq!(keys(&v["bop"]), set(&["ensemble_mean", "ensemble_mean_by_domain", "members", "members_mean_std"]));
    let ars = set(&["AR", "AR_VSD", "AR_MSSD", "AR_MSPD"]);
    assert_eq!(keys(&v["bop"]["ensemble_mean"]), ars);
    assert_eq!(keys(&v["bop"]["ensemble_mean_by_domain"]), set(&["in-domain", "out-of-domain"]));
    for d in ["in-domain", "out-of-domain"] {
        assert_eq!(keys(&v["bop"]["ensemble_mean_by_domain"][d]), ars);
    }
    let members = v["bop"]["members"].as_array().expect("members");
    assert_eq!(members.len(), MEMBERS);
    assert!(members.iter().all(|m| keys(m) == ars));
    let spread = &v["bop"]["members_mean_std"];
    assert_eq!(keys(spread), if vsd { ars.clone() } else { set(&["AR_MSSD", "AR_MSPD"]) });
    assert!(spread.as_object().unwrap().values().all(|s| keys(s) == set(&["mean", "std"])));
    assert_eq!(v["bop"]["ensemble_mean"]["AR"].is_null(), !vsd);
    assert_eq!(v["bop"]["ensemble_mean"]["AR_VSD"].is_null(), !vsd);
    assert!(v["bop"]["ensemble_mean"]["AR_MSSD"].is_f64());
    assert_eq!(v["bop_files"].as_array().expect("files").len(), MEMBERS + 3);
    for d in v["calibration"].as_array().expect("calibration") {
        assert_eq!(keys(d), set(&["domain", "instances", "ucs_pooled"]));
    }
    assert_eq!(keys(&v["calibration_files"]), set(&["json", "plots"]));
}

#[test]
fn without_vsd_ar_is_null_and_the_files_are_the_same_twice() {
    let (dataset, summary) = run();
    let (a, b) = (common::tmp_dir("run_reports_novsd_a"), common::tmp_dir("run_reports_novsd_b"));
    let ra = run_reports(ctx(), renderer(), &config(dataset, a.clone(), false), summary, |_, _, _| {}).expect("a");
    let rb = run_reports(ctx(), renderer(), &config(dataset, b.clone(), false), summary, |_, _, _| {}).expect("b");
    assert!(ra.bop.members.iter().chain([&ra.bop.ensemble_mean]).all(|m| m.ar.is_none() && m.ar_vsd.is_none()));
    assert!(ra.bop.members_mean_std.ar.is_none() && ra.bop.members_mean_std.ar_vsd.is_none());
    // MSSD and MSPD do not depend on VSD.
    assert_eq!(ra.bop.ensemble_mean, reference(dataset, &summary.ensemble_csv, DomainFilter::All, false));
    check_json_keys(&ra, false);
    // Same inputs, byte-identical reports (paths aside).
    assert_eq!(ra.bop, rb.bop);
    assert_eq!(ra.calibration, rb.calibration);
    for rel in ["calibration/uncertainty.json", "bop/ensemble_mean.json", "bop/member_01.json"] {
        assert_eq!(std::fs::read(a.join(rel)).expect("a"), std::fs::read(b.join(rel)).expect("b"), "{rel}");
    }
}

#[test]
fn bad_input_is_an_error_naming_the_file_before_anything_is_written() {
    let (dataset, summary) = run();
    let dir = common::tmp_dir("run_reports_bad");
    let reports = |cfg: &RunReportsConfig, s: &RunSummary| {
        run_reports(ctx(), renderer(), cfg, s, |_, _, _| {}).expect_err("bad input").to_string()
    };
    // A models folder without models_info.json.
    let models = dir.join("models_without_info");
    std::fs::create_dir_all(&models).expect("dir");
    let out = dir.join("no_info");
    let cfg = RunReportsConfig { models: Some(models.clone()), ..config(dataset, out.clone(), false) };
    let e = reports(&cfg, summary);
    assert!(e.contains(&models.join("models_info.json").display().to_string()), "{e}");
    assert!(!out.exists(), "nothing written before the inputs are read");
    // No dataset.
    let missing = dir.join("no_such_dataset");
    let e = reports(&config(&missing, dir.join("no_dataset"), false), summary);
    assert!(e.contains(&missing.display().to_string()), "{e}");
    // A member CSV that is not there.
    let mut s = summary.clone();
    s.member_csvs[1] = dir.join("member_gone.csv");
    let e = reports(&config(dataset, dir.join("no_csv"), false), &s);
    assert!(e.contains("member_gone.csv"), "{e}");
    assert!(!dir.join("no_csv").exists());
}
