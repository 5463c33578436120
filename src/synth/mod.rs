//! Synthetic BOP-format datasets with exact ground truth: several objects per image with occlusions, random
//! backgrounds and light, rendered by [`crate::render`] and written with [`crate::io::bop`]'s writers. The same
//! seed gives byte-identical files (on the same driver). Also the procedural T-LESS-like parts shipped in
//! assets/ ([`parts`]).
//!
//! Two splits ([`SynthSplit`]): `test` (with test_targets_bop19.json) and `train_pbr`, laid out as a BOP PBR
//! training set (rgb, depth, mask, mask_visib, scene_gt, scene_gt_info, scene_camera; no targets). A `train_pbr`
//! scene_camera.json stores K with cx, cy + 0.5 px: BOP's PBR cameras put the pixel origin at the image corner
//! (SurfEmb issue #15), and SurfEmb's reader (and [`crate::train::dataset`] by default) subtracts 0.5, which gives
//! back exactly the K the images were rendered with (pixel centres at integers). The dataset-level camera.json
//! keeps the rendering K.

pub mod parts;
pub mod scene;

use crate::gpu::GpuContext;
use crate::io::bop::{self, CameraEntry, CameraMap, DepthImage, GtEntry, GtInfo, GtInfoMap, GtMap, Mask, Target};
use crate::io::models::ModelSet;
use crate::render::{GpuMesh, Renderer};
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Result};
use scene::{compose_image, SceneConfig, SceneModel};
use std::collections::BTreeMap;
use std::path::Path;

/// Most scenes of one synthetic dataset (BOP writes scene ids with 6 digits; this keeps a run to a size that
/// finishes).
pub const MAX_SCENES: u64 = 1000;
/// Most images per scene.
pub const MAX_IMAGES_PER_SCENE: u64 = 10_000;
/// Most images in all (scenes × images per scene).
pub const MAX_IMAGES: u64 = 100_000;

/// Which BOP split to write.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum SynthSplit {
    /// `test/` plus `test_targets_bop19.json`.
    #[default]
    Test,
    /// `train_pbr/`, a PBR-style training split: no targets, scene_camera K in the PBR corner convention
    /// (module doc).
    TrainPbr,
}

impl SynthSplit {
    /// The split folder's name.
    pub fn folder(&self) -> &'static str {
        match self {
            SynthSplit::Test => "test",
            SynthSplit::TrainPbr => "train_pbr",
        }
    }

    /// From the folder name (`test` or `train_pbr`).
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "test" => Ok(SynthSplit::Test),
            "train_pbr" => Ok(SynthSplit::TrainPbr),
            other => Err(Error::invalid("synth split", format!("\"{other}\": expected test or train_pbr"))),
        }
    }
}

/// What to synthesise.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    /// The split to write.
    pub split: SynthSplit,
    /// Number of scenes (folders SPLIT/000001 …).
    pub scenes: u32,
    /// Images per scene (ids 1 …).
    pub images_per_scene: u32,
    /// Seed of every random choice.
    pub seed: u64,
    /// Depth PNG scale: stored value × depth_scale = mm (0.1 as T-LESS/YCB-V: 0.1 mm steps up to 6.5 m).
    pub depth_scale: f64,
    /// Image composition.
    pub scene: SceneConfig,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            split: SynthSplit::Test,
            scenes: 1,
            images_per_scene: 3,
            seed: 0,
            depth_scale: 0.1,
            scene: SceneConfig::default(),
        }
    }
}

/// Counts of what was written.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SynthSummary {
    /// Scenes written.
    pub scenes: u32,
    /// Images written.
    pub images: u32,
    /// GT instances written.
    pub instances: u32,
    /// Targets in test_targets_bop19.json.
    pub targets: u32,
    /// GT instances with visib_fract < 1 (occluded or cut by the border).
    pub occluded_instances: u32,
    /// GT instances that pass SurfEmb's training filters (visib_fract ≥ 0.1 and px_count_visib ≥ 1024).
    pub train_filter_passing: u32,
}

