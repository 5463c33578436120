//! SurfEmb's training instances (`BopInstanceDataset`, spec surfemb-training.md §1.1): takes a BOP dataset root
//! with a `train_pbr`-style split (SCENE/{rgb, mask_visib, scene_gt.json, scene_gt_info.json, scene_camera.json})
//! and the model set; gives the instance list in a fixed order (scene, image, GT index) with SurfEmb's filters,
//! the validation hold-out, per-epoch orders, and a summary of what was kept and why the rest was not.
//!
//! The JSON files are read by [`crate::io::bop`] (its strict checks: a NaN or non-orthonormal pose, a missing
//! field, scene_gt/scene_gt_info disagreeing, are errors naming the file, image, GT index and field). Problems
//! that concern one instance only are counted skips: no model for the object, below either filter, the model
//! centre behind the camera, a missing mask_visib or rgb file. An empty mask file whose GT info claims visible
//! pixels is found when the item is built, and is an error naming the mask file.

use crate::io::bop::{self, BopDataset};
use crate::io::models::ModelSet;
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Pose, Result};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Stream word of the validation split's shuffle ("VALS").
pub const VAL_STREAM: u32 = 0x5641_4c53;
/// Stream word of the per-epoch orders ("EPOC").
pub const EPOCH_STREAM: u32 = 0x4550_4f43;
/// How many example paths a summary keeps per kind of skip.
const MAX_EXAMPLES: usize = 5;

/// What to read and how to filter; the defaults are SurfEmb's.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DatasetConfig {
    /// Split folder under the dataset root (`train_pbr`).
    pub split: String,
    /// Keep an instance only if visib_fract ≥ this (SurfEmb's `--min-visib-fract`, 0.1).
    pub min_visib_fract: f64,
    /// Keep an instance only if px_count_visib ≥ this (1024; not on SurfEmb's command line).
    pub min_px_count_visib: u64,
    /// Subtract 0.5 px from cx and cy of every camera (SurfEmb does for PBR data, issue #15: BlenderProc's K
    /// puts the origin at the image corner). True for `train_pbr`; set false for real images.
    pub pbr_k_shift: bool,
    /// Only these scenes (SurfEmb's `--debug` keeps scene 1); None = all.
    pub scene_ids: Option<Vec<u32>>,
    /// Validation instances held out (SurfEmb: 200) …
    pub val_instances: usize,
    /// … but at most this fraction of the kept instances (so a tiny set keeps most of itself for training).
    pub val_max_fraction: f64,
    /// Seed of the hold-out shuffle. SurfEmb uses torch's `random_split` with generator seed 0; torch's generator
    /// is not reproduced here: the shuffle is a Fisher–Yates over [`CounterRng`] (seed, [`VAL_STREAM`]), with
    /// the last N of the permutation held out as `random_split` does.
    pub val_seed: u64,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            split: "train_pbr".to_string(),
            min_visib_fract: 0.1,
            min_px_count_visib: 1024,
            pbr_k_shift: true,
            scene_ids: None,
            val_instances: 200,
            val_max_fraction: 0.1,
            val_seed: 0,
        }
    }
}

impl DatasetConfig {
    /// The defaults for `split`, with the PBR shift on exactly for `train_pbr*` splits.
    pub fn for_split(split: &str) -> Self {
        DatasetConfig { split: split.to_string(), pbr_k_shift: split.starts_with("train_pbr"), ..Default::default() }
    }

    /// Checks the ranges (visib_fract threshold in [0, 1], fraction in [0, 1]).
    pub fn validate(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.min_visib_fract) {
            return Err(Error::invalid("min_visib_fract", format!("{}: must be in [0, 1]", self.min_visib_fract)));
        }
        if !(0.0..=1.0).contains(&self.val_max_fraction) {
            return Err(Error::invalid("val_max_fraction", format!("{}: must be in [0, 1]", self.val_max_fraction)));
        }
        Ok(())
    }
}

/// One image that has at least one kept instance.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainImage {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// The scene folder.
    pub scene_dir: PathBuf,
    /// rgb/ (or gray/) image.
    pub rgb_path: PathBuf,
    /// The camera, with the PBR shift applied when configured.
    pub k: Intrinsics,
}

