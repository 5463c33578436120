//! SurfEmb-style square crops (inference settings of `RandomRotatedMaskCrop`). Takes a detector box (BOP xywh,
//! px), the image size and K; gives the crop's centre and side in source pixels, the affine M (source px → crop
//! px), K_crop = M·K, and bilinear resampling of an image into the crop.
//!
//! Pixel convention (OpenCV): the centre of pixel (u, v) is at (u, v). With s = res / side,
//! `crop = s·(src − centre) + res/2` (as SurfEmb: the box centre lands on crop coordinate (res/2, res/2), i.e. half a
//! pixel right/below the middle of the crop's pixel grid). Crop pixel (i, j) therefore samples the source at
//! `(cx + (i − res/2)/s, cy + (j − res/2)/s)`, which is what `cv2.warpAffine(img, M, (res, res), INTER_LINEAR)`
//! does (up to its 1/32-pixel fixed-point weights).

use super::Intrinsics;
use crate::{Error, Result};
use nalgebra::{Matrix3, Vector2, Vector3};

/// Largest crop side, px: 4.6 × SurfEmb's 224 and a multiple of 32 (the U-Net's need). A crop is resampled,
/// rendered and run through every member at res², so this bounds each detection's memory (1024² RGB is 3 MiB, one
/// member's queries 48 MiB).
pub const MAX_CROP_RES_PX: u32 = 1024;

/// How to build a crop from a box; the defaults are SurfEmb's inference settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropConfig {
    /// The crop side is the box's longer side × this (SurfEmb's `crop_scale`, 1.2).
    pub pad_factor: f64,
    /// Output width = height in pixels (SurfEmb's `--res-crop`, 224), 1..=[`MAX_CROP_RES_PX`].
    pub res_px: u32,
    /// Round the box corners (x1, y1, x2, y2) to integers first, half to even as numpy does (SurfEmb: yes).
    pub round_box: bool,
}

impl CropConfig {
    /// Checks the resolution (1..=[`MAX_CROP_RES_PX`]) and the pad factor (finite, > 0).
    pub fn validate(&self) -> Result<()> {
        if self.res_px == 0 || self.res_px > MAX_CROP_RES_PX {
            return Err(Error::invalid(
                "crop resolution",
                format!("{} px: must be in 1..={MAX_CROP_RES_PX}", self.res_px),
            ));
        }
        if !(self.pad_factor.is_finite() && self.pad_factor > 0.0) {
            return Err(Error::invalid("crop pad factor", format!("must be finite and > 0, got {}", self.pad_factor)));
        }
        Ok(())
    }
}

impl Default for CropConfig {
    fn default() -> Self {
        CropConfig { pad_factor: 1.2, res_px: 224, round_box: true }
    }
}

/// One square, axis-aligned crop of a source image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SquareCrop {
    /// Centre of the crop in source pixel coordinates (the box centre).
    pub center_px: Vector2<f64>,
    /// Side of the crop in source pixels (longer box side × pad_factor).
    pub side_px: f64,
    /// Output resolution (width = height), px.
    pub res_px: u32,
    /// Affine map source px → crop px (homogeneous 3×3, last row 0 0 1).
    pub m: Matrix3<f64>,
    /// Intrinsics of the crop: M·K.
    pub k_crop: Intrinsics,
}

impl SquareCrop {
    /// The crop around `bbox_xywh_px` = (x, y, w, h) as BOP writes boxes (w = max x − min x). Errors on a
    /// non-finite or negative box, one with w = h = 0, a box with no pixel centre of the `image_wh_px` image in it,
    /// an empty image, a resolution of 0 or above [`MAX_CROP_RES_PX`], a pad factor ≤ 0, and an invalid K.
    pub fn new(bbox_xywh_px: [f64; 4], image_wh_px: (u32, u32), k: &Intrinsics, cfg: &CropConfig) -> Result<Self> {
        k.validate()?;
        let [x, y, w, h] = bbox_xywh_px;
        if bbox_xywh_px.iter().any(|v| !v.is_finite()) || w < 0.0 || h < 0.0 {
            return Err(Error::invalid("bbox", format!("need finite x, y and w, h ≥ 0, got {bbox_xywh_px:?}")));
        }
        cfg.validate()?;
        let (iw, ih) = image_wh_px;
        if iw == 0 || ih == 0 {
            return Err(Error::invalid("image size", format!("{iw}×{ih} is empty")));
        }
        let (mut x1, mut y1, mut x2, mut y2) = (x, y, x + w, y + h);
        if cfg.round_box {
            (x1, y1, x2, y2) = (x1.round_ties_even(), y1.round_ties_even(), x2.round_ties_even(), y2.round_ties_even());
        }
        if x2 < 0.0 || y2 < 0.0 || x1 > (iw - 1) as f64 || y1 > (ih - 1) as f64 {
            return Err(Error::invalid("bbox", format!("{bbox_xywh_px:?} lies entirely outside the {iw}×{ih} image")));
        }
        let side_px = (x2 - x1).max(y2 - y1) * cfg.pad_factor;
        if side_px <= 0.0 {
            return Err(Error::invalid("bbox", format!("{bbox_xywh_px:?} is empty (w = h = 0 after rounding)")));
        }
        let center_px = Vector2::new(0.5 * (x1 + x2), 0.5 * (y1 + y2));
        let res = cfg.res_px as f64;
        let s = res / side_px;
        let (tx, ty) = (0.5 * res - s * center_px.x, 0.5 * res - s * center_px.y);
        let m = Matrix3::new(s, 0.0, tx, 0.0, s, ty, 0.0, 0.0, 1.0);
        let k_crop = Intrinsics { fx: s * k.fx, fy: s * k.fy, cx: s * k.cx + tx, cy: s * k.cy + ty, skew: s * k.skew };
        k_crop.validate()?;
        Ok(SquareCrop { center_px, side_px, res_px: cfg.res_px, m, k_crop })
    }

