//! Sharded dataset runs (`infer --shard I/N`, `merge`, `report`) and `estimate-outputs`, on a 4-image synthetic
//! set (2 scenes × 2 images, 160×120, 2 objects each) with a 3-member simulated ensemble, 48 px crops, 64
//! hypotheses and no refinement, so a whole run takes seconds on lavapipe.
//!
//! "Byte for byte" as the determinism test means it: every byte of every file, except the wall-clock fields by
//! design (`time_s` and `timings` of each images.jsonl line, the BOP19 CSVs' `time` column), which differ between
//! any two runs, single-process ones included. Where no clock is involved the check is exact: run.json; the merged
//! images.jsonl is its shards' lines, byte for byte; and a merged folder resumed as the single run runs no image
//! and leaves every byte as it was.

use crate::common;
use crate::gpu_shared::ctx;
use posemble::engine::runner::{
    finished_run, merge_runs, run_dataset, run_dataset_shard, DetectionSource, RunConfig, Shard,
};
use posemble::engine::{Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::io::models::ModelSet;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const MEMBERS: usize = 3;
const SEED: u64 = 31;

/// 2 scenes × 2 images of the shipped T-LESS-like parts at 160×120 (LM-O's K scaled by ¼), written once.
fn dataset() -> &'static PathBuf {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        use posemble::synth::{synthesize, SynthConfig};
        let dir = common::tmp_dir("shards_dataset");
        let models = ModelSet::load(common::asset("models/tless_like")).expect("models");
        let mut cfg = SynthConfig { scenes: 2, images_per_scene: 2, seed: 7, ..Default::default() };
        cfg.scene.objects_per_image = (2, 2);
        let (k, s) = (cfg.scene.k, 0.25);
        cfg.scene.k =
            posemble::Intrinsics::new(k.fx * s, k.fy * s, (k.cx + 0.5) * s - 0.5, (k.cy + 0.5) * s - 0.5).expect("K");
        cfg.scene.width = 160;
        cfg.scene.height = 120;
        synthesize(ctx(), crate::gpu_shared::renderer(), &models, &cfg, &dir, |_, _| {}).expect("synth");
        dir
    })
}

fn engine() -> Engine<'static> {
    let models = ModelSet::load(dataset().join("models")).expect("models");
    let mut c = EngineConfig::default();
    c.crop.res_px = 48;
    c.surface_samples = 300;
    c.estimator.n_hyp = 64;
    c.estimator.refine = false;
    c.estimator.seed = SEED;
    c.seed = SEED;
    let sim = SimulatedEnsemble { members: MEMBERS, sigma: 0.2, seed: SEED, ..Default::default() };
    Engine::new(ctx(), &models, MemberSource::Simulated(sim), c).expect("engine")
}

fn config(out: &Path, tag: &str) -> RunConfig {
    RunConfig {
        dataset: dataset().clone(),
        split: "test".into(),
        detections: DetectionSource::GtCrops,
        out: out.to_path_buf(),
        max_images: None,
        use_depth: false,
        fingerprint: serde_json::json!({ "test": "shards", "tag": tag }),
    }
}

fn shard(s: &str) -> Shard {
    s.parse().expect("shard")
}

/// The single-process run and the runs of 2 and 3 shards, made once (folders the tests only read; a test that
/// changes one works on a copy).
struct Runs {
    single: PathBuf,
    two: Vec<PathBuf>,
    three: Vec<PathBuf>,
}

fn runs() -> &'static Runs {
    static R: OnceLock<Runs> = OnceLock::new();
    R.get_or_init(|| {
        let e = engine();
        let root = common::tmp_dir("shards_runs");
        let t0 = std::time::Instant::now();
        let single = root.join("single");
        let s = run_dataset(&e, &config(&single, "a"), |_, _, _| {}).expect("single run");
        assert_eq!((s.images, s.images_run_now), (4, 4));
        eprintln!("[shards] single run {:.1} s", t0.elapsed().as_secs_f64());
        let of = |n: u32| -> Vec<PathBuf> {
            (0..n)
                .map(|i| {
                    let dir = root.join(format!("shard_{i}_of_{n}"));
                    let s = run_dataset_shard(&e, &config(&dir, "a"), Shard::new(i, n).expect("shard"), |_, _, _| {})
                        .expect("shard run");
                    assert_eq!(s.images, (4 + (n - 1 - i) as usize) / n as usize, "shard {i}/{n}");
                    dir
                })
                .collect()
        };
        let (two, three) = (of(2), of(3));
        eprintln!("[shards] single + 5 shard runs {:.1} s", t0.elapsed().as_secs_f64());
        Runs { single, two, three }
    })
}