/// One kept GT instance.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainInstance {
    /// Index into [`TrainDataset::images`].
    pub image: usize,
    /// Position in the image's scene_gt list (the mask file's second number).
    pub gt_id: usize,
    /// BOP object id.
    pub obj_id: u32,
    /// Position of obj_id in the model set's sorted ids (decoder / key-net index, as SurfEmb's `obj_idx`).
    pub obj_index: usize,
    /// Model → camera, from scene_gt.json.
    pub pose: Pose,
    /// From scene_gt_info.json.
    pub visib_fract: f64,
    /// From scene_gt_info.json.
    pub px_count_visib: u64,
}

/// Counts of what the reader found and kept.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DatasetSummary {
    /// Scenes read.
    pub scenes: usize,
    /// Images with GT read.
    pub images: usize,
    /// GT instances listed.
    pub gt_instances: usize,
    /// Instances kept.
    pub kept: usize,
    /// Skipped: obj_id has no model.
    pub skipped_no_model: usize,
    /// Skipped: visib_fract below the threshold (tested first, as SurfEmb does).
    pub skipped_visib_fract: usize,
    /// Skipped: px_count_visib below the threshold (instances with no visible pixel land here).
    pub skipped_px_count: usize,
    /// Skipped: the model's centre is not in front of the camera (nothing to render).
    pub skipped_behind_camera: usize,
    /// Skipped: the mask_visib file does not exist.
    pub skipped_missing_mask: usize,
    /// Skipped: the image has no rgb/ or gray/ file.
    pub skipped_missing_rgb: usize,
    /// Up to 5 paths of missing files, for the message.
    pub missing_examples: Vec<PathBuf>,
    /// Training instances.
    pub train: usize,
    /// Validation instances.
    pub val: usize,
}

/// The kept instances of a split, their images, and the train/validation split.
#[derive(Clone, Debug)]
pub struct TrainDataset {
    /// The split folder.
    pub split_dir: PathBuf,
    /// Sorted object ids of the model set (index = obj_index).
    pub obj_ids: Vec<u32>,
    /// Images with kept instances.
    pub images: Vec<TrainImage>,
    /// Kept instances in (scene, image, GT index) order.
    pub instances: Vec<TrainInstance>,
    /// Indices into `instances` used for training, ascending.
    pub train: Vec<usize>,
    /// Indices into `instances` held out for validation, ascending.
    pub val: Vec<usize>,
    /// What was read and kept.
    pub summary: DatasetSummary,
}

