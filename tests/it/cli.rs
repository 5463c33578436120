//! The binary end to end: each subcommand's JSON and files, and clear errors (exit 1, file and field named).

use crate::common;
use std::process::Command;

fn posemble(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

#[test]
fn info_reports_adapter_and_limits() {
    let (code, out, err) = posemble(&["info"]);
    assert_eq!(code, 0, "{err}");
    let v = json(&out);
    assert!(v["name"].as_str().is_some_and(|s| !s.is_empty()));
    assert!(v["limits"]["max_storage_buffer_binding_size"].as_u64().is_some());
}

#[test]
fn no_vulkan_driver_names_the_package_to_install() {
    let out = Command::new(env!("CARGO_BIN_EXE_posemble"))
        .arg("info")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("mesa-vulkan-drivers"), "{err}");
}

#[test]
fn model_info_gives_bops_diameter() {
    let model = common::asset("models/ycbv/obj_000001.ply");
    let (code, out, err) = posemble(&["model-info", "--model", model.to_str().expect("path")]);
    assert_eq!(code, 0, "{err}");
    let v = json(&out);
    assert_eq!(v["vertices"], 9951);
    assert_eq!(v["faces"], 15728);
    assert!((v["diameter_mm"].as_f64().expect("d") - 172.063).abs() < 5e-4);
    // Any enclosing sphere holds the two farthest vertices (r ≥ d/2); Jung's theorem bounds the minimal one by d·√(3/8).
    let r = v["bounding_sphere"]["radius_mm"].as_f64().expect("r");
    assert!(r >= 172.063 / 2.0 - 1e-3 && r <= 172.063 * (3.0f64 / 8.0).sqrt(), "{r}");
}