/// Writes a complete BOP dataset into `out_dir`: models/, camera.json and SPLIT/SCENE/… (plus
/// test_targets_bop19.json for the test split). `progress(done, total)` is called after each image.
pub fn synthesize(
    ctx: &GpuContext,
    renderer: &Renderer,
    models: &ModelSet,
    cfg: &SynthConfig,
    out_dir: &Path,
    mut progress: impl FnMut(u32, u32),
) -> Result<SynthSummary> {
    if cfg.scenes == 0 || cfg.images_per_scene == 0 {
        return Err(Error::invalid("synth config", "need at least one scene and one image per scene"));
    }
    let total = cfg.scenes as u64 * cfg.images_per_scene as u64;
    if cfg.scenes as u64 > MAX_SCENES || cfg.images_per_scene as u64 > MAX_IMAGES_PER_SCENE || total > MAX_IMAGES {
        return Err(Error::invalid(
            "synth config",
            format!(
                "{} scenes × {} images = {total}: at most {MAX_SCENES} scenes, {MAX_IMAGES_PER_SCENE} images per \
                 scene and {MAX_IMAGES} images in all",
                cfg.scenes, cfg.images_per_scene
            ),
        ));
    }
    if !(cfg.depth_scale > 0.0 && cfg.depth_scale.is_finite()) {
        return Err(Error::invalid("depth_scale", format!("must be > 0, got {}", cfg.depth_scale)));
    }
    cfg.scene.k.validate()?;
    let gpu_meshes: Vec<GpuMesh> =
        models.models.iter().map(|m| GpuMesh::new(ctx, &m.mesh, &format!("obj {}", m.id))).collect::<Result<_>>()?;
    let scene_models: Vec<SceneModel> =
        models.models.iter().zip(&gpu_meshes).map(|(m, g)| SceneModel { obj_id: m.id, mesh: g }).collect();

    copy_models(models, &out_dir.join("models"))?;
    write_camera_json(&out_dir.join("camera.json"), cfg)?;

    let (w, h) = (cfg.scene.width, cfg.scene.height);
    let total = total as u32; // ≤ MAX_IMAGES
    let mut summary = SynthSummary { scenes: cfg.scenes, ..Default::default() };
    let mut targets = Vec::new();
    for scene_id in 1..=cfg.scenes {
        let dir = out_dir.join(cfg.split.folder()).join(format!("{scene_id:06}"));
        for sub in ["rgb", "depth", "mask", "mask_visib"] {
            std::fs::create_dir_all(dir.join(sub)).map_err(|e| Error::io(dir.join(sub), e))?;
        }
        let (mut cams, mut gts, mut infos) = (CameraMap::new(), GtMap::new(), GtInfoMap::new());
        for im_id in 1..=cfg.images_per_scene {
            let mut rng = CounterRng::new(cfg.seed, [scene_id, im_id, 0x5c3e]);
            let img = compose_image(ctx, renderer, &scene_models, &cfg.scene, &mut rng)?;
            let rgb = image::RgbImage::from_raw(w, h, img.rgb.iter().flatten().copied().collect())
                .ok_or_else(|| Error::shape("synth rgb", &[h as usize, w as usize, 3], &[img.rgb.len()]))?;
            bop::write_rgb_png(dir.join("rgb").join(format!("{im_id:06}.png")), &rgb)?;
            bop::write_depth_png(bop::depth_path(&dir, im_id), &DepthImage::new(w, h, img.depth_mm)?, cfg.depth_scale)?;
            let mut per_obj: BTreeMap<u32, u32> = BTreeMap::new();
            for (gt_id, o) in img.objects.iter().enumerate() {
                bop::write_mask_png(bop::mask_path(&dir, im_id, gt_id, false), &Mask::new(w, h, o.mask.clone())?)?;
                bop::write_mask_png(bop::mask_path(&dir, im_id, gt_id, true), &Mask::new(w, h, o.mask_visib.clone())?)?;
                if o.visib_fract >= 0.1 {
                    *per_obj.entry(o.obj_id).or_default() += 1;
                }
                summary.occluded_instances += (o.visib_fract < 1.0) as u32;
                summary.train_filter_passing += (o.visib_fract >= bop::IN_DOMAIN_MIN_VISIB_FRACT
                    && o.px_count_visib >= bop::IN_DOMAIN_MIN_PX_COUNT_VISIB)
                    as u32;
            }
            summary.instances += img.objects.len() as u32;
            targets.extend(per_obj.into_iter().map(|(obj_id, inst_count)| Target {
                scene_id,
                im_id,
                obj_id,
                inst_count,
            }));
            let k = match cfg.split {
                SynthSplit::Test => cfg.scene.k,
                SynthSplit::TrainPbr => {
                    Intrinsics { cx: cfg.scene.k.cx + 0.5, cy: cfg.scene.k.cy + 0.5, ..cfg.scene.k }
                }
            };
            cams.insert(im_id, CameraEntry { k, depth_scale: cfg.depth_scale, w2c: None, view_level: None });
            gts.insert(im_id, img.objects.iter().map(|o| GtEntry { obj_id: o.obj_id, pose: o.pose }).collect());
            infos.insert(
                im_id,
                img.objects
                    .iter()
                    .map(|o| GtInfo {
                        bbox_obj: o.bbox_obj,
                        bbox_visib: o.bbox_visib,
                        px_count_all: o.px_count_all,
                        px_count_valid: o.px_count_valid,
                        px_count_visib: o.px_count_visib,
                        visib_fract: o.visib_fract,
                    })
                    .collect(),
            );
            summary.images += 1;
            progress(summary.images, total);
        }
        bop::write_scene_camera(dir.join("scene_camera.json"), &cams)?;
        bop::write_scene_gt(dir.join("scene_gt.json"), &gts)?;
        bop::write_scene_gt_info(dir.join("scene_gt_info.json"), &infos)?;
    }
    if cfg.split == SynthSplit::Test {
        summary.targets = targets.len() as u32;
        bop::write_targets(out_dir.join("test_targets_bop19.json"), &targets)?;
    }
    Ok(summary)
}

