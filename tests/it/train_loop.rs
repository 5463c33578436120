//! The training loop end to end ([`posemble::train::trainer::train`] and `posemble train`) on a tiny synthetic
//! train_pbr set: 50 steps lower both losses; the same seed gives bit-identical files and a resumed run equals a
//! straight one; a trained member loads into the WGSL and CPU backends, which agree with the f64 reference;
//! bad options and data give clear errors naming the option or the split. Also the loss values it minimises:
//! mask BCE and InfoNCE against a hand-computed case and against the f64 [`reference_loss`].
//!
//! Settings are CPU-test sized and stated in each test: w = 1/8, SIREN hidden 32, 32² or 64² crops, batch 4,
//! n_pos = n_neg = 64, and in the learning test lr 1e-3 for both groups (SurfEmb: 1e-4 / 3e-5) with a 5-step
//! warm-up (SurfEmb: 2000), so that 50 steps show learning.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use burn::tensor::{DType, Device, Tensor, TensorData};
use posemble::io::bop;
use posemble::io::models::ModelSet;
use posemble::nets::cpu::{query_net, rel_l2, siren, Act};
use posemble::nets::cpu_backend::CpuEnsemble;
use posemble::nets::weights::{load_member, read_safetensors};
use posemble::nets::{normalize_rgb, Crop, Ensemble};
use posemble::synth::{synthesize, SynthConfig, SynthSplit};
use posemble::train::loss::{gather_queries, info_nce, mask_bce, reference_loss, ReferenceCrop, BCE_CAP};
use posemble::train::optim::OptimConfig;
use posemble::train::trainer::{train, BnTraining, DatasetConfigSer, StepLog, TrainConfig, TrainSummary};
use posemble::Intrinsics;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Instant;

fn models_dir() -> PathBuf {
    common::asset("models/tless_like")
}

/// The tiny set: 1 scene, 4 images at 320×240 with 3–4 of the three shipped parts each, written once.
fn tiny_set() -> &'static Path {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        let out = common::tmp_dir("train_loop_set");
        let mut cfg =
            SynthConfig { split: SynthSplit::TrainPbr, scenes: 1, images_per_scene: 4, seed: 13, ..Default::default() };
        cfg.scene.width = 320;
        cfg.scene.height = 240;
        cfg.scene.k = Intrinsics::new(286.2, 286.8, 162.4, 120.8).expect("K");
        cfg.scene.objects_per_image = (3, 4);
        let models = ModelSet::load(models_dir()).expect("shipped parts");
        synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| {}).expect("synth");
        out
    })
}

/// The small configuration every test starts from: w = 1/8, SIREN hidden 32, 32² crops, batch 4, 64 positives
/// and negatives, lr 1e-3 for both groups, 5 warm-up steps, BatchNorm in batch mode, augmentation on.
fn tiny_cfg(seed: u64, steps: u64) -> TrainConfig {
    TrainConfig {
        seed,
        width: 0.125,
        siren_hidden: 32,
        res_px: 32,
        batch: 4,
        steps,
        n_pos: 64,
        n_neg: 64,
        key_noise: 1e-3,
        optim: OptimConfig { lr_cnn: 1e-3, lr_mlp: 1e-3, warmup_steps: 5 },
        bn: BnTraining::Batch,
        augment: true,
        checkpoint_every: 2,
        val_every: 0,
        val_items: 2,
        dataset: DatasetConfigSer {
            split: "train_pbr".into(),
            min_visib_fract: 0.1,
            min_px_count_visib: 1024,
            val_instances: 200,
        },
    }
}

fn run(out: &Path, cfg: &TrainConfig, resume: bool) -> TrainSummary {
    let t = Instant::now();
    let s = train(ctx(), tiny_set(), &models_dir(), out, cfg, resume, false).unwrap_or_else(|e| panic!("train: {e}"));
    eprintln!(
        "[train] {} steps (w {}, {} px, batch {}) in {:.1} s: {:.2} steps/s",
        s.steps_run,
        cfg.width,
        cfg.res_px,
        cfg.batch,
        t.elapsed().as_secs_f64(),
        s.steps_per_s
    );
    s
}

