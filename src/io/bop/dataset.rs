//! The dataset reader every command uses (infer, estimate, debug, bop-eval, paper-table, calibrate): [`BopDataset`]
//! (split folder, scenes, targets) and [`Scene`] (one scene's JSON files, images on demand), with one set of
//! consistency checks, so that no command trusts what another rejects:
//!
//! * targets: no (scene, image, object) twice ([`read_targets`]); every target's scene is a folder of the split
//!   and its image has a `scene_camera.json` entry (errors name the targets file); [`BopDataset::check_target_models`]
//!   for the objects;
//! * `scene_gt.json` and `scene_gt_info.json`, when both exist, list the same images with the same number of
//!   instances (errors name both files and the image);
//! * every image read through a [`Scene`] (rgb/gray, depth, masks) has the image size: `width`/`height` of its
//!   scene_camera.json entry if given there, else the dataset's (`camera[_TYPE].json`'s `width`/`height`, else the
//!   size of the dataset's first image), else (a scene opened alone) its own rgb image's.

use super::domain::{info_for, split_gt_instances, Domain, DomainSplit, GtInstance};
use super::files::{read_scene_camera_with_sizes, read_scene_gt, read_scene_gt_info, read_targets, size_fields};
use super::files::{ImageSizeMap, MAX_IMAGE_SIDE_PX};
use super::images::{depth_path, image_size_px, mask_path, read_depth_mm, read_mask, read_rgb, rgb_path};
use super::json::{as_object, read_json, Ctx};
use super::{CameraEntry, CameraMap, DepthImage, GtInfoMap, GtMap, Mask, Target};
use crate::{Error, Result};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The image size every image of a dataset must have, and where it comes from (for error messages).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageSize {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// Where the size was read: `camera.json (width, height)`, or `the dataset's first image PATH`.
    pub source: String,
}

/// A BOP dataset split (e.g. `lmo/test`): the split folder, its scene ids, and the BOP19 targets if present.
/// Scenes are read on demand with [`BopDataset::scene`].
#[derive(Clone, Debug)]
pub struct BopDataset {
    /// Dataset root (holds `test_targets_bop19.json`, `models_eval/`, …).
    pub root: PathBuf,
    /// The split folder (`root/test` or `root/test_primesense`, …).
    pub split_dir: PathBuf,
    /// Scene ids found in the split folder (6-digit numeric folder names), sorted.
    pub scene_ids: Vec<u32>,
    /// Where the targets are looked for: `root/{split before '_'}_targets_bop19.json`.
    pub targets_path: PathBuf,
    /// The targets, when that file exists.
    pub targets: Option<Vec<Target>>,
    /// The dataset's image size (None when neither a camera file nor any image gives one).
    pub image_size: Option<ImageSize>,
}

fn not_found(p: &Path, msg: impl Into<String>) -> Error {
    Error::io(p, std::io::Error::new(std::io::ErrorKind::NotFound, msg.into()))
}

/// `width`/`height` of `root/camera_TYPE.json` (split `test_TYPE`) or `root/camera.json`, the first that exists.
fn camera_file_size(root: &Path, split_dir: &Path) -> Result<Option<ImageSize>> {
    let split = split_dir.file_name().and_then(|s| s.to_str()).unwrap_or("");
    let mut names = Vec::new();
    if let Some((_, ty)) = split.split_once('_') {
        names.push(format!("camera_{ty}.json"));
    }
    names.push("camera.json".to_string());
    for name in names {
        let p = root.join(&name);
        if !p.is_file() {
            continue;
        }
        let v = read_json(&p)?;
        let ctx = Ctx { path: &p, loc: String::new() };
        let obj = as_object(&ctx, &v, "an object with the camera parameters")?;
        return Ok(size_fields(&ctx, obj)?.map(|(w, h)| ImageSize {
            width_px: w,
            height_px: h,
            source: format!("{} (width, height)", p.display()),
        }));
    }
    Ok(None)
}

