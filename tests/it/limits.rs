//! Issue 12's bounds on sizes and arguments: renders refused before they allocate (memory budget), no wgpu panic
//! on an error outside a scope, crop resolutions and engine sizes bounded in the library, every CLI count argument
//! with a maximum named in its error, errors naming the file they come from, and `demo`'s JSON off the terminal.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use posemble::engine::{limits, Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::geometry::crop::{CropConfig, SquareCrop};
use posemble::gpu::GpuContext;
use posemble::io::models::ModelSet;
use posemble::render::{GpuMesh, RenderItem, RenderOptions};
use posemble::{Intrinsics, Pose};
use std::path::Path;
use std::process::Command;

fn posemble(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs the CLI and demands exit 1 with every one of `needles` in the error message.
fn refused(args: &[&str], needles: &[&str]) {
    let (code, _, err) = posemble(args);
    assert_eq!(code, 1, "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: the error should name {n:?}: {err}");
    }
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

fn pose_at(z_mm: f64) -> Pose {
    Pose::from_bop(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &[0.0, 0.0, z_mm]).expect("pose")
}

#[test]
fn render_at_16384_squared_is_refused_by_the_memory_budget_without_allocating() {
    let gm = GpuMesh::new(ctx(), &crate::render::cube(40.0), "cube").expect("upload");
    let k = Intrinsics::new(500.0, 500.0, 8191.5, 8191.5).expect("K");
    let item = RenderItem { mesh: &gm, pose: pose_at(600.0), instance_id: 1, albedo: [0.5; 3] };
    let e = renderer().render(ctx(), &[item], &k, 16384, 16384, &RenderOptions::default()).expect_err("16384²");
    let msg = e.to_string();
    assert!(msg.contains("16384×16384") && msg.contains("budget"), "{msg}");
    let e = renderer().render_depth_batch(ctx(), &gm, &[pose_at(600.0)], &k, 16384, 16384).expect_err("depth 16384²");
    let msg = e.to_string();
    assert!(msg.contains("16384×16384") && msg.contains("budget"), "{msg}");
    // What the check counts: about 155 B/px for a full render, so 16384² needs ~39 GiB.
    let bytes = posemble::render::render_bytes(16384, 16384).expect("fits u64");
    assert!(bytes > 16384 * 16384 * 150 && bytes > ctx().memory_budget_bytes, "{bytes}");
    assert!(posemble::render::render_bytes(640, 480).expect("fits") < ctx().memory_budget_bytes);
}

#[test]
fn depth_batch_of_many_poses_is_refused_when_the_outputs_exceed_the_budget() {
    let gm = GpuMesh::new(ctx(), &crate::render::cube(40.0), "cube").expect("upload");
    let k = Intrinsics::new(500.0, 500.0, 1023.5, 1023.5).expect("K");
    // 2048² × 4 B = 16 MiB per output image: a few more than the budget holds. Every pose is behind the camera,
    // so without the check the batch allocated them all (zeros) and drew nothing.
    let n = (ctx().memory_budget_bytes / (2048 * 2048 * 4)) as usize + 8;
    let poses = vec![pose_at(-600.0); n];
    let e = renderer().render_depth_batch(ctx(), &gm, &poses, &k, 2048, 2048).expect_err("too many poses");
    assert!(e.to_string().contains("budget"), "{e}");
}

#[test]
fn an_error_outside_every_scope_is_recorded_not_a_panic() {
    // Its own device: the recorded error must not reach the other tests' `checked` calls on the shared one.
    let own = GpuContext::new().expect("device");
    // MAP_READ with STORAGE is invalid usage: outside a scope, wgpu's default handler panics on it.
    let _bad = own.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("invalid usage"),
        size: 16,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let e = own.checked("next op", || ()).expect_err("the earlier error is reported");
    assert!(e.to_string().contains("earlier GPU operation failed"), "{e}");
    assert!(own.checked("after", || ()).is_ok(), "reported once");
}

#[test]
fn cli_render_at_16384_squared_names_the_camera_file_and_the_budget() {
    let dir = common::tmp_dir("limits_render_size");
    let cam = dir.join("cam.json");
    std::fs::write(&cam, r#"{"cam_K": [500, 0, 8191.5, 0, 500, 8191.5, 0, 0, 1], "width": 16384, "height": 16384}"#)
        .expect("write");
    let pose = dir.join("pose.json");
    std::fs::write(&pose, r#"{"cam_R_m2c": [1,0,0, 0,1,0, 0,0,1], "cam_t_m2c": [0, 0, 600]}"#).expect("write");
    let model = common::asset("models/tless_like/obj_000001.ply");
    let out = dir.join("out");
    let args = ["render", "--model", p(&model), "--camera", p(&cam), "--pose", p(&pose), "--out", p(&out)];
    refused(&args, &[p(&cam), "16384×16384", "budget"]);
}

#[test]
fn cli_render_behind_the_camera_names_the_pose_file() {
    let dir = common::tmp_dir("limits_render_behind");
    let cam = dir.join("cam.json");
    std::fs::write(&cam, r#"{"cam_K": [500, 0, 79.5, 0, 500, 59.5, 0, 0, 1], "width": 160, "height": 120}"#)
        .expect("write");
    let pose = dir.join("pose.json");
    std::fs::write(&pose, r#"{"cam_R_m2c": [1,0,0, 0,1,0, 0,0,1], "cam_t_m2c": [0, 0, -600]}"#).expect("write");
    let model = common::asset("models/tless_like/obj_000001.ply");
    let out = dir.join("out");
    let args = ["render", "--model", p(&model), "--camera", p(&cam), "--pose", p(&pose), "--out", p(&out)];
    refused(&args, &[p(&pose), "behind the camera"]);
}

#[test]
fn crop_resolution_u32_max_is_refused_by_the_library() {
    let k = Intrinsics::new(500.0, 500.0, 319.5, 239.5).expect("K");
    let cfg = CropConfig { res_px: u32::MAX, ..Default::default() };
    let e = SquareCrop::new([100.0, 100.0, 50.0, 50.0], (640, 480), &k, &cfg).expect_err("res 2³² − 1");
    assert!(e.to_string().contains("1024"), "{e}");
    // A crop built at a legal size and then given an illegal one (the field is public) errors, never overflows.
    let mut c = SquareCrop::new([100.0, 100.0, 50.0, 50.0], (640, 480), &k, &CropConfig::default()).expect("crop");
    c.res_px = u32::MAX;
    assert!(c.resample_rgb(&vec![0u8; 640 * 480 * 3], 640, 480).is_err());
}

fn tless_models() -> ModelSet {
    ModelSet::load(common::asset("models/tless_like")).expect("models")
}

fn tiny_config() -> EngineConfig {
    let mut c = EngineConfig::quick();
    c.crop.res_px = 64;
    c.surface_samples = 500;
    c.estimator.n_hyp = 200;
    c.estimator.refine = false;
    c
}

#[test]
fn engine_refuses_sizes_past_their_bounds() {
    let models = tless_models();
    let sim = |members| MemberSource::Simulated(SimulatedEnsemble { members, ..Default::default() });
    let mut c = tiny_config();
    c.crop.res_px = u32::MAX;
    let e = Engine::new(ctx(), &models, sim(2), c).err().expect("res 2³² − 1");
    assert!(e.to_string().contains("1..=1024"), "{e}");
    let mut c = tiny_config();
    c.surface_samples = 10_000_000_000;
    let e = Engine::new(ctx(), &models, sim(2), c).err().expect("10¹⁰ samples");
    assert!(e.to_string().contains("262144"), "{e}");
    let mut c = tiny_config();
    c.estimator.n_hyp = 100_000;
    assert!(Engine::new(ctx(), &models, sim(2), c).is_err(), "10⁵ hypotheses");
    let e = Engine::new(ctx(), &models, sim(limits::MAX_MEMBERS + 1), tiny_config()).err().expect("65 members");
    assert!(e.to_string().contains("1..=64"), "{e}");
}

#[test]
fn engine_names_models_info_and_the_object_for_a_zero_diameter() {
    let mut models = tless_models();
    let id = models.models[1].id;
    models.models[1].info.diameter_mm = 0.0;
    let sim = MemberSource::Simulated(SimulatedEnsemble { members: 2, ..Default::default() });
    let e = Engine::new(ctx(), &models, sim, tiny_config()).err().expect("diameter 0");
    let msg = e.to_string();
    assert!(msg.contains("models_info.json") && msg.contains(&format!("{id}.diameter")), "{msg}");
}

#[test]
fn simulated_detection_behind_the_camera_gets_a_reason_and_the_image_goes_on() {
    let models = tless_models();
    let id = models.models[0].id;
    let sim = MemberSource::Simulated(SimulatedEnsemble { members: 2, ..Default::default() });
    let engine = Engine::new(ctx(), &models, sim, tiny_config()).expect("engine");
    let k = Intrinsics::new(300.0, 300.0, 79.5, 59.5).expect("K");
    let image = image::RgbImage::new(160, 120);
    let det = |z_mm: f64| Detection {
        obj_id: id,
        bbox_xywh_px: [40.0, 20.0, 80.0, 80.0],
        score: 1.0,
        gt_pose: Some(pose_at(z_mm)),
    };
    let r = engine.estimate(&image, &k, &[det(400.0), det(-400.0)], None).expect("the image is not aborted");
    let behind = r.detections[1].reason.as_ref().map(|r| r.to_string()).unwrap_or_default();
    assert!(behind.contains("behind the camera"), "{behind}");
    assert!(matches!(r.detections[1].reason, Some(posemble::engine::DetectionSkip::TruePoseBehindCamera { .. })));
    assert!(r.detections[1].members.is_empty());
    assert!(
        r.detections[0].reason.as_ref().is_none_or(|s| !s.to_string().contains("behind")),
        "{:?}",
        r.detections[0].reason
    );
    assert_eq!(r.detections[0].members.len(), 2, "the detection in front ran");
    // A depth image of another size than the RGB image is an error that says both sizes.
    let depth = posemble::io::bop::DepthImage::new(80, 60, vec![0.0; 80 * 60]).expect("depth");
    let e = engine.estimate(&image, &k, &[det(400.0)], Some(&depth)).expect_err("size mismatch");
    assert!(e.to_string().contains("80×60") && e.to_string().contains("160×120"), "{e}");
}

#[test]
fn cli_engine_arguments_have_stated_maxima() {
    let dir = common::tmp_dir("limits_cli_engine");
    let ds = dir.join("no_dataset");
    let out = dir.join("out");
    let base = |cmd: &'static str| -> Vec<String> {
        let mut v = vec![cmd.to_string(), "--dataset".into(), p(&ds).into(), "--out".into(), p(&out).into()];
        if cmd != "debug" {
            v.push("--gt-crops".into());
        }
        v.push("--simulated".into());
        v
    };
    let run = |cmd: &'static str, extra: &[&str], needles: &[&str]| {
        let mut v = base(cmd);
        v.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        refused(&args, needles);
    };
    run("estimate", &["--members", "100000"], &["--members", "2..=64"]);
    run("estimate", &["--res", "4294967295"], &["--res", "1..=1024"]);
    for cmd in ["estimate", "infer", "debug"] {
        run(cmd, &["--res", "100000"], &["--res", "1..=1024"]);
    }
    run("estimate", &["--samples", "10000000000"], &["--samples", "4..=262144"]);
    run("infer", &["--hypotheses", "1000000"], &["--hypotheses", "1..=65535"]);
    run("debug", &["--width", "100000"], &["--width", "64..=4096"]);
    // Networks need a multiple of 32.
    let (code, _, err) =
        posemble(&["estimate", "--dataset", p(&ds), "--out", p(&out), "--gt-crops", "--weights", "x", "--res", "100"]);
    assert_eq!(code, 1);
    assert!(err.contains("--res") && err.contains("multiple of 32"), "{err}");
}

#[test]
fn cli_bench_and_synth_arguments_have_stated_maxima() {
    let dir = common::tmp_dir("limits_cli_bench");
    let out = dir.join("bench.json");
    refused(&["bench", "--quick", "--res", "100000", "--out", p(&out)], &["--res", "1..=1024"]);
    refused(&["bench", "--quick", "--samples", "10000000000", "--out", p(&out)], &["--samples"]);
    refused(&["bench", "--quick", "--members", "100000", "--out", p(&out)], &["--members", "1..=64"]);
    refused(&["bench", "--quick", "--nets-res", "4096", "--out", p(&out)], &["--nets-res"]);
    let models = common::asset("models/tless_like");
    let synth = dir.join("synth");
    let args =
        ["synth", "--models", p(&models), "--out", p(&synth), "--images", "4294967295", "--scenes", "4294967295"];
    refused(&args, &["--scenes", "1..=1000"]);
    let args = ["synth", "--models", p(&models), "--out", p(&synth), "--images", "10000", "--scenes", "1000"];
    refused(&args, &["--scenes × --images", "100000"]);
    let args = ["synth", "--models", p(&models), "--out", p(&synth), "--max-objects", "4294967295"];
    refused(&args, &["--max-objects"]);
    assert!(!synth.exists(), "nothing written before the arguments are checked");
}

fn write_npy(path: &Path, shape: &[usize], data: &[f32]) {
    posemble::io::npy::write_npy_f32(path, shape, data).expect("write npy");
}

#[test]
fn cli_npy_inputs_name_their_file_for_a_bad_crop_size_or_non_finite_values() {
    let dir = common::tmp_dir("limits_npy");
    let odd = dir.join("crop_40.npy");
    write_npy(&odd, &[3, 40, 40], &vec![0.0; 3 * 40 * 40]);
    let mut v = vec![0.0; 3 * 32 * 32];
    v[7] = f32::NAN;
    let nan = dir.join("crop_nan.npy");
    write_npy(&nan, &[3, 32, 32], &v);
    let pts = dir.join("points_inf.npy");
    write_npy(&pts, &[2, 3], &[0.0, 0.0, 0.0, f32::INFINITY, 0.0, 0.0]);
    let w = dir.join("missing.safetensors");
    let out = dir.join("out");
    for (input, why) in [(&odd, "multiple of 32"), (&nan, "non-finite")] {
        let fwd = ["forward", "--weights", p(&w), "--object-index", "0", "--input", p(input), "--out", p(&out)];
        refused(&fwd, &[p(input), why]);
    }
    let keys = ["keys", "--weights", p(&w), "--object-index", "0", "--points", p(&pts), "--out", p(&out)];
    refused(&keys, &[p(&pts), "non-finite"]);
}

#[test]
fn demo_on_a_terminal_prints_no_json_and_writes_report_json() {
    let dir = common::tmp_dir("limits_demo_tty");
    let out = dir.join("demo");
    let err_log = dir.join("stderr.txt");
    // `script` gives the command a terminal for stdout; stderr goes to a file, so the captured text is stdout.
    let cmd = format!(
        "{} demo --simulated --images 1 --members 2 --hypotheses 200 --res 64 --samples 1000 --no-vsd --out {} 2>{}",
        env!("CARGO_BIN_EXE_posemble"),
        p(&out),
        p(&err_log)
    );
    let o = Command::new("script").args(["-qec", &cmd, "/dev/null"]).output().expect("script (util-linux)");
    let tty = String::from_utf8_lossy(&o.stdout);
    let err = std::fs::read_to_string(&err_log).unwrap_or_default();
    assert!(o.status.success(), "{tty}\n{err}");
    assert!(!tty.contains("\"ensemble_label\""), "no JSON on a terminal: {tty}");
    let report = out.join("report.json");
    assert!(err.contains(p(&report)) && err.contains("--json"), "the path and --json are named: {err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("report.json")).expect("report.json is JSON");
    assert!(v["ensemble_label"].as_str().is_some_and(|s| s.starts_with("SIMULATED")), "{}", v["ensemble_label"]);
}
