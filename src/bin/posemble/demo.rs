//! `posemble demo`: synthesise a small dataset, run the ensemble on it, evaluate, draw the debug view. The human
//! table and the file paths go to stderr; the full JSON report goes to OUT/report.json, and to stdout only with
//! `--json` or when stdout is not a terminal (a pipe or a file), so scripts keep reading it there.

use crate::infer::{curves_from_report, debug_detection, infer_run, write_debug_view, EngineOpts, InferArgs};
use anyhow::Result;
use posemble::engine::limits;
use posemble::engine::runner::{pose_from_json, DetectionSource, RunSummary};
use posemble::gpu::GpuContext;
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use posemble::io::models_info::read_models_info;
use posemble::Error;
use serde_json::{json, Value};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

/// Most images the demo synthesises (one scene): it is a demonstration, not a dataset generator (use `synth`).
const MAX_DEMO_IMAGES: u64 = 100;

/// The ten members shipped in the repository (`posemble train`, seeds 0–9; assets/SOURCES.md has the commands).
pub fn shipped_members_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/members")
}

/// Crop side the shipped members were trained at (their `--res`); the demo runs them at it.
pub const SHIPPED_MEMBERS_RES_PX: u32 = 64;

/// Image size of the shipped members' training images (`synth --width 320 --height 240`): the demo scene has the
/// same size, so that objects cover as many pixels as in training.
pub const SHIPPED_MEMBERS_IMAGE_PX: (u32, u32) = (320, 240);

/// Seed of the demo scene with the shipped members: the held-out split's (`synth --split test --seed 1001`); the
/// members were trained on `synth --split train_pbr --seed 1` and never saw it.
pub const HELD_OUT_SEED: u64 = 1001;

/// `posemble demo` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct DemoArgs {
    /// A BOP models folder (default: the shipped T-LESS-like parts).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Images to synthesise (one scene), 1..=100.
    #[arg(long, default_value_t = 3)]
    pub images: u32,
    /// Also print the full JSON report on stdout when stdout is a terminal (it always goes to OUT/report.json,
    /// and to stdout whenever stdout is not a terminal).
    #[arg(long)]
    pub json: bool,
    /// Skip VSD in the BOP evaluation.
    #[arg(long)]
    pub no_vsd: bool,
    #[command(flatten)]
    pub engine: EngineOpts,
}

/// Per detection: GT, mean, std and error vs GT (read back from the run's JSON lines, as a user's tool would).
fn detection_table(dataset: &Path, run: &RunSummary, models_dir: &Path) -> Result<Vec<Value>> {
    use posemble::ensemble::{align_to, ContinuousMode};
    use posemble::geometry::rotation::geodesic_angle_rad;
    let info = read_models_info(models_dir.join("models_info.json"))?;
    let ds = BopDataset::open(dataset, "test")?;
    let text = std::fs::read_to_string(&run.images_jsonl).map_err(|e| Error::io(&run.images_jsonl, e))?;
    let mut rows = Vec::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: Value =
            serde_json::from_str(line).map_err(|e| Error::parse(&run.images_jsonl, "line", e.to_string()))?;
        let (scene_id, im_id) = (v["scene_id"].as_u64().unwrap_or(0) as u32, v["im_id"].as_u64().unwrap_or(0) as u32);
        let scene = ds.scene(scene_id)?;
        let gt_list = scene.gt.as_ref().and_then(|g| g.get(&im_id));
        for d in v["detections"].as_array().into_iter().flatten() {
            let obj_id = d["obj_id"].as_u64().unwrap_or(0) as u32;
            let gt = d["gt_id"].as_u64().and_then(|g| gt_list.and_then(|l| l.get(g as usize))).map(|g| g.pose);
            let mean =
                d["ensemble"].get("mean_pose").and_then(|v| pose_from_json(v, &run.images_jsonl, "mean_pose").ok());
            let syms = info.get(&obj_id).map(|i| i.symmetries.clone()).unwrap_or_default();
            let err = match (gt, mean) {
                (Some(g), Some(m)) => align_to(&g, &m, &syms, ContinuousMode::Exact).ok().map(|a| {
                    json!({ "rot_deg": geodesic_angle_rad(&m.r, &a.r).to_degrees(), "t_mm": (m.t_mm - a.t_mm).norm() })
                }),
                _ => None,
            };
            let std = &d["ensemble"]["std"];
            rows.push(json!({
                "scene_id": scene_id, "im_id": im_id, "obj_id": obj_id,
                "gt_t_mm": gt.map(|g| [g.t_mm.x, g.t_mm.y, g.t_mm.z]),
                "mean_t_mm": mean.map(|m| [m.t_mm.x, m.t_mm.y, m.t_mm.z]),
                "mean_R": mean.map(|m| m.r_row_major()),
                "std_t_mm": std.get("translation"),
                "std_rotvec_rad": std.get("rotvec"),
                "error_vs_gt": err,
                "members_with_pose": d["members"].as_array().map_or(0, |m| m.iter().filter(|x| !x["pose"].is_null()).count()),
                "reason": d["reason"],
            }));
        }
    }
    Ok(rows)
}

