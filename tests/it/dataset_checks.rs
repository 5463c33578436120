//! The one dataset reader and its checks, as every command meets them (issue 12, items 11, 12, 13, 17, 18, 23):
//! image sizes against scene_camera / camera.json / the first image, scene_gt vs scene_gt_info, duplicate targets,
//! target objects without a model, GT crops and detections with an empty box, the run folder's lock and the
//! checks on resume. Each test builds a tiny 160×120 dataset of one plate object (16 px at z = 1 m).

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use posemble::bop::eval::{evaluate, EvalConfig};
use posemble::engine::runner::{run_dataset, DetectionSource, RunConfig, RunSummary};
use posemble::engine::{Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::io::bop::{self as bio, BopDataset, CameraEntry, DepthImage, GtEntry, GtInfo, Target};
use posemble::io::models::ModelSet;
use posemble::io::results_csv::PoseResult;
use posemble::{Intrinsics, Pose};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const W: u32 = 160;
const H: u32 = 120;

fn plate_ply() -> &'static str {
    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\n\
     property list uchar int vertex_indices\nend_header\n-32 -32 0\n32 -32 0\n32 32 0\n-32 32 0\n3 0 1 2\n3 0 2 3\n"
}

fn at(x: f64) -> Pose {
    Pose::new(nalgebra::Matrix3::identity(), nalgebra::Vector3::new(x, 0.0, 1000.0))
}

fn info(bbox_visib: [i32; 4], visib_fract: f64) -> GtInfo {
    GtInfo {
        bbox_obj: [72, 52, 16, 16],
        bbox_visib,
        px_count_all: 256,
        px_count_valid: 256,
        px_count_visib: (256.0 * visib_fract) as u64,
        visib_fract,
    }
}

fn scene(root: &Path) -> PathBuf {
    root.join("test/000001")
}

fn write_rgb(root: &Path, im_id: u32, (w, h): (u32, u32)) {
    bio::write_rgb_png(scene(root).join(format!("rgb/{im_id:06}.png")), &image::RgbImage::new(w, h)).expect("rgb");
}

fn write_depth(root: &Path, im_id: u32, (w, h): (u32, u32)) {
    let d = DepthImage::new(w, h, vec![1000.0; (w * h) as usize]).expect("depth");
    bio::write_depth_png(bio::depth_path(scene(root), im_id), &d, 1.0).expect("depth png");
}

/// Images 1 and 2 (160×120 rgb and depth), one plate (obj 1) each at the image centre; image 2 also has a second,
/// invisible plate (bbox_visib [-1, -1, -1, -1]). Targets: obj 1 in both images, one instance.
fn dataset(name: &str) -> PathBuf {
    let root = common::tmp_dir(&format!("dschk_{name}"));
    let models = root.join("models");
    std::fs::create_dir_all(&models).expect("models");
    std::fs::write(models.join("obj_000001.ply"), plate_ply()).expect("ply");
    std::fs::write(
        models.join("models_info.json"),
        r#"{"1": {"diameter": 90.50966799187809, "min_x": -32, "min_y": -32, "min_z": 0, "size_x": 64, "size_y": 64, "size_z": 0}}"#,
    )
    .expect("models_info");
    let k = Intrinsics::new(250.0, 250.0, 80.0, 60.0).expect("K");
    let cams: BTreeMap<u32, CameraEntry> =
        [1, 2].into_iter().map(|i| (i, CameraEntry { k, depth_scale: 1.0, w2c: None, view_level: None })).collect();
    bio::write_scene_camera(scene(&root).join("scene_camera.json"), &cams).expect("cams");
    let mut gt = BTreeMap::new();
    gt.insert(1, vec![GtEntry { obj_id: 1, pose: at(0.0) }]);
    gt.insert(2, vec![GtEntry { obj_id: 1, pose: at(0.0) }, GtEntry { obj_id: 1, pose: at(0.0) }]);
    bio::write_scene_gt(scene(&root).join("scene_gt.json"), &gt).expect("gt");
    let mut gi = BTreeMap::new();
    gi.insert(1, vec![info([72, 52, 16, 16], 1.0)]);
    gi.insert(2, vec![info([72, 52, 16, 16], 1.0), info([-1, -1, -1, -1], 0.0)]);
    bio::write_scene_gt_info(scene(&root).join("scene_gt_info.json"), &gi).expect("gt info");
    for im in [1, 2] {
        write_rgb(&root, im, (W, H));
        write_depth(&root, im, (W, H));
    }
    let t = |im_id| Target { scene_id: 1, im_id, obj_id: 1, inst_count: 1 };
    bio::write_targets(root.join("test_targets_bop19.json"), &[t(1), t(2)]).expect("targets");
    root
}

