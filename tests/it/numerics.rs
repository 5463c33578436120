//! Calibration and ensemble numerics on extreme but finite inputs (issue 12, item 16): every metric is a finite
//! number equal to an independent value, or a clear error when the exact value is beyond f64; never a JSON null.
//! Also the argument bounds of `calibrate` and `ucs-sim` (item 7).
//!
//! Reference values: "mpmath" ones are printed by tests/data/numerics_reference.py (mpmath 1.3, 60 digits,
//! uncertainty-toolbox's definitions, with the f64 levels of numpy.linspace taken exactly; `python3
//! tests/data/numerics_reference.py`); "hand" ones are derived in the comment beside them. The mpmath digits are
//! quoted as printed, beyond f64's precision on purpose.
#![allow(clippy::excessive_precision)]

use crate::common;
use posemble::calibration::metrics::*;
use posemble::calibration::{ucs, MetricsConfig, ProportionType};
use posemble::ensemble::{ensemble_stats, mean_std, MemberPose, StatsConfig};
use posemble::geometry::symmetry::Symmetries;
use posemble::report::finite::check_finite;
use posemble::Pose;
use std::process::Command;

fn posemble_cli(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Relative closeness: the f64 paths round (ppf via erfc_inv, sums of 99 levels), so 1e-12 relative.
fn close(got: f64, want: f64, what: &str) {
    assert!(got.is_finite(), "{what}: {got} is not finite");
    let tol = 1e-12 * want.abs().max(1e-300);
    assert!((got - want).abs() <= tol, "{what}: {got:e} vs expected {want:e}");
}

fn err_text<T: std::fmt::Debug>(r: posemble::Result<T>) -> String {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => e.to_string(),
    }
}

/// The issue's three rows (y_pred, y_std, y_true).
const ROW_TINY_STD: [f64; 3] = [1.0, 1e-300, 2.0];
const ROW_HUGE_RESIDUAL: [f64; 3] = [1e308, 1.0, -1e308];
const ROW_HUGE_STD: [f64; 3] = [1.0, 1e308, 2.0];

fn cols(r: [f64; 3]) -> ([f64; 1], [f64; 1], [f64; 1]) {
    ([r[0]], [r[1]], [r[2]])
}

// Shared by the three rows (hand): the interval-type observed proportions are 0 or 1 only, so the miscalibration
// area is the area between a unit step and the diagonal: ∫₀^{98/99} p dp + 49/99² = (98/99)²/2 + 49/9801
// = 4851/9801 for a step at the last level (rows 1, 2), and the mirror image for a step at the first (row 3).
const MISCAL_STEP: f64 = 4851.0 / 9801.0;

#[test]
fn tiny_std_row_gives_toolbox_values_and_an_nll_error() {
    let (p, s, y) = cols(ROW_TINY_STD);
    close(sharpness(&s).unwrap(), 1e-300, "sharpness"); // mpmath 1.0000000000000000251e-300
    close(crps_gaussian(&p, &s, &y).unwrap(), 1.0, "crps"); // mpmath 1.0 (|y − μ| − σ/√π)
    close(check_score(&p, &s, &y).unwrap(), 0.500_000_000_000_000_017_54, "check"); // mpmath
    close(interval_score(&p, &s, &y).unwrap(), 10.459_348_520_484_080_65, "interval"); // mpmath
    use ProportionType::Interval;
    close(rms_calibration_error(&p, &s, &y, 100, Interval).unwrap(), 0.570_102_477_644_883_657_18, "rmsce");
    close(mean_absolute_calibration_error(&p, &s, &y, 100, Interval).unwrap(), 0.490_000_000_000_000_040_33, "mace");
    close(miscalibration_area(&p, &s, &y, 100, Interval).unwrap(), MISCAL_STEP, "miscal area");
    // hand: F = Φ(1e300) = 1, so p̂ = 0 below p = 1: A = 0.1·(0.1 + … + 0.9) = 0.45, UCS = 1 − 0.45/0.25.
    close(ucs(&p, &s, &y, 0.1).unwrap().ucs, -0.8, "ucs");
    // hand: Σ_{j=0}^{98} (j/99)² = (98·99·197/6)/99².
    close(kuleshov_calibration_error(&p, &s, &y, 100).unwrap(), 318_549.0 / 9801.0, "kuleshov");
    // mpmath: 4.9999999999999997494e599, beyond f64.
    let e = err_text(nll_gaussian(&p, &s, &y));
    assert!(e.contains("nll") && e.contains("beyond the f64 range") && e.contains("y_std = 1e-300"), "{e}");
}

