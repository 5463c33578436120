//! Issue 12, item 21: every file the CLI writes is byte-identical when the same command runs twice with the same
//! seed. Each command runs twice into the same path (the first output renamed aside, so paths written inside
//! the files agree), and every file of the two outputs is compared byte for byte. Sizes are tiny (128 × 96
//! images, 2 members, 64 px crops) so the whole chain runs in seconds on lavapipe.
//!
//! Wall-clock fields by design, masked before comparing (and only these, [`TIMING_KEYS`]): the `time` column of
//! BOP19 result CSVs (seconds per image, the BOP format's own field) and the BOP report's
//! `bop19_average_time_per_image` derived from it; `time_s` and `timings` on each line of a run's images.jsonl;
//! `per_detection_ms` and `seconds` of a run's summary.json, and `seconds` of the synthesis in demo's report.json.
//! Every other byte must agree. `bench` is not run: its report is a
//! timing report by design.

use crate::common;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn s(p: &Path) -> String {
    p.to_str().expect("utf-8 path").to_string()
}

/// Every file under `root` (or `root` itself when it is a file), by path relative to `root`.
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
            out.insert(rel, std::fs::read(&p).expect("read file"));
        }
    }
    out
}

/// The BOP19 CSV `time` column (the last field) replaced by a marker: seconds per image, a timing by design.
fn mask_csv_time(bytes: &[u8]) -> Vec<u8> {
    let text = String::from_utf8_lossy(bytes);
    let mut out = String::new();
    for line in text.lines() {
        match (line.starts_with("scene_id"), line.rfind(',')) {
            (false, Some(i)) => {
                out.push_str(&line[..i]);
                out.push_str(",<time>");
            }
            _ => out.push_str(line),
        }
        out.push('\n');
    }
    out.into_bytes()
}

/// JSON keys whose values are wall-clock timings by design (see the module docs).
const TIMING_KEYS: [&str; 5] = ["time_s", "timings", "per_detection_ms", "seconds", "bop19_average_time_per_image"];

fn strip_timing_keys(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            for k in TIMING_KEYS {
                if m.remove(k).is_some() {
                    m.insert(k.to_string(), serde_json::Value::String("<timing>".into()));
                }
            }
            m.values_mut().for_each(strip_timing_keys);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_timing_keys),
        _ => {}
    }
}

/// One JSON text with the timing keys masked; a text serde_json cannot read (the BOP reports' `Infinity`) has
/// each line naming a timing key masked instead (those reports are pretty-printed, one key per line).
fn mask_json(text: &str) -> String {
    if let Ok(mut v) = serde_json::from_str::<serde_json::Value>(text) {
        strip_timing_keys(&mut v);
        return v.to_string();
    }
    text.lines()
        .map(|l| if TIMING_KEYS.iter().any(|k| l.contains(&format!("\"{k}\""))) { "<timing>" } else { l })
        .collect::<Vec<_>>()
        .join("\n")
}

fn normalised(rel: &str, bytes: &[u8]) -> Vec<u8> {
    let text = || String::from_utf8_lossy(bytes).into_owned();
    if rel.ends_with(".csv") && bytes.starts_with(b"scene_id,im_id,obj_id,score,R,t,time") {
        mask_csv_time(bytes)
    } else if rel.ends_with(".jsonl") {
        text().lines().map(mask_json).collect::<Vec<_>>().join("\n").into_bytes()
    } else if rel.ends_with(".json") {
        mask_json(&text()).into_bytes()
    } else {
        bytes.to_vec()
    }
}

