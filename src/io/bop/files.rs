//! The scene JSON files (`scene_camera.json`, `scene_gt.json`, `scene_gt_info.json`) and the BOP19 targets file:
//! readers that name the file, image key, GT index and field in every error, and writers in the toolkit's layout.

use super::json::{
    as_object, describe, field, get_f64, get_f64s, get_i32x4, get_u32, get_u64, keyed_by_image, read_json, write_keyed,
    write_list, Ctx, J,
};
use super::{CameraEntry, CameraMap, GtEntry, GtInfo, GtInfoMap, GtMap, Target};
use crate::{Error, Intrinsics, Pose, Result};
use std::collections::BTreeMap;
use std::path::Path;

// scene_camera.json

/// Largest image side (px) accepted from a size field (`width`/`height` of scene_camera.json or camera.json).
pub const MAX_IMAGE_SIDE_PX: u32 = 65_536;

/// Per image (width, height) px, from the optional `width`/`height` fields of scene_camera.json entries.
pub type ImageSizeMap = BTreeMap<u32, (u32, u32)>;

/// Reads `scene_camera.json`. `cam_K` and `depth_scale` are required; `cam_R_w2c`/`cam_t_w2c` come together or
/// not at all; BOP24 `cam_model` cameras are rejected (not pinhole).
pub fn read_scene_camera(path: impl AsRef<Path>) -> Result<CameraMap> {
    Ok(read_scene_camera_with_sizes(path)?.0)
}

/// `width`/`height` of a JSON object (both or neither; each in 1..=[`MAX_IMAGE_SIDE_PX`]).
pub(crate) fn size_fields(ctx: &Ctx, obj: &serde_json::Map<String, serde_json::Value>) -> Result<Option<(u32, u32)>> {
    let side = |k: &str, v: &serde_json::Value| -> Result<u32> {
        let x = get_u32(ctx, k, v)?;
        if x == 0 || x > MAX_IMAGE_SIDE_PX {
            return Err(ctx.err(k, format!("must be in 1..={MAX_IMAGE_SIDE_PX} px, got {x}")));
        }
        Ok(x)
    };
    match (obj.get("width"), obj.get("height")) {
        (None, None) => Ok(None),
        (Some(w), Some(h)) => Ok(Some((side("width", w)?, side("height", h)?))),
        (Some(_), None) => Err(ctx.err("height", "missing (width is present)")),
        (None, Some(_)) => Err(ctx.err("width", "missing (height is present)")),
    }
}

/// [`read_scene_camera`], plus the image sizes of the entries that give `width` and `height` (both or neither;
/// not part of the BOP format, but some converters write them; every image of that id must then have that size).
pub fn read_scene_camera_with_sizes(path: impl AsRef<Path>) -> Result<(CameraMap, ImageSizeMap)> {
    let path = path.as_ref();
    let root = read_json(path)?;
    let mut out = BTreeMap::new();
    let mut sizes = BTreeMap::new();
    for (im_id, v) in keyed_by_image(path, &root)? {
        let ctx = Ctx { path, loc: format!("image \"{im_id}\"") };
        let obj = as_object(&ctx, v, "an object with cam_K and depth_scale")?;
        if obj.contains_key("cam_model") && !obj.contains_key("cam_K") {
            return Err(ctx.err("cam_model", "BOP24 camera models are not supported, only pinhole cam_K"));
        }
        let kv = get_f64s(&ctx, "cam_K", field(&ctx, obj, "cam_K")?, 9)?;
        let k = Intrinsics::from_row_major(&kv).map_err(|e| ctx.wrap("cam_K", e))?;
        let depth_scale = get_f64(&ctx, "depth_scale", field(&ctx, obj, "depth_scale")?)?;
        if depth_scale <= 0.0 {
            return Err(ctx.err("depth_scale", format!("must be > 0, got {depth_scale}")));
        }
        let w2c = match (obj.get("cam_R_w2c"), obj.get("cam_t_w2c")) {
            (None, None) => None,
            (Some(r), Some(t)) => {
                let r = get_f64s(&ctx, "cam_R_w2c", r, 9)?;
                let t = get_f64s(&ctx, "cam_t_w2c", t, 3)?;
                Some(Pose::from_bop(&r, &t).map_err(|e| ctx.wrap("cam_R_w2c", e))?)
            }
            (Some(_), None) => return Err(ctx.err("cam_t_w2c", "missing (cam_R_w2c is present)")),
            (None, Some(_)) => return Err(ctx.err("cam_R_w2c", "missing (cam_t_w2c is present)")),
        };
        let view_level = match obj.get("view_level") {
            None => None,
            Some(v) => Some(get_u32(&ctx, "view_level", v)?),
        };
        if let Some(wh) = size_fields(&ctx, obj)? {
            sizes.insert(im_id, wh);
        }
        out.insert(im_id, CameraEntry { k, depth_scale, w2c, view_level });
    }
    Ok((out, sizes))
}