fn print_human(v: &Value, rows: &[Value]) {
    eprintln!("\n== posemble demo: {} ==", v["ensemble_label"].as_str().unwrap_or(""));
    eprintln!(
        "{:>5} {:>5} {:>4} | {:>26} | {:>20} | {:>16} | {:>14}",
        "scene", "image", "obj", "mean t (mm)", "std t (mm)", "std rotvec (°)", "err (°, mm)"
    );
    let f3 = |x: &Value, s: f64| -> String {
        x.as_array().map_or("-".into(), |a| {
            a.iter().map(|y| format!("{:.1}", y.as_f64().unwrap_or(f64::NAN) * s)).collect::<Vec<_>>().join(" ")
        })
    };
    for r in rows {
        let err = &r["error_vs_gt"];
        eprintln!(
            "{:>5} {:>5} {:>4} | {:>26} | {:>20} | {:>16} | {:>14}",
            r["scene_id"].to_string(),
            r["im_id"].to_string(),
            r["obj_id"].to_string(),
            f3(&r["mean_t_mm"], 1.0),
            f3(&r["std_t_mm"], 1.0),
            f3(&r["std_rotvec_rad"], 180.0 / std::f64::consts::PI),
            if err.is_null() {
                "-".to_string()
            } else {
                format!(
                    "{:.2}, {:.1}",
                    err["rot_deg"].as_f64().unwrap_or(f64::NAN),
                    err["t_mm"].as_f64().unwrap_or(f64::NAN)
                )
            },
        );
    }
    if let Some(b) = v.get("bop") {
        eprintln!("BOP AR (ensemble mean): {}", b["ensemble_mean"]);
        eprintln!("BOP AR (ensemble mean, by domain): {}", b["ensemble_mean_by_domain"]);
        eprintln!("BOP AR (members, mean/std): {}", b["members_mean_std"]);
        let per_member: Vec<String> = b["members"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|m| match m["AR"].as_f64() {
                Some(x) => format!("{x:.3}"),
                // Without VSD, AR is undefined: show the two recalls that are.
                None => format!(
                    "(MSPD {:.3}, MSSD {:.3})",
                    m["AR_MSPD"].as_f64().unwrap_or(f64::NAN),
                    m["AR_MSSD"].as_f64().unwrap_or(f64::NAN)
                ),
            })
            .collect();
        if !per_member.is_empty() {
            eprintln!("BOP AR per member: {}", per_member.join(" "));
        }
    }
    if let Some(q) = v.get("query_calibration").filter(|q| !q.is_null()) {
        eprintln!("query-model calibration (pixel-wise, min–max normalised): {q}");
    }
    if let Some(c) = v.get("calibration") {
        for d in c.as_array().into_iter().flatten() {
            eprintln!("UCS {} ({} instances): {}", d["domain"].as_str().unwrap_or(""), d["instances"], d["ucs_pooled"]);
        }
    }
    eprintln!("plots: {}", v["calibration_files"]["plots"]);
    eprintln!("debug view: {}", v["debug_png"]);
}