fn write_targets_json(root: &Path, text: &str) {
    std::fs::write(root.join("test_targets_bop19.json"), text).expect("targets");
}

fn engine(root: &Path) -> Engine<'static> {
    let models = ModelSet::load(root.join("models")).expect("models");
    let mut c = EngineConfig::quick();
    c.crop.res_px = 32;
    c.surface_samples = 300;
    c.estimator.n_hyp = 64;
    c.estimator.refine = false;
    let sim = SimulatedEnsemble { members: 2, sigma: 0.1, seed: 3, ..Default::default() };
    Engine::new(ctx(), &models, MemberSource::Simulated(sim), c).expect("engine")
}

fn config(dataset: &Path, out: &Path) -> RunConfig {
    RunConfig {
        dataset: dataset.to_path_buf(),
        split: "test".into(),
        detections: DetectionSource::GtCrops,
        out: out.to_path_buf(),
        max_images: None,
        use_depth: false,
        fingerprint: serde_json::json!({ "tag": "dataset_checks" }),
    }
}

fn run(e: &Engine, root: &Path, out: &Path) -> posemble::Result<RunSummary> {
    run_dataset(e, &config(root, out), |_, _, _| {})
}

fn err_of<T: std::fmt::Debug>(r: posemble::Result<T>) -> String {
    r.expect_err("should be an error").to_string()
}

fn assert_mentions(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "expected {p:?} in: {msg}");
    }
}

/// The GT as results: AR 1 when every image is read at the dataset's size.
fn gt_results() -> Vec<PoseResult> {
    [1, 2].map(|im_id| PoseResult { scene_id: 1, im_id, obj_id: 1, score: 1.0, pose: at(0.0), time_s: 0.5 }).to_vec()
}

// ------------------------------------------------------------------------------------------------ item 11: sizes

#[test]
fn bop_eval_rejects_an_80x60_depth_in_a_160x120_dataset() {
    let root = dataset("eval_depth");
    let cpu = EvalConfig { compute_vsd: false, ..Default::default() };
    let rep = evaluate(None, &root, &gt_results(), &cpu, |_, _| {}).expect("eval");
    assert_eq!(rep.ar.ar_mspd, 1.0);
    write_depth(&root, 2, (80, 60));
    let msg = err_of(evaluate(None, &root, &gt_results(), &cpu, |_, _| {}));
    assert_mentions(&msg, &["depth/000002.png", "80×60", "160×120", "rgb/000001.png"]);
    // The VSD path reads the depth itself: the same error, not a changed AR.
    let msg = err_of(evaluate(Some((ctx(), renderer())), &root, &gt_results(), &EvalConfig::default(), |_, _| {}));
    assert_mentions(&msg, &["depth/000002.png", "160×120"]);
}

