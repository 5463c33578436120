//! `posemble infer`, `posemble estimate`, `posemble debug`: the engine over a dataset (the whole run or one shard
//! of it), its reports (BOP AR per member and for the ensemble mean, calibration per representation; `posemble
//! report` makes them from a finished folder), and the debug view (`demo` is in demo.rs).

use anyhow::{Context, Result};
use posemble::calibration::evaluation::DomainReport;
use posemble::engine::runner::{
    image_detections, run_dataset_shard, run_images, DetectionSource, RunConfig, RunSummary, Shard,
};
use posemble::engine::{limits, DetectionResult, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
use posemble::ensemble::Representation;
use posemble::gpu::GpuContext;
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use posemble::report::{run_reports, RunReports, RunReportsConfig};
use posemble::Error;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `--nets-backend` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetsBackendArg {
    /// CPU where the adapter is a CPU device, WGSL otherwise.
    Auto,
    /// WGSL on the adapter.
    Wgsl,
    /// burn on the CPU.
    Cpu,
}

impl From<NetsBackendArg> for posemble::nets::NetsBackend {
    fn from(a: NetsBackendArg) -> Self {
        match a {
            NetsBackendArg::Auto => posemble::nets::NetsBackend::Auto,
            NetsBackendArg::Wgsl => posemble::nets::NetsBackend::Wgsl,
            NetsBackendArg::Cpu => posemble::nets::NetsBackend::Cpu,
        }
    }
}

/// How the engine is built (shared by infer, estimate, debug, demo).
#[derive(clap::Args, Clone, Debug)]
pub struct EngineOpts {
    /// SurfEmb .ckpt or .safetensors members (repeat, or a folder): run the real networks.
    #[arg(long)]
    pub weights: Vec<PathBuf>,
    /// obj_ids in the checkpoints' object order, comma-separated (default: the models' ids, sorted).
    #[arg(long, value_delimiter = ',')]
    pub object_ids: Vec<u32>,
    /// SurfEmb's 4-rotation test-time ensemble (networks only).
    #[arg(long)]
    pub rotation_ensemble: bool,
    /// Where the networks run: `auto` (the CPU backend when the adapter is a CPU device such as lavapipe,
    /// WGSL otherwise), `wgsl` or `cpu`.
    #[arg(long, value_enum, default_value_t = NetsBackendArg::Auto)]
    pub nets_backend: NetsBackendArg,
    /// Run the SIMULATED ensemble (no trained weights needed; uses the dataset's GT poses to fake the networks).
    #[arg(long)]
    pub simulated: bool,
    /// Members of the simulated ensemble, 2..=64.
    #[arg(long, default_value_t = 10)]
    pub members: usize,
    /// Query noise σ of the simulated members (keys have amplitude 2.5).
    #[arg(long, default_value_t = 0.3)]
    pub sigma: f64,
    /// Shorthand for `--simulated --sigma S` (issue 4's spelling).
    #[arg(long)]
    pub simulated_sigma: Option<f64>,
    /// Fraction of wrong correspondences of the simulated members.
    #[arg(long, default_value_t = 0.1)]
    pub outliers: f64,
    /// Crop side in px, 1..=1024 (a multiple of 32 for networks).
    #[arg(long)]
    pub res: Option<u32>,
    /// Hypotheses per member and detection, 1..=65535.
    #[arg(long)]
    pub hypotheses: Option<usize>,
    /// Surface samples per object (m), 4..=262144.
    #[arg(long)]
    pub samples: Option<usize>,
    /// Skip the local refinement.
    #[arg(long)]
    pub no_refine: bool,
    /// Small sizes for a CPU driver: crop 96 px, m = 3 000, 600 hypotheses (each overridable).
    #[arg(long)]
    pub quick: bool,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl EngineOpts {
    /// The engine settings, every argument checked against its bound first ([`limits`]; the error names it).
    pub fn config(&self) -> Result<EngineConfig> {
        let mut c = if self.quick { EngineConfig::quick() } else { EngineConfig::default() };
        if let Some(r) = self.res {
            limits::check_res_px("--res", r, !self.simulated && self.simulated_sigma.is_none())?;
            c.crop.res_px = r;
        }
        if let Some(h) = self.hypotheses {
            limits::check_hypotheses("--hypotheses", h)?;
            c.estimator.n_hyp = h;
        }
        if let Some(m) = self.samples {
            limits::check_surface_samples("--samples", m)?;
            c.surface_samples = m;
        }
        if self.simulated || self.simulated_sigma.is_some() {
            limits::check_range("--members", self.members as u64, 2, limits::MAX_MEMBERS as u64)?;
        }
        c.estimator.refine = !self.no_refine;
        c.estimator.seed = self.seed;
        c.seed = self.seed;
        Ok(c)
    }

    /// A JSON description for resumable runs and reports.
    pub fn fingerprint(&self, cfg: &EngineConfig) -> Value {
        json!({
            "source": if self.simulated { "SIMULATED" } else { "networks" },
            "weights": self.weights, "object_ids": self.object_ids, "rotation_ensemble": self.rotation_ensemble,
            "nets_backend": posemble::nets::NetsBackend::from(self.nets_backend).name(),
            "members": if self.simulated { self.members } else { 0 }, "sigma": self.sigma, "outliers": self.outliers,
            "res_px": cfg.crop.res_px, "n_hyp": cfg.estimator.n_hyp, "surface_samples": cfg.surface_samples,
            "refine": cfg.estimator.refine, "seed": self.seed,
        })
    }

    /// Folds `--simulated-sigma` into `--simulated --sigma`.
    pub fn normalised(&self) -> EngineOpts {
        let mut o = self.clone();
        if let Some(s) = self.simulated_sigma {
            o.simulated = true;
            o.sigma = s;
        }
        o
    }

    pub fn build<'g>(&self, ctx: &'g GpuContext, models: &ModelSet) -> Result<Engine<'g>> {
        let cfg = self.config()?;
        let source = if self.simulated {
            if !self.weights.is_empty() {
                anyhow::bail!("pass either --weights or --simulated, not both");
            }
            MemberSource::Simulated(SimulatedEnsemble {
                members: self.members,
                sigma: self.sigma,
                outlier_fraction: self.outliers,
                seed: self.seed,
                ..Default::default()
            })
        } else {
            if self.weights.is_empty() {
                anyhow::bail!(
                    "no ensemble: pass --weights (SurfEmb checkpoints, safetensors, or a folder of them such as the \
                     shipped assets/members) or --simulated"
                );
            }
            networks_source(ctx, models, &self.weights, &self.object_ids, self.nets_backend, self.rotation_ensemble)?
        };
        Ok(Engine::new(ctx, models, source, cfg)?)
    }
}