#[test]
fn huge_residual_row_gives_the_check_score_and_errors_for_nll_crps_interval() {
    let (p, s, y) = cols(ROW_HUGE_RESIDUAL);
    close(sharpness(&s).unwrap(), 1.0, "sharpness");
    close(check_score(&p, &s, &y).unwrap(), 9.999_999_999_999_999_759e307, "check"); // mpmath
    use ProportionType::Interval;
    close(rms_calibration_error(&p, &s, &y, 100, Interval).unwrap(), 0.570_102_477_644_883_657_18, "rmsce");
    close(mean_absolute_calibration_error(&p, &s, &y, 100, Interval).unwrap(), 0.490_000_000_000_000_040_33, "mace");
    close(miscalibration_area(&p, &s, &y, 100, Interval).unwrap(), MISCAL_STEP, "miscal area");
    // hand: F = Φ(−2e308) = 0, p̂ ≡ 1: A = 0.1·(0.5 + 0.9 + … + 0.1) = 0.5, UCS = −1.
    close(ucs(&p, &s, &y, 0.1).unwrap().ucs, -1.0, "ucs");
    // hand: Σ_{j=0}^{99} (1 − j/99)² = (99·100·199/6)/99².
    close(kuleshov_calibration_error(&p, &s, &y, 100).unwrap(), 328_350.0 / 9801.0, "kuleshov");
    // mpmath: nll 2.0e616, crps 2.000000000000000022e308, interval 2.091869704096816153e309: beyond f64.
    for (name, r) in [
        ("nll", nll_gaussian(&p, &s, &y)),
        ("crps", crps_gaussian(&p, &s, &y)),
        ("interval", interval_score(&p, &s, &y)),
    ] {
        let e = err_text(r);
        assert!(e.contains(name) && e.contains("beyond the f64 range") && e.contains("row 0"), "{e}");
    }
}

#[test]
fn huge_std_row_gives_every_metric() {
    let (p, s, y) = cols(ROW_HUGE_STD);
    let cfg = MetricsConfig::default();
    let m = all_metrics(&p, &s, &y, &cfg).unwrap();
    close(m.sharpness, 1e308, "sharpness"); // mpmath 1.000000000000000011e308
    close(m.nll, 710.115_147_175_370_743_43, "nll"); // mpmath
    close(m.crps, 2.336_949_772_551_090_715e307, "crps"); // mpmath
    close(m.check, 1.179_559_939_066_826_568e307, "check"); // mpmath
    close(m.interval, 1.580_030_664_268_167_195e308, "interval"); // mpmath
    close(m.rms_cal, 0.570_102_477_644_883_586_43, "rmsce"); // mpmath
    close(m.ma_cal, 0.489_999_999_999_999_959_67, "mace"); // mpmath
    close(m.miscal_area, MISCAL_STEP, "miscal area");
    // hand: F = Φ(1e-308) = ½ (to f64): p̂ jumps at p = 0.5; |p̂ − p| = 0, .1, …, .5, .4, …, 0: A = 0.25, UCS = 0.
    assert!(m.ucs.abs() < 1e-12 && (m.ucs_area - 0.25).abs() < 1e-12, "{m:?}");
    // hand: Σ_{j<50} (j/99)² + Σ_{j≥50} (1 − j/99)² = 2·(49·50·99/6)/99².
    close(m.kuleshov_cal, 80_850.0 / 9801.0, "kuleshov");
}

