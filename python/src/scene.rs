//! `posemble.synth` (one synthetic image in memory, exactly as the dataset writer composes it),
//! `posemble.synth_dataset` (a BOP dataset on disk, as `posemble synth`) and `posemble.render` (meshes at poses →
//! depth, model coordinates, instance ids, shaded RGB), all on the GPU with the GIL released.

use crate::arrays::{intrinsics, new_array, poses};
use crate::convert::serde_to_py;
use crate::errors::{bad_arg, IntoPy};
use posemble::io::models::{load_mesh, ModelSet};
use posemble::render::{GpuMesh, RenderItem, RenderOptions};
use posemble::rng::CounterRng;
use posemble::synth::scene::{compose_image, SceneConfig, SceneModel};
use posemble::synth::{synthesize, SynthConfig, SynthSplit};
use posemble::{Intrinsics, Pose, Result};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

/// The stream words the dataset writer (`synth::synthesize`) draws image (scene, im) from; the same here, so
/// `synth(seed=s, scene_id=a, im_id=b)` is that dataset's image a/b.
fn image_rng(seed: u64, scene_id: u32, im_id: u32) -> CounterRng {
    CounterRng::new(seed, [scene_id, im_id, 0x5c3e])
}

/// A scene configuration from the keyword arguments (defaults: 640×480 px, LM-O's K, 3–5 objects).
fn scene_config(
    width: u32,
    height: u32,
    k: Option<&Bound<'_, PyAny>>,
    objects_per_image: (u32, u32),
    apparent_size: (f64, f64),
) -> PyResult<SceneConfig> {
    let mut c = SceneConfig { width, height, objects_per_image, apparent_size, ..Default::default() };
    if let Some(k) = k {
        c.k = intrinsics(k, "K")?;
    }
    Ok(c)
}

/// Composes one synthetic image of the models in `models_dir` (random poses, occlusions, background and light).
///
/// width, height: px; K: (3, 3) (default LM-O's); objects_per_image: (lo, hi) inclusive; apparent_size: each
/// object's bounding-sphere diameter over the image height, a (lo, hi) range; seed, scene_id, im_id: the random
/// stream — the image `synth_dataset(seed=seed)` writes as scene scene_id, image im_id.
///
/// Returns dict(rgb (H, W, 3) uint8, depth_mm (H, W) float32, K (3, 3), objects: list of dict(obj_id, R (3, 3),
/// t (3,) mm, bbox_obj, bbox_visib ([x, y, w, h] px, [-1]*4 when nothing shows), px_count_all, px_count_valid,
/// px_count_visib, visib_fract, mask (H, W) bool — the full silhouette —, mask_visib (H, W) bool)).
#[pyfunction]
#[pyo3(signature = (
    models_dir, *, width=640, height=480, K=None, objects_per_image=(3, 5), apparent_size=(0.15, 0.35), seed=0,
    scene_id=1, im_id=1
))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn synth<'py>(
    py: Python<'py>,
    models_dir: PathBuf,
    width: u32,
    height: u32,
    K: Option<&Bound<'py, PyAny>>,
    objects_per_image: (u32, u32),
    apparent_size: (f64, f64),
    seed: u64,
    scene_id: u32,
    im_id: u32,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = scene_config(width, height, K, objects_per_image, apparent_size)?;
    let img = py
        .detach(|| -> Result<_> {
            let (ctx, renderer) = crate::gpu()?;
            let models = ModelSet::load(&models_dir)?;
            let meshes: Vec<GpuMesh> = models
                .models
                .iter()
                .map(|m| GpuMesh::new(ctx, &m.mesh, &format!("obj {}", m.id)))
                .collect::<Result<_>>()?;
            let scene: Vec<SceneModel> =
                models.models.iter().zip(&meshes).map(|(m, g)| SceneModel { obj_id: m.id, mesh: g }).collect();
            compose_image(ctx, renderer, &scene, &cfg, &mut image_rng(seed, scene_id, im_id))
        })
        .py_err()?;
    let (w, h) = (width as usize, height as usize);
    let d = PyDict::new(py);
    d.set_item("rgb", new_array(py, img.rgb.concat(), &[h, w, 3])?)?;
    d.set_item("depth_mm", new_array(py, img.depth_mm, &[h, w])?)?;
    d.set_item("K", new_array(py, cfg.k.to_row_major().to_vec(), &[3, 3])?)?;
    let objects = img
        .objects
        .into_iter()
        .map(|o| {
            let e = PyDict::new(py);
            e.set_item("obj_id", o.obj_id)?;
            e.set_item("R", new_array(py, o.pose.r_row_major().to_vec(), &[3, 3])?)?;
            e.set_item("t", new_array(py, vec![o.pose.t_mm.x, o.pose.t_mm.y, o.pose.t_mm.z], &[3])?)?;
            e.set_item("bbox_obj", o.bbox_obj.to_vec())?;
            e.set_item("bbox_visib", o.bbox_visib.to_vec())?;
            e.set_item("px_count_all", o.px_count_all)?;
            e.set_item("px_count_valid", o.px_count_valid)?;
            e.set_item("px_count_visib", o.px_count_visib)?;
            e.set_item("visib_fract", o.visib_fract)?;
            e.set_item("mask", new_array(py, o.mask, &[h, w])?)?;
            e.set_item("mask_visib", new_array(py, o.mask_visib, &[h, w])?)?;
            Ok(e)
        })
        .collect::<PyResult<Vec<_>>>()?;
    d.set_item("objects", PyList::new(py, objects)?)?;
    Ok(d)
}