/// `posemble demo`: synthesise, infer, evaluate, draw.
pub fn demo(a: &DemoArgs) -> Result<Value> {
    limits::check_range("--images", a.images as u64, 1, MAX_DEMO_IMAGES)?;
    a.engine.normalised().config()?;
    let models = a.models.clone().unwrap_or_else(crate::default_models);
    let dataset = a.out.join("dataset");
    let mut engine = a.engine.normalised();
    // Real networks by default: the shipped members, unless --weights names others or --simulated asks for the
    // simulation.
    let shipped = !engine.simulated && engine.weights.is_empty();
    if shipped {
        let dir = shipped_members_dir();
        if !dir.is_dir() {
            anyhow::bail!("no shipped members at {}: pass --weights DIR or --simulated", dir.display());
        }
        engine.weights = vec![dir];
        engine.res = Some(engine.res.unwrap_or(SHIPPED_MEMBERS_RES_PX));
    }
    engine.quick = true;
    let mut synth_cfg = posemble::synth::SynthConfig {
        scenes: 1,
        images_per_scene: a.images,
        seed: if shipped { HELD_OUT_SEED } else { a.engine.seed },
        ..Default::default()
    };
    if shipped {
        crate::scale_camera(&mut synth_cfg, SHIPPED_MEMBERS_IMAGE_PX.0, SHIPPED_MEMBERS_IMAGE_PX.1)?;
    }
    let written = crate::synth(&models, &dataset, &synth_cfg)?;
    let infer_args = InferArgs {
        dataset: dataset.clone(),
        test_split: "test".into(),
        detections: None,
        gt_crops: true,
        models: None,
        max_images: None,
        depth: false,
        no_query_calibration: false,
        no_eval: false,
        no_vsd: a.no_vsd,
        calibration: None,
        out: a.out.join("run"),
        engine: engine.clone(),
    };
    let run = infer_run(&infer_args, true)?;
    let mut v = run.value;
    let ctx = GpuContext::shared()?;
    let label = if engine.simulated {
        format!(
            "SIMULATED ensemble of {} members (not networks: each member's query image is faked from the GT pose \
             with its own random keys + noise σ = {}, {} % wrong correspondences)",
            engine.members,
            engine.sigma,
            engine.outliers * 100.0
        )
    } else {
        let n = posemble::nets::weights::member_paths(&engine.weights)?.len();
        let backend = posemble::nets::NetsBackend::from(engine.nets_backend).resolve(ctx).name();
        let what = if shipped {
            format!(
                "the shipped members ({}: posemble train, seeds 0–9, see assets/SOURCES.md) on a held-out scene \
                 (synth seed {HELD_OUT_SEED}, {}×{} px, GT crops at {} px)",
                shipped_members_dir().display(),
                SHIPPED_MEMBERS_IMAGE_PX.0,
                SHIPPED_MEMBERS_IMAGE_PX.1,
                engine.res.unwrap_or(SHIPPED_MEMBERS_RES_PX)
            )
        } else {
            format!("{} weight paths given", engine.weights.len())
        };
        format!("REAL trained networks: {n} members, {what}; networks on the {backend} backend")
    };
    v["ensemble_label"] = json!(label);
    v["dataset"] = written;
    // Debug view of detection 0 with the dataset-level reliability curves.
    let mset = ModelSet::load(dataset.join("models"))?;
    let mut eng = engine.build(ctx, &mset)?;
    eng.set_keep_debug(true);
    let ds = BopDataset::open(&dataset, "test")?;
    let (scene_id, im_id, det, _) = debug_detection(&eng, &ds, &DetectionSource::GtCrops, 0)?;
    let png = a.out.join("debug_view.png");
    let curves = curves_from_report(&run.calibration);
    let png = write_debug_view(
        &eng,
        scene_id,
        im_id,
        0,
        &det,
        curves,
        "reliability: whole demo dataset, pooled per representation",
        &png,
        (1280, 900),
    );
    v["debug_png"] = match png {
        Ok(p) => json!(p),
        Err(e) => json!(format!("not written: {e:#}")),
    };
    let rows = detection_table(&dataset, &run.summary, &dataset.join("models"))?;
    v["detections"] = json!(rows);
    let report = a.out.join("report.json");
    v["report_json"] = json!(report);
    std::fs::write(&report, serde_json::to_string_pretty(&v)?).map_err(|e| Error::io(&report, e))?;
    print_human(&v, &rows);
    // The terminal gets the table and the paths (above, on stderr); a pipe, a file or --json gets the JSON.
    let to_stdout = a.json || !std::io::stdout().is_terminal();
    eprintln!("report: {}{}", report.display(), if to_stdout { "" } else { " (pass --json to print it here)" });
    Ok(if to_stdout { v } else { Value::Null })
}
