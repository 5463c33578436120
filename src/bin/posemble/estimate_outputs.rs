//! `posemble estimate-outputs --outputs DIR --out DIR`: the estimator and the ensemble statistics on network
//! outputs made elsewhere (a SurfEmb member in PyTorch), read from .npy files, through the library's
//! `outputs::estimate_outputs`. The layout of DIR (also in README.md):
//!
//! - `meta.json`: `K_crop` (9 numbers, row-major), `members` (N); the object by `diameter_mm`, `mesh` (a
//!   .ply/.obj) and/or `models_info` + `obj_id` (diameter and symmetries; the mesh for depth refinement); optional
//!   `detection_id` (keys the random streams; an engine run's gives its draws), `hypotheses`, `seed`, `alpha`,
//!   `down_sample`, `depth_refine` (needs `depth.npy` and the mesh). Paths are relative to DIR.
//! - `points.npy`, `normals.npy`: float32 (m, 3), the surface points (model frame, mm) and unit normals.
//! - per member k (two digits, from 00): `member_KK_queries.npy` float32 (res, res, 12) — channels last, SurfEmb's
//!   (12, res, res) transposed —, `member_KK_mask_logits.npy` float32 (res, res), `member_KK_keys.npy` float32
//!   (m, 12), the member's keys of the points.
//! - optional `depth.npy`: float32 (res, res), sensor depth in the crop, mm, 0 = no measurement.
//!
//! Writes OUT/result.json: per member the pose, hypothesis score and counts (or the reason there is none), the
//! ensemble's mean pose and standard deviations per representation (or the reason there are none). Refinement
//! is off: it keys points of the rendered surface, which only the networks can (the Python API takes a `key_fn`).

use anyhow::Result;
use posemble::ensemble::{Representation, StatsConfig};
use posemble::gpu::GpuContext;
use posemble::hypotheses::EstimatorConfig;
use posemble::io::npy::{check_finite, read_npy_f32};
use posemble::outputs::{estimate_outputs, MemberOutputs, OutputsInput, OutputsObject};
use posemble::{Error, Intrinsics, Pose};
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};

/// `posemble estimate-outputs` arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct EstimateOutputsArgs {
    /// Folder of the outputs: meta.json, points.npy, normals.npy, member_KK_{queries,mask_logits,keys}.npy
    /// (the layout is in README.md, "Your own network outputs").
    #[arg(long)]
    pub outputs: PathBuf,
    /// Output folder (created): result.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// The keys meta.json may hold.
const META_KEYS: [&str; 12] = [
    "K_crop",
    "members",
    "mesh",
    "models_info",
    "obj_id",
    "diameter_mm",
    "detection_id",
    "hypotheses",
    "seed",
    "alpha",
    "down_sample",
    "depth_refine",
];

/// meta.json, every field checked by name.
struct Meta {
    k_crop: Intrinsics,
    members: usize,
    mesh: Option<PathBuf>,
    models_info: Option<(PathBuf, u32)>,
    diameter_mm: Option<f64>,
    detection_id: u32,
    cfg: EstimatorConfig,
}

