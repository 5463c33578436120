//! `posemble train`: SurfEmb's training loop (spec surfemb-training.md §2–3) on burn's CPU backend. Each step
//! builds `batch` items ([`super::targets::ItemMaker`], augmented by [`super::augment`]), runs the query net on
//! the batch (BatchNorm in train mode, or frozen), takes mask BCE + InfoNCE ([`super::loss`]) with the key nets
//! on the noisy positives and negatives, and steps Adam ([`super::optim`]). Every random choice is keyed by
//! (seed, step, item), so the same seed and settings give bit-identical weights, and a resumed run continues the
//! same sequence. Writes to OUT: config.json, log.jsonl (one line per step), val.jsonl, loss.png,
//! checkpoint.safetensors (every `checkpoint_every` steps and at the end) and member.safetensors.

use super::checkpoint;
use super::dataset::{DatasetConfig, TrainDataset};
use super::loss::{gather_queries, info_nce, mask_bce};
use super::optim::{OptimConfig, TrainOptimizer};
use super::targets::{ItemConfig, ItemKey, ItemMaker, TrainItem, TrainObjects};
use crate::gpu::GpuContext;
use crate::io::models::ModelSet;
use crate::nets::burn_net::{BnMode, BurnMember};
use crate::nets::init::init_member_with;
use crate::nets::weights::{write_safetensors, NetShape};
use crate::render::Renderer;
use crate::report::loss_plot::{plot_loss_curves, LossSeries};
use crate::rng::CounterRng;
use crate::{Error, Result};
use burn::tensor::{Device, Tensor, TensorData};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// RNG stream of the key noise.
const NOISE_STREAM: u32 = 0x4e4f_4953;
/// The `step` of validation item keys (never a training step).
const VAL_STEP: u32 = u32::MAX;

/// How BatchNorm is handled while training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum BnTraining {
    /// SurfEmb: batch statistics, running statistics updated (momentum 0.1).
    Batch,
    /// Running statistics only (eval mode), a deviation for very small batches (spec §7.10).
    Frozen,
}

/// Everything a run depends on; written to config.json and every checkpoint's metadata.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// Seed of the initialisation and of every data draw.
    pub seed: u64,
    /// Width multiplier w (1 = SurfEmb).
    pub width: f64,
    /// SIREN hidden width (SurfEmb: 256).
    pub siren_hidden: usize,
    /// Crop side, px (SurfEmb: 224; a multiple of 32).
    pub res_px: u32,
    /// Crops per step (SurfEmb: 16).
    pub batch: usize,
    /// Optimizer steps in all (SurfEmb: 500,000).
    pub steps: u64,
    /// Positive pixels per crop (SurfEmb: 1024).
    pub n_pos: usize,
    /// Negative surface points per crop (SurfEmb: 1024).
    pub n_neg: usize,
    /// σ of the key noise in normalised units (SurfEmb: 1e-3).
    pub key_noise: f64,
    /// Learning rates and warm-up.
    pub optim: OptimConfig,
    /// BatchNorm handling.
    pub bn: BnTraining,
    /// Photometric augmentation on (SurfEmb: on).
    pub augment: bool,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// Steps between validations (SurfEmb: ≈ 625); 0 = only at the end.
    pub val_every: u64,
    /// Validation crops per validation (from the held-out instances).
    pub val_items: usize,
    /// Dataset split, filters and hold-out.
    pub dataset: DatasetConfigSer,
}

/// The serialisable part of [`DatasetConfig`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatasetConfigSer {
    /// Split folder (train_pbr).
    pub split: String,
    /// visib_fract filter (SurfEmb: 0.1).
    pub min_visib_fract: f64,
    /// px_count_visib filter (SurfEmb: 1024).
    pub min_px_count_visib: u64,
    /// Held-out instances (SurfEmb: 200).
    pub val_instances: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 0,
            width: 1.0,
            siren_hidden: 256,
            res_px: 224,
            batch: 16,
            steps: 500_000,
            n_pos: 1024,
            n_neg: 1024,
            key_noise: 1e-3,
            optim: OptimConfig::default(),
            bn: BnTraining::Batch,
            augment: true,
            checkpoint_every: 625,
            val_every: 625,
            val_items: 16,
            dataset: DatasetConfigSer {
                split: "train_pbr".into(),
                min_visib_fract: 0.1,
                min_px_count_visib: 1024,
                val_instances: 200,
            },
        }
    }
}