/// Trained members from `--weights` (files or folders), on `backend`, for the models' objects (`object_ids` in
/// the checkpoints' object order; default: the models' ids, sorted).
pub fn networks_source(
    ctx: &GpuContext,
    models: &ModelSet,
    weights: &[PathBuf],
    object_ids: &[u32],
    backend: NetsBackendArg,
    rotation_ensemble: bool,
) -> Result<MemberSource> {
    let paths = posemble::nets::weights::member_paths(weights)?;
    let ensemble = posemble::nets::Networks::load(ctx, &paths, backend.into())?;
    let ids = if object_ids.is_empty() { models.ids() } else { object_ids.to_vec() };
    if ids.len() > ensemble.n_objects() {
        anyhow::bail!(
            "{} object ids but the checkpoints hold {} objects: pass --object-ids",
            ids.len(),
            ensemble.n_objects()
        );
    }
    let object_index: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
    Ok(MemberSource::Networks { ensemble, object_index, rotation_ensemble })
}

/// `infer` / `estimate` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct InferArgs {
    /// BOP dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Split folder name.
    #[arg(long, default_value = "test")]
    pub test_split: String,
    /// BOP default-detections file (JSON or .json.gz).
    #[arg(long, conflicts_with = "gt_crops")]
    pub detections: Option<PathBuf>,
    /// One detection per GT instance of the targets, boxed by its visible box.
    #[arg(long)]
    pub gt_crops: bool,
    /// Models folder (default: DATASET/models).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Stop after this many images.
    #[arg(long)]
    pub max_images: Option<usize>,
    /// Depth refinement (§4.11) with the dataset's depth images.
    #[arg(long)]
    pub depth: bool,
    /// Skip the query-model calibration (with GT crops it is a second, cheap pass through the networks on at most
    /// 200 crops; the queries do not depend on refinement, so one run of a set is enough).
    #[arg(long)]
    pub no_query_calibration: bool,
    /// Skip the reports (BOP evaluation and calibration) even where the dataset has GT.
    #[arg(long)]
    pub no_eval: bool,
    /// Skip VSD in the BOP evaluation (faster; AR_VSD and AR are then null).
    #[arg(long)]
    pub no_vsd: bool,
    /// A scales file from `posemble uncertainty --recalibrate-on` (recalibration.json): after the run, writes
    /// OUT/calibrated/images.jsonl with each detection's ensemble std scaled per representation.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Output folder (resumable: rerun the same command to continue).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub engine: EngineOpts,
}