fn read_meta(dir: &Path) -> Result<Meta, Error> {
    let path = dir.join("meta.json");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| Error::parse(&path, "json", e.to_string()))?;
    let obj = v.as_object().ok_or_else(|| Error::parse(&path, "json", "expected an object"))?;
    if let Some(k) = obj.keys().find(|k| !META_KEYS.contains(&k.as_str())) {
        return Err(Error::parse(&path, k.as_str(), format!("unknown key (known: {})", META_KEYS.join(", "))));
    }
    let bad = |k: &str, want: &str| Error::parse(&path, k, format!("expected {want}"));
    let uint = |k: &str| -> Result<Option<u64>, Error> {
        obj.get(k).map(|x| x.as_u64().ok_or_else(|| bad(k, "an integer ≥ 0"))).transpose()
    };
    let u32_of = |k: &str| -> Result<Option<u32>, Error> {
        uint(k)?.map(|x| u32::try_from(x).map_err(|_| bad(k, "a 32-bit integer"))).transpose()
    };
    let num = |k: &str| -> Result<Option<f64>, Error> {
        obj.get(k).map(|x| x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| bad(k, "a finite number"))).transpose()
    };
    let file = |k: &str| -> Result<Option<PathBuf>, Error> {
        obj.get(k).map(|x| x.as_str().map(|s| dir.join(s)).ok_or_else(|| bad(k, "a path (text)"))).transpose()
    };
    let k9: Vec<f64> = match obj.get("K_crop").and_then(Value::as_array) {
        Some(a) if a.len() == 9 => a.iter().filter_map(Value::as_f64).collect(),
        _ => return Err(bad("K_crop", "9 numbers (the crop's 3×3 intrinsics, row-major)")),
    };
    if k9.len() != 9 {
        return Err(bad("K_crop", "9 numbers"));
    }
    let k_crop = Intrinsics::from_row_major(&k9).map_err(|e| Error::parse(&path, "K_crop", e.to_string()))?;
    let members = uint("members")?.ok_or_else(|| Error::parse(&path, "members", "missing"))? as usize;
    let models_info = match (file("models_info")?, u32_of("obj_id")?) {
        (Some(p), Some(id)) => Some((p, id)),
        (None, None) => None,
        _ => return Err(Error::parse(&path, "models_info/obj_id", "give both or neither")),
    };
    let mut cfg = EstimatorConfig { refine: false, ..Default::default() };
    if let Some(h) = uint("hypotheses")? {
        cfg.n_hyp = usize::try_from(h).map_err(|_| bad("hypotheses", "a count"))?;
    }
    if let Some(s) = uint("seed")? {
        cfg.seed = s;
    }
    if let Some(a) = num("alpha")? {
        cfg.alpha = a;
    }
    if let Some(d) = uint("down_sample")? {
        cfg.down_sample = usize::try_from(d).map_err(|_| bad("down_sample", "a count"))?;
    }
    if let Some(d) = obj.get("depth_refine") {
        cfg.depth_refine = d.as_bool().ok_or_else(|| bad("depth_refine", "true or false"))?;
    }
    Ok(Meta {
        k_crop,
        members,
        mesh: file("mesh")?,
        models_info,
        diameter_mm: num("diameter_mm")?,
        detection_id: u32_of("detection_id")?.unwrap_or(0),
        cfg,
    })
}

/// An f32 array of `path` with shape `want` (None: any size there; the first such gives the size), every value
/// finite; errors name the file.
fn read_array(path: &Path, want: &[Option<usize>], pattern: &str) -> Result<(Vec<usize>, Vec<f32>), Error> {
    let (shape, data) = read_npy_f32(path)?;
    let fits = shape.len() == want.len() && shape.iter().zip(want).all(|(s, w)| w.is_none_or(|w| *s == w));
    if !fits {
        return Err(Error::parse(path, "shape", format!("{shape:?}: expected {pattern}")));
    }
    check_finite(path, &data)?;
    Ok((shape, data))
}