/// Every file under `root`, by relative path.
fn tree(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(p) = stack.pop() {
        if p.is_dir() {
            for e in std::fs::read_dir(&p).expect("read dir") {
                stack.push(e.expect("entry").path());
            }
        } else {
            let rel = p.strip_prefix(root).expect("under root").to_string_lossy().into_owned();
            out.insert(rel, std::fs::read(&p).expect("read"));
        }
    }
    out
}

fn copy_dir(from: &Path, to: &Path) {
    for (rel, bytes) in tree(from) {
        let p = to.join(rel);
        std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
        std::fs::write(p, bytes).expect("write");
    }
}

/// The wall-clock fields masked (see the module doc): `time_s`/`timings` of JSON lines, a BOP19 CSV's last
/// column, and the BOP reports' `bop19_average_time_per_image`. Everything else is kept byte for byte.
fn masked(rel: &str, bytes: &[u8]) -> Vec<u8> {
    let text = String::from_utf8_lossy(bytes);
    if rel.ends_with(".csv") {
        let lines = text.lines().map(|l| match (l.starts_with("scene_id"), l.rfind(',')) {
            (false, Some(i)) => format!("{},<time>", &l[..i]),
            _ => l.to_string(),
        });
        return lines.collect::<Vec<_>>().join("\n").into_bytes();
    }
    if rel.ends_with(".jsonl") {
        let lines = text.lines().map(|l| {
            let mut v: Value = serde_json::from_str(l).expect("a JSON line");
            v["time_s"] = Value::Null;
            v["timings"] = Value::Null;
            v.to_string()
        });
        return lines.collect::<Vec<_>>().join("\n").into_bytes();
    }
    if rel.ends_with(".json") && rel.starts_with("bop") {
        let lines = text.lines().map(|l| if l.contains("\"bop19_average_time_per_image\"") { "<time>" } else { l });
        return lines.collect::<Vec<_>>().join("\n").into_bytes();
    }
    bytes.to_vec()
}

/// The files of `a` and `b` that differ (masked), or exist in one only; `skip`: files compared elsewhere.
fn differences(a: &Path, b: &Path, skip: &[&str]) -> Vec<String> {
    let (ta, tb) = (tree(a), tree(b));
    assert!(!ta.is_empty(), "{} is empty", a.display());
    let names: std::collections::BTreeSet<&String> = ta.keys().chain(tb.keys()).collect();
    let mut out = Vec::new();
    for n in names.into_iter().filter(|n| !skip.contains(&n.as_str())) {
        match (ta.get(n), tb.get(n)) {
            (Some(x), Some(y)) if masked(n, x) == masked(n, y) => {}
            (Some(_), Some(_)) => out.push(format!("{n}: differs")),
            _ => out.push(format!("{n}: only in one")),
        }
    }
    out
}

fn err_of<T: std::fmt::Debug>(r: posemble::Result<T>) -> String {
    format!("{:#}", r.expect_err("should be an error"))
}

fn assert_mentions(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "expected {p:?} in: {msg}");
    }
}