#[test]
fn render_writes_npy_and_png() {
    let dir = common::tmp_dir("cli_render");
    std::fs::write(
        dir.join("cam.json"),
        r#"{"cam_K": [500, 0, 79.5, 0, 500, 59.5, 0, 0, 1], "width": 160, "height": 120}"#,
    )
    .expect("write");
    std::fs::write(dir.join("pose.json"), r#"{"cam_R_m2c": [1,0,0, 0,1,0, 0,0,1], "cam_t_m2c": [0, 0, 600]}"#)
        .expect("write");
    let model = common::asset("models/tless_like/obj_000001.ply");
    let out_dir = dir.join("out");
    let (cam_path, pose_path) = (dir.join("cam.json"), dir.join("pose.json"));
    let args = [
        "render",
        "--model",
        model.to_str().expect("path"),
        "--camera",
        cam_path.to_str().expect("path"),
        "--pose",
        pose_path.to_str().expect("path"),
        "--out",
        out_dir.to_str().expect("path"),
    ];
    let (code, out, err) = posemble(&args);
    assert_eq!(code, 0, "{err}");
    let v = json(&out);
    let (shape, depth) = posemble::io::npy::read_npy_f32(out_dir.join("depth.npy")).expect("depth.npy");
    assert_eq!(shape, vec![120, 160]);
    let (shape, _) = posemble::io::npy::read_npy_f32(out_dir.join("xyz.npy")).expect("xyz.npy");
    assert_eq!(shape, vec![120, 160, 3]);
    // The 60×40×25 box shows its z = −12.5 face at depth 587.5 mm: half-widths 30·500/587.5 = 25.53 px and
    // 20·500/587.5 = 17.02 px around (79.5, 59.5) hold pixel centres u = 54..=105 (52) and v = 43..=76 (34).
    let fg = depth.iter().filter(|&&d| d > 0.0).count();
    assert_eq!(v["foreground_px"].as_u64(), Some(fg as u64));
    assert!(depth.iter().filter(|&&d| d > 0.0).all(|&d| (d - 587.5).abs() < 1e-3), "front face only");
    assert_eq!(fg, 52 * 34);
    assert!(out_dir.join("mask.png").exists() && out_dir.join("rgb.png").exists());

    // Bad camera and pose files: exit 1, the file and the field named.
    std::fs::write(
        dir.join("bad_cam.json"),
        r#"{"cam_K": [500, 0, 79.5, 0, 500, 59.5, 0, 0], "width": 160, "height": 120}"#,
    )
    .expect("write");
    let mut bad = args;
    let bad_cam = dir.join("bad_cam.json");
    bad[4] = bad_cam.to_str().expect("path");
    let (code, _, err) = posemble(&bad);
    assert_eq!(code, 1);
    assert!(err.contains("bad_cam.json") && err.contains("cam_K") && err.contains("9 numbers"), "{err}");
    std::fs::write(dir.join("bad_pose.json"), r#"{"cam_R_m2c": [1,0.3,0, 0,1,0, 0,0,1], "cam_t_m2c": [0, 0, 600]}"#)
        .expect("write");
    let mut bad = args;
    let bad_pose = dir.join("bad_pose.json");
    bad[6] = bad_pose.to_str().expect("path");
    let (code, _, err) = posemble(&bad);
    assert_eq!(code, 1);
    assert!(err.contains("bad_pose.json") && err.contains("orthonormal"), "{err}");
    std::fs::write(dir.join("behind.json"), r#"{"cam_R_m2c": [1,0,0, 0,1,0, 0,0,1], "cam_t_m2c": [0, 0, -600]}"#)
        .expect("write");
    let mut bad = args;
    let behind = dir.join("behind.json");
    bad[6] = behind.to_str().expect("path");
    let (code, _, err) = posemble(&bad);
    assert_eq!(code, 1);
    assert!(err.contains("behind the camera"), "{err}");
    std::fs::write(
        dir.join("broken.ply"),
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n",
    )
    .expect("write");
    let mut bad = args;
    let broken = dir.join("broken.ply");
    bad[2] = broken.to_str().expect("path");
    let (code, _, err) = posemble(&bad);
    assert_eq!(code, 1);
    assert!(err.contains("broken.ply"), "{err}");
}

#[test]
fn synth_then_demo_style_read_back() {
    let dir = common::tmp_dir("cli_synth");
    let models = common::asset("models/tless_like");
    let out = dir.join("ds");
    let args = ["synth", "--models", models.to_str().expect("p"), "--out", out.to_str().expect("p")];
    let extra = ["--scenes", "1", "--images", "1", "--seed", "3", "--width", "128", "--height", "96"];
    let all: Vec<&str> = args.iter().chain(extra.iter()).copied().collect();
    let (code, stdout, err) = posemble(&all);
    assert_eq!(code, 0, "{err}");
    let v = json(&stdout);
    assert_eq!(v["summary"]["images"], 1);
    let ds = posemble::io::bop::BopDataset::open(&out, "test").expect("reads back");
    let scene = ds.scene(1).expect("scene");
    let cam = scene.camera(1).expect("camera");
    // LM-O's K scaled from 640 × 480 to 128 × 96 with pixel centres kept: c' = (c + ½)·s − ½.
    assert!((cam.k.fx - 572.4114 * 0.2).abs() < 1e-9 && (cam.k.cx - (325.2611 + 0.5) * 0.2 + 0.5).abs() < 1e-9);
    let (code, _, err) = posemble(&["synth", "--models", "/nonexistent", "--out", out.to_str().expect("p")]);
    assert_eq!(code, 1);
    assert!(err.contains("/nonexistent"), "{err}");
}

#[test]
fn calibrate_prints_every_metric_and_draws_the_diagram() {
    let dir = common::tmp_dir("cli_calibrate");
    // uncertainty-toolbox's fixture (see tests/it/calibration.rs), columns in another order.
    let csv = dir.join("pred.csv");
    std::fs::write(&csv, "y_true,y_pred,y_std\n1.5,1,0.1\n3,2,0.5\n2,3,1\n").unwrap();
    let png = dir.join("rel.png");
    let (code, out, err) = posemble(&["calibrate", "--input", csv.to_str().unwrap(), "--plot", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let v = json(&out);
    for (k, want) in [
        ("rms_cal", 0.4165757476562379),
        ("ma_cal", 0.3733333333333335),
        ("miscal_area", 0.37710437710437716),
        ("sharpness", 0.648074069840786),
        ("nll", 4.920361108686675),
        ("crps", 0.59080610693),
        ("check", 0.29801437323836477),
        ("interval", 3.20755700861995),
    ] {
        assert!((v[k].as_f64().unwrap() - want).abs() < 1e-6, "{k}: {}", v[k]);
    }
    assert!(v["ucs"].as_f64().is_some() && v["kuleshov_cal"].as_f64().is_some());
    assert_eq!(v["reliability"]["expected"].as_array().unwrap().len(), 11);
    assert_eq!(image::open(&png).unwrap().to_rgb8().dimensions(), (900, 800));
    // Bad input names the file, line and field.
    std::fs::write(&csv, "y_pred,y_std,y_true\n1,0.1,1.5\n2,zero,3\n").unwrap();
    let (code, _, err) = posemble(&["calibrate", "--input", csv.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("pred.csv") && err.contains("line 3") && err.contains("y_std"), "{err}");
    std::fs::write(&csv, "y_pred,y_std,y_true\n1,0.1,1.5\n2,0,3\n").unwrap();
    let (code, _, err) = posemble(&["calibrate", "--input", csv.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(
        err.contains("pred.csv") && err.contains("line 3") && err.contains("y_std") && err.contains("> 0"),
        "{err}"
    );
    std::fs::write(&csv, "y_pred,sigma,y_true\n1,0.1,1.5\n").unwrap();
    let (code, _, err) = posemble(&["calibrate", "--input", csv.to_str().unwrap()]);
    assert!(code == 1 && err.contains("y_std"), "{err}");
}

#[test]
fn ensemble_stats_aligns_symmetric_members_and_rejects_unknown_objects() {
    let dir = common::tmp_dir("cli_ensemble_stats");
    let info = common::asset("models/tless_like/models_info.json");
    // Object 3 is continuously symmetric about z: a member rotated 90° about z aligns back onto the reference.
    let members = dir.join("m.json");
    std::fs::write(
        &members,
        r#"{"detections": [{"obj_id": 3, "members": [
            {"R": [1,0,0, 0,1,0, 0,0,1], "t": [0, 0, 500], "score": 0.9},
            {"R": [0,-1,0, 1,0,0, 0,0,1], "t": [2, 0, 510], "score": 0.5}]}]}"#,
    )
    .unwrap();
    let out = dir.join("s.json");
    let (code, stdout, err) = posemble(&[
        "ensemble-stats",
        "--members",
        members.to_str().unwrap(),
        "--models-info",
        info.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v = json(&stdout);
    let d = &v["detections"][0];
    assert_eq!(d["reference"], 0);
    assert!(d["aligned_members"][1]["angle_to_reference_deg"].as_f64().unwrap() < 1e-9);
    let std = &d["std"];
    assert!(std["rotvec_rad"].as_array().unwrap().iter().all(|x| x.as_f64().unwrap() < 1e-9));
    assert!((std["translation_mm"][0].as_f64().unwrap() - 1.0).abs() < 1e-12, "std of {{0, 2}} (ddof 0) is 1");
    assert!((std["translation_mm"][2].as_f64().unwrap() - 5.0).abs() < 1e-12);
    assert_eq!(json(&std::fs::read_to_string(&out).unwrap()), v);
    // Unknown obj_id: exit 1, file and field named.
    std::fs::write(
        &members,
        r#"{"detections": [{"obj_id": 99, "members": [{"R": [1,0,0,0,1,0,0,0,1], "t": [0,0,1], "score": 1}]}]}"#,
    )
    .unwrap();
    let (code, _, err) =
        posemble(&["ensemble-stats", "--members", members.to_str().unwrap(), "--models-info", info.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("m.json") && err.contains("detections[0].obj_id") && err.contains("99"), "{err}");
}

#[test]
fn ucs_sim_prints_the_table_and_draws_the_plot() {
    let dir = common::tmp_dir("cli_ucs_sim");
    let png = dir.join("ucs.png");
    let (code, out, err) = posemble(&["ucs-sim", "--t", "2000", "--plot", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let v = json(&out);
    let rows = v["rows"].as_array().unwrap();
    let best = rows.iter().max_by(|a, b| a["ucs"].as_f64().unwrap().total_cmp(&b["ucs"].as_f64().unwrap())).unwrap();
    assert_eq!(best["sigma_pred"], 0.3);
    assert!(v["at_sigma_true"]["expected_ucs_calibrated"].as_f64().unwrap() > 0.97);
    assert_eq!(image::open(&png).unwrap().to_rgb8().dimensions(), (900, 800));
}

#[test]
fn demo_runs_the_simulated_ensemble_end_to_end_and_says_so() {
    let dir = common::tmp_dir("cli_demo");
    let out = dir.join("demo");
    let o = out.to_str().expect("p");
    let args = [
        "demo",
        "--simulated",
        "--images",
        "1",
        "--members",
        "2",
        "--hypotheses",
        "200",
        "--res",
        "64",
        "--samples",
        "1000",
    ];
    let all: Vec<&str> = args.iter().copied().chain(["--no-vsd", "--out", o]).collect();
    let (code, stdout, err) = posemble(&all);
    assert_eq!(code, 0, "{err}");
    let v = json(&stdout);
    assert!(v["ensemble_label"].as_str().expect("label").starts_with("SIMULATED"), "{}", v["ensemble_label"]);
    assert!(err.contains("SIMULATED"), "the human summary names the simulation: {err}");
    let ar = v["bop"]["ensemble_mean"]["AR_MSSD"].as_f64().expect("AR_MSSD");
    assert!((0.0..=1.0).contains(&ar));
    assert!(v["calibration"].as_array().expect("ucs").iter().any(|d| d["domain"] == "all"));
    assert!(std::path::Path::new(v["debug_png"].as_str().expect("png")).is_file(), "{}", v["debug_png"]);
    assert!(out.join("run/members/member_01.csv").is_file());
    assert!(!v["detections"].as_array().expect("rows").is_empty());
    // infer without an ensemble says what to pass.
    let (code, _, err) = posemble(&["infer", "--dataset", &format!("{o}/dataset"), "--gt-crops", "--out", o]);
    assert_eq!(code, 1);
    assert!(err.contains("--simulated") && err.contains("--weights"), "{err}");
}

#[test]
fn loss_plot_draws_several_runs_labelled_by_seed_and_names_a_bad_log() {
    let dir = common::tmp_dir("cli_loss_plot");
    let mut runs = Vec::new();
    for seed in [3u64, 7] {
        let run = dir.join(format!("run{seed}"));
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(run.join("config.json"), format!("{{\"seed\": {seed}, \"steps\": 40}}")).unwrap();
        let log: String = (0..40)
            .map(|k| {
                format!(
                    "{{\"step\":{k},\"mask_loss\":{},\"nce_loss\":{}}}\n",
                    0.7 - 0.01 * k as f64,
                    5.5 - 0.02 * k as f64
                )
            })
            .collect();
        std::fs::write(run.join("log.jsonl"), log).unwrap();
        runs.push(run.to_str().expect("p").to_string());
    }
    let png = dir.join("loss.png");
    let (code, stdout, err) =
        posemble(&["loss-plot", &runs[0], &runs[1], "--smooth", "10", "--out", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let v = json(&stdout);
    let labels: Vec<&str> = v["runs"].as_array().unwrap().iter().map(|r| r["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["seed 3", "seed 7"]);
    // The last point is the trailing mean of steps 30..=39: 5.5 − 0.02 · 34.5.
    assert!((v["runs"][0]["nce_loss_final"].as_f64().unwrap() - (5.5 - 0.02 * 34.5)).abs() < 1e-9);
    assert!(image::open(&png).is_ok());
    std::fs::write(dir.join("run7/log.jsonl"), "{\"step\":0,\"mask_loss\":0.5}\n").unwrap();
    let (code, _, err) = posemble(&["loss-plot", &runs[1], "--out", png.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("log.jsonl") && err.contains("nce_loss"), "{err}");
}