/// The header size of the first image (by file name) in the first scene's rgb/ or gray/ folder that has one.
fn first_image_size(split_dir: &Path, scene_ids: &[u32]) -> Result<Option<ImageSize>> {
    for &s in scene_ids {
        for sub in ["rgb", "gray"] {
            let d = split_dir.join(format!("{s:06}")).join(sub);
            let Ok(rd) = std::fs::read_dir(&d) else { continue };
            let mut files: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "png" || x == "jpg"))
                .collect();
            files.sort();
            if let Some(p) = files.first() {
                let (w, h) = image_size_px(p)?;
                return Ok(Some(ImageSize {
                    width_px: w,
                    height_px: h,
                    source: format!("the dataset's first image {}", p.display()),
                }));
            }
        }
    }
    Ok(None)
}

impl BopDataset {
    /// Opens `root/split` (e.g. split "test"); when that folder does not exist, the single `root/split_*`
    /// folder (e.g. `test_primesense`) is used, and several such folders are an error asking for the full name.
    /// Targets are read from `root/{split before '_'}_targets_bop19.json` if present, and checked (see the module
    /// doc); the dataset's image size is read from the camera file or the first image.
    pub fn open(root: impl AsRef<Path>, split: &str) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let direct = root.join(split);
        let split_dir = if direct.is_dir() {
            direct
        } else {
            let rd = std::fs::read_dir(&root).map_err(|e| Error::io(&root, e))?;
            let prefix = format!("{split}_");
            let mut found = Vec::new();
            for ent in rd {
                let ent = ent.map_err(|e| Error::io(&root, e))?;
                let name = ent.file_name().to_string_lossy().into_owned();
                if name.starts_with(&prefix) && ent.path().is_dir() {
                    found.push(name);
                }
            }
            found.sort();
            match found.len() {
                1 => root.join(&found[0]),
                0 => {
                    return Err(not_found(
                        &direct,
                        format!("no split folder {split}/ or {split}_*/ in {}", root.display()),
                    ))
                }
                _ => {
                    return Err(Error::invalid(
                        "split",
                        format!("\"{split}\" is ambiguous in {}: pass one of {found:?}", root.display()),
                    ))
                }
            }
        };
        let mut scene_ids = Vec::new();
        let rd = std::fs::read_dir(&split_dir).map_err(|e| Error::io(&split_dir, e))?;
        for ent in rd {
            let ent = ent.map_err(|e| Error::io(&split_dir, e))?;
            let name = ent.file_name().to_string_lossy().into_owned();
            if !name.is_empty() && name.bytes().all(|b| b.is_ascii_digit()) && ent.path().is_dir() {
                if let Ok(id) = name.parse::<u32>() {
                    scene_ids.push(id);
                }
            }
        }
        scene_ids.sort_unstable();
        scene_ids.dedup();
        let image_size = match camera_file_size(&root, &split_dir)? {
            Some(s) => Some(s),
            None => first_image_size(&split_dir, &scene_ids)?,
        };
        let base = split.split('_').next().unwrap_or(split);
        let targets_path = root.join(format!("{base}_targets_bop19.json"));
        let ds =
            BopDataset { root, split_dir, scene_ids, targets_path: targets_path.clone(), targets: None, image_size };
        if targets_path.is_file() {
            ds.with_targets(&targets_path)
        } else {
            Ok(ds)
        }
    }

    /// The same dataset with the targets of `path` instead (read and checked as [`BopDataset::open`] does).
    pub fn with_targets(mut self, path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let targets = read_targets(path)?;
        let scenes: BTreeSet<u32> = self.scene_ids.iter().copied().collect();
        for (i, t) in targets.iter().enumerate() {
            if !scenes.contains(&t.scene_id) {
                return Err(Error::parse(
                    path,
                    format!("target {i}"),
                    format!("scene {} has no folder {}", t.scene_id, self.scene_dir(t.scene_id).display()),
                ));
            }
        }
        self.targets_path = path.to_path_buf();
        self.targets = Some(targets);
        Ok(self)
    }

    /// `split_dir/SCENE_ID` (6 digits).
    pub fn scene_dir(&self, scene_id: u32) -> PathBuf {
        self.split_dir.join(format!("{scene_id:06}"))
    }

    /// Reads one scene's JSON files (camera required; GT and GT info when present) and checks them and the targets
    /// of this scene (module doc). Images stay on disk; each is size-checked when read.
    pub fn scene(&self, scene_id: u32) -> Result<Scene> {
        let mut scene = Scene::open(self.scene_dir(scene_id), scene_id)?;
        scene.dataset_size = self.image_size.clone();
        for (i, t) in self.targets.iter().flatten().enumerate() {
            if t.scene_id == scene_id && !scene.cameras.contains_key(&t.im_id) {
                return Err(Error::parse(
                    &self.targets_path,
                    format!("target {i}"),
                    format!(
                        "scene {scene_id} image {} is not in {}",
                        t.im_id,
                        scene.dir.join("scene_camera.json").display()
                    ),
                ));
            }
        }
        Ok(scene)
    }

    /// The targets of one image, in file order (empty without a targets file).
    pub fn targets_for_image(&self, scene_id: u32, im_id: u32) -> Vec<Target> {
        self.targets.iter().flatten().filter(|t| t.scene_id == scene_id && t.im_id == im_id).copied().collect()
    }

    /// Errors, naming the targets file and the first such target, when a target's object has no model
    /// (`has_model(obj_id)` false); `models` names the model set in the message.
    pub fn check_target_models(&self, has_model: impl Fn(u32) -> bool, models: &str) -> Result<()> {
        for (i, t) in self.targets.iter().flatten().enumerate() {
            if !has_model(t.obj_id) {
                return Err(Error::parse(
                    &self.targets_path,
                    format!("target {i}"),
                    format!("obj {} (scene {} image {}) has no model in {models}", t.obj_id, t.scene_id, t.im_id),
                ));
            }
        }
        Ok(())
    }

    /// Splits the GT instances that the targets ask for (every GT instance of the target's object in the target's
    /// image, whatever its visibility) into in- and out-of-domain. Needs the targets file and each scene's
    /// scene_gt.json and scene_gt_info.json; each scene is read once.
    pub fn split_target_instances(&self) -> Result<DomainSplit> {
        let targets =
            self.targets.as_ref().ok_or_else(|| not_found(&self.targets_path, "no targets file for this split"))?;
        let mut scenes: BTreeMap<u32, Scene> = BTreeMap::new();
        let mut out = DomainSplit::default();
        for t in targets {
            if let std::collections::btree_map::Entry::Vacant(e) = scenes.entry(t.scene_id) {
                e.insert(self.scene(t.scene_id)?);
            }
            let Some(scene) = scenes.get(&t.scene_id) else { continue };
            let (gt, info) = scene.gt_and_info()?;
            let (infos, _) = info_for(&scene.gt_info_path(), gt, info, t.im_id)?;
            let list = gt.get(&t.im_id).ok_or_else(|| {
                Error::parse(scene.gt_path(), format!("image \"{}\"", t.im_id), "missing (a target names this image)")
            })?;
            for (gt_id, (g, i)) in list.iter().zip(infos).enumerate() {
                if g.obj_id != t.obj_id {
                    continue;
                }
                let inst = GtInstance { scene_id: t.scene_id, im_id: t.im_id, gt_id, obj_id: g.obj_id };
                match Domain::of(i) {
                    Domain::In => out.in_domain.push(inst),
                    Domain::Out => out.out_of_domain.push(inst),
                }
            }
        }
        Ok(out)
    }
}