/// `infer` / `estimate` with the shard options (apart from [`InferArgs`], which `demo` builds for a whole run).
#[derive(clap::Args, Clone, Debug)]
pub struct ShardedInferArgs {
    #[command(flatten)]
    pub infer: InferArgs,
    /// Run shard I of N only: the images at positions I, I + N, I + 2N, … of the run's order (sorted by scene and
    /// image id, after --max-images), each shard into its own --out; `posemble merge` joins the folders into the
    /// whole run's. The reports are made after the merge (`posemble report`).
    #[arg(long, value_name = "I/N", conflicts_with = "shard_from_env")]
    pub shard: Option<Shard>,
    /// Take the shard from the environment of an array job: POSEMBLE_SHARD_INDEX with POSEMBLE_SHARD_COUNT; a
    /// SLURM array's SLURM_ARRAY_TASK_ID (less SLURM_ARRAY_TASK_MIN) of SLURM_ARRAY_TASK_COUNT; or a Kubernetes
    /// indexed Job's JOB_COMPLETION_INDEX with POSEMBLE_SHARD_COUNT (set to the Job's completions).
    #[arg(long)]
    pub shard_from_env: bool,
}

impl ShardedInferArgs {
    /// The shard to run and where it came from (None: the whole run).
    fn shard(&self) -> Result<Option<(Shard, String)>> {
        if self.shard_from_env {
            let (s, from) = Shard::from_env(|k| std::env::var(k).ok()).context("--shard-from-env")?;
            return Ok(Some((s, from)));
        }
        Ok(self.shard.map(|s| (s, "--shard".to_string())))
    }
}

fn models_dir(dataset: &Path, models: Option<&Path>) -> PathBuf {
    models.map(Path::to_path_buf).unwrap_or_else(|| dataset.join("models"))
}

fn detection_source(a: &InferArgs) -> Result<DetectionSource> {
    match (&a.detections, a.gt_crops) {
        (Some(p), false) => Ok(DetectionSource::File(p.clone())),
        (None, true) => Ok(DetectionSource::GtCrops),
        (None, false) => anyhow::bail!("pass --detections FILE or --gt-crops"),
        (Some(_), true) => anyhow::bail!("--detections and --gt-crops exclude each other"),
    }
}

