//! SurfEmb's random rotated training crop (`RandomRotatedMaskCropDefinition` and `…Apply`, spec
//! surfemb-training.md §1.3 and §1.2 step 4). Takes the visible mask, K and the random draws; gives the affine M
//! (source px → crop px), K_crop = [M; 0 0 1]·K, the source box the pre-crop augmentation runs in, and the
//! `cv2.warpAffine` of the RGB image into the res×res crop.
//!
//! Pixel convention (OpenCV, everywhere): pixel (x, y) has its centre at the integer (x, y). A source pixel p maps
//! to u = s·(R·p − c) + res/2 + δ, so without jitter the rotated mask centre lands on (res/2, res/2).
//!
//! [`warp_affine`] reproduces OpenCV's fixed-point path for 8-bit images (imgwarp.cpp: `WarpAffineInvoker`,
//! `remapNearest`, `remapBilinear`, `remapBicubic`, `initInterTab2D`): the inverse map is sampled with
//! AB_BITS = 10 fixed-point steps, rounded to INTER_BITS = 5 (1/32 px) sub-pixel positions, and weighted by the
//! 15-bit integer tables (bilinear; bicubic with A = −0.75), with out-of-image taps taken as the border value 0.
//! The tables are built exactly as OpenCV builds them, including its sum correction (which for bilinear puts the
//! missing unit of the saturated weight 32768 → 32767 on the diagonal tap). The output is byte-identical to
//! OpenCV 4.5.5 (SurfEmb's era) and 4.14.0 (opencv-python-headless): checked on 40 random training-like M
//! (θ ∈ (−π, π), scale 0.3–4, centres partly outside the image) × 224² × 3 interpolations from a 640×480 image,
//! and in the suite on a small case (tests/it/train_data/geometry.rs). The guaranteed tolerance is ±1 grey level.

use crate::geometry::crop::MAX_CROP_RES_PX;
use crate::io::bop::Mask;
use crate::rng::CounterRng;
use crate::{Error, Intrinsics, Result};
use std::sync::OnceLock;

/// Crop settings; the defaults are SurfEmb's training settings (`crop_res=224`, `crop_scale=1.2`,
/// `max_angle=π`, `offset_scale=1`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TrainCropConfig {
    /// Crop side, px (SurfEmb's `--res-crop`, 224), 1..=[`MAX_CROP_RES_PX`].
    pub res_px: u32,
    /// The mask extent × this fills the crop (1.2).
    pub crop_scale: f64,
    /// θ ~ U(−max, max), rad (π).
    pub max_angle_rad: f64,
    /// Jitter strength: scale × U(1 ± 0.05·o), shift U(±(res − res/crop_scale)/2·o) per axis (o = 1).
    pub offset_scale: f64,
}

impl Default for TrainCropConfig {
    fn default() -> Self {
        TrainCropConfig { res_px: 224, crop_scale: 1.2, max_angle_rad: std::f64::consts::PI, offset_scale: 1.0 }
    }
}

impl TrainCropConfig {
    /// Checks the ranges: res in 1..=1024, crop_scale finite ≥ 1, max angle in [0, π], offset scale in [0, 1].
    pub fn validate(&self) -> Result<()> {
        if self.res_px == 0 || self.res_px > MAX_CROP_RES_PX {
            return Err(Error::invalid("crop res", format!("{} px: must be in 1..={MAX_CROP_RES_PX}", self.res_px)));
        }
        if !(self.crop_scale.is_finite() && self.crop_scale >= 1.0) {
            return Err(Error::invalid("crop scale", format!("{}: must be finite and ≥ 1", self.crop_scale)));
        }
        if !(0.0..=std::f64::consts::PI).contains(&self.max_angle_rad) {
            return Err(Error::invalid("crop max angle", format!("{} rad: must be in [0, π]", self.max_angle_rad)));
        }
        if !(0.0..=1.0).contains(&self.offset_scale) {
            return Err(Error::invalid("crop offset scale", format!("{}: must be in [0, 1]", self.offset_scale)));
        }
        Ok(())
    }

    /// Largest |δ| per axis, px: (res − res/crop_scale)/2 · offset_scale (18.67 px at 224).
    pub fn max_shift_px(&self) -> f64 {
        let r = self.res_px as f64;
        (r - r / self.crop_scale) / 2.0 * self.offset_scale
    }
}