/// One scene folder with its JSON files read; images are read on demand.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Scene id.
    pub scene_id: u32,
    /// The scene folder.
    pub dir: PathBuf,
    /// `scene_camera.json`.
    pub cameras: CameraMap,
    /// `width`/`height` given in scene_camera.json entries (usually none).
    pub image_sizes: ImageSizeMap,
    /// The dataset's image size (set by [`BopDataset::scene`]; None for a scene opened alone).
    pub dataset_size: Option<ImageSize>,
    /// `scene_gt.json`, when present (test sets without public GT lack it).
    pub gt: Option<GtMap>,
    /// `scene_gt_info.json`, when present.
    pub gt_info: Option<GtInfoMap>,
}

/// scene_gt.json and scene_gt_info.json list the same images with the same number of instances.
fn check_gt_info(gt_path: &Path, gt: &GtMap, info_path: &Path, info: &GtInfoMap) -> Result<()> {
    for (&im_id, list) in gt {
        match info.get(&im_id) {
            None => {
                return Err(Error::parse(
                    info_path,
                    format!("image \"{im_id}\""),
                    format!("missing, but {} has {} GT for it", gt_path.display(), list.len()),
                ))
            }
            Some(infos) if infos.len() != list.len() => {
                return Err(Error::parse(
                    info_path,
                    format!("image \"{im_id}\""),
                    format!("has {} GT info entries but {} has {} GT", infos.len(), gt_path.display(), list.len()),
                ))
            }
            Some(_) => {}
        }
    }
    if let Some((&im_id, infos)) = info.iter().find(|(k, _)| !gt.contains_key(k)) {
        return Err(Error::parse(
            gt_path,
            format!("image \"{im_id}\""),
            format!("missing, but {} has {} GT info entries for it", info_path.display(), infos.len()),
        ));
    }
    Ok(())
}