fn read_log(out: &Path) -> Vec<StepLog> {
    let text = std::fs::read_to_string(out.join("log.jsonl")).expect("log.jsonl");
    text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("log line {l}: {e}"))).collect()
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A 5-step run of seed S shared by the determinism and backend tests.
fn five_step_run() -> &'static (PathBuf, TrainConfig) {
    static R: OnceLock<(PathBuf, TrainConfig)> = OnceLock::new();
    R.get_or_init(|| {
        let cfg = tiny_cfg(common::seed("train_loop_five_steps"), 5);
        let out = common::tmp_dir("train_loop_five");
        run(&out, &cfg, false);
        (out, cfg)
    })
}

#[test]
fn fifty_steps_lower_both_losses() {
    // 64² crops here (the others use 32²); everything else as tiny_cfg.
    let cfg = TrainConfig { res_px: 64, ..tiny_cfg(common::seed("fifty_steps_lower_both_losses"), 50) };
    let out = common::tmp_dir("train_loop_fifty");
    let s = run(&out, &cfg, false);
    let log = read_log(&out);
    assert_eq!(log.len(), 50);
    assert!(log.iter().enumerate().all(|(i, l)| l.step == i as u64), "steps 0..50 in order");
    assert_eq!(log[0].lr_cnn, 0.0, "the first warm-up step has lr 0");
    assert!((log[5].lr_cnn - 1e-3).abs() < 1e-15 && (log[2].lr_cnn - 0.4e-3).abs() < 1e-15, "linear warm-up");
    let mean = |s: &[StepLog], f: fn(&StepLog) -> f64| s.iter().map(f).sum::<f64>() / s.len() as f64;
    let (first, last) = (&log[..5], &log[45..]);
    let (m0, m1) = (mean(first, |l| l.mask_loss), mean(last, |l| l.mask_loss));
    let (n0, n1) = (mean(first, |l| l.nce_loss), mean(last, |l| l.nce_loss));
    eprintln!("[train] 50 steps: mask {m0:.4} → {m1:.4}, InfoNCE {n0:.4} → {n1:.4} (means of steps 0–4 and 45–49)");
    // InfoNCE starts near ln(65) = 4.17 (65-way softmax).
    assert!((n0 - 65f64.ln()).abs() < 1.0, "initial InfoNCE {n0} far from ln 65");
    // Stated margins: mask BCE at least 30 % lower, InfoNCE at least 0.15 lower.
    assert!(m1 < 0.7 * m0, "mask loss {m0} → {m1}: less than 30 % lower");
    assert!(n1 < n0 - 0.15, "InfoNCE {n0} → {n1}: less than 0.15 lower");
    // The summary's first/last 10 % means agree with the log.
    assert!((s.first_mask_loss - mean(&log[..5], |l| l.mask_loss)).abs() < 1e-12);
    assert!((s.last_nce_loss - mean(&log[45..], |l| l.nce_loss)).abs() < 1e-12);
    for f in ["config.json", "log.jsonl", "loss.png", "checkpoint.safetensors", "member.safetensors"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let v = s.val.expect("a validation at the end");
    assert!(v.0.is_finite() && v.1.is_finite(), "validation losses {v:?}");
}

#[test]
fn same_seed_same_bytes_and_resume_continues_exactly() {
    let (a, cfg) = five_step_run();
    // Same seed, another folder: identical member and checkpoint (moments included) and losses.
    let b = common::tmp_dir("train_loop_five_again");
    run(&b, cfg, false);
    assert!(bytes(&a.join("member.safetensors")) == bytes(&b.join("member.safetensors")), "same seed, other member");
    assert!(bytes(&a.join("checkpoint.safetensors")) == bytes(&b.join("checkpoint.safetensors")), "checkpoints differ");
    let la: Vec<(f64, f64)> = read_log(a).iter().map(|l| (l.mask_loss, l.nce_loss)).collect();
    assert_eq!(la, read_log(&b).iter().map(|l| (l.mask_loss, l.nce_loss)).collect::<Vec<_>>());
    // Another seed: other weights (tensors compared, not just the metadata).
    let c = common::tmp_dir("train_loop_five_other_seed");
    run(&c, &TrainConfig { seed: cfg.seed ^ 1, ..cfg.clone() }, false);
    let (sa, sc) = (
        read_safetensors(a.join("member.safetensors")).expect("a"),
        read_safetensors(c.join("member.safetensors")).expect("c"),
    );
    assert_eq!(sa.keys().collect::<Vec<_>>(), sc.keys().collect::<Vec<_>>());
    let differ = sa.iter().filter(|(k, t)| sc[*k].data != t.data).count();
    assert!(differ > sa.len() / 2, "another seed changed only {differ} of {} tensors", sa.len());
    // 3 steps, then --resume to 5: the same bytes as the straight 5-step run.
    let r = common::tmp_dir("train_loop_resume");
    let s3 = run(&r, &TrainConfig { steps: 3, ..cfg.clone() }, false);
    assert_eq!(s3.steps_run, 3);
    let s5 = run(&r, cfg, true);
    assert_eq!(s5.steps_run, 2, "the resumed run takes the remaining 2 steps");
    assert!(bytes(&a.join("member.safetensors")) == bytes(&r.join("member.safetensors")), "resume ≠ straight run");
    assert!(bytes(&a.join("checkpoint.safetensors")) == bytes(&r.join("checkpoint.safetensors")), "checkpoints");
    assert_eq!(la, read_log(&r).iter().map(|l| (l.mask_loss, l.nce_loss)).collect::<Vec<_>>(), "log after resume");
    // A resume with other settings, or with nothing to resume, is refused with a clear error.
    let other = TrainConfig { optim: OptimConfig { lr_cnn: 2e-3, ..cfg.optim }, steps: 6, ..cfg.clone() };
    let e =
        train(ctx(), tiny_set(), &models_dir(), &r, &other, true, false).expect_err("changed lr refused").to_string();
    assert!(e.contains("--resume") && e.contains("checkpoint.safetensors") && e.contains("settings"), "{e}");
    let empty = common::tmp_dir("train_loop_resume_nothing");
    let e =
        train(ctx(), tiny_set(), &models_dir(), &empty, cfg, true, false).expect_err("nothing to resume").to_string();
    assert!(e.contains("--resume") && e.contains("no checkpoint"), "{e}");
}

/// The reference layout of a head output (mask plane, then H×W×12 queries pixel-major).
fn act_to_head(a: &Act) -> Vec<f64> {
    let p = a.h * a.w;
    let mut v: Vec<f64> = a.data[..p].to_vec();
    for px in 0..p {
        v.extend((0..12).map(|j| a.data[(1 + j) * p + px]));
    }
    v
}

#[test]
fn trained_member_loads_into_both_backends_which_agree() {
    let (dir, cfg) = five_step_run();
    let w = load_member(dir.join("member.safetensors")).expect("load trained member");
    assert_eq!(w.check_shape().expect("shape").width_label(), "1/8");
    // Training moved the BatchNorm running statistics (batch mode): the eval-mode path is not the identity.
    let bn = &w.encoder.conv1.bn;
    assert!(bn.mean.iter().any(|&m| m != 0.0) && bn.var.iter().any(|&v| v != 1.0), "running statistics untouched");
    // Two 64² crops of a dataset image (any side divisible by 32 runs; training used 32²), objects 0 and 2.
    let scene = first_scene(tiny_set());
    let im_id = *bop::read_scene_gt_info(scene.join("scene_gt_info.json")).expect("info").keys().next().expect("image");
    let img = image::open(bop::rgb_path(&scene, im_id).expect("rgb")).expect("rgb").to_rgb8();
    let res = 64;
    let inputs: Vec<Vec<f32>> = [(100, 60), (180, 120)]
        .iter()
        .map(|&(x, y)| normalize_rgb(&image::imageops::crop_imm(&img, x, y, 64, 64).to_image()))
        .collect();
    let crops: Vec<Crop> = inputs.iter().zip([0usize, 2]).map(|(i, o)| Crop { object: o, input: i }).collect();
    let gpu = Ensemble::new(ctx(), std::slice::from_ref(&w)).expect("WGSL ensemble");
    let gpu_out = gpu.forward(ctx(), &crops).expect("WGSL forward").read(ctx()).expect("read");
    let cpu = CpuEnsemble::new(std::slice::from_ref(&w)).expect("CPU ensemble");
    let cpu_out = cpu.forward(&crops).expect("CPU forward");
    for (c, crop) in crops.iter().enumerate() {
        let reference = act_to_head(&query_net(&w, crop.object, &Act::from_f32(3, res, res, crop.input)));
        let flat = |o: &posemble::nets::CropOutput| [o.mask_logits.clone(), o.query.clone()].concat();
        let (g, k) = (flat(&gpu_out[0][c]), flat(&cpu_out[0][c]));
        let (eg, ek) = (rel_l2(&g, &reference), rel_l2(&k, &reference));
        let gk = rel_l2(&g, &k.iter().map(|&v| v as f64).collect::<Vec<_>>());
        eprintln!("[backends] crop {c}: WGSL vs f64 {eg:.2e}, CPU vs f64 {ek:.2e}, WGSL vs CPU {gk:.2e}");
        assert!(eg <= 1e-4 && ek <= 1e-4 && gk <= 1e-4, "crop {c}: {eg:.2e} {ek:.2e} {gk:.2e}");
    }
    // The key nets too, on points in the normalised unit ball.
    let mut rng = posemble::rng::CounterRng::new(cfg.seed, [3, 0, 0]);
    let pts: Vec<f32> = (0..3 * 50).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
    for obj in 0..w.n_objects() {
        let reference = siren(&w.sirens[obj], &pts);
        let g = gpu.keys(ctx(), obj, &pts).expect("WGSL keys")[0].read(ctx()).expect("read");
        let k = cpu.keys(0, obj, &pts).expect("CPU keys");
        let (eg, ek) = (rel_l2(&g, &reference), rel_l2(&k, &reference));
        eprintln!("[backends] keys of object {obj}: WGSL vs f64 {eg:.2e}, CPU vs f64 {ek:.2e}");
        assert!(eg <= 1e-4 && ek <= 1e-4, "object {obj} keys: {eg:.2e} {ek:.2e}");
    }
}

#[test]
fn bad_options_name_the_option() {
    let ok = tiny_cfg(1, 5);
    ok.validate().expect("the tiny configuration is valid");
    TrainConfig { batch: 1, bn: BnTraining::Frozen, ..ok.clone() }.validate().expect("batch 1 with frozen BN");
    let cases: Vec<(TrainConfig, &str)> = vec![
        (TrainConfig { res_px: 48, ..ok.clone() }, "--res"),
        (TrainConfig { res_px: 0, ..ok.clone() }, "--res"),
        (TrainConfig { batch: 1, ..ok.clone() }, "--batch"),
        (TrainConfig { batch: 0, bn: BnTraining::Frozen, ..ok.clone() }, "--batch"),
        (TrainConfig { width: 0.3, ..ok.clone() }, "width"),
        (TrainConfig { siren_hidden: 0, ..ok.clone() }, "SIREN hidden"),
        (TrainConfig { n_pos: 0, ..ok.clone() }, "--n-pos"),
        (TrainConfig { steps: 0, ..ok.clone() }, "--steps"),
        (TrainConfig { key_noise: f64::NAN, ..ok.clone() }, "--key-noise"),
        (TrainConfig { optim: OptimConfig { lr_cnn: -1e-4, ..ok.optim }, ..ok.clone() }, "--lr-cnn"),
        (TrainConfig { checkpoint_every: 0, ..ok.clone() }, "--checkpoint-every"),
    ];
    for (cfg, want) in cases {
        let e = cfg.validate().err().unwrap_or_else(|| panic!("{want}: accepted")).to_string();
        assert!(e.contains(want), "error for {want}: {e}");
        // train() refuses it before touching the data.
        let e2 = train(
            ctx(),
            Path::new("/nonexistent"),
            &models_dir(),
            &common::tmp_dir("train_loop_bad_opt"),
            &cfg,
            false,
            false,
        )
        .expect_err("refused")
        .to_string();
        assert_eq!(e2, e);
    }
}

#[test]
fn unusable_training_data_gives_clear_errors_or_counted_skips() {
    // Every instance filtered out: the error names the split folder and the filters.
    let strict = TrainConfig {
        dataset: DatasetConfigSer { min_px_count_visib: 10_000_000, ..tiny_cfg(1, 2).dataset },
        ..tiny_cfg(1, 2)
    };
    let e = train(ctx(), tiny_set(), &models_dir(), &common::tmp_dir("train_loop_filtered"), &strict, false, false)
        .expect_err("nothing passes")
        .to_string();
    assert!(e.contains("train_pbr") && e.contains("no instance passes"), "{e}");
    // No split at all: an error naming the missing folder.
    let empty = common::tmp_dir("train_loop_no_split");
    let e =
        train(ctx(), &empty, &models_dir(), &common::tmp_dir("train_loop_no_split_out"), &tiny_cfg(1, 2), false, false)
            .expect_err("no split")
            .to_string();
    assert!(e.contains("train_pbr"), "{e}");
    // A missing mask_visib file: a counted skip, and training runs on the rest.
    let root = common::tmp_dir("train_loop_missing_mask");
    copy_dir(tiny_set(), &root);
    let scene = first_scene(&root);
    let info = bop::read_scene_gt_info(scene.join("scene_gt_info.json")).expect("gt info");
    let (im_id, gt_id) = info
        .iter()
        .flat_map(|(&im, v)| v.iter().enumerate().map(move |(g, i)| (im, g, i)))
        .find(|(_, _, i)| i.visib_fract >= 0.1 && i.px_count_visib >= 1024)
        .map(|(im, g, _)| (im, g))
        .expect("a passing instance");
    let mask = bop::mask_path(&scene, im_id, gt_id, true);
    std::fs::remove_file(&mask).unwrap_or_else(|e| panic!("{}: {e}", mask.display()));
    let cfg = TrainConfig { steps: 1, ..tiny_cfg(1, 1) };
    let s = train(ctx(), &root, &models_dir(), &common::tmp_dir("train_loop_missing_mask_out"), &cfg, false, false)
        .unwrap_or_else(|e| panic!("train with one mask missing: {e}"));
    assert_eq!(s.dataset.skipped_missing_mask, 1);
    assert_eq!(s.steps_run, 1);
}

/// The first scene folder of the set's train_pbr split.
fn first_scene(root: &Path) -> PathBuf {
    let mut scenes: Vec<PathBuf> =
        std::fs::read_dir(root.join("train_pbr")).expect("train_pbr").map(|e| e.expect("entry").path()).collect();
    scenes.sort();
    scenes.into_iter().next().expect("a scene")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let dst = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), &dst).expect("copy");
        }
    }
}