impl TrainConfig {
    /// Checks every field; errors name the option.
    pub fn validate(&self) -> Result<NetShape> {
        let shape = NetShape::from_width(self.width, self.siren_hidden)?;
        let bad = |what: &str, why: String| Err(Error::invalid(what, why));
        if self.res_px == 0 || self.res_px % 32 != 0 || self.res_px > 1024 {
            return bad("--res", format!("{}: must be a multiple of 32 in 32..=1024", self.res_px));
        }
        if !(1..=256).contains(&self.batch) {
            return bad("--batch", format!("{}: must be 1..=256", self.batch));
        }
        if self.bn == BnTraining::Batch && self.batch < 2 {
            return bad("--batch", "batch statistics need at least 2 crops (or --bn frozen)".into());
        }
        if !(1..=65_536).contains(&self.n_pos) || !(1..=65_536).contains(&self.n_neg) {
            return bad("--n-pos/--n-neg", format!("{} / {}: must be 1..=65536", self.n_pos, self.n_neg));
        }
        if self.steps == 0 || self.steps > 100_000_000 {
            return bad("--steps", format!("{}: must be 1..=1e8", self.steps));
        }
        if !(self.key_noise >= 0.0 && self.key_noise.is_finite()) {
            return bad("--key-noise", format!("{}: must be ≥ 0", self.key_noise));
        }
        let o = &self.optim;
        if !(o.lr_cnn >= 0.0 && o.lr_cnn.is_finite() && o.lr_mlp >= 0.0 && o.lr_mlp.is_finite()) {
            return bad("--lr-cnn/--lr-mlp", format!("{} / {}: must be finite and ≥ 0", o.lr_cnn, o.lr_mlp));
        }
        if self.checkpoint_every == 0 {
            return bad("--checkpoint-every", "must be ≥ 1".into());
        }
        Ok(shape)
    }

    fn dataset_config(&self) -> DatasetConfig {
        let mut d = DatasetConfig::for_split(&self.dataset.split);
        d.min_visib_fract = self.dataset.min_visib_fract;
        d.min_px_count_visib = self.dataset.min_px_count_visib;
        d.val_instances = self.dataset.val_instances;
        d
    }
}

/// One logged step.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct StepLog {
    /// Optimizer step (0-based).
    pub step: u64,
    /// Mask BCE.
    pub mask_loss: f64,
    /// InfoNCE.
    pub nce_loss: f64,
    /// lr of the cnn group at this step.
    pub lr_cnn: f64,
    /// Wall time of the step, s.
    pub seconds: f64,
}

/// What a finished run reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainSummary {
    /// Steps run in this call (after a resume, fewer than `steps`).
    pub steps_run: u64,
    /// Steps per second over this call.
    pub steps_per_s: f64,
    /// Mean losses of the first and last 10 % of all logged steps.
    pub first_mask_loss: f64,
    /// See `first_mask_loss`.
    pub first_nce_loss: f64,
    /// See `first_mask_loss`.
    pub last_mask_loss: f64,
    /// See `first_mask_loss`.
    pub last_nce_loss: f64,
    /// Last validation (mask, nce), if any.
    pub val: Option<(f64, f64)>,
    /// The trained member.
    pub member_path: PathBuf,
    /// Instances kept and held out.
    pub dataset: super::dataset::DatasetSummary,
}