fn triples(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn pose_json(p: &Pose) -> Value {
    json!({ "R": p.r_row_major(), "t": [p.t_mm.x, p.t_mm.y, p.t_mm.z] })
}

/// `posemble estimate-outputs`.
pub fn estimate_outputs_cmd(a: &EstimateOutputsArgs) -> Result<Value> {
    let dir = &a.outputs;
    let meta = read_meta(dir)?;
    posemble::engine::limits::check_members("meta.json members", meta.members)?;
    let (pshape, points) = read_array(&dir.join("points.npy"), &[None, Some(3)], "(m, 3)")?;
    let m = pshape[0];
    let (_, normals) = read_array(&dir.join("normals.npy"), &[Some(m), Some(3)], &format!("({m}, 3), as points.npy"))?;
    let (mut res, mut arrays) = (None, Vec::with_capacity(meta.members));
    for k in 0..meta.members {
        let f = |what: &str| dir.join(format!("member_{k:02}_{what}.npy"));
        let (qs, queries) = read_array(&f("queries"), &[res, res, Some(12)], "(res, res, 12) as member 00's")?;
        if qs[0] != qs[1] {
            return Err(Error::parse(f("queries"), "shape", format!("{qs:?}: expected a square (res, res, 12)")).into());
        }
        res = Some(qs[0]);
        let (_, mask) = read_array(&f("mask_logits"), &[res, res], &format!("({}, {}), as the queries", qs[0], qs[0]))?;
        let (_, keys) = read_array(&f("keys"), &[Some(m), Some(12)], &format!("({m}, 12): m as points.npy"))?;
        arrays.push((queries, mask, keys));
    }
    let res_px = res.unwrap_or(0);
    let depth_path = dir.join("depth.npy");
    let depth = if depth_path.is_file() {
        Some(
            read_array(&depth_path, &[Some(res_px), Some(res_px)], &format!("({res_px}, {res_px}), as the queries"))?.1,
        )
    } else if meta.cfg.depth_refine {
        return Err(Error::parse(dir.join("meta.json"), "depth_refine", "true, but there is no depth.npy").into());
    } else {
        None
    };
    let object = OutputsObject::load(
        triples(&points),
        triples(&normals),
        meta.mesh.as_deref(),
        meta.models_info.as_ref().map(|(p, id)| (p.as_path(), *id)),
        meta.diameter_mm,
    )?;
    let members: Vec<MemberOutputs> =
        arrays.iter().map(|(queries, mask_logits, keys)| MemberOutputs { queries, mask_logits, keys }).collect();
    let input = OutputsInput {
        object: &object,
        res_px,
        k_crop: meta.k_crop,
        members,
        key_fns: Vec::new(),
        detection_id: meta.detection_id,
        depth_mm: depth.as_deref().filter(|_| meta.cfg.depth_refine),
    };
    let ctx = GpuContext::shared()?;
    let renderer = posemble::render::Renderer::new(ctx)?;
    let r = estimate_outputs(ctx, &renderer, &input, &meta.cfg, &StatsConfig::default())?;
    let members_v: Vec<Value> = r
        .members
        .iter()
        .map(|e| {
            let fin = r.member_poses.iter().find(|(k, _)| *k == e.member).map(|(_, p)| p.pose);
            json!({
                "member": e.member,
                "pose": fin.as_ref().map(pose_json),
                "hypothesis_pose": e.pose.as_ref().map(pose_json),
                "score": if e.score.is_finite() { json!(e.score) } else { Value::Null },
                "counts": e.counts,
                "reason": e.reason,
                "depth_refined": e.depth_refined.is_some(),
                "depth_note": e.depth_note,
            })
        })
        .collect();
    let ensemble = r.ensemble.as_ref().map(|s| {
        let (mut mean, mut std) = (Map::new(), Map::new());
        for rep in Representation::ALL {
            mean.insert(rep.name().into(), json!(s.mean.get(rep)));
            std.insert(rep.name().into(), json!(s.std.get(rep)));
        }
        json!({ "mean_pose": pose_json(&s.mean_pose), "reference_member": s.aligned.reference, "mean": mean, "std": std })
    });
    let v = json!({
        "members": members_v,
        "members_with_pose": r.member_poses.len(),
        "ensemble": ensemble,
        "reason": r.reason,
        "res_px": res_px,
        "surface_points": m,
        "detection_id": meta.detection_id,
        "timings": r.timings,
    });
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let path = a.out.join("result.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v)?).map_err(|e| Error::io(&path, e))?;
    let mut v = v;
    v["result_json"] = json!(path);
    Ok(v)
}