impl Scene {
    /// Reads `dir/scene_camera.json` (required) and `scene_gt.json`, `scene_gt_info.json` (if present; when both
    /// are, they must agree image by image).
    pub fn open(dir: impl AsRef<Path>, scene_id: u32) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        let (cameras, image_sizes) = read_scene_camera_with_sizes(dir.join("scene_camera.json"))?;
        let gp = dir.join("scene_gt.json");
        let gt = if gp.is_file() { Some(read_scene_gt(&gp)?) } else { None };
        let ip = dir.join("scene_gt_info.json");
        let gt_info = if ip.is_file() { Some(read_scene_gt_info(&ip)?) } else { None };
        if let (Some(g), Some(i)) = (&gt, &gt_info) {
            check_gt_info(&gp, g, &ip, i)?;
        }
        Ok(Scene { scene_id, dir, cameras, image_sizes, dataset_size: None, gt, gt_info })
    }

    /// Image ids with a camera entry, ascending.
    pub fn image_ids(&self) -> Vec<u32> {
        self.cameras.keys().copied().collect()
    }

    /// `dir/scene_gt.json`.
    pub fn gt_path(&self) -> PathBuf {
        self.dir.join("scene_gt.json")
    }

    /// `dir/scene_gt_info.json`.
    pub fn gt_info_path(&self) -> PathBuf {
        self.dir.join("scene_gt_info.json")
    }

    /// The camera of `im_id`; an error naming scene_camera.json when it has no such image.
    pub fn camera(&self, im_id: u32) -> Result<&CameraEntry> {
        self.cameras
            .get(&im_id)
            .ok_or_else(|| Error::parse(self.dir.join("scene_camera.json"), format!("image \"{im_id}\""), "missing"))
    }

    /// GT and GT info together, or an error naming the missing file.
    pub fn gt_and_info(&self) -> Result<(&GtMap, &GtInfoMap)> {
        let gt = self.gt.as_ref().ok_or_else(|| not_found(&self.gt_path(), "file not found"))?;
        let info = self.gt_info.as_ref().ok_or_else(|| not_found(&self.gt_info_path(), "file not found"))?;
        Ok((gt, info))
    }

    /// The size every image of `im_id` must have, with its source: scene_camera.json's `width`/`height` for this
    /// image, else the dataset's size, else (a scene opened alone) the size of this image's rgb, else None.
    pub fn expected_size_px(&self, im_id: u32) -> Result<Option<ImageSize>> {
        if let Some(&(w, h)) = self.image_sizes.get(&im_id) {
            let source = format!("{} image \"{im_id}\" (width, height)", self.dir.join("scene_camera.json").display());
            return Ok(Some(ImageSize { width_px: w, height_px: h, source }));
        }
        if let Some(s) = &self.dataset_size {
            return Ok(Some(s.clone()));
        }
        match rgb_path(&self.dir, im_id) {
            Ok(p) => {
                let (w, h) = image_size_px(&p)?;
                Ok(Some(ImageSize { width_px: w, height_px: h, source: format!("its rgb image {}", p.display()) }))
            }
            Err(_) => Ok(None),
        }
    }

    /// Errors, naming `path` and the expected size's source, when an image of `im_id` of size `got` is not the
    /// expected size.
    fn check_size(&self, path: &Path, im_id: u32, got: (u32, u32)) -> Result<()> {
        if got.0 > MAX_IMAGE_SIDE_PX || got.1 > MAX_IMAGE_SIDE_PX {
            return Err(Error::parse(
                path,
                "image size",
                format!("{}×{} px exceeds the limit of {MAX_IMAGE_SIDE_PX} px a side", got.0, got.1),
            ));
        }
        if let Some(e) = self.expected_size_px(im_id)? {
            if (e.width_px, e.height_px) != got {
                return Err(Error::parse(
                    path,
                    "image size",
                    format!("is {}×{} px but {} says {}×{} px", got.0, got.1, e.source, e.width_px, e.height_px),
                ));
            }
        }
        Ok(())
    }

    /// The image size of `im_id` from its depth (else rgb/gray) image's header, checked against the expected size.
    pub fn image_size_px(&self, im_id: u32) -> Result<(u32, u32)> {
        let depth = depth_path(&self.dir, im_id);
        let p = if depth.is_file() { depth } else { rgb_path(&self.dir, im_id)? };
        let got = image_size_px(&p)?;
        self.check_size(&p, im_id, got)?;
        Ok(got)
    }

    /// The colour image path (rgb/ or gray/, .png or .jpg).
    pub fn rgb_path(&self, im_id: u32) -> Result<PathBuf> {
        rgb_path(&self.dir, im_id)
    }

    /// Reads the colour image as RGB8 (size-checked: header first, so a wrong-sized image is not decoded).
    pub fn read_rgb(&self, im_id: u32) -> Result<image::RgbImage> {
        let p = self.rgb_path(im_id)?;
        self.check_size(&p, im_id, image_size_px(&p)?)?;
        read_rgb(p)
    }

    /// Reads the depth image in mm, scaled by this image's depth_scale (size-checked).
    pub fn read_depth_mm(&self, im_id: u32) -> Result<DepthImage> {
        let scale = self.camera(im_id)?.depth_scale;
        let p = depth_path(&self.dir, im_id);
        self.check_size(&p, im_id, image_size_px(&p)?)?;
        read_depth_mm(p, scale)
    }

    /// Reads `mask_visib/` (visib = true) or `mask/` for GT `gt_id` of `im_id` (size-checked).
    pub fn read_mask(&self, im_id: u32, gt_id: usize, visib: bool) -> Result<Mask> {
        let p = mask_path(&self.dir, im_id, gt_id, visib);
        self.check_size(&p, im_id, image_size_px(&p)?)?;
        read_mask(p)
    }

    /// Splits this scene's GT instances into in- and out-of-domain (needs scene_gt.json and scene_gt_info.json).
    pub fn split_domains(&self) -> Result<DomainSplit> {
        let (gt, info) = self.gt_and_info()?;
        split_gt_instances(self.scene_id, gt, info, &self.gt_info_path())
    }

    /// The GT and GT info lists of `im_id` (None when either file is absent or lacks the image), checked to have
    /// the same length so that they can be walked together.
    pub fn gt_with_info(&self, im_id: u32) -> Result<Option<(&[super::GtEntry], &[super::GtInfo])>> {
        let (Some(gt), Some(info)) =
            (self.gt.as_ref().and_then(|g| g.get(&im_id)), self.gt_info.as_ref().and_then(|g| g.get(&im_id)))
        else {
            return Ok(None);
        };
        if gt.len() != info.len() {
            return Err(Error::parse(
                self.gt_info_path(),
                format!("image \"{im_id}\""),
                format!("has {} GT info entries but {} has {} GT", info.len(), self.gt_path().display(), gt.len()),
            ));
        }
        Ok(Some((gt, info)))
    }
}
