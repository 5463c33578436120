//! The ten shipped members (assets/members, issue 14): they load, carry the training config that made them (seed k
//! for member k, the same settings otherwise), fit the 40 MB budget, differ from each other, run on the CPU
//! backend, the WGSL networks and the f64 reference within 1e-4 relative L2 (trained weights, not an
//! initialisation), and `posemble demo` runs them by default, labelled as real networks.

use crate::{common, gpu_shared::ctx};
use posemble::nets::cpu::{self, rel_l2, Act};
use posemble::nets::cpu_backend::CpuEnsemble;
use posemble::nets::weights::{load_member, member_paths, MemberWeights, NetShape, EMB_DIM};
use posemble::nets::{Crop, Ensemble};
use posemble::rng::CounterRng;
use serde_json::Value;
use std::path::PathBuf;

/// The members' budget in the issue: 40 MB in all.
const BUDGET_BYTES: u64 = 40_000_000;
const MEMBERS: usize = 10;
/// The settings every member shares (assets/SOURCES.md): w = 1/8, SIREN 64, 64-px crops, 1200 steps.
const WIDTH: f64 = 0.125;
const SIREN_HIDDEN: usize = 64;
const RES_PX: usize = 64;
const STEPS: u64 = 1200;

fn shipped() -> Vec<PathBuf> {
    member_paths(&[common::asset("members")]).expect("assets/members holds the shipped members")
}

/// The `__metadata__` of a safetensors file, read from its header (8-byte little-endian length, then JSON).
fn metadata(path: &std::path::Path) -> serde_json::Map<String, Value> {
    let bytes = std::fs::read(path).expect("member file");
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).expect("header JSON");
    header["__metadata__"].as_object().expect("metadata").clone()
}

#[test]
fn ten_members_load_with_their_training_config_fit_the_budget_and_differ() {
    let paths = shipped();
    assert_eq!(paths.len(), MEMBERS, "{paths:?}");
    let total: u64 = paths.iter().map(|p| std::fs::metadata(p).expect("size").len()).sum();
    assert!(total <= BUDGET_BYTES, "{total} bytes > {BUDGET_BYTES}");
    let n_objects =
        posemble::io::models::ModelSet::load(common::asset("models/tless_like")).expect("models").ids().len();
    let mut members: Vec<MemberWeights> = Vec::new();
    let mut configs: Vec<Value> = Vec::new();
    for (k, p) in paths.iter().enumerate() {
        assert_eq!(p.file_name().and_then(|n| n.to_str()), Some(format!("member_s{k}.safetensors").as_str()));
        let m = load_member(p).expect("loads");
        assert_eq!(m.net_shape(), NetShape::from_width(WIDTH, SIREN_HIDDEN).expect("shape"), "{p:?}");
        assert_eq!(m.n_objects(), n_objects, "{p:?}: one decoder and key net per shipped part");
        let meta = metadata(p);
        assert_eq!(meta["posemble.train.steps"], STEPS.to_string(), "{p:?}");
        let cfg: Value = serde_json::from_str(meta["posemble.train.config"].as_str().expect("config")).expect("JSON");
        assert_eq!(cfg["seed"], k as u64, "{p:?}: member k is seed k");
        assert_eq!((cfg["width"].as_f64(), cfg["res_px"].as_u64()), (Some(WIDTH), Some(RES_PX as u64)), "{p:?}");
        assert_eq!(cfg["steps"], STEPS, "{p:?}");
        // The same settings as member 0 but the seed.
        let mut same = cfg.clone();
        same["seed"] = Value::from(0);
        match configs.first() {
            Some(first) => assert_eq!(&same, first, "{p:?}: settings differ from member 0's beyond the seed"),
            None => configs.push(same),
        }
        members.push(m);
    }
    // Different initialisations and data orders give different weights: every pair differs in the stem conv.
    for i in 0..MEMBERS {
        for j in i + 1..MEMBERS {
            let (a, b) = (&members[i].encoder.conv1.conv.w, &members[j].encoder.conv1.conv.w);
            let rel = rel_l2(a, &b.iter().map(|&v| v as f64).collect::<Vec<_>>());
            assert!(rel > 0.1, "members {i} and {j}: stem weights rel L2 {rel:.3}");
        }
    }
}