/// Writes `scene_camera.json` in the toolkit's layout (deterministic bytes).
pub fn write_scene_camera(path: impl AsRef<Path>, cameras: &CameraMap) -> Result<()> {
    let entries = cameras
        .iter()
        .map(|(&id, c)| {
            let mut kv = vec![("cam_K", J::floats(&c.k.to_row_major()))];
            if let Some(p) = &c.w2c {
                kv.push(("cam_R_w2c", J::floats(&p.r_row_major())));
                kv.push(("cam_t_w2c", J::floats(p.t_mm.as_slice())));
            }
            kv.push(("depth_scale", J::F(c.depth_scale)));
            if let Some(l) = c.view_level {
                kv.push(("view_level", J::I(l as i64)));
            }
            (id, J::Obj(kv))
        })
        .collect();
    write_keyed(path.as_ref(), entries)
}

// ---------------------------------------------------------------------------------------------------------------
// scene_gt.json

/// Reads `scene_gt.json`: per image a list of {obj_id, cam_R_m2c, cam_t_m2c}; R is checked for orthonormality.
pub fn read_scene_gt(path: impl AsRef<Path>) -> Result<GtMap> {
    read_per_image_lists(path.as_ref(), "GT", "an object with obj_id, cam_R_m2c, cam_t_m2c", |ctx, obj| {
        let obj_id = get_u32(ctx, "obj_id", field(ctx, obj, "obj_id")?)?;
        let r = get_f64s(ctx, "cam_R_m2c", field(ctx, obj, "cam_R_m2c")?, 9)?;
        let t = get_f64s(ctx, "cam_t_m2c", field(ctx, obj, "cam_t_m2c")?, 3)?;
        let pose = Pose::from_bop(&r, &t).map_err(|e| ctx.wrap("cam_R_m2c", e))?;
        Ok(GtEntry { obj_id, pose })
    })
}

/// The frame scene_gt.json and scene_gt_info.json share: per image key a list (gt order) of objects, each parsed by
/// `entry` with a context naming the file, image and gt index.
fn read_per_image_lists<T>(
    path: &Path,
    what: &str,
    expected: &str,
    entry: impl Fn(&Ctx, &serde_json::Map<String, serde_json::Value>) -> Result<T>,
) -> Result<BTreeMap<u32, Vec<T>>> {
    let root = read_json(path)?;
    let mut out = BTreeMap::new();
    for (im_id, v) in keyed_by_image(path, &root)? {
        let list = v.as_array().ok_or_else(|| {
            Error::parse(path, format!("image \"{im_id}\""), format!("expected a list of {what}, got {}", describe(v)))
        })?;
        let mut entries = Vec::with_capacity(list.len());
        for (gt_id, g) in list.iter().enumerate() {
            let ctx = Ctx { path, loc: format!("image \"{im_id}\", gt {gt_id}") };
            entries.push(entry(&ctx, as_object(&ctx, g, expected)?)?);
        }
        out.insert(im_id, entries);
    }
    Ok(out)
}

/// Writes `scene_gt.json` in the toolkit's layout (lists in gt order, deterministic bytes).
pub fn write_scene_gt(path: impl AsRef<Path>, gt: &GtMap) -> Result<()> {
    let entries = gt
        .iter()
        .map(|(&id, list)| {
            let l = list
                .iter()
                .map(|g| {
                    J::Obj(vec![
                        ("cam_R_m2c", J::floats(&g.pose.r_row_major())),
                        ("cam_t_m2c", J::floats(g.pose.t_mm.as_slice())),
                        ("obj_id", J::I(g.obj_id as i64)),
                    ])
                })
                .collect();
            (id, J::Arr(l))
        })
        .collect();
    write_keyed(path.as_ref(), entries)
}

// ---------------------------------------------------------------------------------------------------------------
// scene_gt_info.json