#[test]
fn two_and_three_shards_merge_into_the_single_runs_folder() {
    let r = runs();
    let root = common::tmp_dir("shards_merge");
    let single = tree(&r.single);
    assert_eq!(
        single.keys().map(String::as_str).collect::<Vec<_>>(),
        [
            "ensemble_mean.csv",
            "images.jsonl",
            "members/member_00.csv",
            "members/member_01.csv",
            "members/member_02.csv",
            "run.json"
        ]
    );
    // The shards split the run's order (sorted by scene, image): shard i/N has positions i, i + N, ….
    let order: Vec<(u64, u64)> = String::from_utf8_lossy(&single["images.jsonl"])
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).expect("line"))
        .map(|v| (v["scene_id"].as_u64().expect("scene"), v["im_id"].as_u64().expect("im")))
        .collect();
    assert_eq!(order, [(1, 1), (1, 2), (2, 1), (2, 2)]);
    for (i, dir) in r.three.iter().enumerate() {
        let text = std::fs::read_to_string(dir.join("images.jsonl")).expect("shard lines");
        let ids: Vec<(u64, u64)> = text
            .lines()
            .map(|l| serde_json::from_str::<Value>(l).expect("line"))
            .map(|v| (v["scene_id"].as_u64().expect("s"), v["im_id"].as_u64().expect("i")))
            .collect();
        let want: Vec<(u64, u64)> = order.iter().copied().skip(i).step_by(3).collect();
        assert_eq!(ids, want, "shard {i}/3");
    }
    for (name, dirs) in [("two", r.two.clone()), ("three", r.three.iter().rev().cloned().collect())] {
        let out = root.join(name);
        let t0 = std::time::Instant::now();
        let m = merge_runs(&dirs, &out).expect("merge");
        eprintln!("[shards] merge of {} shards {:.3} s", dirs.len(), t0.elapsed().as_secs_f64());
        assert_eq!((m.run.images, m.run.detections, m.lines_left_out), (4, 8, 0));
        assert_eq!(m.shards.iter().map(|s| s.images).sum::<usize>(), 4);
        // Every file of the single run, nothing else; run.json exactly.
        let diffs = differences(&r.single, &out, &[]);
        assert!(diffs.is_empty(), "{name} shards merged vs the single run: {diffs:?}");
        let merged = tree(&out);
        assert_eq!(merged["run.json"], single["run.json"], "run.json, exactly");
        // The merged lines are the shards' lines, exactly, in the run's order.
        let mut by_image: BTreeMap<(u64, u64), String> = BTreeMap::new();
        for d in &dirs {
            for l in std::fs::read_to_string(d.join("images.jsonl")).expect("lines").lines() {
                let v: Value = serde_json::from_str(l).expect("line");
                by_image.insert((v["scene_id"].as_u64().expect("s"), v["im_id"].as_u64().expect("i")), l.to_string());
            }
        }
        let want: String = order.iter().map(|k| format!("{}\n", by_image[k])).collect();
        assert_eq!(String::from_utf8_lossy(&merged["images.jsonl"]), want, "{name}: lines as the shards wrote them");
        // A merged folder is a finished single run: resuming it runs nothing and rewrites the same bytes.
        let s = run_dataset(&engine(), &config(&out, "a"), |_, _, _| {}).expect("resume the merged folder");
        assert_eq!((s.images_resumed, s.images_run_now), (4, 0));
        assert_eq!(tree(&out), merged, "{name}: the single run's writer gives the merged bytes");
        // Merging again into the same folder is the same merge.
        merge_runs(&dirs, &out).expect("merge again");
        assert_eq!(tree(&out), merged);
    }
    // The reports read a merged folder as a finished run; a shard's folder is refused.
    let fin = finished_run(&root.join("two")).expect("finished run");
    assert_eq!((fin.summary.images, fin.summary.member_csvs.len(), fin.split.as_str()), (4, MEMBERS, "test"));
    assert_eq!(fin.dataset, std::fs::canonicalize(dataset()).expect("canonical"));
    assert_mentions(&err_of(finished_run(&r.two[1])), &["shard 1/2", "merge the shards first"]);
}