/// The random part of one crop: rotation, scale factor and shift.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CropDraw {
    /// In-plane rotation θ, rad.
    pub theta_rad: f64,
    /// Multiplies the scale, U(1 ± 0.05·offset_scale).
    pub scale_factor: f64,
    /// δ added to M's translation, px.
    pub shift_px: [f64; 2],
}

impl CropDraw {
    /// Draws θ, then the scale factor, then δx, δy (SurfEmb's order), each uniform.
    pub fn draw(cfg: &TrainCropConfig, rng: &mut CounterRng) -> Self {
        let a = cfg.max_angle_rad;
        let theta_rad = -a + 2.0 * a * rng.next_f64();
        let j = 0.05 * cfg.offset_scale;
        let scale_factor = (1.0 - j) + 2.0 * j * rng.next_f64();
        let d = cfg.max_shift_px();
        let shift_px = [-d + 2.0 * d * rng.next_f64(), -d + 2.0 * d * rng.next_f64()];
        CropDraw { theta_rad, scale_factor, shift_px }
    }

    /// No jitter: rotation θ only (scale factor 1, shift 0).
    pub fn rotation_only(theta_rad: f64) -> Self {
        CropDraw { theta_rad, scale_factor: 1.0, shift_px: [0.0, 0.0] }
    }
}

/// One crop's geometry.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CropDefinition {
    /// The draw it came from.
    pub draw: CropDraw,
    /// The rotated mask's centre c = ((l + r)/2, (t + b)/2), px (rotated frame).
    pub center_px: [f64; 2],
    /// max(r − l, b − t): the extent between extreme rotated pixel centres, px.
    pub extent_px: f64,
    /// s = res / (crop_scale · extent) · scale factor, crop px per source px.
    pub scale: f64,
    /// M (2×3): source px → crop px.
    pub m: [[f64; 3]; 2],
    /// K_crop = [M; 0 0 1] · K (a general intrinsic matrix: its 2×2 is s·R·K₂ₓ₂).
    pub k_crop: [[f64; 3]; 3],
    /// Source box of the crop as numpy slice bounds (left, top, right, bottom), right/bottom exclusive: the low
    /// ends clamped at 0, the high ends not clamped to the image (see [`CropDefinition::aabb_clipped`]).
    pub aabb: [i64; 4],
}

impl CropDefinition {
    /// [`CropDefinition::aabb`] clipped to a `width × height` image as numpy slicing clips it: (x0, y0, x1, y1)
    /// with x1 ≤ width, y1 ≤ height; empty (x0 ≥ x1 or y0 ≥ y1) when the box lies outside the image.
    pub fn aabb_clipped(&self, width: u32, height: u32) -> [u32; 4] {
        let c = |v: i64, hi: u32| v.clamp(0, hi as i64) as u32;
        [c(self.aabb[0], width), c(self.aabb[1], height), c(self.aabb[2], width), c(self.aabb[3], height)]
    }
}