/// One batch's inputs as tensors on `device`.
fn batch_loss(
    member: &mut BurnMember,
    items: &[TrainItem],
    cfg: &TrainConfig,
    noise: &mut [CounterRng],
    mode: BnMode,
) -> Result<(Tensor<1>, Tensor<1>)> {
    let device = member.device().clone();
    let r = cfg.res_px as usize;
    let b = items.len();
    let input: Vec<f32> = items.iter().flat_map(|it| it.input_chw()).collect();
    let x = Tensor::<1>::from_data(TensorData::new(input, [b * 3 * r * r]), &device).reshape([b, 3, r, r]);
    let objects: Vec<usize> = items.iter().map(|it| it.obj_index).collect();
    let out = member.forward(x, &objects, mode)?;
    let target: Vec<f32> = items.iter().flat_map(|it| it.obj_coord.iter().map(|p| p[3])).collect();
    let target = Tensor::<1>::from_data(TensorData::new(target, [b * r * r]), &device).reshape([b, r * r]);
    let logits = out.clone().narrow(1, 0, 1).reshape([b, r * r]);
    let l_mask = mask_bce(logits, target);
    let mut l_nce: Option<Tensor<1>> = None;
    for (i, it) in items.iter().enumerate() {
        let rng = &mut noise[i];
        let noisy = |p: [f32; 3], rng: &mut CounterRng| p.map(|v| v + (cfg.key_noise * rng.next_normal()) as f32);
        let pos: Vec<f32> = it
            .positives
            .iter()
            .flat_map(|&[y, xx]| {
                let c = it.obj_coord[y as usize * r + xx as usize];
                noisy([c[0], c[1], c[2]], rng)
            })
            .collect();
        let neg: Vec<f32> = it.negatives.iter().flat_map(|&p| noisy(p, rng)).collect();
        let (np, nn) = (it.positives.len(), it.negatives.len());
        let kp = member
            .keys(it.obj_index, Tensor::<1>::from_data(TensorData::new(pos, [np * 3]), &device).reshape([np, 3]))?;
        let kn = member
            .keys(it.obj_index, Tensor::<1>::from_data(TensorData::new(neg, [nn * 3]), &device).reshape([nn, 3]))?;
        let q = gather_queries(out.clone().narrow(0, i, 1).reshape([13, r, r]), &it.positives);
        let l = info_nce(q, kp, kn);
        l_nce = Some(match l_nce {
            None => l,
            Some(acc) => acc + l,
        });
    }
    let l_nce = l_nce.ok_or_else(|| Error::invalid("batch", "empty"))? / b as f64;
    Ok((l_mask, l_nce))
}

fn json_err(e: serde_json::Error) -> Error {
    Error::invalid("JSON", e.to_string())
}

fn scalar(t: &Tensor<1>) -> Result<f64> {
    Ok(crate::nets::burn_net::to_vec(t)?.first().copied().unwrap_or(f32::NAN) as f64)
}

/// Makes the items of step `step` (training) or of the validation set.
fn make_items(
    maker: &ItemMaker,
    ds: &TrainDataset,
    picks: &[(usize, ItemKey)],
    augment: bool,
) -> Result<Vec<TrainItem>> {
    picks
        .iter()
        .map(|&(idx, key)| {
            let mut pre = |img: &mut image::RgbImage, aabb: [u32; 4], rng: &mut CounterRng| {
                if augment {
                    super::augment::pre_crop(img, aabb, rng)
                }
            };
            let mut post = |img: &mut image::RgbImage, rng: &mut CounterRng| {
                if augment {
                    super::augment::post_crop(img, rng)
                }
            };
            maker.make(ds, idx, key, &mut pre, &mut post)
        })
        .collect()
}

fn append_line(path: &Path, line: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| Error::io(path, e))?;
    writeln!(f, "{line}").map_err(|e| Error::io(path, e))
}

/// Reads log.jsonl lines with step < `keep_below` (a resumed run drops what came after its checkpoint).
fn read_log(path: &Path, keep_below: u64) -> Result<Vec<StepLog>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let s: StepLog =
            serde_json::from_str(l).map_err(|e| Error::parse(path, format!("line {}", i + 1), e.to_string()))?;
        if s.step < keep_below {
            out.push(s);
        }
    }
    Ok(out)
}