#[test]
fn sharpness_and_std_do_not_underflow() {
    // hand: √mean(σ²) of equal σ is σ; σ² = 1e-400 underflows to 0 in the plain formula.
    close(sharpness(&[1e-200, 1e-200]).unwrap(), 1e-200, "sharpness");
    // hand: {1e-300, 3e-300} has mean 2e-300 and population std 1e-300 ((x − x̄)² = 1e-600 underflows).
    let (mu, sd) = mean_std(&[1e-300, 3e-300], 0);
    close(mu, 2e-300, "mean");
    close(sd, 1e-300, "std");
}

fn member(t: [f64; 3]) -> MemberPose {
    MemberPose { pose: Pose::from_bop(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &t).unwrap(), score: 1.0 }
}

#[test]
fn ensemble_std_of_plus_minus_1e308_is_1e308() {
    let ms = [member([1e308, 0.0, 500.0]), member([-1e308, 0.0, 500.0])];
    let s = ensemble_stats(&ms, &Symmetries::default(), &StatsConfig::default()).unwrap();
    // hand: mean 0, population std √((1e308² + 1e308²)/2) = 1e308 exactly.
    assert_eq!(s.mean.translation_mm[0], 0.0);
    assert_eq!(s.std.translation_mm[0], 1e308);
    // ddof 1 of ±1.7e308: √2·1.7e308 ≈ 2.4e308 is beyond f64: an error naming the component.
    let ms = [member([1.7e308, 0.0, 500.0]), member([-1.7e308, 0.0, 500.0])];
    let e = err_text(ensemble_stats(&ms, &Symmetries::default(), &StatsConfig { ddof: 1, ..Default::default() }));
    assert!(e.contains("translation t_x") && e.contains("beyond the f64"), "{e}");
}

#[test]
fn check_finite_names_the_path_of_a_nan() {
    #[derive(serde::Serialize)]
    struct Inner {
        std: [f64; 2],
    }
    #[derive(serde::Serialize)]
    struct Outer {
        detections: Vec<Inner>,
        plot: Option<String>,
    }
    let ok = Outer { detections: vec![Inner { std: [1.0, 2.0] }], plot: None };
    check_finite("report", &ok).unwrap();
    let bad = Outer { detections: vec![Inner { std: [1.0, 2.0] }, Inner { std: [3.0, f64::NAN] }], plot: None };
    let e = err_text(check_finite("report", &bad));
    assert!(e.contains("report.detections[1].std[1]") && e.contains("NaN"), "{e}");
}

fn write_csv(dir: &std::path::Path, name: &str, rows: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, format!("y_pred,y_std,y_true\n{rows}")).unwrap();
    p.to_str().unwrap().to_string()
}

/// Every number in a JSON tree is a number: no null where a metric goes.
fn assert_no_null_metrics(v: &serde_json::Value) {
    for k in ["ucs", "ucs_area", "rms_cal", "ma_cal", "miscal_area", "sharpness", "nll", "crps", "check", "interval"] {
        assert!(v[k].as_f64().is_some_and(f64::is_finite), "{k} = {}", v[k]);
    }
}