fn progress_bar(total: u64) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template("infer {bar:30} {pos}/{len} images  {msg}  eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

/// Everything an infer run produced.
pub struct InferOutput {
    pub summary: RunSummary,
    pub value: Value,
    pub calibration: Vec<DomainReport>,
}

fn per_detection_ms(s: &RunSummary) -> Value {
    let n = s.detections.max(1) as f64;
    let t = &s.timings;
    let ms = |x: f64| x * 1000.0 / n;
    json!({
        "crop": ms(t.crop_s), "members": ms(t.members_s), "logz": ms(t.logz_s), "sample": ms(t.sample_s),
        "p3p": ms(t.p3p_s), "score": ms(t.score_s), "select": ms(t.select_s), "refine": ms(t.refine_s),
        "stats": ms(t.stats_s), "total": ms(t.total_s),
    })
}

/// `posemble infer` (and `estimate` with `eval = false`) over the whole run.
pub fn infer_run(a: &InferArgs, eval: bool) -> Result<InferOutput> {
    infer_run_shard(a, None, eval)
}

/// [`infer_run`] over one shard (`shard`: it and where it came from). A shard's folder gets no reports: they need
/// every image (merge the shards, then `posemble report`).
fn infer_run_shard(a: &InferArgs, shard: Option<(Shard, String)>, eval: bool) -> Result<InferOutput> {
    a.engine.normalised().config()?;
    // A bad scales file fails before the engine starts, naming the file and field.
    let recal = a.calibration.as_ref().map(posemble::calibration::recalibrate::Recalibration::read).transpose()?;
    let ctx = GpuContext::shared()?;
    let mdir = models_dir(&a.dataset, a.models.as_deref());
    let models = ModelSet::load(&mdir)?;
    let opts = a.engine.normalised();
    let mut engine = opts.build(ctx, &models)?;
    engine.estimator_config_mut().depth_refine = a.depth;
    let cfg = RunConfig {
        dataset: a.dataset.clone(),
        split: a.test_split.clone(),
        detections: detection_source(a)?,
        out: a.out.clone(),
        max_images: a.max_images,
        use_depth: a.depth,
        fingerprint: opts.fingerprint(engine.config()),
    };
    let label = engine.source().label();
    eprintln!("posemble: {} ensemble of {} members on {}", label, engine.members(), ctx.info.name);
    let bar = progress_bar(0);
    let t0 = std::time::Instant::now();
    let (shard, shard_from) = shard.map_or((Shard::WHOLE, None), |(s, from)| (s, Some(from)));
    let summary = run_dataset_shard(&engine, &cfg, shard, |done, total, dets| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        let s = t0.elapsed().as_secs_f64().max(1e-9);
        bar.set_message(format!("{dets} detections  {:.2} det/s", dets as f64 / s));
    })?;
    bar.finish_and_clear();
    let mut v = json!({
        "ensemble": label,
        "members": engine.members(),
        "adapter": ctx.info.name,
        "run": summary,
        "per_detection_ms": per_detection_ms(&summary),
        "seconds": t0.elapsed().as_secs_f64(),
    });
    if let Some(from) = shard_from {
        v["shard"] = json!(shard.to_string());
        v["shard_from"] = json!(from);
    }
    let mut calibration = Vec::new();
    let ds = BopDataset::open(&a.dataset, &a.test_split)?;
    let has_gt = ds.targets.is_some() && ds.scene_ids.iter().all(|&s| ds.scene(s).is_ok_and(|sc| sc.gt.is_some()));
    if eval && !a.no_eval && !shard.is_whole() {
        v["reports"] = json!(format!(
            "skipped: shard {shard} holds part of the run; merge the shards (posemble merge), then posemble report"
        ));
    } else if eval && !a.no_eval && has_gt {
        let r = reports(ctx, engine.renderer(), &report_config(a), &summary)?;
        // bop, bop_files, calibration, calibration_files.
        if let Value::Object(m) = serde_json::to_value(&r)? {
            for (k, x) in m {
                v[k] = x;
            }
        }
        calibration = r.domains;
        if cfg.detections == DetectionSource::GtCrops && !a.no_query_calibration {
            v["query_calibration"] =
                crate::query_cal::query_calibration(&mut engine, &models, &ds, &a.out, a.max_images)?;
        }
    } else if eval && !a.no_eval {
        v["reports"] = json!("skipped: the dataset has no GT (scene_gt.json, targets)");
    }
    if let (Some(recal), Some(file)) = (&recal, &a.calibration) {
        let dir = a.out.join("calibrated");
        let n = posemble::calibration::recalibrate::recalibrate_images_jsonl(
            recal,
            &a.out.join("images.jsonl"),
            &dir.join("images.jsonl"),
        )?;
        let p = dir.join("recalibration.json");
        std::fs::write(&p, serde_json::to_string_pretty(&recal.to_json())?).map_err(|e| Error::io(&p, e))?;
        v["recalibration"] = json!({ "file": file, "detections": n, "images_jsonl": dir.join("images.jsonl") });
    }
    let path = a.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v)?).map_err(|e| Error::io(&path, e))?;
    v["summary_json"] = json!(path);
    Ok(InferOutput { summary, value: v, calibration })
}