#[test]
fn cli_train_writes_every_output() {
    let out = common::tmp_dir("train_loop_cli");
    let set = tiny_set().to_str().expect("path").to_string();
    let models = models_dir().to_str().expect("path").to_string();
    let o = out.to_str().expect("path").to_string();
    let args = [
        "train",
        "--dataset",
        &set,
        "--models",
        &models,
        "--out",
        &o,
        "--seed",
        "3",
        "--width",
        "0.125",
        "--siren-hidden",
        "16",
        "--res",
        "32",
        "--batch",
        "2",
        "--steps",
        "3",
        "--n-pos",
        "32",
        "--n-neg",
        "32",
        "--warmup",
        "0",
        "--checkpoint-every",
        "2",
        "--val-every",
        "0",
        "--val-items",
        "2",
    ];
    let r = Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    let (stdout, stderr) = (String::from_utf8_lossy(&r.stdout), String::from_utf8_lossy(&r.stderr));
    assert_eq!(r.status.code(), Some(0), "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"));
    assert_eq!(v["summary"]["steps_run"], 3);
    assert!(stderr.contains("deviation from SurfEmb: width"), "{stderr}");
    for f in ["config.json", "log.jsonl", "loss.png", "checkpoint.safetensors", "member.safetensors"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert_eq!(read_log(&out).len(), 3);
    let cfg: TrainConfig = serde_json::from_slice(&bytes(&out.join("config.json"))).expect("config.json");
    assert_eq!((cfg.width, cfg.siren_hidden, cfg.res_px, cfg.batch, cfg.seed), (0.125, 16, 32, 2, 3));
    // A bad option: exit 1 and the option named.
    let bad = Command::new(env!("CARGO_BIN_EXE_posemble"))
        .args(["train", "--dataset", &set, "--out", &o, "--res", "48"])
        .output()
        .expect("run posemble");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(1), "{err}");
    assert!(err.contains("--res"), "{err}");
}