fn copy_models(models: &ModelSet, dst: &Path) -> Result<()> {
    std::fs::create_dir_all(dst).map_err(|e| Error::io(dst, e))?;
    let info = models.dir.join("models_info.json");
    // The source file as is, unless it left fields out: then the entries completed from the meshes, so the
    // dataset's models_info.json is complete for every reader.
    let partial = crate::io::models_info::read_models_info_partial(&info)?;
    if partial.values().all(|i| i.missing.is_empty()) {
        std::fs::copy(&info, dst.join("models_info.json")).map_err(|e| Error::io(&info, e))?;
    } else {
        let complete: BTreeMap<u32, _> = models.models.iter().map(|m| (m.id, m.info.clone())).collect();
        crate::io::models_info::write_models_info(dst.join("models_info.json"), &complete)?;
    }
    for m in &models.models {
        let src = ModelSet::mesh_path(&models.dir, m.id);
        let name = src.file_name().map(|n| n.to_os_string()).unwrap_or_default();
        std::fs::copy(&src, dst.join(name)).map_err(|e| Error::io(&src, e))?;
    }
    Ok(())
}

/// BOP's dataset-level camera.json: {cx, cy, depth_scale, fx, fy, height, width}.
fn write_camera_json(path: &Path, cfg: &SynthConfig) -> Result<()> {
    let k = &cfg.scene.k;
    let v = serde_json::json!({
        "cx": k.cx, "cy": k.cy, "depth_scale": cfg.depth_scale, "fx": k.fx, "fy": k.fy,
        "height": cfg.scene.height, "width": cfg.scene.width,
    });
    let text = serde_json::to_string_pretty(&v).map_err(|e| Error::invalid("camera.json", e.to_string()))?;
    std::fs::write(path, text + "\n").map_err(|e| Error::io(path, e))
}