fn report_config(a: &InferArgs) -> RunReportsConfig {
    RunReportsConfig {
        dataset: a.dataset.clone(),
        test_split: a.test_split.clone(),
        models: a.models.clone(),
        out: a.out.clone(),
        compute_vsd: !a.no_vsd,
    }
}

/// The BOP and calibration reports of a finished run, one progress bar per BOP evaluation.
pub fn reports(
    ctx: &GpuContext,
    renderer: &posemble::render::Renderer,
    cfg: &RunReportsConfig,
    s: &RunSummary,
) -> Result<RunReports> {
    let mut bar: Option<(String, indicatif::ProgressBar)> = None;
    let r = run_reports(ctx, renderer, cfg, s, |label, done, total| {
        if bar.as_ref().is_none_or(|(l, _)| l != label) {
            if let Some((_, b)) = bar.take() {
                b.finish_and_clear();
            }
            bar = Some((label.to_string(), crate::bop_eval::progress_bar(total, label)));
        }
        if let Some((_, b)) = &bar {
            b.set_length(total);
            b.set_position(done);
        }
    });
    if let Some((_, b)) = bar {
        b.finish_and_clear();
    }
    Ok(r?)
}

/// `posemble infer`.
pub fn infer(a: &ShardedInferArgs) -> Result<Value> {
    Ok(infer_run_shard(&a.infer, a.shard()?, true)?.value)
}

/// `posemble estimate`: per detection and member the poses (images.jsonl) and BOP19 CSVs, no reports.
pub fn estimate(a: &ShardedInferArgs) -> Result<Value> {
    Ok(infer_run_shard(&a.infer, a.shard()?, false)?.value)
}

/// `posemble debug` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct DebugArgs {
    /// BOP dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Split folder name.
    #[arg(long, default_value = "test")]
    pub test_split: String,
    /// Index of the detection (in run order: images sorted by scene and image id, detections in file order).
    #[arg(long, default_value_t = 0)]
    pub detection: usize,
    /// BOP default-detections file (default: GT crops).
    #[arg(long)]
    pub detections: Option<PathBuf>,
    /// Models folder (default: DATASET/models).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Width of the PNG, px, 64..=4096.
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    /// Height of the PNG, px, 64..=4096.
    #[arg(long, default_value_t = 900)]
    pub height: u32,
    #[command(flatten)]
    pub engine: EngineOpts,
}

/// Smallest and largest side of the debug view's PNG, px: the view is laid out for about 1280×900 and rendered in
/// one RGBA texture (4096² is 64 MiB).
const MIN_DEBUG_VIEW_PX: u64 = 64;
const MAX_DEBUG_VIEW_PX: u64 = 4096;

/// Finds the `index`-th detection of the dataset and runs its image with debug data kept.
pub fn debug_detection<'g>(
    engine: &Engine<'g>,
    ds: &BopDataset,
    source: &DetectionSource,
    index: usize,
) -> Result<(u32, u32, DetectionResult, Vec<DetectionResult>)> {
    let file_dets = posemble::engine::runner::detections_by_image(source)?;
    let mut seen = 0;
    for (scene_id, im_id) in run_images(ds)? {
        let scene = ds.scene(scene_id)?;
        let (dets, _) = image_detections(ds, &scene, im_id, source, &file_dets)?;
        if index < seen + dets.len() {
            let rgb = scene.read_rgb(im_id)?;
            let cam = scene.camera(im_id)?;
            let r = engine.estimate_frame(posemble::engine::frame_id(scene_id, im_id), &rgb, &cam.k, &dets, None)?;
            let all = r.detections.clone();
            return Ok((scene_id, im_id, r.detections[index - seen].clone(), all));
        }
        seen += dets.len();
    }
    anyhow::bail!("--detection {index}: the dataset has only {seen} detections")
}

const REP_COLOURS: [[u8; 3]; 5] = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189]];

