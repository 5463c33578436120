//! `init-ensemble`, `forward` and `keys`: the ensemble networks from the command line, for checks against PyTorch.

use anyhow::{Context, Result};
use posemble::gpu::GpuContext;
use posemble::io::npy::write_npy_f32;
use posemble::nets::torch_ckpt::{self, HyperValue};
use posemble::nets::{init, normalize_rgb, weights, Crop, CropOutput, Ensemble};
use posemble::Error;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Member file format of `init-ensemble`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemberFormat {
    /// posemble's safetensors (DIR/member_NN.safetensors).
    Safetensors,
    /// SurfEmb's PyTorch Lightning checkpoint (DIR/member_NN.ckpt), loadable by SurfEmb's strict loader at w = 1.
    Ckpt,
}

/// `posemble init-ensemble`.
#[derive(clap::Args, Clone, Debug)]
pub struct InitEnsembleArgs {
    /// Members, 1..=64.
    #[arg(long)]
    pub members: usize,
    /// Objects (one decoder and one SIREN each), 1..=64.
    #[arg(long)]
    pub objects: usize,
    /// Seed; member i draws from its own stream, the same seed gives identical files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Width multiplier w: every encoder/decoder channel count is SurfEmb's × w (1, 0.5, 0.25 or 0.125).
    #[arg(long, default_value_t = 1.0)]
    pub width: f64,
    /// SIREN hidden width, 1..=4096 (SurfEmb: 256).
    #[arg(long, default_value_t = posemble::nets::weights::SURFEMB_SIREN_HIDDEN)]
    pub siren_hidden: usize,
    /// File format.
    #[arg(long, value_enum, default_value_t = MemberFormat::Safetensors)]
    pub format: MemberFormat,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// Writes N freshly initialised members (paper's initialisation) of width w as safetensors or SurfEmb `.ckpt`.
pub fn init_ensemble(a: &InitEnsembleArgs) -> Result<Value> {
    let (members, objects, seed, out) = (a.members, a.objects, a.seed, a.out.as_path());
    if !(1..=init::MAX_MEMBERS).contains(&members) {
        anyhow::bail!(
            "--members {members}: must be 1 to {} (each member is a file of 45 MB + 27 MB per object at w = 1)",
            init::MAX_MEMBERS
        );
    }
    if !(1..=init::MAX_OBJECTS).contains(&objects) {
        anyhow::bail!("--objects {objects}: must be 1 to {} (BOP's largest dataset has 33 objects)", init::MAX_OBJECTS);
    }
    let shape = weights::NetShape::from_width(a.width, a.siren_hidden)
        .with_context(|| format!("--width {} --siren-hidden {}", a.width, a.siren_hidden))?;
    let paths = match a.format {
        MemberFormat::Safetensors => init::init_ensemble_with(out, members, objects, seed, shape)?,
        MemberFormat::Ckpt => {
            std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
            let hyper = BTreeMap::from([
                ("posemble_init".to_string(), "He normal convs, identity BN, SIREN uniform".into()),
                ("posemble_seed".to_string(), HyperValue::Str(seed.to_string())),
            ]);
            (0..members)
                .map(|m| {
                    let w = init::init_member_with(seed, m as u32, objects, shape);
                    let mut hyper = hyper.clone();
                    hyper.insert("posemble_member".to_string(), HyperValue::Int(m as i64));
                    let path = out.join(format!("member_{m:02}.ckpt"));
                    torch_ckpt::write_surfemb_ckpt(&path, &w, &hyper, 0)?;
                    Ok(path)
                })
                .collect::<posemble::Result<Vec<_>>>()?
        }
    };
    let params = init::init_member_with(seed, 0, objects, shape).parameter_count();
    Ok(json!({
        "members": paths,
        "objects": objects,
        "seed": seed,
        "width": shape.width_multiplier(),
        "siren_hidden": shape.siren_hidden,
        "format": format!("{:?}", a.format).to_lowercase(),
        "parameters_per_member": params,
    }))
}

fn load(ctx: &GpuContext, w: &[PathBuf]) -> Result<(Ensemble, Vec<PathBuf>)> {
    let paths = weights::member_paths(w)?;
    let members = paths.iter().map(weights::load_member).collect::<posemble::Result<Vec<_>>>()?;
    Ok((Ensemble::new(ctx, &members)?, paths))
}

fn read_input(image: Option<&Path>, input: Option<&Path>) -> Result<(Vec<f32>, usize)> {
    match (image, input) {
        (Some(p), None) => {
            let img = image::open(p).map_err(|e| Error::parse(p, "image", e.to_string()))?.to_rgb8();
            if img.width() != img.height() {
                return Err(
                    Error::parse(p, "image", format!("{}×{} crop: must be square", img.width(), img.height())).into()
                );
            }
            Ok((normalize_rgb(&img), img.width() as usize))
        }
        (None, Some(p)) => Ok(posemble::io::npy::read_npy_crop_f32(p)?),
        _ => anyhow::bail!("give exactly one of --image and --input"),
    }
}

/// Query-net forward of one crop through every member.
pub fn forward(
    weights: &[PathBuf],
    object: usize,
    image: Option<&Path>,
    input: Option<&Path>,
    rotation_ensemble: bool,
    out: &Path,
) -> Result<Value> {
    let (x, res) = read_input(image, input)?;
    let ctx = GpuContext::shared()?;
    let (ens, paths) = load(ctx, weights)?;
    let crop = [Crop { object, input: &x }];
    let t0 = std::time::Instant::now();
    let outs: Vec<CropOutput> = if rotation_ensemble {
        ens.forward_rotation_ensemble(ctx, &crop)?.into_iter().map(|mut m| m.remove(0)).collect()
    } else {
        ens.forward(ctx, &crop)?.read(ctx)?.into_iter().map(|mut m| m.remove(0)).collect()
    };
    let secs = t0.elapsed().as_secs_f64();
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let n = outs.len();
    let lead: Vec<usize> = if n > 1 { vec![n] } else { vec![] };
    let mask: Vec<f32> = outs.iter().flat_map(|o| o.mask_logits.iter().copied()).collect();
    let query: Vec<f32> = outs.iter().flat_map(|o| o.query.iter().copied()).collect();
    let (mp, qp) = (out.join("mask_logits.npy"), out.join("query.npy"));
    write_npy_f32(&mp, &[lead.clone(), vec![res, res]].concat(), &mask)?;
    write_npy_f32(&qp, &[lead, vec![res, res, 12]].concat(), &query)?;
    let flops = ens.flops_per_crop(res) * n as u64 * if rotation_ensemble { 4 } else { 1 };
    Ok(json!({
        "adapter": ctx.info.name,
        "members": paths,
        "object_index": object,
        "res": res,
        "rotation_ensemble": rotation_ensemble,
        "seconds": secs,
        "gflop": flops as f64 / 1e9,
        "memory": ens.memory(ctx),
        "files": [mp, qp],
    }))
}

/// Key-net forward of normalised points through every member.
pub fn keys(weights: &[PathBuf], object: usize, points: &Path, out: &Path) -> Result<Value> {
    let (p, n_points) = posemble::io::npy::read_npy_points_f32(points)?;
    let shape = [n_points, 3];
    let ctx = GpuContext::shared()?;
    let (ens, paths) = load(ctx, weights)?;
    let bufs = ens.keys(ctx, object, &p)?;
    let mut all = Vec::new();
    for b in &bufs {
        all.extend(b.read(ctx)?);
    }
    let n = bufs.len();
    let shape: Vec<usize> = if n > 1 { vec![n, shape[0], 12] } else { vec![shape[0], 12] };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e)).context("output folder")?;
    }
    write_npy_f32(out, &shape, &all)?;
    Ok(
        json!({ "members": paths, "object_index": object, "points": shape[shape.len() - 2], "out": out, "shape": shape }),
    )
}