/// The first differing line (text) or byte offset (binary) of two files.
fn first_difference(a: &[u8], b: &[u8]) -> String {
    if let (Ok(x), Ok(y)) = (std::str::from_utf8(a), std::str::from_utf8(b)) {
        for (i, (l, r)) in x.lines().zip(y.lines()).enumerate() {
            if l != r {
                // Around the first differing character (JSON lines can be long).
                let c = l.chars().zip(r.chars()).take_while(|(a, b)| a == b).count();
                let around = |t: &str| t.chars().skip(c.saturating_sub(60)).take(140).collect::<String>();
                return format!("line {}, char {c}: …{:?}… vs …{:?}…", i + 1, around(l), around(r));
            }
        }
        return format!("{} vs {} lines", x.lines().count(), y.lines().count());
    }
    let i = a.iter().zip(b).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
    format!("byte {i} of {} / {}", a.len(), b.len())
}

/// Runs `args` twice; each time the `outputs` (files or folders) are fresh. Returns the differences between the
/// two runs' files (masked as the module docs say), and the first run's stdout.
fn twice(args: &[String], outputs: &[PathBuf]) -> (Vec<String>, String) {
    let run = || {
        for o in outputs {
            let _ = std::fs::remove_dir_all(o);
            let _ = std::fs::remove_file(o);
        }
        let t0 = std::time::Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
        eprintln!("[determinism] {} {:.1} s", args[0], t0.elapsed().as_secs_f64());
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(0), "{args:?}: {err}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let stdout = run();
    let first: Vec<BTreeMap<String, Vec<u8>>> = outputs.iter().map(|o| tree(o)).collect();
    run();
    let mut diffs = Vec::new();
    for (o, a) in outputs.iter().zip(&first) {
        let b = tree(o);
        assert!(!a.is_empty(), "{args:?} wrote nothing at {}", o.display());
        let names: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        for n in names {
            match (a.get(n), b.get(n)) {
                (Some(x), Some(y)) => {
                    let (x, y) = (normalised(n, x), normalised(n, y));
                    if x != y {
                        diffs.push(format!("{}/{n}: {}", o.display(), first_difference(&x, &y)));
                    }
                }
                _ => diffs.push(format!("{}/{n}: written by one run only", o.display())),
            }
        }
    }
    (diffs, stdout)
}

fn strings(xs: &[&str]) -> Vec<String> {
    xs.iter().map(|x| x.to_string()).collect()
}

/// The engine options of every simulated run: tiny, seeded, and without the local refinement (it dominates the
/// time; `estimate` runs it, with [`REFINE`] removed).
const TINY_ENGINE: [&str; 12] = [
    "--simulated",
    "--members",
    "2",
    "--hypotheses",
    "64",
    "--res",
    "64",
    "--samples",
    "500",
    "--seed",
    "5",
    "--no-refine",
];
const REFINE: usize = 11;

/// Runs commands twice each (see [`twice`]) and collects the differences.
#[derive(Default)]
struct Runs {
    diffs: Vec<String>,
}

impl Runs {
    fn check(&mut self, args: Vec<String>, outputs: Vec<PathBuf>) -> String {
        let (d, stdout) = twice(&args, &outputs);
        self.diffs.extend(d);
        stdout
    }

    fn assert_identical(&self) {
        assert!(
            self.diffs.is_empty(),
            "files that differ between two runs with the same seed:\n{}",
            self.diffs.join("\n")
        );
    }
}

#[test]
fn dataset_engine_and_evaluation_files_are_byte_identical() {
    let dir = common::tmp_dir("determinism_pipeline");
    let models = common::asset("models/tless_like");
    let mut runs = Runs::default();
    // synth: the dataset every later command reads.
    let ds = dir.join("ds");
    let synth = ["synth", "--models", &s(&models), "--out", &s(&ds), "--scenes", "1", "--images", "1"];
    let size = ["--seed", "3", "--width", "128", "--height", "96", "--min-objects", "1", "--max-objects", "2"];
    runs.check(strings(&[&synth[..], &size[..]].concat()), vec![ds.clone()]);

    // render
    let cam = dir.join("cam.json");
    std::fs::write(&cam, r#"{"cam_K": [500, 0, 79.5, 0, 500, 59.5, 0, 0, 1], "width": 160, "height": 120}"#).unwrap();
    let pose = dir.join("pose.json");
    std::fs::write(&pose, r#"{"cam_R_m2c": [1,0,0, 0,1,0, 0,0,1], "cam_t_m2c": [0, 0, 600]}"#).unwrap();
    let model = models.join("obj_000001.ply");
    let render = dir.join("render");
    runs.check(
        strings(&["render", "--model", &s(&model), "--camera", &s(&cam), "--pose", &s(&pose), "--out", &s(&render)]),
        vec![render],
    );

    // estimate / infer (simulated ensemble on GT crops), debug
    let est = dir.join("est");
    let a = ["estimate", "--dataset", &s(&ds), "--gt-crops", "--out", &s(&est)];
    runs.check(strings(&[&a[..], &TINY_ENGINE[..REFINE]].concat()), vec![est.clone()]);
    let inf = dir.join("inf");
    let a = ["infer", "--dataset", &s(&ds), "--gt-crops", "--no-vsd", "--out", &s(&inf)];
    runs.check(strings(&[&a[..], &TINY_ENGINE[..]].concat()), vec![inf.clone()]);
    let dbg = dir.join("debug.png");
    let a = ["debug", "--dataset", &s(&ds), "--out", &s(&dbg), "--width", "320", "--height", "240"];
    runs.check(strings(&[&a[..], &TINY_ENGINE[..]].concat()), vec![dbg]);

    // BOP evaluation of a member's results (with VSD: the renders too), paper table, pose errors.
    let members = est.join("members");
    let member_csv = std::fs::read_dir(&members)
        .expect("estimate wrote members/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .min()
        .expect("a member CSV");
    let be = dir.join("bop_eval");
    runs.check(strings(&["bop-eval", "--dataset", &s(&ds), "--results", &s(&member_csv), "--out", &s(&be)]), vec![be]);
    let pt = dir.join("paper_table");
    runs.check(
        strings(&["paper-table", "--dataset", &s(&ds), "--members", &s(&members), "--no-vsd", "--out", &s(&pt)]),
        vec![pt],
    );
    let cases = dir.join("cases.json");
    let info = models.join("models_info.json");
    std::fs::write(
        &cases,
        format!(
            r#"[{{"model": {m:?}, "models_info": {i:?}, "obj_id": 1, "K": [500, 0, 79.5, 0, 500, 59.5, 0, 0, 1],
               "width": 160, "height": 120, "R_est": [1,0,0, 0,1,0, 0,0,1], "t_est": [3, -2, 610],
               "R_gt": [0.9950042, -0.0998334, 0, 0.0998334, 0.9950042, 0, 0, 0, 1], "t_gt": [0, 0, 600],
               "depth": null, "depth_scale": 1.0}}]"#,
            m = s(&model),
            i = s(&info)
        ),
    )
    .unwrap();
    let pe = dir.join("pose_error.json");
    runs.check(strings(&["pose-error", "--cases", &s(&cases), "--out", &s(&pe)]), vec![pe]);

    let unc = dir.join("uncertainty");
    runs.check(strings(&["uncertainty", "--poses", &s(&members), "--dataset", &s(&ds), "--out", &s(&unc)]), vec![unc]);

    // demo: synth + infer + evaluation + debug view in one
    let demo = dir.join("demo");
    let a = ["demo", "--images", "1", "--no-vsd", "--out", &s(&demo)];
    runs.check(strings(&[&a[..], &TINY_ENGINE[..]].concat()), vec![demo]);

    runs.assert_identical();
}

#[test]
fn calibration_and_p3p_files_are_byte_identical() {
    let dir = common::tmp_dir("determinism_calibration");
    let info = common::asset("models/tless_like/models_info.json");
    let mut runs = Runs::default();
    // calibration commands
    let csv = dir.join("cal.csv");
    std::fs::write(&csv, "y_pred,y_std,y_true\n1,0.1,1.5\n2,0.5,3\n3,1,2\n0.5,0.2,0.4\n").unwrap();
    let cal_png = dir.join("cal.png");
    let cal = runs.check(strings(&["calibrate", "--input", &s(&csv), "--plot", &s(&cal_png)]), vec![cal_png]);
    let ucs_png = dir.join("ucs.png");
    runs.check(strings(&["ucs-sim", "--t", "500", "--repeats", "2", "--plot", &s(&ucs_png)]), vec![ucs_png]);
    let m = dir.join("members.json");
    std::fs::write(
        &m,
        r#"{"detections": [{"obj_id": 3, "members": [
            {"R": [1,0,0, 0,1,0, 0,0,1], "t": [0, 0, 500], "score": 0.9},
            {"R": [0,-1,0, 1,0,0, 0,0,1], "t": [2, 0, 510], "score": 0.5}]}]}"#,
    )
    .unwrap();
    let es = dir.join("stats.json");
    runs.check(
        strings(&["ensemble-stats", "--members", &s(&m), "--models-info", &s(&info), "--out", &s(&es)]),
        vec![es],
    );
    // P3P, GPU and CPU
    let p3p_in = dir.join("p3p.json");
    std::fs::write(
        &p3p_in,
        r#"{"problems": [{"bearings": [[0.1, 0.05, 1], [-0.2, 0.1, 1], [0.05, -0.15, 1]],
                         "points": [[10, 5, 100], [-20, 10, 100], [5, -15, 100]]}]}"#,
    )
    .unwrap();
    for cpu in [false, true] {
        let out = dir.join(format!("p3p_{cpu}.json"));
        let mut a = strings(&["p3p", "--input", &s(&p3p_in), "--out", &s(&out)]);
        if cpu {
            a.push("--cpu".into());
        }
        runs.check(a, vec![out]);
    }

    // loss-plot over a training log
    let run = dir.join("train_run");
    std::fs::create_dir_all(&run).unwrap();
    let log: String = (0..30)
        .map(|k| format!("{{\"step\":{k},\"mask_loss\":{},\"nce_loss\":5.5}}\n", 0.6 - 0.01 * k as f64))
        .collect();
    std::fs::write(run.join("log.jsonl"), log).unwrap();
    let loss_png = dir.join("loss.png");
    runs.check(strings(&["loss-plot", &s(&run), "--out", &s(&loss_png)]), vec![loss_png]);

    assert!(cal.contains("\"ucs\""), "calibrate printed its metrics: {cal}");
    runs.assert_identical();
}

