//! BOP "scenewise" datasets (spec: shared/spec/bop.md §1–2).
//!
//! Takes a dataset folder (`DATASET/test[_TYPE]/SCENE_ID/…`) or single files, and gives:
//! * `scene_camera.json` → [`CameraEntry`] per image, `scene_gt.json` → [`GtEntry`] lists, `scene_gt_info.json` →
//!   [`GtInfo`] lists, `test_targets_bop19.json` → [`Target`]s; each with a writer that produces the toolkit's
//!   own layout (`{\n  "3": {...},\n  ...\n}`, keys sorted numerically, inner keys sorted, `", "`/`": "`
//!   separators), so the same input always gives the same bytes;
//! * images: rgb/gray PNG or JPEG → RGB8, 16-bit depth PNG × depth_scale → f32 mm (0 = no measurement), masks
//!   (`mask/` and `mask_visib/` `IMID_GTID.png`, 8-bit or 1-bit grey, nonzero = inside), and their writers;
//! * [`BopDataset::open`], which finds the split folder and lists scenes; scenes are read only when asked for;
//! * the paper's in-domain / out-of-domain split of GT instances ([`Domain`]).
//!
//! Every parse error names the file, the image key, the GT index and the field, e.g.
//! `scene_gt.json: image "3", gt 2, field "cam_R_m2c": expected 9 numbers, got 8`.

use crate::{Error, Intrinsics, Pose, Result};

use std::collections::BTreeMap;

// ---------------------------------------------------------------------------------------------------------------
// Types

/// One image's camera (`scene_camera.json` entry): what projects the GT poses and scales the depth PNG.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraEntry {
    /// Intrinsics (`cam_K`, validated: positive focal lengths, last row 0 0 1).
    pub k: Intrinsics,
    /// Multiply depth PNG values by this to get mm (`depth_scale`, > 0).
    pub depth_scale: f64,
    /// World → camera transform (`cam_R_w2c`, `cam_t_w2c` in mm), when the file has it (both or neither).
    pub w2c: Option<Pose>,
    /// `view_level`, present only in rendered training sets; kept so that files round-trip.
    pub view_level: Option<u32>,
}

/// One GT instance (`scene_gt.json` list element); its position in the list is the gt_id used in mask names.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtEntry {
    /// Object id.
    pub obj_id: u32,
    /// Model → camera pose (`cam_R_m2c`, `cam_t_m2c` in mm), orthonormality-checked.
    pub pose: Pose,
}

/// Visibility statistics of one GT instance (`scene_gt_info.json`), same order as [`GtEntry`] lists.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtInfo {
    /// [x, y, w, h] px of the whole silhouette (may extend past the image; w = max x − min x, no +1).
    pub bbox_obj: [i32; 4],
    /// [x, y, w, h] px of the visible part ([-1, -1, -1, -1] when nothing is visible).
    pub bbox_visib: [i32; 4],
    /// Pixels of the whole silhouette.
    pub px_count_all: u64,
    /// Silhouette pixels with a depth measurement.
    pub px_count_valid: u64,
    /// Visible pixels.
    pub px_count_visib: u64,
    /// px_count_visib / px_count_all (0 when px_count_all = 0).
    pub visib_fract: f64,
}

/// A BOP19 localisation target (`test_targets_bop19.json` element): which objects to find in which image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Target {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Number of instances with visib_fract ≥ 0.1 to find.
    pub inst_count: u32,
}

/// `scene_camera.json`: image id → camera.
pub type CameraMap = BTreeMap<u32, CameraEntry>;
/// `scene_gt.json`: image id → GT instances in gt_id order.
pub type GtMap = BTreeMap<u32, Vec<GtEntry>>;
/// `scene_gt_info.json`: image id → GT info in gt_id order.
pub type GtInfoMap = BTreeMap<u32, Vec<GtInfo>>;

/// A depth image in mm (row-major, `depth_mm[v * width_px + u]`), 0 where the sensor has no measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// Z in mm per pixel, row-major.
    pub depth_mm: Vec<f32>,
}

impl DepthImage {
    /// A depth image from row-major data; errors when `depth_mm.len() != width_px * height_px`.
    pub fn new(width_px: u32, height_px: u32, depth_mm: Vec<f32>) -> Result<Self> {
        let n = width_px as usize * height_px as usize;
        if depth_mm.len() != n {
            return Err(Error::shape("depth image", &[height_px as usize, width_px as usize], &[depth_mm.len()]));
        }
        Ok(DepthImage { width_px, height_px, depth_mm })
    }

    /// Depth at pixel (u, v) in mm, None outside the image.
    pub fn get_mm(&self, u_px: u32, v_px: u32) -> Option<f32> {
        if u_px >= self.width_px || v_px >= self.height_px {
            return None;
        }
        self.depth_mm.get(v_px as usize * self.width_px as usize + u_px as usize).copied()
    }

    /// (width, height) in px, to compare with the rgb image.
    pub fn size_px(&self) -> (u32, u32) {
        (self.width_px, self.height_px)
    }
}

/// A binary mask (row-major, `data[v * width_px + u]`), as stored in `mask/` and `mask_visib/`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// true = inside, row-major.
    pub data: Vec<bool>,
}

impl Mask {
    /// A mask from row-major data; errors when `data.len() != width_px * height_px`.
    pub fn new(width_px: u32, height_px: u32, data: Vec<bool>) -> Result<Self> {
        let n = width_px as usize * height_px as usize;
        if data.len() != n {
            return Err(Error::shape("mask", &[height_px as usize, width_px as usize], &[data.len()]));
        }
        Ok(Mask { width_px, height_px, data })
    }

    /// An empty (all-false) mask.
    pub fn empty(width_px: u32, height_px: u32) -> Self {
        Mask { width_px, height_px, data: vec![false; width_px as usize * height_px as usize] }
    }

    /// Whether pixel (u, v) is inside (false outside the image).
    pub fn get(&self, u_px: u32, v_px: u32) -> bool {
        if u_px >= self.width_px || v_px >= self.height_px {
            return false;
        }
        self.data.get(v_px as usize * self.width_px as usize + u_px as usize).copied().unwrap_or(false)
    }

    /// Number of pixels inside (BOP's px_count_*).
    pub fn count_px(&self) -> u64 {
        self.data.iter().filter(|&&b| b).count() as u64
    }

    /// (width, height) in px, to compare with the rgb image.
    pub fn size_px(&self) -> (u32, u32) {
        (self.width_px, self.height_px)
    }
}

pub use crate::geometry::pose::FILE_R_ORTHONORMAL_TOL;

mod dataset;
mod domain;
mod files;
mod images;
mod json;

pub use dataset::*;
pub use domain::*;
pub use files::*;
pub use images::*;
pub(crate) use json::{
    as_object, describe, field, get_f64, get_f64s, get_u32, list_text, parse_json_bytes, write_file, Ctx, J,
};