/// Runs (or resumes) training of one member on `dataset_root` into `out`.
pub fn train(
    ctx: &GpuContext,
    dataset_root: &Path,
    models_dir: &Path,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    progress: bool,
) -> Result<TrainSummary> {
    let shape = cfg.validate()?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let models = ModelSet::load(models_dir)?;
    let ds = TrainDataset::open(dataset_root, &models, &cfg.dataset_config())?;
    if ds.train.is_empty() {
        return Err(Error::invalid(
            format!("training set {}", ds.split_dir.display()),
            format!("no instance passes the filters ({:?})", ds.summary),
        ));
    }
    let objects = TrainObjects::new(ctx, &models)?;
    let renderer = Renderer::new(ctx)?;
    let mut item_cfg = ItemConfig { n_pos: cfg.n_pos, n_neg: cfg.n_neg, ..Default::default() };
    item_cfg.crop.res_px = cfg.res_px;
    let maker = ItemMaker { ctx, renderer: &renderer, objects: &objects, cfg: item_cfg };
    let config_json = serde_json::to_string_pretty(cfg).map_err(json_err)?;
    std::fs::write(out.join("config.json"), &config_json).map_err(|e| Error::io(out.join("config.json"), e))?;

    let device = Device::flex().autodiff();
    let ckpt_path = out.join("checkpoint.safetensors");
    let fresh = init_member_with(cfg.seed, 0, ds.obj_ids.len(), shape);
    let mut member = BurnMember::from_weights(&fresh, &device)?.require_grad();
    let mut opt = TrainOptimizer::new(&member, cfg.optim);
    if resume && ckpt_path.exists() {
        let c = checkpoint::load(&ckpt_path, &member)?;
        let saved: TrainConfig = serde_json::from_str(&c.config_json)
            .map_err(|e| Error::parse(&ckpt_path, "__metadata__.posemble.train.config", e.to_string()))?;
        if (TrainConfig { steps: cfg.steps, ..saved.clone() }) != *cfg {
            return Err(Error::invalid(
                format!("--resume {}", ckpt_path.display()),
                "the checkpoint was written with other settings (only --steps may change); see its config".to_string(),
            ));
        }
        member = BurnMember::from_weights(&c.weights, &device)?.require_grad();
        if c.step > cfg.steps {
            return Err(Error::invalid(
                format!("--resume {}", ckpt_path.display()),
                format!("the checkpoint is at step {} > --steps {}", c.step, cfg.steps),
            ));
        }
        opt.import(&member, c.moments, c.step)?;
    } else if resume {
        return Err(Error::invalid("--resume", format!("no checkpoint at {}", ckpt_path.display())));
    }
    let log_path = out.join("log.jsonl");
    let mut logs = read_log(&log_path, opt.step)?;
    let text: String = logs.iter().map(|l| serde_json::to_string(l).unwrap_or_default() + "\n").collect();
    std::fs::write(&log_path, text).map_err(|e| Error::io(&log_path, e))?;
    let val_path = out.join("val.jsonl");
    if !resume {
        let _ = std::fs::remove_file(&val_path);
    }
    let mode = match cfg.bn {
        BnTraining::Batch => BnMode::Train { momentum: 0.1 },
        BnTraining::Frozen => BnMode::Eval,
    };
    let bar = progress.then(|| {
        let b = indicatif::ProgressBar::new(cfg.steps);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} [{elapsed} < {eta}]")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_position(opt.step);
        b
    });
    let n_train = ds.train.len() as u64;
    let t_run = Instant::now();
    let start_step = opt.step;
    let mut last_val = None;
    while opt.step < cfg.steps {
        let step = opt.step;
        let t = Instant::now();
        let picks: Vec<(usize, ItemKey)> = (0..cfg.batch as u64)
            .map(|b| {
                let g = step * cfg.batch as u64 + b;
                let order = ds.epoch_order(cfg.seed, (g / n_train) as u32);
                (order[(g % n_train) as usize], ItemKey { seed: cfg.seed, step: step as u32, item: b as u32 })
            })
            .collect();
        let items = make_items(&maker, &ds, &picks, cfg.augment)?;
        let mut noise: Vec<CounterRng> =
            (0..items.len()).map(|b| CounterRng::new(cfg.seed, [NOISE_STREAM, step as u32, b as u32])).collect();
        let (l_mask, l_nce) = batch_loss(&mut member, &items, cfg, &mut noise, mode)?;
        let (m, n) = (scalar(&l_mask)?, scalar(&l_nce)?);
        if !(m.is_finite() && n.is_finite()) {
            return Err(Error::invalid("training", format!("loss is not finite at step {step} (mask {m}, nce {n})")));
        }
        let grads = (l_mask + l_nce).backward();
        let lr = cfg.optim.lr_cnn * cfg.optim.warmup_factor(step);
        opt.step(&mut member, &grads)?;
        let log = StepLog { step, mask_loss: m, nce_loss: n, lr_cnn: lr, seconds: t.elapsed().as_secs_f64() };
        append_line(&log_path, &serde_json::to_string(&log).map_err(json_err)?)?;
        logs.push(log);
        if let Some(b) = &bar {
            let done = (opt.step - start_step) as f64;
            b.set_message(format!("mask {m:.4} nce {n:.3} {:.2} steps/s", done / t_run.elapsed().as_secs_f64()));
            b.set_position(opt.step);
        }
        let at_end = opt.step == cfg.steps;
        if (cfg.val_every > 0 && opt.step % cfg.val_every == 0) || at_end {
            last_val = validate(&mut member, &maker, &ds, cfg, opt.step, &val_path)?.or(last_val);
        }
        if opt.step % cfg.checkpoint_every == 0 || at_end {
            checkpoint::save(&ckpt_path, &member, &opt.export()?, opt.step, &config_json)?;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let secs = t_run.elapsed().as_secs_f64();
    let member_path = out.join("member.safetensors");
    let mut meta = BTreeMap::new();
    meta.insert("posemble.train.config".to_string(), config_json.clone());
    meta.insert("posemble.train.steps".to_string(), opt.step.to_string());
    write_safetensors(&member_path, &member.state_dict()?, meta)?;
    let series = LossSeries {
        label: format!("seed {}", cfg.seed),
        nce: logs.iter().map(|l| (l.step as f64, l.nce_loss)).collect(),
        mask: logs.iter().map(|l| (l.step as f64, l.mask_loss)).collect(),
    };
    plot_loss_curves(
        out.join("loss.png"),
        &format!("posemble train (w = {}, {} px)", shape.width_label(), cfg.res_px),
        &[series],
    )?;
    let tenth = (logs.len() / 10).max(1);
    let mean = |s: &[StepLog], f: fn(&StepLog) -> f64| s.iter().map(f).sum::<f64>() / s.len().max(1) as f64;
    let (first, last) = (&logs[..tenth.min(logs.len())], &logs[logs.len().saturating_sub(tenth)..]);
    let steps_run = opt.step - start_step;
    Ok(TrainSummary {
        steps_run,
        steps_per_s: steps_run as f64 / secs.max(1e-9),
        first_mask_loss: mean(first, |l| l.mask_loss),
        first_nce_loss: mean(first, |l| l.nce_loss),
        last_mask_loss: mean(last, |l| l.mask_loss),
        last_nce_loss: mean(last, |l| l.nce_loss),
        val: last_val,
        member_path,
        dataset: ds.summary.clone(),
    })
}

/// Losses on the held-out instances (fixed item keys, BatchNorm in eval mode, no optimizer step); None without
/// held-out instances.
fn validate(
    member: &mut BurnMember,
    maker: &ItemMaker,
    ds: &TrainDataset,
    cfg: &TrainConfig,
    step: u64,
    path: &Path,
) -> Result<Option<(f64, f64)>> {
    if ds.val.is_empty() || cfg.val_items == 0 {
        return Ok(None);
    }
    let picks: Vec<(usize, ItemKey)> = (0..cfg.val_items.min(ds.val.len()))
        .map(|j| (ds.val[j], ItemKey { seed: cfg.seed, step: VAL_STEP, item: j as u32 }))
        .collect();
    let (mut m, mut n) = (0.0, 0.0);
    for chunk in picks.chunks(cfg.batch) {
        let items = make_items(maker, ds, chunk, cfg.augment)?;
        let mut noise: Vec<CounterRng> =
            (0..items.len()).map(|b| CounterRng::new(cfg.seed, [NOISE_STREAM, VAL_STEP, b as u32])).collect();
        let (lm, ln) = batch_loss(member, &items, cfg, &mut noise, BnMode::Eval)?;
        m += scalar(&lm.detach())? * items.len() as f64;
        n += scalar(&ln.detach())? * items.len() as f64;
    }
    let k = picks.len() as f64;
    let (m, n) = (m / k, n / k);
    append_line(path, &serde_json::json!({"step": step, "mask_loss": m, "nce_loss": n}).to_string())?;
    Ok(Some((m, n)))
}