/// init-ensemble's safetensors (its metadata once came out in HashMap order), and the networks' outputs.
#[test]
fn network_files_are_byte_identical() {
    let dir = common::tmp_dir("determinism_nets");
    let mut runs = Runs::default();
    // networks: fresh members, a forward and a key-net pass
    let ens = dir.join("ens");
    runs.check(
        strings(&["init-ensemble", "--members", "1", "--objects", "1", "--seed", "7", "--out", &s(&ens)]),
        vec![ens.clone()],
    );
    let crop = dir.join("crop.npy");
    let x: Vec<f32> = (0..3 * 32 * 32).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    posemble::io::npy::write_npy_f32(&crop, &[3, 32, 32], &x).unwrap();
    let fwd = dir.join("forward");
    runs.check(
        strings(&["forward", "--weights", &s(&ens), "--object-index", "0", "--input", &s(&crop), "--out", &s(&fwd)]),
        vec![fwd],
    );
    let pts = dir.join("points.npy");
    posemble::io::npy::write_npy_f32(&pts, &[2, 3], &[0.1, -0.2, 0.3, 0.5, 0.0, -0.4]).unwrap();
    let keys = dir.join("keys.npy");
    runs.check(
        strings(&["keys", "--weights", &s(&ens), "--object-index", "0", "--points", &s(&pts), "--out", &s(&keys)]),
        vec![keys],
    );

    runs.assert_identical();
}