#[test]
fn image_sizes_come_from_scene_camera_then_camera_json_then_the_first_image() {
    let root = dataset("sizes");
    // scene_camera.json's width/height (here 80×60 for image 1) wins over the images.
    let cam = scene(&root).join("scene_camera.json");
    let text = std::fs::read_to_string(&cam).expect("cam");
    std::fs::write(
        &cam,
        text.replacen("\"depth_scale\": 1.0", "\"depth_scale\": 1.0, \"width\": 80, \"height\": 60", 1),
    )
    .expect("cam");
    let ds = BopDataset::open(&root, "test").expect("ds");
    let msg = err_of(ds.scene(1).expect("scene").read_rgb(1));
    assert_mentions(&msg, &["rgb/000001.png", "scene_camera.json", "image \"1\"", "80×60"]);
    std::fs::write(&cam, text.replacen("\"depth_scale\": 1.0", "\"depth_scale\": 1.0, \"width\": 80", 1)).expect("cam");
    assert_mentions(&err_of(BopDataset::open(&root, "test").expect("ds").scene(1)), &["scene_camera.json", "height"]);
    std::fs::write(&cam, &text).expect("cam");
    // camera.json's size (BOP's dataset-level camera file) comes next; masks are checked too.
    std::fs::write(
        root.join("camera.json"),
        r#"{"cx": 80, "cy": 60, "fx": 250, "fy": 250, "width": 320, "height": 240}"#,
    )
    .expect("camera.json");
    let s = BopDataset::open(&root, "test").expect("ds").scene(1).expect("scene");
    assert_mentions(&err_of(s.read_depth_mm(1)), &["depth/000001.png", "camera.json", "320×240"]);
    bio::write_mask_png(bio::mask_path(scene(&root), 1, 0, true), &bio::Mask::empty(W, H)).expect("mask");
    assert_mentions(&err_of(s.read_mask(1, 0, true)), &["mask_visib/000001_000000.png", "camera.json"]);
    std::fs::remove_file(root.join("camera.json")).expect("rm");
    let s = BopDataset::open(&root, "test").expect("ds").scene(1).expect("scene");
    s.read_mask(1, 0, true).expect("a mask of the first image's size");
}

#[test]
fn estimate_rejects_an_80x60_rgb_in_a_160x120_dataset() {
    let root = dataset("estimate_rgb");
    write_rgb(&root, 2, (80, 60));
    let out = root.join("out");
    let msg = err_of(run(&engine(&root), &root, &out));
    assert_mentions(&msg, &["rgb/000002.png", "80×60", "160×120"]);
    assert!(!out.join("run.lock").exists(), "the lock is removed on error");
}

// ------------------------------------------------------------------------------------------------ item 12, 18

#[test]
fn scene_gt_and_scene_gt_info_of_different_lengths_are_an_error_naming_both() {
    let root = dataset("gt_info_len");
    let mut gi = BTreeMap::new();
    gi.insert(1, vec![info([72, 52, 16, 16], 1.0)]);
    gi.insert(2, vec![info([72, 52, 16, 16], 1.0)]);
    bio::write_scene_gt_info(scene(&root).join("scene_gt_info.json"), &gi).expect("gt info");
    let msg = err_of(run(&engine(&root), &root, &root.join("out")));
    assert_mentions(&msg, &["scene_gt_info.json", "scene_gt.json", "image \"2\"", "1 GT info", "2 GT"]);
    // An image in one file only.
    gi.insert(2, vec![info([72, 52, 16, 16], 1.0), info([-1, -1, -1, -1], 0.0)]);
    gi.insert(3, vec![]);
    bio::write_scene_gt_info(scene(&root).join("scene_gt_info.json"), &gi).expect("gt info");
    let msg = err_of(bio::Scene::open(scene(&root), 1));
    assert_mentions(&msg, &["scene_gt.json", "image \"3\"", "missing", "scene_gt_info.json"]);
}

