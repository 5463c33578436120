//! albumentations' `ColorJitter(brightness=0.2, contrast=0.2, saturation=0.2, hue=0.1)` on uint8 RGB: factors
//! b, c, s ~ U(0.8, 1.2), h ~ U(−0.1, 0.1), the four adjustments in a random order, each with albumentations'
//! `*_torchvision` uint8 formula:
//! - brightness: LUT `trunc(clip(v·b))`;
//! - contrast: LUT `trunc(clip(v·c + ḡ·(1 − c)))`, ḡ the mean of `RGB2GRAY`;
//! - saturation: `addWeighted(I, s, grey, 1 − s, 0)`;
//! - hue: `RGB2HSV`, H ← `trunc((H + 180·h) mod 180)`, `HSV2RGB`.

use super::blur::add_weighted_u8;
use super::convert::{hsv_to_rgb_row, rgb_to_gray, rgb_to_hsv};
use super::uniform;
use crate::rng::CounterRng;
use image::RgbImage;

/// One ColorJitter adjustment with its factor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Jitter {
    /// Brightness factor.
    Brightness(f64),
    /// Contrast factor.
    Contrast(f64),
    /// Saturation factor.
    Saturation(f64),
    /// Hue shift in turns (fraction of the hue circle).
    Hue(f64),
}

impl Jitter {
    /// Apply this adjustment in place.
    pub fn apply(self, img: &mut RgbImage) {
        match self {
            Jitter::Brightness(f) => brightness(img, f),
            Jitter::Contrast(f) => contrast(img, f),
            Jitter::Saturation(f) => saturation(img, f),
            Jitter::Hue(f) => hue(img, f),
        }
    }
}

/// Draw the four factors (b, c, s, h, in that order) and a uniformly random order (`random.shuffle`, i.e.
/// Fisher–Yates from the end), then apply them.
pub fn color_jitter(img: &mut RgbImage, rng: &mut CounterRng) -> [Jitter; 4] {
    let b = uniform(rng, 0.8, 1.2);
    let c = uniform(rng, 0.8, 1.2);
    let s = uniform(rng, 0.8, 1.2);
    let h = uniform(rng, -0.1, 0.1);
    let mut ops = [Jitter::Brightness(b), Jitter::Contrast(c), Jitter::Saturation(s), Jitter::Hue(h)];
    for i in (1..4).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        ops.swap(i, j);
    }
    for op in ops {
        op.apply(img);
    }
    ops
}

/// `cv2.LUT` on every channel.
fn apply_lut(img: &mut RgbImage, lut: &[u8; 256]) {
    let dst: &mut [u8] = img;
    for p in dst.iter_mut() {
        *p = lut[*p as usize];
    }
}

/// `np.clip(v, 0, 255).astype(np.uint8)` for one LUT entry.
fn clip_trunc(v: f64) -> u8 {
    v.clamp(0.0, 255.0) as u8
}

/// `adjust_brightness_torchvision`: factor 1 is the identity, 0 gives black.
pub fn brightness(img: &mut RgbImage, factor: f64) {
    if factor == 1.0 {
        return;
    }
    let lut: [u8; 256] = std::array::from_fn(|i| if factor == 0.0 { 0 } else { clip_trunc(i as f64 * factor) });
    apply_lut(img, &lut);
}

/// The mean of `COLOR_RGB2GRAY` over the image, in f64.
pub fn mean_gray(img: &RgbImage) -> f64 {
    let n = img.width() as f64 * img.height() as f64;
    let sum: u64 = img.pixels().map(|p| rgb_to_gray(p[0], p[1], p[2]) as u64).sum();
    if n == 0.0 {
        0.0
    } else {
        sum as f64 / n
    }
}

/// `adjust_contrast_torchvision`: factor 1 is the identity, 0 fills with `int(ḡ + 0.5)`.
pub fn contrast(img: &mut RgbImage, factor: f64) {
    if factor == 1.0 {
        return;
    }
    let mean = mean_gray(img);
    let lut: [u8; 256] = std::array::from_fn(|i| {
        if factor == 0.0 {
            (mean + 0.5) as u8
        } else {
            clip_trunc(i as f64 * factor + mean * (1.0 - factor))
        }
    });
    apply_lut(img, &lut);
}

/// `adjust_saturation_torchvision`: blend with the grey image by `addWeighted`; factor 1 is the identity.
pub fn saturation(img: &mut RgbImage, factor: f64) {
    if factor == 1.0 {
        return;
    }
    let (alpha, beta) = (factor as f32, (1.0 - factor) as f32);
    for p in img.pixels_mut() {
        let g = rgb_to_gray(p[0], p[1], p[2]);
        p.0 = if factor == 0.0 { [g; 3] } else { p.0.map(|v| add_weighted_u8(v, alpha, g, beta)) };
    }
}

/// `_adjust_hue_torchvision_uint8`: shift OpenCV's H (degrees / 2) by `180·factor` with a LUT; 0 is the identity.
pub fn hue(img: &mut RgbImage, factor: f64) {
    if factor == 0.0 {
        return;
    }
    let lut: [u8; 256] = std::array::from_fn(|i| {
        let x = i as f64 + 180.0 * factor;
        // np.mod: fmod, then shifted to the divisor's sign (may round up to exactly 180)
        let m = x % 180.0;
        (if m < 0.0 { m + 180.0 } else { m }) as u8
    });
    let w = img.width() as usize;
    if w == 0 {
        return;
    }
    let raw: &mut [u8] = img;
    for row in raw.chunks_exact_mut(w * 3) {
        let mut hsv = vec![0u8; row.len()];
        for (d, s) in hsv.chunks_exact_mut(3).zip(row.chunks_exact(3)) {
            let [h, sat, v] = rgb_to_hsv(s[0], s[1], s[2]);
            d.copy_from_slice(&[lut[h as usize], sat, v]);
        }
        hsv_to_rgb_row(&hsv, row);
    }
}