#[test]
fn a_shipped_member_agrees_on_cpu_wgsl_and_the_f64_reference() {
    const TOL: f64 = 1e-4;
    let m = load_member(&shipped()[3]).expect("member 3");
    let mut rng = CounterRng::new(common::seed("shipped_member_agreement"), [RES_PX as u32, 0, 0]);
    let x: Vec<f32> = (0..3 * RES_PX * RES_PX).map(|_| (rng.next_f64() * 4.0 - 2.0) as f32).collect();
    let crops = [Crop { object: 1, input: &x }];
    let want = cpu::query_net(&m, 1, &Act::from_f32(3, RES_PX, RES_PX, &x));
    let p = RES_PX * RES_PX;
    let want_mask = &want.data[..p];
    let want_q: Vec<f64> =
        (0..p).flat_map(|px| (0..EMB_DIM).map(move |j| (px, j))).map(|(px, j)| want.data[(1 + j) * p + px]).collect();
    let cpu_out = CpuEnsemble::new(std::slice::from_ref(&m)).expect("cpu").forward(&crops).expect("cpu forward");
    let gpu_out = Ensemble::new(ctx(), std::slice::from_ref(&m))
        .expect("wgsl")
        .forward(ctx(), &crops)
        .expect("wgsl forward")
        .read(ctx())
        .expect("read");
    for (what, o) in [("cpu", &cpu_out[0][0]), ("wgsl", &gpu_out[0][0])] {
        let (em, eq) = (rel_l2(&o.mask_logits, want_mask), rel_l2(&o.query, &want_q));
        eprintln!("shipped member 3, {what} vs f64: mask {em:.1e}, queries {eq:.1e}");
        assert!(em <= TOL && eq <= TOL, "{what} vs f64: mask {em:.2e}, queries {eq:.2e}");
    }
    let as64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let (c, g) = (&cpu_out[0][0], &gpu_out[0][0]);
    assert!(rel_l2(&c.query, &as64(&g.query)) <= TOL && rel_l2(&c.mask_logits, &as64(&g.mask_logits)) <= TOL);
    // A trained mask head is not constant: the logits spread over more than 1 (a fresh one sits near 0).
    let (lo, hi) = want_mask.iter().fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(hi - lo > 1.0, "mask logits span {lo:.3}..{hi:.3}");
    // Keys: CPU backend and WGSL against the f64 SIREN.
    let pts: Vec<f32> = (0..3 * 200).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect();
    let want_k = cpu::siren(&m.sirens[1], &pts);
    let cpu_k = CpuEnsemble::new(std::slice::from_ref(&m)).expect("cpu").keys(0, 1, &pts).expect("cpu keys");
    let gpu_k = Ensemble::new(ctx(), std::slice::from_ref(&m)).expect("wgsl").keys(ctx(), 1, &pts).expect("keys");
    let gpu_k = gpu_k[0].read(ctx()).expect("read");
    assert!(rel_l2(&cpu_k, &want_k) <= TOL, "cpu keys");
    assert!(rel_l2(&gpu_k, &want_k) <= TOL, "wgsl keys");
}

#[test]
fn demo_runs_the_shipped_real_ensemble_by_default_and_says_so() {
    let dir = common::tmp_dir("shipped_demo");
    let out = dir.join("demo");
    let o = out.to_str().expect("path");
    let args =
        ["demo", "--images", "1", "--hypotheses", "100", "--samples", "1000", "--no-vsd", "--no-refine", "--out", o];
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("runs");
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    let v: Value = serde_json::from_slice(&run.stdout).expect("JSON on a pipe");
    let label = v["ensemble_label"].as_str().expect("label");
    assert!(label.starts_with("REAL trained networks: 10 members"), "{label}");
    assert!(err.contains("REAL trained networks") && err.contains("BOP AR per member"), "{err}");
    let members = v["bop"]["members"].as_array().expect("per-member AR");
    assert_eq!(members.len(), MEMBERS);
    // Without VSD, AR is undefined (null); the MSPD and MSSD recalls are numbers in [0, 1].
    let recall = |m: &Value, k: &str| m[k].as_f64().is_some_and(|a| (0.0..=1.0).contains(&a));
    assert!(members.iter().all(|m| recall(m, "AR_MSPD") && recall(m, "AR_MSSD") && m["AR"].is_null()), "{members:?}");
    assert!(v["calibration"].as_array().expect("ucs").iter().any(|d| d["domain"] == "all"));
    assert!(out.join("run/members/member_09.csv").is_file());
}