/// Builds the crop of spec §1.3 from the non-zero pixels of `mask_visib`, the camera K and a draw. Errors when
/// the mask has no pixel, or only one (extent 0: no scale), or the configuration is out of range.
pub fn define_crop(mask: &Mask, k: &Intrinsics, cfg: &TrainCropConfig, draw: &CropDraw) -> Result<CropDefinition> {
    cfg.validate()?;
    k.validate()?;
    let (sin, cos) = draw.theta_rad.sin_cos();
    let (mut l, mut r, mut t, mut b) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let w = mask.width_px as usize;
    for (i, _) in mask.data.iter().enumerate().filter(|(_, &v)| v) {
        let (x, y) = ((i % w) as f64, (i / w) as f64);
        let (xr, yr) = (cos * x - sin * y, sin * x + cos * y);
        (l, r, t, b) = (l.min(xr), r.max(xr), t.min(yr), b.max(yr));
    }
    if l > r {
        return Err(Error::invalid("mask_visib", "no visible pixels: the crop cannot be defined"));
    }
    let extent_px = (b - t).max(r - l);
    if extent_px <= 0.0 {
        return Err(Error::invalid("mask_visib", "a single visible pixel (extent 0): the crop cannot be scaled"));
    }
    let res = cfg.res_px as f64;
    let (cx, cy) = ((l + r) / 2.0, (t + b) / 2.0);
    let scale = res / extent_px / cfg.crop_scale * draw.scale_factor;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::invalid("crop scale", format!("{scale}: from extent {extent_px} px and {draw:?}")));
    }
    let m = [
        [cos * scale, -sin * scale, -cx * scale + res / 2.0 + draw.shift_px[0]],
        [sin * scale, cos * scale, -cy * scale + res / 2.0 + draw.shift_px[1]],
    ];
    let km = k.matrix();
    let mut k_crop = [[0.0; 3]; 3];
    for (i, row) in k_crop.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if i < 2 { (0..3).map(|a| m[i][a] * km[(a, j)]).sum() } else { km[(2, j)] };
        }
    }
    // AABB: the crop's corner points (−½, −½) … (res − ½, res − ½) mapped back to the source.
    let inv = invert_affine(&m);
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (u, v) in [(-0.5, -0.5), (-0.5, res - 0.5), (res - 0.5, -0.5), (res - 0.5, res - 0.5)] {
        let (x, y) = (inv[0] * u + inv[1] * v + inv[2], inv[3] * u + inv[4] * v + inv[5]);
        (x_lo, x_hi, y_lo, y_hi) = (x_lo.min(x), x_hi.max(x), y_lo.min(y), y_hi.max(y));
    }
    let (left, top) = ((x_lo.floor() as i64).max(0), (y_lo.floor() as i64).max(0));
    let (right, bottom) = ((x_hi.ceil() as i64 + 1).max(left + 1), (y_hi.ceil() as i64 + 1).max(top + 1));
    Ok(CropDefinition {
        draw: *draw,
        center_px: [cx, cy],
        extent_px,
        scale,
        m,
        k_crop,
        aabb: [left, top, right, bottom],
    })
}

/// The inverse of a 2×3 affine map as OpenCV's warpAffine computes it (row-major 6 numbers; a singular M gives
/// zeros, as OpenCV's D = 0 case does).
pub fn invert_affine(m: &[[f64; 3]; 2]) -> [f64; 6] {
    let [m0, m1, m2] = m[0];
    let [m3, m4, m5] = m[1];
    let d = m0 * m4 - m1 * m3;
    let d = if d != 0.0 { 1.0 / d } else { 0.0 };
    let (a11, a22) = (m4 * d, m0 * d);
    let (i1, i3) = (-m1 * d, -m3 * d);
    let b1 = -a11 * m2 - i1 * m5;
    let b2 = -i3 * m2 - a22 * m5;
    [a11, i1, b1, i3, a22, b2]
}

/// The RGB interpolations SurfEmb draws from for the crop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Interpolation {
    /// `cv2.INTER_NEAREST`.
    Nearest,
    /// `cv2.INTER_LINEAR` (also what warpAffine does for `INTER_AREA`).
    Linear,
    /// `cv2.INTER_CUBIC` (A = −0.75).
    Cubic,
}

impl Interpolation {
    /// Uniform over {NEAREST, LINEAR, AREA, CUBIC} with AREA → LINEAR: p = ¼, ½, ¼.
    pub fn draw(rng: &mut CounterRng) -> Self {
        match rng.below(4) {
            0 => Interpolation::Nearest,
            1 | 2 => Interpolation::Linear,
            _ => Interpolation::Cubic,
        }
    }
}

const AB_BITS: i32 = 10;
const AB_SCALE: f64 = 1024.0;
const INTER_BITS: i32 = 5;
const INTER_TAB_SIZE: i32 = 1 << INTER_BITS;
const COEF_BITS: i32 = 15;
const COEF_SCALE: f32 = 32768.0;

/// `saturate_cast<int>(double)`: round half to even (SSE2 `cvtsd2si`), saturated.
fn cv_round_i32(x: f64) -> i64 {
    let r = x.round_ties_even();
    if r.is_nan() {
        return i32::MIN as i64;
    }
    r.clamp(i32::MIN as f64, i32::MAX as f64) as i64
}

fn sat_i16(x: i64) -> i64 {
    x.clamp(i16::MIN as i64, i16::MAX as i64)
}