#[test]
fn merge_refuses_mixed_runs_overlaps_gaps_and_running_shards() {
    let r = runs();
    let root = common::tmp_dir("shards_merge_errors");
    let out = root.join("out");
    let s = |p: &Path| p.display().to_string();
    // The same shard twice.
    let e = err_of(merge_runs(&[r.two[0].clone(), r.two[0].clone()], &out));
    assert_mentions(&e, &["holds shard 0/2", "give each shard once"]);
    // Two shardings mixed: 1/3's images overlap those of 0/2 and 1/2.
    let e = err_of(merge_runs(&[r.two[0].clone(), r.two[1].clone(), r.three[1].clone()], &out));
    assert_mentions(&e, &["images.jsonl", "line 1", "is also in", &s(&r.two[1]), "no image may be in two shards"]);
    // Missing images: shard 2/3 not given, named with its images.
    let e = err_of(merge_runs(&r.three[..2], &out));
    assert_mentions(&e, &["1 of the run's 4 images", "scene 2 image 1", "shard 2/3, not given"]);
    // A shard interrupted after its first image (its last line cut mid-write): named as not yet run.
    let cut = root.join("cut");
    copy_dir(&r.two[1], &cut);
    let text = std::fs::read_to_string(cut.join("images.jsonl")).expect("lines");
    let first = text.lines().next().expect("a line");
    std::fs::write(cut.join("images.jsonl"), format!("{first}\n{{\"scene_id\": 2, \"im_")).expect("cut");
    let e = err_of(merge_runs(&[r.two[0].clone(), cut.clone()], &out));
    assert_mentions(&e, &["1 of the run's 4 images", "scene 2 image 2", "shard 1/2 in", &s(&cut), "not yet run"]);
    // A shard a run is still writing.
    let locked = root.join("locked");
    copy_dir(&r.two[1], &locked);
    std::fs::write(locked.join("run.lock"), "1\n").expect("lock");
    assert_mentions(&err_of(merge_runs(&[r.two[0].clone(), locked.clone()], &out)), &["run.lock", "is writing"]);
    // Another configuration: the field and both run.json files are named.
    let other = root.join("other");
    let shard1 = shard("1/2");
    run_dataset_shard(&engine(), &config(&other, "b"), shard1, |_, _, _| {}).expect("shard of another run");
    let e = err_of(merge_runs(&[r.two[0].clone(), other.clone()], &out));
    assert_mentions(&e, &[&s(&other.join("run.json")), "engine.tag", "\"b\" here but \"a\" in", "one configuration"]);
    // Other --max-images: the run's image lists differ (shard.json's `images`).
    let fewer = root.join("fewer");
    let mut c = config(&fewer, "a");
    c.max_images = Some(3);
    run_dataset_shard(&engine(), &c, shard1, |_, _, _| {}).expect("shard with max_images");
    let e = err_of(merge_runs(&[r.two[0].clone(), fewer.clone()], &out));
    assert_mentions(&e, &[&s(&fewer.join("shard.json")), "images", "--max-images"]);
    // A damaged shard.json: an impossible shard, or one that is not run.json's.
    let damaged = root.join("damaged");
    copy_dir(&r.two[1], &damaged);
    let shard_json = |shard: &str| format!(r#"{{"images":[[1,1],[1,2],[2,1],[2,2]],"members":3,"shard":{shard}}}"#);
    std::fs::write(damaged.join("shard.json"), shard_json(r#"{"count":2,"index":3}"#)).expect("write");
    let e = err_of(merge_runs(&[r.two[0].clone(), damaged.clone()], &out));
    assert_mentions(&e, &[&s(&damaged.join("shard.json")), "the index I must be below the count N"]);
    std::fs::write(damaged.join("shard.json"), shard_json(r#"{"count":2,"index":0}"#)).expect("write");
    let e = err_of(merge_runs(std::slice::from_ref(&damaged), &out));
    assert_mentions(&e, &[&s(&damaged.join("run.json")), "shard", "mixes two runs"]);
    // Not a shard: a whole run needs no merge; not a run folder at all.
    assert_mentions(
        &err_of(merge_runs(std::slice::from_ref(&r.single), &out)),
        &["shard.json", "not a shard's folder"],
    );
    assert_mentions(&err_of(merge_runs(&[root.join("nothing")], &out)), &["nothing", "no run.json"]);
    // The output may not be a shard folder, nor hold another run.
    assert_mentions(&err_of(merge_runs(&r.two, &r.two[0])), &["one of the shard folders"]);
    let foreign = root.join("foreign");
    copy_dir(&other, &foreign);
    std::fs::remove_file(foreign.join("shard.json")).expect("rm");
    assert_mentions(&err_of(merge_runs(&r.two, &foreign)), &["holds another run", "engine.tag"]);
    assert!(!out.exists(), "nothing written by a refused merge");
}

#[test]
fn a_shard_resumes_its_own_images_and_keeps_to_its_folder() {
    let r = runs();
    let root = common::tmp_dir("shards_resume");
    let e = engine();
    // A shard killed after its first image: the rerun runs only the rest and ends as the uninterrupted shard.
    let dir = root.join("killed");
    copy_dir(&r.three[0], &dir);
    let text = std::fs::read_to_string(dir.join("images.jsonl")).expect("lines");
    let first = text.lines().next().expect("line");
    std::fs::write(dir.join("images.jsonl"), format!("{first}\n")).expect("cut");
    std::fs::write(dir.join("run.lock"), "4194303999\n").expect("a stale lock (no such pid)");
    let s = run_dataset_shard(&e, &config(&dir, "a"), shard("0/3"), |_, _, _| {}).expect("resume");
    assert_eq!((s.images, s.images_resumed, s.images_run_now), (2, 1, 1));
    assert!(differences(&r.three[0], &dir, &[]).is_empty(), "{:?}", differences(&r.three[0], &dir, &[]));
    assert!(std::fs::read_to_string(dir.join("images.jsonl")).expect("lines").starts_with(first));
    // Another shard, or the whole run, in this shard's folder is refused, naming run.json and the field.
    let e1 = err_of(run_dataset_shard(&e, &config(&dir, "a"), shard("1/3"), |_, _, _| {}));
    assert_mentions(&e1, &["run.json", "different configuration", "shard.index"]);
    let e2 = err_of(run_dataset(&e, &config(&dir, "a"), |_, _, _| {}));
    assert_mentions(&e2, &["run.json", "shard: {\"count\":3,\"index\":0} there, (absent) now"]);
    // A line of another shard's image in a shard folder is named on resume.
    let foreign = root.join("foreign");
    copy_dir(&r.three[0], &foreign);
    let other = std::fs::read_to_string(r.three[1].join("images.jsonl")).expect("lines");
    let mut text = std::fs::read_to_string(foreign.join("images.jsonl")).expect("lines");
    text.push_str(other.lines().next().expect("line"));
    text.push('\n');
    std::fs::write(foreign.join("images.jsonl"), text).expect("write");
    let e3 = err_of(run_dataset_shard(&e, &config(&foreign, "a"), shard("0/3"), |_, _, _| {}));
    assert_mentions(&e3, &["line 3", "not an image of this run shard 0/3"]);
    // More shards than images: the empty shards merge too.
    let many: Vec<PathBuf> = (0..6)
        .map(|i| {
            let d = root.join(format!("of6_{i}"));
            let s = run_dataset_shard(&e, &config(&d, "a"), Shard::new(i, 6).expect("shard"), |_, _, _| {});
            assert_eq!(s.expect("shard").images, usize::from(i < 4));
            d
        })
        .collect();
    merge_runs(&many, &root.join("merged6")).expect("merge of 6");
    assert!(differences(&r.single, &root.join("merged6"), &[]).is_empty());
}

#[test]
fn shard_arguments_and_environments_parse_or_name_the_problem() {
    assert_eq!(shard("2/5"), Shard::new(2, 5).expect("2/5"));
    assert!(shard("0/1").is_whole());
    for (bad, says) in [
        ("3/2", "index I must be below the count N"),
        ("2/2", "below the count"),
        ("0/0", "the count N must be in 1..="),
        ("a/2", "the index I \"a\" is not a non-negative integer"),
        ("-1/2", "is not a non-negative integer"),
        ("1", "expected I/N"),
        ("1/2/3", "the count N \"2/3\""),
        ("0/1000001", "1..=1000000"),
    ] {
        let e = bad.parse::<Shard>().expect_err(bad).to_string();
        assert!(e.contains(says), "{bad}: {e}");
    }
    let s = shard("1/3");
    assert_eq!(s.select(&[10, 11, 12, 13, 14, 15, 16]), [11, 14]);
    let env = |vars: &[(&str, &str)]| {
        let m: BTreeMap<String, String> = vars.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        Shard::from_env(move |k| m.get(k).cloned()).map(|(s, from)| (s.to_string(), from))
    };
    let ok = |vars: &[(&str, &str)]| env(vars).expect("a shard");
    assert_eq!(ok(&[("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_COUNT", "4")]).0, "3/4");
    let slurm_from_1 =
        ok(&[("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_MIN", "1"), ("SLURM_ARRAY_TASK_COUNT", "4")]);
    assert_eq!(slurm_from_1, ("2/4".into(), "SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT".into()));
    assert_eq!(ok(&[("JOB_COMPLETION_INDEX", "1"), ("POSEMBLE_SHARD_COUNT", "3")]).0, "1/3");
    // The explicit pair wins over a scheduler's.
    let both = [("POSEMBLE_SHARD_INDEX", "0"), ("POSEMBLE_SHARD_COUNT", "2"), ("SLURM_ARRAY_TASK_ID", "1")];
    assert_eq!(ok(&both), ("0/2".into(), "POSEMBLE_SHARD_INDEX/POSEMBLE_SHARD_COUNT".into()));
    for (vars, says) in [
        (&[("SLURM_ARRAY_TASK_ID", "1")][..], "SLURM_ARRAY_TASK_COUNT: not set"),
        (&[("JOB_COMPLETION_INDEX", "1")][..], "POSEMBLE_SHARD_COUNT: not set (JOB_COMPLETION_INDEX is)"),
        (&[("JOB_COMPLETION_INDEX", "x1"), ("POSEMBLE_SHARD_COUNT", "2")][..], "JOB_COMPLETION_INDEX: \"x1\""),
        (&[("JOB_COMPLETION_INDEX", "2"), ("POSEMBLE_SHARD_COUNT", "2")][..], "below the count"),
        (
            &[("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "3"), ("SLURM_ARRAY_TASK_STEP", "2")][..],
            "SLURM_ARRAY_TASK_STEP: 2",
        ),
        (&[][..], "none of POSEMBLE_SHARD_INDEX, SLURM_ARRAY_TASK_ID"),
    ] {
        let e = env(vars).expect_err("no shard").to_string();
        assert!(e.contains(says), "{vars:?}: {e}");
    }
}

fn posemble(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_posemble"));
    cmd.args(args);
    for k in ["POSEMBLE_SHARD_INDEX", "POSEMBLE_SHARD_COUNT", "SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"] {
        cmd.env_remove(k);
    }
    cmd.envs(env.iter().copied());
    let out = cmd.output().expect("run posemble");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.code().unwrap_or(-1), text(&out.stdout), text(&out.stderr))
}

#[test]
fn cli_shards_from_flag_and_environment_merge_and_report_as_the_single_run() {
    let root = common::tmp_dir("shards_cli");
    let ds = dataset().to_str().expect("utf-8").to_string();
    let p = |name: &str| root.join(name).to_str().expect("utf-8").to_string();
    let engine_args = [
        "--simulated",
        "--members",
        "3",
        "--res",
        "48",
        "--hypotheses",
        "64",
        "--samples",
        "300",
        "--no-refine",
        "--seed",
        "5",
        "--gt-crops",
        "--dataset",
        &ds,
    ];
    let run = |out: &str, extra: &[&str], env: &[(&str, &str)]| {
        let mut args = vec!["estimate", "--out", out];
        args.extend(engine_args);
        args.extend(extra);
        let t0 = std::time::Instant::now();
        let (code, stdout, err) = posemble(&args, env);
        eprintln!("[shards] posemble {extra:?} {env:?} {:.1} s", t0.elapsed().as_secs_f64());
        assert_eq!(code, 0, "{args:?}: {err}");
        serde_json::from_str::<Value>(&stdout).expect("JSON")
    };
    run(&p("single"), &[], &[]);
    let v0 = run(&p("s0"), &["--shard", "0/2"], &[]);
    assert_eq!((v0["shard"].as_str(), v0["run"]["images"].as_u64()), (Some("0/2"), Some(2)));
    let v1 = run(&p("s1"), &["--shard-from-env"], &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "2")]);
    assert_eq!(v1["shard"].as_str(), Some("1/2"));
    assert_eq!(v1["shard_from"].as_str(), Some("SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT"));
    // infer on a shard writes no reports, and says why.
    let s0 = p("s0");
    let mut args = vec!["infer", "--out", &s0, "--shard", "0/2", "--no-vsd"];
    args.extend(engine_args);
    let (code, stdout, err) = posemble(&args, &[]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("skipped: shard 0/2 holds part of the run"), "{stdout}");
    assert!(!root.join("s0/bop").exists());
    let (code, stdout, err) = posemble(&["merge", &p("s1"), &p("s0"), "--out", &p("merged")], &[]);
    assert_eq!(code, 0, "{err}");
    let m: Value = serde_json::from_str(&stdout).expect("JSON");
    assert_eq!((m["run"]["images"].as_u64(), m["shards"].as_array().map(Vec::len)), (Some(4), Some(2)));
    // summary.json is the command's own (with its timings), not part of the run's data.
    let d = differences(&root.join("single"), &root.join("merged"), &["summary.json"]);
    assert!(d.is_empty(), "CLI merge vs single: {d:?}");
    for dir in ["single", "merged"] {
        let (code, _, err) = posemble(&["report", "--run", &p(dir), "--no-vsd"], &[]);
        assert_eq!(code, 0, "report {dir}: {err}");
    }
    let d = differences(&root.join("single"), &root.join("merged"), &["summary.json", "report.json"]);
    assert!(d.is_empty(), "reports of the merged folder vs the single run's: {d:?}");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("merged/report.json")).expect("report")).expect("json");
    assert!(report["bop"]["ensemble_mean"]["AR_MSSD"].as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)), "{report}");
    assert!(root.join("merged/calibration/uncertainty.json").is_file());
    // Usage errors name the flag (exit 2); a missing environment names the variables (exit 1).
    let (code, _, err) =
        posemble(&["estimate", "--shard", "2/2", "--out", &p("x"), "--gt-crops", "--dataset", &ds], &[]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--shard") && err.contains("below the count"), "{err}");
    let y = p("y");
    let mut args = vec!["estimate", "--out", &y, "--shard-from-env"];
    args.extend(engine_args);
    let (code, _, err) = posemble(&args, &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--shard-from-env") && err.contains("JOB_COMPLETION_INDEX"), "{err}");
    let (code, _, err) = posemble(&["merge", &p("s0"), "--out", &p("z")], &[]);
    assert_eq!(code, 1);
    assert!(err.contains("shard 1/2, not given"), "{err}");
    let (code, _, err) = posemble(&["report", "--run", &p("s0")], &[]);
    assert_eq!(code, 1);
    assert!(err.contains("merge the shards first"), "{err}");
}

#[test]
fn estimate_outputs_cli_gives_the_engines_poses_and_names_bad_files() {
    use posemble::io::npy::{write_npy, write_npy_f32};
    let mut e = engine();
    e.set_keep_debug(true);
    let ds = posemble::io::bop::BopDataset::open(dataset(), "test").expect("dataset");
    let scene = ds.scene(1).expect("scene");
    let (dets, _) =
        posemble::engine::runner::image_detections(&ds, &scene, 1, &DetectionSource::GtCrops, &BTreeMap::new())
            .expect("detections");
    let (cam, rgb) = (scene.camera(1).expect("camera"), scene.read_rgb(1).expect("rgb"));
    let r = e.estimate_frame(posemble::engine::frame_id(1, 1), &rgb, &cam.k, &dets, None).expect("engine");
    let d = r.detections.iter().find(|d| d.ensemble.is_some()).expect("a detection with a mean");
    let (dbg, crop) = (d.debug.as_ref().expect("debug"), d.crop.expect("crop"));
    let surf = e.object_surface(d.detection.obj_id).expect("surface");
    let (res, m) = (dbg.res_px, surf.points_mm.len());
    let dir = common::tmp_dir("shards_outputs");
    let outs = dir.join("outputs");
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    write_npy_f32(outs.join("points.npy"), &[m, 3], &flat(surf.points_mm)).expect("points");
    write_npy_f32(outs.join("normals.npy"), &[m, 3], &flat(surf.normals)).expect("normals");
    for k in 0..MEMBERS {
        write_npy_f32(outs.join(format!("member_{k:02}_queries.npy")), &[res, res, 12], &dbg.queries[k]).expect("q");
        write_npy_f32(outs.join(format!("member_{k:02}_mask_logits.npy")), &[res, res], &dbg.mask_logits[k])
            .expect("m");
        write_npy_f32(outs.join(format!("member_{k:02}_keys.npy")), &[m, 12], &surf.keys[k]).expect("keys");
    }
    let meta = serde_json::json!({
        "K_crop": crop.k_crop.to_row_major(), "members": MEMBERS,
        "models_info": dataset().join("models/models_info.json"), "obj_id": d.detection.obj_id,
        "detection_id": d.members[0].detection_id, "hypotheses": 64, "seed": SEED,
    });
    std::fs::write(outs.join("meta.json"), meta.to_string()).expect("meta");
    let (o, out) = (outs.to_str().expect("utf-8"), dir.join("out"));
    let t0 = std::time::Instant::now();
    let (code, stdout, err) =
        posemble(&["estimate-outputs", "--outputs", o, "--out", out.to_str().expect("utf-8")], &[]);
    eprintln!("[shards] estimate-outputs {:.1} s", t0.elapsed().as_secs_f64());
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&stdout).expect("JSON");
    let file: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("result.json")).expect("result")).expect("json");
    assert_eq!(file["members"], v["members"]);
    // The engine's own members, pose for pose (the same outputs, keys, K_crop and random streams).
    let close = |a: &Value, b: &[f64], what: &str| {
        let a: Vec<f64> = a.as_array().expect(what).iter().map(|x| x.as_f64().expect("number")).collect();
        assert_eq!(a.len(), b.len(), "{what}");
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-9 * (1.0 + y.abs()), "{what}: {a:?} vs {b:?}");
        }
    };
    for (k, me) in d.members.iter().enumerate() {
        let got = &v["members"][k];
        assert_eq!(got["counts"], serde_json::json!(me.counts), "member {k} counts");
        match d.member_poses.iter().find(|(i, _)| *i == k) {
            Some((_, p)) => {
                close(&got["pose"]["R"], &p.pose.r_row_major(), &format!("member {k} R"));
                let t = p.pose.t_mm;
                close(&got["pose"]["t"], &[t.x, t.y, t.z], &format!("member {k} t"));
                assert!((got["score"].as_f64().expect("score") - me.score).abs() <= 1e-9 * me.score.abs().max(1.0));
            }
            None => assert!(got["pose"].is_null(), "member {k}: the engine has no pose"),
        }
    }
    let ens = d.ensemble.as_ref().expect("ensemble");
    let mp = ens.mean_pose;
    close(&v["ensemble"]["mean_pose"]["t"], &[mp.t_mm.x, mp.t_mm.y, mp.t_mm.z], "mean t");
    let std_t = ens.std.get(posemble::ensemble::Representation::Translation);
    close(&v["ensemble"]["std"]["translation"], std_t, "std of t");
    // Bad input names the file and the field.
    let bad = |name: &str, fix: &dyn Fn(&Path), says: &[&str]| {
        let b = dir.join(name);
        copy_dir(&outs, &b);
        fix(&b);
        let (code, _, err) = posemble(
            &[
                "estimate-outputs",
                "--outputs",
                b.to_str().expect("utf-8"),
                "--out",
                &dir.join("o").display().to_string(),
            ],
            &[],
        );
        assert_eq!(code, 1, "{name}: {err}");
        for s in says {
            assert!(err.contains(s), "{name}: expected {s:?} in {err}");
        }
    };
    bad(
        "f64",
        &|b| write_npy(b.join("member_01_queries.npy"), &[res, res, 12], &vec![0.0f64; res * res * 12]).expect("w"),
        &["member_01_queries.npy", "expected dtype <f4"],
    );
    bad(
        "keys",
        &|b| write_npy_f32(b.join("member_02_keys.npy"), &[m, 11], &vec![0.0; m * 11]).expect("w"),
        &["member_02_keys.npy", "shape", &format!("({m}, 12)")],
    );
    bad(
        "nan",
        &|b| {
            let mut q = dbg.mask_logits[0].clone();
            q[5] = f32::NAN;
            write_npy_f32(b.join("member_00_mask_logits.npy"), &[res, res], &q).expect("w")
        },
        &["member_00_mask_logits.npy", "non-finite value NaN at flat index 5"],
    );
    bad(
        "missing",
        &|b| std::fs::remove_file(b.join("member_02_mask_logits.npy")).expect("rm"),
        &["member_02_mask_logits.npy"],
    );
    let with_meta = |f: &dyn Fn(&mut Value)| {
        let mut m = meta.clone();
        f(&mut m);
        move |b: &Path| std::fs::write(b.join("meta.json"), m.to_string()).expect("meta")
    };
    bad("k", &with_meta(&|m| m["K_crop"] = serde_json::json!([1, 0, 0])), &["meta.json", "K_crop", "9 numbers"]);
    bad("typo", &with_meta(&|m| m["hypothesis"] = serde_json::json!(3)), &["meta.json", "hypothesis", "unknown key"]);
    bad("members", &with_meta(&|m| m["members"] = serde_json::json!(4)), &["member_03_queries.npy"]);
    bad("obj", &with_meta(&|m| m["obj_id"] = serde_json::json!(99)), &["models_info.json", "obj 99"]);
    bad(
        "depth",
        &with_meta(&|m| m["depth_refine"] = serde_json::json!(true)),
        &["meta.json", "depth_refine", "no depth.npy"],
    );
}