// ---- the loss values -------------------------------------------------------------------------------------------

/// A tensor on burn's CPU device in `dtype` (F32 is what the trainer uses).
fn tensor<const D: usize>(v: &[f64], shape: [usize; D], dtype: DType) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), (&Device::flex(), dtype))
}

fn value(t: Tensor<1>) -> f64 {
    t.cast(DType::F64).to_data().try_to_vec::<f64>().expect("f64")[0]
}

#[test]
fn loss_values_match_a_hand_computed_case() {
    // InfoNCE, 2 pixels, 2 negatives, 12-D. With 1 = (1, …, 1) and a = (1, −1, 1, −1, …):
    //   pixel 1: q = 1, k⁺ = 1/6, k⁻ = (1/12, a):   z = [2, 1, 0]    → log(e² + e¹ + e⁰) − 2 = 0.40760596…
    //   pixel 2: q = a·ln2/12, k⁺ = 1, same k⁻:     z = [0, 0, ln 2] → log(1 + 1 + 2) − 0   = ln 4
    // InfoNCE = mean = (log(e² + e + 1) − 2 + ln 4) / 2.
    let ones = [1.0; 12];
    let alt: Vec<f64> = (0..12).map(|i| if i % 2 == 0 { 1.0 } else { -1.0 }).collect();
    let scale = |v: &[f64], s: f64| v.iter().map(|x| x * s).collect::<Vec<f64>>();
    let q = [ones.to_vec(), scale(&alt, 2f64.ln() / 12.0)].concat();
    let kp = [scale(&ones, 1.0 / 6.0), ones.to_vec()].concat();
    let kn = [scale(&ones, 1.0 / 12.0), alt.clone()].concat();
    let want_nce = ((1f64.exp().powi(2) + 1f64.exp() + 1.0).ln() - 2.0 + 4f64.ln()) / 2.0;
    assert!((want_nce - 0.896_950_1).abs() < 1e-7, "hand arithmetic: {want_nce}");
    // Mask BCE, 6 pixels (ℓ, m): (0, 1) → ln 2; (ln 3, 1) → ln(1 + 1/3); (−ln 3, 0) → ln(4/3); (200, 0) and
    // (−200, 1) → capped at 100 (PyTorch clamps log at −100); (−200, 0) → log(1 + e^−200) ≈ 1e-87.
    let l3 = 3f64.ln();
    let logits = [0.0, l3, -l3, 200.0, -200.0, -200.0];
    let target = [1.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let want_bce = (2f64.ln() + 2.0 * (4.0f64 / 3.0).ln() + 2.0 * BCE_CAP) / 6.0;
    for (dtype, tol) in [(DType::F64, 1e-15), (DType::F32, 1e-6)] {
        let nce = value(info_nce(tensor(&q, [2, 12], dtype), tensor(&kp, [2, 12], dtype), tensor(&kn, [2, 12], dtype)));
        let bce = value(mask_bce(tensor(&logits, [1, 6], dtype), tensor(&target, [1, 6], dtype)));
        eprintln!("[loss] {dtype:?}: InfoNCE {nce} (hand {want_nce}), BCE {bce} (hand {want_bce})");
        assert!((nce - want_nce).abs() <= tol * want_nce, "{dtype:?} InfoNCE {nce} vs {want_nce}");
        assert!((bce - want_bce).abs() <= tol * want_bce, "{dtype:?} BCE {bce} vs {want_bce}");
    }
    // The host reference agrees: the InfoNCE pixels as one 1×2 crop with channel 0 = 0.
    let mut out = vec![0.0; 13 * 2];
    for (px, qv) in q.chunks(12).enumerate() {
        for (k, v) in qv.iter().enumerate() {
            out[(1 + k) * 2 + px] = *v;
        }
    }
    let crop =
        ReferenceCrop { out: &out, target: &[0.0, 0.0], positives: &[[0, 0], [0, 1]], keys_pos: &kp, keys_neg: &kn };
    let (_, nce) = reference_loss(&[crop], 1, 2);
    assert!((nce - want_nce).abs() < 1e-15, "reference InfoNCE {nce}");
    let mut out = vec![0.0; 13 * 6];
    out[..6].copy_from_slice(&logits);
    let crop = ReferenceCrop { out: &out, target: &target, positives: &[], keys_pos: &[], keys_neg: &[] };
    assert!((reference_loss(&[crop], 1, 6).0 - want_bce).abs() < 1e-15, "reference BCE");
}

#[test]
fn loss_matches_the_f64_reference_on_random_crops() {
    let seed = common::seed("loss_matches_the_f64_reference_on_random_crops");
    let mut rng = posemble::rng::CounterRng::new(seed, [1, 0, 0]);
    let (b, h, w, n, m) = (3, 8, 6, 16, 20);
    let mut uni = |lo: f64, hi: f64, k: usize| (0..k).map(|_| lo + (hi - lo) * rng.next_f64()).collect::<Vec<f64>>();
    let out = uni(-4.0, 4.0, b * 13 * h * w);
    let target: Vec<f64> = uni(0.0, 1.0, b * h * w).iter().map(|u| (*u < 0.4) as u32 as f64).collect();
    let kp = uni(-1.0, 1.0, b * n * 12);
    let kn = uni(-1.0, 1.0, b * m * 12);
    let px = uni(0.0, 1.0, b * n * 2);
    let positives: Vec<Vec<[u32; 2]>> = (0..b)
        .map(|c| {
            (0..n)
                .map(|i| [(px[(c * n + i) * 2] * h as f64) as u32, (px[(c * n + i) * 2 + 1] * w as f64) as u32])
                .collect()
        })
        .collect();
    let p = 13 * h * w;
    let crops: Vec<ReferenceCrop> = (0..b)
        .map(|c| ReferenceCrop {
            out: &out[c * p..(c + 1) * p],
            target: &target[c * h * w..(c + 1) * h * w],
            positives: &positives[c],
            keys_pos: &kp[c * n * 12..(c + 1) * n * 12],
            keys_neg: &kn[c * m * 12..(c + 1) * m * 12],
        })
        .collect();
    let (want_bce, want_nce) = reference_loss(&crops, h, w);
    // The trainer's composition: BCE over [B, H·W] logits, InfoNCE per crop through gather_queries, averaged.
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
        let o = tensor(&out, [b, 13, h, w], dtype);
        let bce = value(mask_bce(o.clone().narrow(1, 0, 1).reshape([b, h * w]), tensor(&target, [b, h * w], dtype)));
        let mut nce = 0.0;
        for c in 0..b {
            let q = gather_queries(o.clone().narrow(0, c, 1).reshape([13, h, w]), &positives[c]);
            let kp = tensor(&kp[c * n * 12..(c + 1) * n * 12], [n, 12], dtype);
            nce += value(info_nce(q, kp, tensor(&kn[c * m * 12..(c + 1) * m * 12], [m, 12], dtype))) / b as f64;
        }
        eprintln!("[loss] {dtype:?}: BCE {bce} vs {want_bce}, InfoNCE {nce} vs {want_nce}");
        assert!((bce - want_bce).abs() <= tol * want_bce, "{dtype:?} BCE {bce} vs reference {want_bce}");
        assert!((nce - want_nce).abs() <= tol * want_nce, "{dtype:?} InfoNCE {nce} vs reference {want_nce}");
    }
}
