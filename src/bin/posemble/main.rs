//! The `posemble` command line: a thin layer over the library. Every subcommand validates its arguments,
//! calls the library and prints JSON on stdout (`demo` on a terminal: only with `--json`). Exit codes: 0 success,
//! 1 error (message on stderr), 2 usage.

mod bench;
mod bop_eval;
mod calibration;
mod debug_view;
mod demo;
mod estimate_outputs;
mod infer;
mod merge;
mod nets;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use posemble::gpu::GpuContext;
use posemble::io::bop;
use posemble::io::models::ModelSet;
use posemble::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
use posemble::synth::{synthesize, SynthConfig, SynthSplit};
use posemble::{Error, Intrinsics, Pose};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

mod p3p;
mod query_cal;
mod stages;
mod train;

#[derive(Parser)]
#[command(name = "posemble", version, about = "6D object poses with calibrated deep-ensemble uncertainty")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The GPU adapter posemble uses, its backend, device type and the limits that matter (JSON).
    Info,
    /// Vertex/face counts, diameter (as BOP computes it), bounding box and minimum bounding sphere (JSON).
    ModelInfo {
        /// A PLY or OBJ model in mm.
        #[arg(long)]
        model: PathBuf,
    },
    /// Renders a model: DIR/depth.npy (H×W f32 mm, 0 = background), DIR/xyz.npy (H×W×3 f32, model frame),
    /// DIR/mask.png, DIR/rgb.png.
    Render {
        /// A PLY or OBJ model in mm.
        #[arg(long)]
        model: PathBuf,
        /// {"cam_K": [9 numbers], "width": W, "height": H}.
        #[arg(long)]
        camera: PathBuf,
        /// {"cam_R_m2c": [9], "cam_t_m2c": [3]} (BOP style, mm).
        #[arg(long)]
        pose: PathBuf,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes a synthetic BOP-format dataset rendered from the models of a BOP models folder.
    Synth {
        /// A BOP models folder: models_info.json and obj_NNNNNN.ply (default: the shipped T-LESS-like parts,
        /// assets/models/tless_like).
        #[arg(long)]
        models: Option<PathBuf>,
        /// Output dataset folder (created).
        #[arg(long)]
        out: PathBuf,
        /// Split to write: `test` (with test_targets_bop19.json) or `train_pbr` (a BOP PBR-style training split
        /// for `posemble train`: rgb, depth, mask, mask_visib, scene_gt[_info], scene_camera with the PBR
        /// corner-origin K; the summary counts the instances passing SurfEmb's filters).
        #[arg(long, default_value = "test", value_parser = ["test", "train_pbr"])]
        split: String,
        /// Number of scenes, 1..=1000.
        #[arg(long, default_value_t = 1)]
        scenes: u32,
        /// Images per scene, 1..=10000 (scenes × images at most 100 000).
        #[arg(long, default_value_t = 3)]
        images: u32,
        /// Seed of every random choice; the same seed gives identical files.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Fewest objects per image, 1..=64.
        #[arg(long, default_value_t = 3)]
        min_objects: u32,
        /// Most objects per image, min-objects..=64.
        #[arg(long, default_value_t = 5)]
        max_objects: u32,
        /// Image width, px, 1..=4096 (K is LM-O's, scaled with the size; the render's memory budget may refuse
        /// less).
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Image height, px, 1..=4096.
        #[arg(long, default_value_t = 480)]
        height: u32,
    },
    /// Toolbox metrics, UCS and the reliability curve of a CSV with columns y_pred,y_std,y_true (JSON).
    Calibrate(calibration::CalibrateArgs),
    /// Symmetry-aligned ensemble statistics per detection: aligned members, mean pose, std per representation.
    EnsembleStats(calibration::EnsembleStatsArgs),
    /// Calibration of an ensemble (one BOP19 CSV per member) over a dataset with GT, per domain,
    /// representation and component: reliability diagrams (PNG), UCS and toolbox metrics (JSON).
    Uncertainty(calibration::UncertaintyArgs),
    /// The paper's σ-simulation: UCS over a sweep of predicted σ (table + optional plot).
    UcsSim(calibration::UcsSimArgs),
    /// Where calibration is lost: the simulated source over σ_q × wrong fraction, every pipeline stage
    /// (queries, correspondences, P3P, refined, ensemble mean) scored by UCS and NLL (JSON, Markdown, PNGs).
    CalibrationStages(stages::StagesArgs),
    /// Solves P3P problems: P.json {"problems": [{"bearings": [[3],[3],[3]], "points": [[3],[3],[3]]}]} →
    /// S.json {"solutions": [[{"R": [9 row-major], "t": [3]}, …], …]} with x_cam ∝ R·X + t (GPU f32; --cpu: f64).
    P3p {
        /// Input problems (JSON).
        #[arg(long)]
        input: PathBuf,
        /// Output solutions (JSON).
        #[arg(long)]
        out: PathBuf,
        /// Use the f64 CPU reference instead of the GPU kernel.
        #[arg(long)]
        cpu: bool,
    },
    /// The main job: synthesise a small scene from the shipped models, run a 10-member ensemble on it end to end
    /// (the shipped real members by default, --weights for others, --simulated for the simulation), evaluate (BOP AR
    /// per member and of the mean, UCS per representation) and write a debug PNG.
    Demo(demo::DemoArgs),
    /// Run an ensemble over a BOP dataset: one BOP19 CSV per member and for the ensemble mean, a JSON line per
    /// image with every detection's member poses, mean and standard deviations, and (where the dataset has GT)
    /// the BOP and calibration reports. Resumable: rerun the same command to continue. `--shard I/N` runs one
    /// shard of the images (for many machines; `merge` joins the shards).
    Infer(infer::ShardedInferArgs),
    /// Per detection (or GT crop) and member, the poses as JSON lines and BOP19 CSVs (infer without reports).
    Estimate(infer::ShardedInferArgs),
    /// Joins the run folders of `infer --shard I/N` into the folder the whole run writes (images.jsonl, member and
    /// ensemble CSVs, run.json), after checking they are one run's shards, each image once, none missing.
    Merge(merge::MergeArgs),
    /// The reports of a finished run folder (merged or not): BOP AR per member and of the mean, calibration per
    /// representation, as `infer` writes them.
    Report(merge::ReportArgs),
    /// The estimator and ensemble statistics on your own network outputs in .npy files (layout: README.md, "Your
    /// own network outputs"): per member pose, score and counts, and the ensemble's mean and std (JSON).
    EstimateOutputs(estimate_outputs::EstimateOutputsArgs),
    /// The debug view of one detection, rendered headless with egui to a PNG.
    Debug(infer::DebugArgs),
    /// Per-stage throughput for N ∈ {1, 5, 10} members against the device's measured FLOP and byte floors;
    /// prints a table and writes JSON.
    Bench(bench::BenchArgs),
    /// Trains one SurfEmb member (query U-Net + key nets) on a BOP train_pbr set, on the CPU (burn).
    Train(train::TrainArgs),
    /// The loss curves of several training runs (an ensemble's members) in one PNG, smoothed by a trailing mean.
    LossPlot(train::LossPlotArgs),
    /// Writes N new SurfEmb members (He-normal convs, identity BN, SIREN init) of width w as
    /// DIR/member_NN.safetensors or, with --format ckpt, as SurfEmb Lightning checkpoints DIR/member_NN.ckpt.
    InitEnsemble(nets::InitEnsembleArgs),
    /// Query-net forward of one crop: DIR/mask_logits.npy (H×W) and DIR/query.npy (H×W×12); with several
    /// members both gain a leading member axis.
    Forward {
        /// SurfEmb .ckpt or .safetensors (repeat, or a folder, for an ensemble).
        #[arg(long, required = true)]
        weights: Vec<PathBuf>,
        /// Object index (position of the object id in the sorted model ids).
        #[arg(long)]
        object_index: usize,
        /// RGB crop (square, side divisible by 32), normalised as SurfEmb does.
        #[arg(long)]
        image: Option<PathBuf>,
        /// Already normalised input, a (3, H, H) float32 .npy.
        #[arg(long)]
        input: Option<PathBuf>,
        /// SurfEmb's 4-rotation test-time ensemble.
        #[arg(long)]
        rotation_ensemble: bool,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Key-net forward: keys (n×12, or members×n×12) of normalised points (n×3 .npy).
    Keys {
        /// SurfEmb .ckpt or .safetensors (repeat, or a folder, for an ensemble).
        #[arg(long, required = true)]
        weights: Vec<PathBuf>,
        /// Object index.
        #[arg(long)]
        object_index: usize,
        /// (n, 3) float32 .npy of points normalised by the object's bounding sphere.
        #[arg(long)]
        points: PathBuf,
        /// Output .npy.
        #[arg(long)]
        out: PathBuf,
    },
    /// BOP19 evaluation of a results CSV (eval_bop19_pose.py): AR, AR_VSD, AR_MSSD, AR_MSPD, per object, per
    /// threshold; writes OUT/bop_eval.json with every estimate's errors (Infinity where gated).
    BopEval {
        #[command(flatten)]
        eval: EvalOpts,
        /// BOP19 results CSV (scene_id,im_id,obj_id,score,R,t,time).
        #[arg(long)]
        results: PathBuf,
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
    },
    /// Pose errors of a list of cases (JSON): mssd, mspd, vsd (10 τ), add, adi, re_deg, te per case.
    PoseError {
        /// JSON list of {"model", "models_info", "obj_id", "K", "width", "height", "R_est", "t_est", "R_gt",
        /// "t_gt", "depth" (PNG path or null), "depth_scale"}.
        #[arg(long)]
        cases: PathBuf,
        /// Output JSON file.
        #[arg(long)]
        out: PathBuf,
    },
    /// The seed paper's Table 1 for one dataset: AR_MSPD, AR_MSSD, AR_VSD, AR per member, Baseline (mean ± std)
    /// and Ensemble; OUT/paper_table.md and OUT/paper_table.json.
    PaperTable {
        #[command(flatten)]
        eval: EvalOpts,
        /// Folder of member results CSVs (*.csv, one per ensemble member, sorted by name).
        #[arg(long)]
        members: PathBuf,
        /// Results CSV of the ensemble's mean poses (default: the members' symmetry-aligned mean, computed here).
        #[arg(long)]
        ensemble: Option<PathBuf>,
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Options of the BOP evaluation commands.
#[derive(clap::Args)]
struct EvalOpts {
    /// BOP dataset folder (test split, models_eval/ or models/, test_targets_bop19.json).
    #[arg(long)]
    dataset: PathBuf,
    /// Targets file (default: DATASET/test_targets_bop19.json).
    #[arg(long)]
    targets: Option<PathBuf>,
    /// Which GT instances count: all (BOP), in-domain or out-of-domain (the paper's split).
    #[arg(long, default_value = "all")]
    split: String,
    /// Split folder name (test, test_primesense, …).
    #[arg(long, default_value = "test")]
    test_split: String,
    /// Models folder (default: DATASET/models_eval if present, else DATASET/models).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Skip VSD (no GPU renders); AR_VSD and AR are then null.
    #[arg(long)]
    no_vsd: bool,
    /// VSD visibility tolerance δ, mm (15 for every BOP-classic dataset but ITODD, 5).
    #[arg(long, default_value_t = 15.0)]
    vsd_delta: f64,
}

impl EvalOpts {
    fn args(self) -> bop_eval::EvalArgs {
        bop_eval::EvalArgs {
            dataset: self.dataset,
            targets: self.targets,
            split: self.split,
            test_split: self.test_split,
            models: self.models,
            no_vsd: self.no_vsd,
            vsd_delta_mm: self.vsd_delta,
        }
    }
}

fn main() {
    let cli = Cli::parse();
    match run(cli) {
        // A command that printed its report elsewhere (demo on a terminal).
        Ok(Value::Null) => {}
        Ok(v) => match serde_json::to_string_pretty(&v) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("error: {e}");
                std::process::exit(1);
            }
        },
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

fn run(cli: Cli) -> Result<Value> {
    match cli.cmd {
        Cmd::Info => Ok(serde_json::to_value(GpuContext::new()?.report())?),
        Cmd::ModelInfo { model } => model_info(&model),
        Cmd::Render { model, camera, pose, out } => render(&model, &camera, &pose, &out),
        Cmd::Synth { models, out, split, scenes, images, seed, min_objects, max_objects, width, height } => {
            check_synth_args(scenes, images, min_objects, max_objects, width, height)?;
            let split = SynthSplit::from_name(&split)?;
            let mut cfg = SynthConfig { split, scenes, images_per_scene: images, seed, ..Default::default() };
            cfg.scene.objects_per_image = (min_objects, max_objects);
            scale_camera(&mut cfg, width, height)?;
            synth(&models.unwrap_or_else(default_models), &out, &cfg)
        }
        Cmd::Calibrate(a) => calibration::calibrate(&a),
        Cmd::EnsembleStats(a) => calibration::ensemble_stats_cmd(&a),
        Cmd::Uncertainty(a) => calibration::uncertainty(&a),
        Cmd::UcsSim(a) => calibration::ucs_sim(&a),
        Cmd::CalibrationStages(a) => stages::calibration_stages(&a),
        Cmd::Demo(a) => demo::demo(&a),
        Cmd::Infer(a) => infer::infer(&a),
        Cmd::Estimate(a) => infer::estimate(&a),
        Cmd::Merge(a) => merge::merge(&a),
        Cmd::Report(a) => merge::report(&a),
        Cmd::EstimateOutputs(a) => estimate_outputs::estimate_outputs_cmd(&a),
        Cmd::Debug(a) => infer::debug(&a),
        Cmd::Bench(a) => bench::bench(&a),
        Cmd::Train(a) => train::run(&a),
        Cmd::LossPlot(a) => train::loss_plot(&a),
        Cmd::InitEnsemble(a) => nets::init_ensemble(&a),
        Cmd::Forward { weights, object_index, image, input, rotation_ensemble, out } => {
            nets::forward(&weights, object_index, image.as_deref(), input.as_deref(), rotation_ensemble, &out)
        }
        Cmd::Keys { weights, object_index, points, out } => nets::keys(&weights, object_index, &points, &out),
        Cmd::BopEval { eval, results, out } => bop_eval::bop_eval(&eval.args(), &results, &out),
        Cmd::PoseError { cases, out } => bop_eval::pose_error(&cases, &out),
        Cmd::PaperTable { eval, members, ensemble, out } => {
            bop_eval::paper_table(&eval.args(), &members, ensemble.as_deref(), &out)
        }
        Cmd::P3p { input, out, cpu } => p3p::run(&input, &out, cpu),
    }
}

use posemble::synth::MAX_SCENES as MAX_SYNTH_SCENES;
/// Bounds of `synth`'s arguments. BOP writes scene and image ids with 6 digits; these keep a run to a size
/// that finishes (100 000 images) and each image's objects to what one render holds.
use posemble::synth::{MAX_IMAGES as MAX_SYNTH_IMAGES, MAX_IMAGES_PER_SCENE as MAX_SYNTH_IMAGES_PER_SCENE};
const MAX_SYNTH_OBJECTS_PER_IMAGE: u64 = 64;
const MAX_SYNTH_SIDE_PX: u64 = 4096;

fn check_synth_args(scenes: u32, images: u32, min_obj: u32, max_obj: u32, width: u32, height: u32) -> Result<()> {
    use posemble::engine::limits::check_range;
    check_range("--scenes", scenes as u64, 1, MAX_SYNTH_SCENES)?;
    check_range("--images", images as u64, 1, MAX_SYNTH_IMAGES_PER_SCENE)?;
    let total = scenes as u64 * images as u64;
    if total > MAX_SYNTH_IMAGES {
        anyhow::bail!("--scenes × --images: {scenes} × {images} = {total} images, more than {MAX_SYNTH_IMAGES}");
    }
    check_range("--min-objects", min_obj as u64, 1, MAX_SYNTH_OBJECTS_PER_IMAGE)?;
    check_range("--max-objects", max_obj as u64, min_obj as u64, MAX_SYNTH_OBJECTS_PER_IMAGE)?;
    check_range("--width", width as u64, 1, MAX_SYNTH_SIDE_PX)?;
    check_range("--height", height as u64, 1, MAX_SYNTH_SIDE_PX)?;
    Ok(())
}

/// The shipped T-LESS-like models folder (the default of every `--models`).
pub fn default_models() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/models/tless_like")
}

fn scale_camera(cfg: &mut SynthConfig, width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 {
        anyhow::bail!("--width and --height must be > 0");
    }
    let (sx, sy) = (width as f64 / cfg.scene.width as f64, height as f64 / cfg.scene.height as f64);
    let k = cfg.scene.k;
    // Pixel centres at integer coordinates: a pixel edge at −½ scales to −½, so c' = (c + ½)·s − ½.
    cfg.scene.k = Intrinsics::new(k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5)?;
    cfg.scene.width = width;
    cfg.scene.height = height;
    Ok(())
}

fn model_info(path: &Path) -> Result<Value> {
    let mesh = posemble::io::models::load_mesh(path)?;
    mesh.validate()?;
    let bbox = mesh.bounding_box()?;
    let sphere = mesh.bounding_sphere()?;
    let v3 = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
    Ok(json!({
        "model": path,
        "vertices": mesh.positions_mm.len(),
        "faces": mesh.triangles.len(),
        "diameter_mm": mesh.diameter_mm()?,
        "bbox": { "min_mm": v3(&bbox.min_mm), "size_mm": v3(&bbox.size_mm) },
        "bounding_sphere": { "center_mm": v3(&sphere.center_mm), "radius_mm": sphere.radius_mm },
        "has_normals": mesh.normals.is_some(),
        "has_colors": mesh.colors.is_some(),
        "has_uvs": mesh.uvs.is_some(),
        "texture_file": mesh.texture_file,
    }))
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Ok(serde_json::from_str(&text).map_err(|e| Error::parse(path, "json", e.to_string()))?)
}

fn numbers(path: &Path, v: &Value, field: &str, n: usize) -> Result<Vec<f64>, Error> {
    let arr = v
        .get(field)
        .ok_or_else(|| Error::parse(path, field, "missing"))?
        .as_array()
        .ok_or_else(|| Error::parse(path, field, "expected an array of numbers"))?;
    if arr.len() != n {
        return Err(Error::parse(path, field, format!("expected {n} numbers, got {}", arr.len())));
    }
    arr.iter()
        .enumerate()
        .map(|(i, x)| x.as_f64().ok_or_else(|| Error::parse(path, format!("{field}[{i}]"), "expected a number")))
        .collect()
}

fn positive_u32(path: &Path, v: &Value, field: &str) -> Result<u32, Error> {
    v.get(field)
        .ok_or_else(|| Error::parse(path, field, "missing"))?
        .as_u64()
        .filter(|&x| x > 0 && x <= u32::MAX as u64)
        .map(|x| x as u32)
        .ok_or_else(|| Error::parse(path, field, "expected a positive integer"))
}

fn render(model: &Path, camera: &Path, pose_path: &Path, out: &Path) -> Result<Value> {
    let cam = read_json(camera)?;
    let k = Intrinsics::from_row_major(&numbers(camera, &cam, "cam_K", 9)?)
        .map_err(|e| Error::parse(camera, "cam_K", e.to_string()))?;
    let (w, h) = (positive_u32(camera, &cam, "width")?, positive_u32(camera, &cam, "height")?);
    let p = read_json(pose_path)?;
    let pose = Pose::from_bop(&numbers(pose_path, &p, "cam_R_m2c", 9)?, &numbers(pose_path, &p, "cam_t_m2c", 3)?)
        .map_err(|e| Error::parse(pose_path, "cam_R_m2c/cam_t_m2c", e.to_string()))?;
    let mesh = posemble::io::models::load_mesh(model)?;
    let ctx = GpuContext::new()?;
    // Size and pose problems name the file they come from, before anything is allocated.
    posemble::render::check_render_size(&ctx, w, h).map_err(|e| Error::parse(camera, "width/height", e.to_string()))?;
    let gm = GpuMesh::new(&ctx, &mesh, "model").with_context(|| format!("{}", model.display()))?;
    let z_mm = pose.transform_vec(&gm.center_mm).z;
    if z_mm <= 0.0 {
        return Err(Error::parse(
            pose_path,
            "cam_t_m2c",
            format!("puts the model's centre behind the camera (z = {z_mm:.1} mm); nothing to render"),
        )
        .into());
    }
    let renderer = Renderer::new(&ctx)?;
    let item = RenderItem { mesh: &gm, pose, instance_id: 1, albedo: [0.8, 0.8, 0.8] };
    let r = renderer.render(&ctx, &[item], &k, w, h, &RenderOptions::default())?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let (hh, ww) = (h as usize, w as usize);
    posemble::io::npy::write_npy_f32(out.join("depth.npy"), &[hh, ww], &r.depth_mm)?;
    let xyz: Vec<f32> = r.xyz_mm.iter().flatten().copied().collect();
    posemble::io::npy::write_npy_f32(out.join("xyz.npy"), &[hh, ww, 3], &xyz)?;
    let mask = bop::Mask::new(w, h, r.foreground_mask())?;
    bop::write_mask_png(out.join("mask.png"), &mask)?;
    let rgb = image::RgbImage::from_raw(w, h, r.rgb.iter().flatten().copied().collect()).context("rgb image size")?;
    bop::write_rgb_png(out.join("rgb.png"), &rgb)?;
    let files: Vec<PathBuf> = ["depth.npy", "xyz.npy", "mask.png", "rgb.png"].iter().map(|f| out.join(f)).collect();
    let fg: Vec<f32> = r.depth_mm.iter().copied().filter(|&d| d > 0.0).collect();
    Ok(json!({
        "adapter": ctx.info.name,
        "width": w, "height": h,
        "foreground_px": fg.len(),
        "depth_min_mm": fg.iter().copied().fold(f32::INFINITY, f32::min),
        "depth_max_mm": fg.iter().copied().fold(0.0f32, f32::max),
        "files": files,
    }))
}

/// Writes a synthetic BOP dataset from `models_dir` into `out`; the JSON summary `posemble synth` prints.
pub fn synth(models_dir: &Path, out: &Path, cfg: &SynthConfig) -> Result<Value> {
    let models = ModelSet::load(models_dir)?;
    let ctx = GpuContext::new()?;
    let renderer = Renderer::new(&ctx)?;
    let total = cfg.scenes as u64 * cfg.images_per_scene as u64;
    let bar = indicatif::ProgressBar::new(total).with_style(
        indicatif::ProgressStyle::with_template("synth {bar:30} {pos}/{len} images  {per_sec}  eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = std::time::Instant::now();
    let summary = synthesize(&ctx, &renderer, &models, cfg, out, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    Ok(json!({
        "out": out,
        "split": cfg.split.folder(),
        "adapter": ctx.info.name,
        "seconds": t0.elapsed().as_secs_f64(),
        "summary": summary,
    }))
}