/// Reliability curves of a calibration report's domain "all" (pooled per representation).
pub fn curves_from_report(domains: &[DomainReport]) -> Vec<posemble::debug::Curve> {
    let Some(d) = domains.iter().find(|d| d.domain == "all") else { return Vec::new() };
    d.representations
        .iter()
        .enumerate()
        .filter_map(|(i, r)| {
            let p = r.pooled.as_ref()?;
            Some(posemble::debug::Curve {
                label: format!("{} UCS {:.3}", r.representation, p.metrics.ucs),
                points: p.reliability.expected.iter().copied().zip(p.reliability.observed.iter().copied()).collect(),
                rgb: REP_COLOURS[i % REP_COLOURS.len()],
            })
        })
        .collect()
}

/// Curves over one image's detections (what `debug` shows without a dataset-level report).
fn curves_from_detections(dets: &[DetectionResult]) -> Vec<posemble::debug::Curve> {
    use posemble::calibration::reliability::{reliability_diagram, uniform_levels, ProportionType};
    let Ok(levels) = uniform_levels(0.1) else { return Vec::new() };
    Representation::ALL
        .iter()
        .enumerate()
        .filter_map(|(i, &rep)| {
            let (mut mu, mut sd, mut y) = (Vec::new(), Vec::new(), Vec::new());
            for d in dets {
                let (Some(s), Some(gt)) = (&d.ensemble, d.detection.gt_pose) else { continue };
                let Ok((_, c)) = s.target_components(&gt) else { continue };
                for k in 0..c.get(rep).len() {
                    if s.std.get(rep)[k] > 0.0 {
                        mu.push(s.mean.get(rep)[k]);
                        sd.push(s.std.get(rep)[k]);
                        y.push(c.get(rep)[k]);
                    }
                }
            }
            let diag = reliability_diagram(&mu, &sd, &y, &levels, ProportionType::Quantile).ok()?;
            Some(posemble::debug::Curve {
                label: format!("{} ({} values)", rep.name(), mu.len()),
                points: diag.expected.iter().copied().zip(diag.observed.iter().copied()).collect(),
                rgb: REP_COLOURS[i % REP_COLOURS.len()],
            })
        })
        .collect()
}

/// Builds and writes the debug view of one detection.
#[allow(clippy::too_many_arguments)]
pub fn write_debug_view(
    engine: &Engine,
    scene_id: u32,
    im_id: u32,
    index: usize,
    det: &DetectionResult,
    curves: Vec<posemble::debug::Curve>,
    curves_note: &str,
    out: &Path,
    size: (u32, u32),
) -> Result<PathBuf> {
    crate::debug_view::write(engine, scene_id, im_id, index, det, curves, curves_note, out, size)
}

/// `posemble debug`.
pub fn debug(a: &DebugArgs) -> Result<Value> {
    limits::check_range("--width", a.width as u64, MIN_DEBUG_VIEW_PX, MAX_DEBUG_VIEW_PX)?;
    limits::check_range("--height", a.height as u64, MIN_DEBUG_VIEW_PX, MAX_DEBUG_VIEW_PX)?;
    a.engine.normalised().config()?;
    let ctx = GpuContext::shared()?;
    let models = ModelSet::load(models_dir(&a.dataset, a.models.as_deref()))?;
    let mut opts = a.engine.normalised();
    if opts.weights.is_empty() && !opts.simulated {
        anyhow::bail!("pass --weights or --simulated");
    }
    opts.quick |= opts.res.is_none() && opts.simulated;
    let mut engine = opts.build(ctx, &models)?;
    engine.set_keep_debug(true);
    let ds = BopDataset::open(&a.dataset, &a.test_split)?;
    let source = a.detections.clone().map_or(DetectionSource::GtCrops, DetectionSource::File);
    let (scene_id, im_id, det, all) = debug_detection(&engine, &ds, &source, a.detection)?;
    let curves = curves_from_detections(&all);
    let path = write_debug_view(
        &engine,
        scene_id,
        im_id,
        a.detection,
        &det,
        curves,
        &format!("reliability over the {} detections of this image", all.len()),
        &a.out,
        (a.width, a.height),
    )
    .context("debug view")?;
    Ok(json!({
        "png": path, "scene_id": scene_id, "im_id": im_id, "obj_id": det.detection.obj_id,
        "ensemble": engine.source().label(), "members_with_pose": det.member_poses.len(), "reason": det.reason,
    }))
}