impl TrainDataset {
    /// Reads `root/cfg.split` against `models` (module doc for errors and skips).
    pub fn open(root: impl AsRef<std::path::Path>, models: &ModelSet, cfg: &DatasetConfig) -> Result<Self> {
        cfg.validate()?;
        let ds = BopDataset::open(root.as_ref(), &cfg.split)?;
        let obj_ids: Vec<u32> = models.models.iter().map(|m| m.id).collect();
        let mut centres = BTreeMap::new();
        for m in &models.models {
            let b = m.mesh.bounding_box()?;
            centres.insert(m.id, b.min_mm + b.size_mm * 0.5);
        }
        let scene_ids: Vec<u32> = match &cfg.scene_ids {
            None => ds.scene_ids.clone(),
            Some(want) => {
                if let Some(s) = want.iter().find(|s| !ds.scene_ids.contains(s)) {
                    return Err(Error::invalid(
                        "scene ids",
                        format!("scene {s} has no folder {}", ds.scene_dir(*s).display()),
                    ));
                }
                ds.scene_ids.iter().copied().filter(|s| want.contains(s)).collect()
            }
        };
        let mut out = TrainDataset {
            split_dir: ds.split_dir.clone(),
            obj_ids: obj_ids.clone(),
            images: Vec::new(),
            instances: Vec::new(),
            train: Vec::new(),
            val: Vec::new(),
            summary: DatasetSummary::default(),
        };
        let sum = &mut out.summary;
        let missing = |sum: &mut DatasetSummary, p: PathBuf| {
            if sum.missing_examples.len() < MAX_EXAMPLES {
                sum.missing_examples.push(p);
            }
        };
        for &scene_id in &scene_ids {
            let scene = ds.scene(scene_id)?;
            let (gt, _) = scene.gt_and_info()?;
            sum.scenes += 1;
            for &im_id in gt.keys() {
                let Some((list, infos)) = scene.gt_with_info(im_id)? else { continue };
                sum.images += 1;
                sum.gt_instances += list.len();
                let cam = scene.camera(im_id)?;
                let mut k = cam.k;
                if cfg.pbr_k_shift {
                    k.cx -= 0.5;
                    k.cy -= 0.5;
                }
                let rgb_path = scene.rgb_path(im_id);
                let mut image_index = None;
                for (gt_id, (g, info)) in list.iter().zip(infos).enumerate() {
                    let Some(obj_index) = obj_ids.iter().position(|&o| o == g.obj_id) else {
                        sum.skipped_no_model += 1;
                        continue;
                    };
                    if info.visib_fract < cfg.min_visib_fract {
                        sum.skipped_visib_fract += 1;
                        continue;
                    }
                    if info.px_count_visib < cfg.min_px_count_visib {
                        sum.skipped_px_count += 1;
                        continue;
                    }
                    if g.pose.transform_vec(&centres[&g.obj_id]).z <= 0.0 {
                        sum.skipped_behind_camera += 1;
                        continue;
                    }
                    let rgb = match &rgb_path {
                        Ok(p) => p,
                        Err(_) => {
                            sum.skipped_missing_rgb += 1;
                            missing(sum, scene.dir.join("rgb").join(format!("{im_id:06}.png")));
                            continue;
                        }
                    };
                    let mask = bop::mask_path(&scene.dir, im_id, gt_id, true);
                    if !mask.is_file() {
                        sum.skipped_missing_mask += 1;
                        missing(sum, mask);
                        continue;
                    }
                    let image = *image_index.get_or_insert_with(|| {
                        out.images.push(TrainImage {
                            scene_id,
                            im_id,
                            scene_dir: scene.dir.clone(),
                            rgb_path: rgb.clone(),
                            k,
                        });
                        out.images.len() - 1
                    });
                    out.instances.push(TrainInstance {
                        image,
                        gt_id,
                        obj_id: g.obj_id,
                        obj_index,
                        pose: g.pose,
                        visib_fract: info.visib_fract,
                        px_count_visib: info.px_count_visib,
                    });
                }
            }
        }
        let n = out.instances.len();
        let n_val = cfg.val_instances.min((n as f64 * cfg.val_max_fraction).floor() as usize);
        let (train, val) = hold_out(n, n_val, cfg.val_seed);
        out.train = train;
        out.val = val;
        out.summary.kept = n;
        out.summary.train = out.train.len();
        out.summary.val = out.val.len();
        Ok(out)
    }

    /// The image of an instance.
    pub fn image_of(&self, inst: &TrainInstance) -> &TrainImage {
        &self.images[inst.image]
    }

    /// `SCENE/mask_visib/IMID_GTID.png` of an instance.
    pub fn mask_visib_path(&self, inst: &TrainInstance) -> PathBuf {
        let img = self.image_of(inst);
        bop::mask_path(&img.scene_dir, img.im_id, inst.gt_id, true)
    }

    /// The training indices in a fresh order for `epoch` (SurfEmb's shuffled DataLoader), a Fisher–Yates over
    /// [`CounterRng`] (seed, [`EPOCH_STREAM`], epoch).
    pub fn epoch_order(&self, seed: u64, epoch: u32) -> Vec<usize> {
        let mut order = self.train.clone();
        shuffle(&mut order, &mut CounterRng::new(seed, [EPOCH_STREAM, epoch, 0]));
        order
    }
}

/// Fisher–Yates from the back, j ~ U{0..=i}.
fn shuffle(v: &mut [usize], rng: &mut CounterRng) {
    for i in (1..v.len()).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        v.swap(i, j);
    }
}

/// (train, val) index lists, each ascending: a shuffled 0..n whose last `n_val` are held out.
pub(crate) fn hold_out(n: usize, n_val: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut perm: Vec<usize> = (0..n).collect();
    shuffle(&mut perm, &mut CounterRng::new(seed, [VAL_STREAM, 0, 0]));
    let n_val = n_val.min(n);
    let mut val = perm.split_off(n - n_val);
    perm.sort_unstable();
    val.sort_unstable();
    (perm, val)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_out_partitions_and_depends_on_the_seed_only() {
        let (t, v) = hold_out(50, 7, 0);
        assert_eq!((t.len(), v.len()), (43, 7));
        let mut all: Vec<usize> = t.iter().chain(&v).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..50).collect::<Vec<_>>());
        assert_eq!(hold_out(50, 7, 0), (t.clone(), v.clone()));
        assert_ne!(hold_out(50, 7, 1).1, v);
        assert_eq!(hold_out(3, 10, 0).1.len(), 3);
    }
}