/// `initInterTab1D` + `initInterTab2D(method, fixpt = true)`: for each of the 32×32 sub-pixel positions
/// (ty·32 + tx), the ksize×ksize integer weights (row = y tap), built and sum-corrected exactly as OpenCV does
/// (its correction scans taps [ksize/2, ksize/2 + 2)², which for ksize 2 reaches into the next, still-zero cell).
fn inter_tab(ksize: usize) -> Vec<i16> {
    let n = INTER_TAB_SIZE as usize;
    let scale = 1.0f32 / INTER_TAB_SIZE as f32;
    let mut tab1 = vec![0f32; n * ksize];
    for i in 0..n {
        let x = i as f32 * scale;
        let c = &mut tab1[i * ksize..(i + 1) * ksize];
        if ksize == 2 {
            c[0] = 1.0 - x;
            c[1] = x;
        } else {
            let a = -0.75f32;
            c[0] = ((a * (x + 1.0) - 5.0 * a) * (x + 1.0) + 8.0 * a) * (x + 1.0) - 4.0 * a;
            c[1] = ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
            c[2] = ((a + 2.0) * (1.0 - x) - (a + 3.0)) * (1.0 - x) * (1.0 - x) + 1.0;
            c[3] = 1.0 - c[0] - c[1] - c[2];
        }
    }
    let kk = ksize * ksize;
    // Padding past the last cell: OpenCV's bilinear correction may read there (it never needs to: the last
    // cell's weights are exact).
    let mut itab = vec![0i16; n * n * kk + kk];
    for i in 0..n {
        for j in 0..n {
            let base = (i * n + j) * kk;
            let mut isum = 0i32;
            for k1 in 0..ksize {
                let vy = tab1[i * ksize + k1];
                for k2 in 0..ksize {
                    let v = vy * tab1[j * ksize + k2];
                    let q = (v * COEF_SCALE).round_ties_even().clamp(i16::MIN as f32, i16::MAX as f32) as i16;
                    itab[base + k1 * ksize + k2] = q;
                    isum += q as i32;
                }
            }
            if isum != COEF_SCALE as i32 {
                let diff = isum - COEF_SCALE as i32;
                let k2_ = ksize / 2;
                let (mut big, mut small) = ((k2_, k2_), (k2_, k2_));
                let at = |t: &[i16], a: (usize, usize)| t[base + a.0 * ksize + a.1];
                for k1 in k2_..k2_ + 2 {
                    for k2 in k2_..k2_ + 2 {
                        if at(&itab, (k1, k2)) < at(&itab, small) {
                            small = (k1, k2);
                        } else if at(&itab, (k1, k2)) > at(&itab, big) {
                            big = (k1, k2);
                        }
                    }
                }
                let (t, d) = if diff < 0 { (big, diff) } else { (small, diff) };
                let idx = base + t.0 * ksize + t.1;
                itab[idx] = (itab[idx] as i32 - d) as i16;
            }
        }
    }
    itab.truncate(n * n * kk);
    itab
}

fn bilinear_tab() -> &'static [i16] {
    static T: OnceLock<Vec<i16>> = OnceLock::new();
    T.get_or_init(|| inter_tab(2))
}

fn bicubic_tab() -> &'static [i16] {
    static T: OnceLock<Vec<i16>> = OnceLock::new();
    T.get_or_init(|| inter_tab(4))
}