#[test]
fn calibrate_cli_never_prints_null_for_extreme_rows() {
    let dir = common::tmp_dir("numerics_calibrate_cli");
    // The issue's rows, each on line 2 of its own file.
    let tiny = write_csv(&dir, "tiny.csv", "1,1e-300,2.0\n");
    let (code, out, err) = posemble_cli(&["calibrate", "--input", &tiny]);
    assert_eq!(code, 1, "{out}");
    assert!(
        err.contains("tiny.csv") && err.contains("nll") && err.contains("line 2") && err.contains("y_std"),
        "{err}"
    );
    let huge = write_csv(&dir, "huge.csv", "1e308,1.0,-1e308\n");
    let (code, out, err) = posemble_cli(&["calibrate", "--input", &huge]);
    assert_eq!(code, 1, "{out}");
    assert!(err.contains("huge.csv") && err.contains("line 2") && err.contains("beyond the f64 range"), "{err}");
    let wide = write_csv(&dir, "wide.csv", "1.0,1e308,2.0\n");
    let (code, out, err) = posemble_cli(&["calibrate", "--input", &wide]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_no_null_metrics(&v);
    close(v["interval"].as_f64().unwrap(), 1.580_030_664_268_167_195e308, "interval");
    // A huge row among ordinary ones: the error names the row that makes the nll overflow.
    let mixed = write_csv(&dir, "mixed.csv", "0,1,0.5\n1e308,1.0,-1e308\n");
    let (code, out, err) = posemble_cli(&["calibrate", "--input", &mixed]);
    assert_eq!(code, 1, "{out}");
    assert!(err.contains("line 3"), "the culprit is line 3: {err}");
}

#[test]
fn calibrate_cli_rejects_non_finite_and_non_positive_values_by_line_and_column() {
    let dir = common::tmp_dir("numerics_calibrate_values");
    for (rows, col) in [("1,inf,2\n", "y_std"), ("NaN,1,2\n", "y_pred"), ("1,1,-inf\n", "y_true"), ("1,0,2\n", "y_std")]
    {
        let f = write_csv(&dir, "bad.csv", &format!("0,1,0\n{rows}"));
        let (code, _, err) = posemble_cli(&["calibrate", "--input", &f]);
        assert_eq!(code, 1, "{rows}");
        assert!(err.contains("bad.csv") && err.contains("line 3") && err.contains(col), "{rows}: {err}");
    }
}

#[test]
fn ensemble_stats_cli_writes_the_std_of_plus_minus_1e308() {
    let dir = common::tmp_dir("numerics_ensemble_stats");
    let info = common::asset("models/tless_like/models_info.json");
    let members = dir.join("m.json");
    std::fs::write(
        &members,
        r#"{"detections": [{"obj_id": 1, "members": [
            {"R": [1,0,0, 0,1,0, 0,0,1], "t": [1e308, 0, 500], "score": 0.9},
            {"R": [1,0,0, 0,1,0, 0,0,1], "t": [-1e308, 0, 500], "score": 0.5}]}]}"#,
    )
    .unwrap();
    let out = dir.join("s.json");
    let (code, stdout, err) = posemble_cli(&[
        "ensemble-stats",
        "--members",
        members.to_str().unwrap(),
        "--models-info",
        info.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["detections"][0]["std"]["translation_mm"][0].as_f64(), Some(1e308), "{stdout}");
    assert!(!std::fs::read_to_string(&out).unwrap().contains("null"));
}

#[test]
fn calibrate_and_ucs_sim_count_arguments_have_a_stated_maximum() {
    let dir = common::tmp_dir("numerics_bounds");
    let f = write_csv(&dir, "ok.csv", "0,1,0.5\n1,2,0\n");
    let (code, _, err) = posemble_cli(&["calibrate", "--input", &f, "--bins", "1000000000"]);
    assert_eq!(code, 1);
    assert!(err.contains("--bins") && err.contains(&MAX_BINS.to_string()), "{err}");
    let (code, _, err) = posemble_cli(&["ucs-sim", "--t", "100000000000"]);
    assert_eq!(code, 1);
    assert!(err.contains("--t") && err.contains("10000000"), "{err}");
    let (code, _, err) = posemble_cli(&["ucs-sim", "--t", "100", "--repeats", "1000000"]);
    assert_eq!(code, 1);
    assert!(err.contains("--repeats"), "{err}");
    let (code, _, err) = posemble_cli(&["calibrate", "--input", &f, "--ucs-step", "1e-7"]);
    assert_eq!(code, 1);
    assert!(err.contains("ucs_step") && err.contains("1000000"), "{err}");
}