#[test]
fn duplicate_targets_and_targets_without_a_model_are_refused_by_estimate() {
    let root = dataset("targets");
    let e = engine(&root);
    let t = |im, obj| format!(r#"{{"scene_id": 1, "im_id": {im}, "obj_id": {obj}, "inst_count": 1}}"#);
    write_targets_json(&root, &format!("[{}, {}, {}]", t(1, 1), t(2, 1), t(1, 1)));
    let msg = err_of(run(&e, &root, &root.join("out1")));
    assert_mentions(&msg, &["test_targets_bop19.json", "target 2", "listed twice", "target 0"]);
    write_targets_json(&root, &format!("[{}, {}]", t(1, 1), t(2, 2)));
    let msg = err_of(run(&e, &root, &root.join("out2")));
    assert_mentions(&msg, &["test_targets_bop19.json", "target 1", "obj 2", "no model"]);
    // A target image without a camera: the error names the targets file, not only scene_camera.json.
    write_targets_json(&root, &format!("[{}, {}]", t(1, 1), t(5, 1)));
    let msg = err_of(BopDataset::open(&root, "test").expect("ds").scene(1));
    assert_mentions(&msg, &["test_targets_bop19.json", "target 1", "image 5", "scene_camera.json"]);
    // A target scene without a folder.
    write_targets_json(&root, r#"[{"scene_id": 9, "im_id": 1, "obj_id": 1, "inst_count": 1}]"#);
    assert_mentions(&err_of(BopDataset::open(&root, "test")), &["test_targets_bop19.json", "target 0", "scene 9"]);
}

#[test]
fn a_gt_crop_with_an_empty_visible_box_gets_a_reason() {
    let root = dataset("empty_box");
    let s = run(&engine(&root), &root, &root.join("out")).expect("run");
    let text = std::fs::read_to_string(&s.images_jsonl).expect("jsonl");
    let line: serde_json::Value = serde_json::from_str(text.lines().nth(1).expect("line 2")).expect("json");
    let dets = line["detections"].as_array().expect("detections");
    assert_eq!(dets.len(), 2, "{line}");
    assert_eq!(dets[1]["gt_id"], 1);
    let reason = dets[1]["reason"].as_str().unwrap_or("");
    assert_mentions(reason, &["width or height <= 0", "not visible"]);
    assert!(
        dets[0]["reason"].as_str().unwrap_or("").is_empty()
            || !dets[0]["reason"].as_str().unwrap_or("").contains("width")
    );
}

#[test]
fn a_zero_width_detection_gets_an_accurate_reason() {
    let root = dataset("zero_width");
    let e = engine(&root);
    let k = Intrinsics::new(250.0, 250.0, 80.0, 60.0).expect("K");
    let rgb = image::RgbImage::new(W, H);
    let d = |b: [f64; 4]| Detection { obj_id: 1, bbox_xywh_px: b, score: 0.5, gt_pose: None };
    let dets = [d([10.0, 10.0, 0.0, 5.0]), d([10.0, 10.0, 5.0, -3.0]), d([10.0, 10.0, 8.0, 8.0])];
    let r = e.estimate_frame(1, &rgb, &k, &dets, None).expect("estimate");
    assert_eq!(r.detections.len(), 3);
    for (i, (got, want)) in r.detections.iter().zip(&dets).take(2).enumerate() {
        let Some(posemble::engine::DetectionSkip::DegenerateBox(reason)) = &got.reason else {
            panic!("{i}: {:?}", got.reason)
        };
        assert!(reason.contains("width or height") && !reason.contains("true pose"), "{i}: {reason}");
        assert_eq!(got.detection, *want);
    }
    // The usable box still gets the engine's own reason (the simulated source needs the true pose).
    assert_eq!(r.detections[2].reason, Some(posemble::engine::DetectionSkip::NoTruePose));
    assert!(r.detections[2].reason.as_ref().is_some_and(|s| s.to_string().contains("true pose")));
}

// ------------------------------------------------------------------------------------------------ item 17: resume

/// A finished run of `dataset(name)` and its images.jsonl lines.
fn finished(name: &str) -> (PathBuf, Engine<'static>, PathBuf, Vec<String>) {
    let root = dataset(name);
    let e = engine(&root);
    let out = root.join("out");
    let s = run(&e, &root, &out).expect("first run");
    assert_eq!(s.images_run_now, 2);
    let lines = std::fs::read_to_string(&s.images_jsonl).expect("jsonl").lines().map(String::from).collect();
    (root, e, out, lines)
}

fn write_lines(out: &Path, lines: &[String]) {
    std::fs::write(out.join("images.jsonl"), lines.join("\n") + "\n").expect("jsonl");
}

#[test]
fn resume_rejects_a_duplicated_line() {
    let (root, e, out, mut lines) = finished("resume_dup");
    lines.push(lines[0].clone());
    write_lines(&out, &lines);
    let msg = err_of(run(&e, &root, &out));
    assert_mentions(&msg, &["images.jsonl", "line 3", "also on line 1"]);
    assert!(!out.join("run.lock").exists(), "the lock is removed on error");
}

#[test]
fn resume_rejects_lines_that_do_not_match_the_targets() {
    let (root, e, out, lines) = finished("resume_foreign");
    // A parseable line with no detections, for an image where this run gives 2.
    let mut v: serde_json::Value = serde_json::from_str(&lines[1]).expect("json");
    v["detections"] = serde_json::json!([]);
    write_lines(&out, &[lines[0].clone(), v.to_string()]);
    let msg = err_of(run(&e, &root, &out));
    assert_mentions(&msg, &["images.jsonl", "line 2", "0 detections", "gives it 2"]);
    // An image that is not one of the targets.
    let mut v: serde_json::Value = serde_json::from_str(&lines[1]).expect("json");
    v["im_id"] = serde_json::json!(7);
    write_lines(&out, &[lines[0].clone(), v.to_string()]);
    assert_mentions(&err_of(run(&e, &root, &out)), &["line 2", "image 7", "not an image of this run"]);
    // A damaged line before the last one is an error; a truncated last line is dropped and rerun.
    write_lines(&out, &["{\"scene_id\": 1, \"im".into(), lines[1].clone()]);
    assert_mentions(&err_of(run(&e, &root, &out)), &["images.jsonl", "line 1", "not the last line"]);
    write_lines(&out, &[lines[0].clone(), "{\"scene_id\": 1, \"im".into()]);
    let s = run(&e, &root, &out).expect("resume");
    assert_eq!((s.images_resumed, s.images_run_now), (1, 1));
    let rows = posemble::io::results_csv::read_results_csv(&s.ensemble_csv).expect("csv");
    assert_eq!(rows.len(), s.detections_with_mean);
    assert_eq!(s.detections, 3);
}

#[test]
fn a_run_folder_is_locked_and_a_stale_lock_is_taken_over() {
    let (root, e, out, _) = finished("resume_lock");
    assert!(!out.join("run.lock").exists(), "removed after a successful run");
    // A live owner (this very process): refused, naming the lock file and the pid.
    std::fs::write(out.join("run.lock"), format!("{}\n", std::process::id())).expect("lock");
    assert_mentions(&err_of(run(&e, &root, &out)), &["run.lock", &format!("pid {}", std::process::id())]);
    assert!(out.join("run.lock").exists(), "another run's lock is left alone");
    // A dead owner: the lock is stale, taken over and removed at the end.
    let mut child = std::process::Command::new("true").spawn().expect("spawn true");
    let pid = child.id();
    child.wait().expect("wait");
    std::fs::write(out.join("run.lock"), format!("{pid}\n")).expect("lock");
    let s = run(&e, &root, &out).expect("stale lock taken over");
    assert_eq!((s.images_resumed, s.images_run_now), (2, 0));
    assert!(!out.join("run.lock").exists());
}

#[test]
fn a_relative_and_an_absolute_dataset_path_are_one_configuration() {
    let (root, e, out, _) = finished("resume_relpath");
    let cwd = std::fs::canonicalize(std::env::current_dir().expect("cwd")).expect("canonical cwd");
    let abs = std::fs::canonicalize(&root).expect("canonical root");
    let ups = cwd.components().count() - 1;
    let rel: PathBuf =
        std::iter::repeat_n(Path::new(".."), ups).collect::<PathBuf>().join(abs.strip_prefix("/").expect("absolute"));
    assert!(rel.is_relative() && rel.is_dir(), "{}", rel.display());
    let s = run_dataset(&e, &config(&rel, &out), |_, _, _| {}).expect("same configuration");
    assert_eq!((s.images_resumed, s.images_run_now), (2, 0));
}

// ------------------------------------------------------------------------------------------------ item 23

#[test]
fn pose_error_reads_its_own_cases_object_shape() {
    let root = dataset("pose_error_shape");
    let case = r#"{"model": "models/obj_000001.ply", "models_info": "models/models_info.json", "obj_id": 1,
        "K": [250, 0, 80, 0, 250, 60, 0, 0, 1], "width": 160, "height": 120,
        "R_est": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_est": [16, 0, 1000],
        "R_gt": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_gt": [0, 0, 1000], "depth": null, "depth_scale": 1.0"#;
    let s = |p: &Path| p.display().to_string();
    let run_cases = |text: String, out: &str| -> serde_json::Value {
        let cases = root.join(format!("{out}.cases.json"));
        std::fs::write(&cases, text).expect("cases");
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_posemble"))
            .args(["pose-error", "--cases", &s(&cases), "--out", &s(&root.join(out))])
            .output()
            .expect("run posemble");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str(&std::fs::read_to_string(root.join(out)).expect("out")).expect("json")
    };
    let bare = run_cases(format!("[{case}}}]"), "bare.json");
    // The output shape, with output fields (Infinity included) beside the inputs.
    let own = run_cases(
        format!(r#"{{"vsd_taus": [0.05], "cases": [{case}, "mssd": Infinity, "vsd": [NaN], "add": -Infinity}}]}}"#),
        "own.json",
    );
    assert_eq!(bare["cases"], own["cases"]);
    assert!((bare["cases"][0]["mssd"].as_f64().expect("mssd") - 16.0).abs() < 1e-9);
}

// ------------------------------------------------------------------------------------------------ corpus

#[test]
fn malformed_scene_files_targets_and_results_csvs_are_rejected() {
    // tests/data/malformed/{scene_camera,scene_gt,scene_gt_info,targets,results_csv}/: duplicate ids (the strict
    // JSON reader), width without height, sizes out of range, duplicate targets, and results CSV lines with
    // numbers beyond the limits (|t| 1e300 mm, time 1e308 s, score 1e308) or not finite.
    type Reader = fn(&Path) -> Option<String>;
    let readers: [(&str, Reader); 5] = [
        ("scene_camera", |p| bio::read_scene_camera(p).err().map(|e| e.to_string())),
        ("scene_gt", |p| bio::read_scene_gt(p).err().map(|e| e.to_string())),
        ("scene_gt_info", |p| bio::read_scene_gt_info(p).err().map(|e| e.to_string())),
        ("targets", |p| bio::read_targets(p).err().map(|e| e.to_string())),
        ("results_csv", |p| posemble::io::results_csv::read_results_csv(p).err().map(|e| e.to_string())),
    ];
    for (format, read) in readers {
        let dir = common::data(&format!("malformed/{format}"));
        let mut n = 0;
        for ent in std::fs::read_dir(&dir).expect("corpus folder") {
            let p = ent.expect("entry").path();
            let name = p.file_name().and_then(|s| s.to_str()).unwrap_or("").to_string();
            let msg = read(&p).unwrap_or_else(|| panic!("{}: accepted", p.display()));
            assert!(msg.contains(&name), "{}: the error does not name the file: {msg}", p.display());
            n += 1;
        }
        assert!(n > 0, "{format}: empty corpus folder");
    }
}