    /// Crop pixels per source pixel, res / side.
    pub fn scale(&self) -> f64 {
        self.m[(0, 0)]
    }

    /// Source pixel coordinates → crop pixel coordinates (M applied).
    pub fn to_crop(&self, src_px: Vector2<f64>) -> Vector2<f64> {
        (self.m * Vector3::new(src_px.x, src_px.y, 1.0)).xy()
    }

    /// Crop pixel coordinates → source pixel coordinates (M⁻¹ applied): where crop pixel (i, j) samples.
    pub fn to_source(&self, crop_px: Vector2<f64>) -> Vector2<f64> {
        let s = self.scale();
        Vector2::new((crop_px.x - self.m[(0, 2)]) / s, (crop_px.y - self.m[(1, 2)]) / s)
    }

    /// Resamples an RGB u8 image (row-major H×W×3) into the res×res×3 crop: bilinear at `to_source(i, j)`, each of
    /// the four taps outside the image counting as 0 (OpenCV's constant-0 border), rounded to nearest.
    pub fn resample_rgb(&self, rgb: &[u8], width_px: u32, height_px: u32) -> Result<Vec<u8>> {
        check_len("rgb image", rgb.len(), width_px, height_px, 3)?;
        let mut out = vec![0u8; self.output_len(3)?];
        self.resample_with(
            width_px,
            height_px,
            3,
            |i| rgb[i] as f64,
            |o, v| out[o] = v.round().clamp(0.0, 255.0) as u8,
        );
        Ok(out)
    }

    /// Resamples an f32 image with `channels` interleaved channels (row-major H×W×C) into res×res×C, bilinear with
    /// constant-0 border as [`SquareCrop::resample_rgb`] (e.g. depth and its validity mask).
    pub fn resample_f32(&self, img: &[f32], width_px: u32, height_px: u32, channels: usize) -> Result<Vec<f32>> {
        if channels == 0 {
            return Err(Error::invalid("channels", "must be > 0"));
        }
        check_len("f32 image", img.len(), width_px, height_px, channels)?;
        let mut out = vec![0f32; self.output_len(channels)?];
        self.resample_with(width_px, height_px, channels, |i| img[i] as f64, |o, v| out[o] = v as f32);
        Ok(out)
    }

    /// res² × `channels`, checked: `res_px` is a public field, so it may exceed [`MAX_CROP_RES_PX`] here.
    fn output_len(&self, channels: usize) -> Result<usize> {
        if self.res_px > MAX_CROP_RES_PX {
            return Err(Error::invalid("crop resolution", format!("{} px: must be ≤ {MAX_CROP_RES_PX}", self.res_px)));
        }
        (self.res_px as usize)
            .checked_mul(self.res_px as usize)
            .and_then(|n| n.checked_mul(channels))
            .ok_or_else(|| Error::invalid("crop size", format!("{}² × {channels} overflows", self.res_px)))
    }

    fn resample_with(&self, w: u32, h: u32, ch: usize, src: impl Fn(usize) -> f64, mut dst: impl FnMut(usize, f64)) {
        let (w, h, res) = (w as i64, h as i64, self.res_px as usize);
        let mut acc = vec![0f64; ch];
        for j in 0..res {
            for i in 0..res {
                let p = self.to_source(Vector2::new(i as f64, j as f64));
                let (u0, v0) = (p.x.floor(), p.y.floor());
                let (fu, fv) = (p.x - u0, p.y - v0);
                acc.iter_mut().for_each(|a| *a = 0.0);
                for (dv, wv) in [(0i64, 1.0 - fv), (1, fv)] {
                    for (du, wu) in [(0i64, 1.0 - fu), (1, fu)] {
                        let (u, v) = (u0 as i64 + du, v0 as i64 + dv);
                        let wt = wu * wv;
                        if u < 0 || v < 0 || u >= w || v >= h || wt == 0.0 {
                            continue;
                        }
                        let base = ((v * w + u) as usize) * ch;
                        acc.iter_mut().enumerate().for_each(|(c, a)| *a += wt * src(base + c));
                    }
                }
                let o = (j * res + i) * ch;
                acc.iter().enumerate().for_each(|(c, &a)| dst(o + c, a));
            }
        }
    }
}

fn check_len(what: &str, len: usize, w: u32, h: u32, ch: usize) -> Result<()> {
    let need = (w as usize).checked_mul(h as usize).and_then(|n| n.checked_mul(ch));
    if need != Some(len) || len == 0 {
        return Err(Error::shape(what, &[h as usize, w as usize, ch], &[len]));
    }
    Ok(())
}