/// Writes a synthetic BOP dataset of the models in `models_dir` into `out_dir` (models/, camera.json,
/// SPLIT/SCENE/{rgb, depth, mask, mask_visib, scene_camera.json, scene_gt.json, scene_gt_info.json} and, for the
/// test split, test_targets_bop19.json). split: "test" or "train_pbr"; depth_scale: depth PNG value × scale = mm;
/// the scene arguments as `synth`. The same seed gives byte-identical files. Returns the counts written.
#[pyfunction]
#[pyo3(signature = (
    models_dir, out_dir, *, split="test", scenes=1, images_per_scene=3, seed=0, depth_scale=0.1, width=640,
    height=480, K=None, objects_per_image=(3, 5), apparent_size=(0.15, 0.35)
))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn synth_dataset<'py>(
    py: Python<'py>,
    models_dir: PathBuf,
    out_dir: PathBuf,
    split: &str,
    scenes: u32,
    images_per_scene: u32,
    seed: u64,
    depth_scale: f64,
    width: u32,
    height: u32,
    K: Option<&Bound<'py, PyAny>>,
    objects_per_image: (u32, u32),
    apparent_size: (f64, f64),
) -> PyResult<Bound<'py, PyAny>> {
    let cfg = SynthConfig {
        split: SynthSplit::from_name(split).py_err()?,
        scenes,
        images_per_scene,
        seed,
        depth_scale,
        scene: scene_config(width, height, K, objects_per_image, apparent_size)?,
    };
    let summary = py
        .detach(|| -> Result<_> {
            let (ctx, renderer) = crate::gpu()?;
            let models = ModelSet::load(&models_dir)?;
            synthesize(ctx, renderer, &models, &cfg, &out_dir, |_, _| {})
        })
        .py_err()?;
    serde_to_py(py, &summary)
}

/// Renders meshes at poses.
///
/// mesh: a .ply/.obj path, or a list of n paths; R: (3, 3) or (n, 3, 3); t: (3,) or (n, 3) mm (x_cam = R·x + t);
/// K: (3, 3); width, height: px. Object i is instance i + 1.
///
/// Returns dict(depth_mm (H, W) float32 camera z, 0 = background; xyz_mm (H, W, 3) float32 model coordinates of
/// the nearest surface; instance (H, W) uint32, 0 = background; mask (H, W) bool, anything drawn; rgb (H, W, 3)
/// uint8 shaded).
#[pyfunction]
#[pyo3(signature = (mesh, R, t, K, width, height))]
#[allow(non_snake_case)]
pub fn render<'py>(
    py: Python<'py>,
    mesh: &Bound<'py, PyAny>,
    R: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    width: u32,
    height: u32,
) -> PyResult<Bound<'py, PyDict>> {
    let paths: Vec<PathBuf> = match mesh.extract::<PathBuf>() {
        Ok(p) => vec![p],
        Err(_) => mesh.extract().map_err(|_| bad_arg("mesh", "expected a path or a list of paths"))?,
    };
    let (ps, _single): (Vec<Pose>, bool) = poses(R, t, "R", "t")?;
    if ps.len() != paths.len() {
        return Err(bad_arg("R", format!("{} poses for {} meshes", ps.len(), paths.len())));
    }
    let k: Intrinsics = intrinsics(K, "K")?;
    let out = py
        .detach(|| -> Result<_> {
            let (ctx, renderer) = crate::gpu()?;
            let meshes: Vec<GpuMesh> = paths
                .iter()
                .map(|p| GpuMesh::new(ctx, &load_mesh(p)?, &p.display().to_string()))
                .collect::<Result<_>>()?;
            let items: Vec<RenderItem> = meshes
                .iter()
                .zip(&ps)
                .enumerate()
                .map(|(i, (m, p))| RenderItem { mesh: m, pose: *p, instance_id: i as u32 + 1, albedo: [0.8; 3] })
                .collect();
            renderer.render(ctx, &items, &k, width, height, &RenderOptions::default())
        })
        .py_err()?;
    let (w, h) = (width as usize, height as usize);
    let d = PyDict::new(py);
    let mask = out.foreground_mask();
    d.set_item("depth_mm", new_array(py, out.depth_mm, &[h, w])?)?;
    d.set_item("xyz_mm", new_array(py, out.xyz_mm.concat(), &[h, w, 3])?)?;
    d.set_item("instance", new_array(py, out.instance, &[h, w])?)?;
    d.set_item("mask", new_array(py, mask, &[h, w])?)?;
    d.set_item("rgb", new_array(py, out.rgb.concat(), &[h, w, 3])?)?;
    Ok(d)
}