/// `cv2.warpAffine(src, M, (out_w, out_h), flags=interp)` with `BORDER_CONSTANT` 0 for an 8-bit RGB image: each
/// destination pixel (x, y) samples the source at M⁻¹·(x, y, 1) (module doc for the fixed-point details).
pub fn warp_affine(
    src: &image::RgbImage,
    m: &[[f64; 3]; 2],
    out_w: u32,
    out_h: u32,
    interp: Interpolation,
) -> image::RgbImage {
    let inv = invert_affine(m);
    let (sw, sh) = (src.width() as i64, src.height() as i64);
    let s = src.as_raw();
    let px = |x: i64, y: i64| -> [i32; 3] {
        if x < 0 || y < 0 || x >= sw || y >= sh {
            return [0; 3];
        }
        let i = ((y * sw + x) * 3) as usize;
        [s[i] as i32, s[i + 1] as i32, s[i + 2] as i32]
    };
    let adelta: Vec<i64> = (0..out_w).map(|x| cv_round_i32(inv[0] * x as f64 * AB_SCALE)).collect();
    let bdelta: Vec<i64> = (0..out_w).map(|x| cv_round_i32(inv[3] * x as f64 * AB_SCALE)).collect();
    let round_delta: i64 = match interp {
        Interpolation::Nearest => (AB_SCALE as i64) / 2,
        _ => (AB_SCALE as i64) / INTER_TAB_SIZE as i64 / 2,
    };
    let mut out = image::RgbImage::new(out_w, out_h);
    let fix = |v: i32| -> u8 { ((v + (1 << (COEF_BITS - 1))) >> COEF_BITS).clamp(0, 255) as u8 };
    for y in 0..out_h {
        let x0 = cv_round_i32((inv[1] * y as f64 + inv[2]) * AB_SCALE) + round_delta;
        let y0 = cv_round_i32((inv[4] * y as f64 + inv[5]) * AB_SCALE) + round_delta;
        for x in 0..out_w {
            let (xa, ya) = (x0 + adelta[x as usize], y0 + bdelta[x as usize]);
            let v: [u8; 3] = match interp {
                Interpolation::Nearest => {
                    let p = px(sat_i16(xa >> AB_BITS), sat_i16(ya >> AB_BITS));
                    [p[0] as u8, p[1] as u8, p[2] as u8]
                }
                Interpolation::Linear | Interpolation::Cubic => {
                    let (xf, yf) = (xa >> (AB_BITS - INTER_BITS), ya >> (AB_BITS - INTER_BITS));
                    let (sx, sy) = (sat_i16(xf >> INTER_BITS), sat_i16(yf >> INTER_BITS));
                    let alpha = ((yf & (INTER_TAB_SIZE as i64 - 1)) * INTER_TAB_SIZE as i64
                        + (xf & (INTER_TAB_SIZE as i64 - 1))) as usize;
                    let (k, tab, off) = match interp {
                        Interpolation::Linear => (2i64, bilinear_tab(), 0i64),
                        _ => (4i64, bicubic_tab(), 1i64),
                    };
                    let w = &tab[alpha * (k * k) as usize..(alpha + 1) * (k * k) as usize];
                    let mut acc = [0i32; 3];
                    for i in 0..k {
                        for j in 0..k {
                            let p = px(sx - off + j, sy - off + i);
                            let wt = w[(i * k + j) as usize] as i32;
                            for c in 0..3 {
                                acc[c] += p[c] * wt;
                            }
                        }
                    }
                    [fix(acc[0]), fix(acc[1]), fix(acc[2])]
                }
            };
            out.put_pixel(x, y, image::Rgb(v));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_table_is_exact_products_with_opencvs_corner_correction() {
        let t = bilinear_tab();
        // Cell (ty, tx) = (0, 0): 32768 saturates to 32767 and the correction adds the unit to tap (1, 1).
        assert_eq!(&t[0..4], &[32767, 0, 0, 1]);
        for (ty, tx) in [(0usize, 5usize), (7, 0), (13, 29), (31, 31)] {
            let w = &t[(ty * 32 + tx) * 4..][..4];
            let (ax, ay) = (tx as i16, ty as i16);
            assert_eq!(w, &[(32 - ax) * (32 - ay) * 32, ax * (32 - ay) * 32, (32 - ax) * ay * 32, ax * ay * 32]);
        }
    }

    #[test]
    fn bicubic_table_sums_to_one_and_matches_keys_kernel() {
        let t = bicubic_tab();
        for cell in 0..1024 {
            let s: i32 = t[cell * 16..(cell + 1) * 16].iter().map(|&v| v as i32).sum();
            assert_eq!(s, 32768, "cell {cell}");
        }
        // Keys' kernel with A = −0.75 at x = 0.5: (−0.09375, 0.59375, 0.59375, −0.09375); the 2-D weight of
        // taps (1, 1) at (ty, tx) = (16, 16) is 0.59375² · 32768 = 11552.
        assert_eq!(t[(16 * 32 + 16) * 16 + 5], 11552);
        assert_eq!(t[(16 * 32 + 16) * 16], 288); // 0.09375² · 32768
    }
}