/// Reads `scene_gt_info.json`: per image a list (gt order) of boxes, pixel counts and visib_fract ∈ [0, 1].
pub fn read_scene_gt_info(path: impl AsRef<Path>) -> Result<GtInfoMap> {
    let expected = "an object with bbox_obj, bbox_visib, px_count_*, visib_fract";
    read_per_image_lists(path.as_ref(), "GT info", expected, |ctx, obj| {
        let visib_fract = get_f64(ctx, "visib_fract", field(ctx, obj, "visib_fract")?)?;
        if !(0.0..=1.0).contains(&visib_fract) {
            return Err(ctx.err("visib_fract", format!("must be in [0, 1], got {visib_fract}")));
        }
        Ok(GtInfo {
            bbox_obj: get_i32x4(ctx, "bbox_obj", field(ctx, obj, "bbox_obj")?)?,
            bbox_visib: get_i32x4(ctx, "bbox_visib", field(ctx, obj, "bbox_visib")?)?,
            px_count_all: get_u64(ctx, "px_count_all", field(ctx, obj, "px_count_all")?)?,
            px_count_valid: get_u64(ctx, "px_count_valid", field(ctx, obj, "px_count_valid")?)?,
            px_count_visib: get_u64(ctx, "px_count_visib", field(ctx, obj, "px_count_visib")?)?,
            visib_fract,
        })
    })
}

/// Writes `scene_gt_info.json` in the toolkit's layout (deterministic bytes).
pub fn write_scene_gt_info(path: impl AsRef<Path>, info: &GtInfoMap) -> Result<()> {
    let i4 = |b: &[i32; 4]| J::Arr(b.iter().map(|&x| J::I(x as i64)).collect());
    let entries = info
        .iter()
        .map(|(&id, list)| {
            let l = list
                .iter()
                .map(|g| {
                    J::Obj(vec![
                        ("bbox_obj", i4(&g.bbox_obj)),
                        ("bbox_visib", i4(&g.bbox_visib)),
                        ("px_count_all", J::I(g.px_count_all as i64)),
                        ("px_count_valid", J::I(g.px_count_valid as i64)),
                        ("px_count_visib", J::I(g.px_count_visib as i64)),
                        ("visib_fract", J::F(g.visib_fract)),
                    ])
                })
                .collect();
            (id, J::Arr(l))
        })
        .collect();
    write_keyed(path.as_ref(), entries)
}

// ---------------------------------------------------------------------------------------------------------------
// test_targets_bop19.json

/// Reads `test_targets_bop19.json` (a list of {scene_id, im_id, obj_id, inst_count}), in file order. A (scene,
/// image, object) listed twice is an error naming both entries (the toolkit's evaluation would count it twice).
pub fn read_targets(path: impl AsRef<Path>) -> Result<Vec<Target>> {
    let path = path.as_ref();
    let root = read_json(path)?;
    let list = root.as_array().ok_or_else(|| {
        Error::parse(path, "top level", format!("expected a list of targets, got {}", describe(&root)))
    })?;
    let mut first: BTreeMap<(u32, u32, u32), usize> = BTreeMap::new();
    let mut out = Vec::with_capacity(list.len());
    for (i, v) in list.iter().enumerate() {
        let ctx = Ctx { path, loc: format!("target {i}") };
        let obj = as_object(&ctx, v, "an object with scene_id, im_id, obj_id, inst_count")?;
        let t = Target {
            scene_id: get_u32(&ctx, "scene_id", field(&ctx, obj, "scene_id")?)?,
            im_id: get_u32(&ctx, "im_id", field(&ctx, obj, "im_id")?)?,
            obj_id: get_u32(&ctx, "obj_id", field(&ctx, obj, "obj_id")?)?,
            inst_count: get_u32(&ctx, "inst_count", field(&ctx, obj, "inst_count")?)?,
        };
        if let Some(j) = first.insert((t.scene_id, t.im_id, t.obj_id), i) {
            return Err(ctx.err_here(format!(
                "scene {} image {} obj {} is listed twice (also target {j})",
                t.scene_id, t.im_id, t.obj_id
            )));
        }
        out.push(t);
    }
    Ok(out)
}

/// Writes `test_targets_bop19.json` in the toolkit's layout, in the given order.
pub fn write_targets(path: impl AsRef<Path>, targets: &[Target]) -> Result<()> {
    let entries = targets
        .iter()
        .map(|t| {
            J::Obj(vec![
                ("im_id", J::I(t.im_id as i64)),
                ("inst_count", J::I(t.inst_count as i64)),
                ("obj_id", J::I(t.obj_id as i64)),
                ("scene_id", J::I(t.scene_id as i64)),
            ])
        })
        .collect();
    write_list(path.as_ref(), entries)
}
