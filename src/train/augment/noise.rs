//! albumentations' `ISONoise` and `GaussNoise` on uint8 RGB, and an exact Poisson sampler.
//!
//! ISONoise (`F.iso_noise`): RGB/255 in f32 → OpenCV HLS (H in degrees, row by row with OpenCV's SIMD/scalar
//! split, see [`super::convert::rgb_to_hls_row`]); λ = std(L)·i·255 over the whole region;
//! H += N(0, 360·c·i) per pixel, wrapped once into [0, 360]; L += Poisson(λ)/255·(1 − L); back to RGB, ×255,
//! truncated. The float widths follow numpy: the HLS planes are f32, the noise terms f64 added into f32.
//! GaussNoise: x + N(0, var) per pixel and channel, clipped to [0, 255], truncated.

use super::convert::{hls_to_rgb_row, rgb_to_hls_row};
use crate::rng::CounterRng;
use image::RgbImage;

/// A Poisson(λ) draw, exactly distributed: numpy's `random_poisson`, i.e. Knuth's multiplication method for
/// λ < 10 and Hörmann's PTRS transformed rejection (1993) for λ ≥ 10. λ ≤ 0 or non-finite gives 0.
pub fn poisson(rng: &mut CounterRng, lambda: f64) -> u64 {
    if lambda.is_nan() || lambda <= 0.0 {
        return 0;
    }
    if lambda < 10.0 {
        let limit = (-lambda).exp();
        let mut x = 0;
        let mut prod = 1.0;
        loop {
            prod *= rng.next_f64();
            if prod > limit {
                x += 1;
            } else {
                return x;
            }
        }
    }
    ptrs(rng, lambda)
}

/// Hörmann, "The transformed rejection method for generating Poisson random variables", Insurance: Mathematics
/// and Economics 12 (1993), algorithm PTRS, in numpy's form.
fn ptrs(rng: &mut CounterRng, lambda: f64) -> u64 {
    let slam = lambda.sqrt();
    let loglam = lambda.ln();
    let b = 0.931 + 2.53 * slam;
    let a = -0.059 + 0.02483 * b;
    let invalpha = 1.1239 + 1.1328 / (b - 3.4);
    let vr = 0.9277 - 3.6224 / (b - 2.0);
    loop {
        let u = rng.next_f64() - 0.5;
        let v = rng.next_f64();
        let us = 0.5 - u.abs();
        let k = ((2.0 * a / us + b) * u + lambda + 0.43).floor();
        if us >= 0.07 && v <= vr {
            return k as u64;
        }
        if k < 0.0 || (us < 0.013 && v > us) {
            continue;
        }
        let lhs = v.ln() + invalpha.ln() - (a / (us * us) + b).ln();
        let rhs = -lambda + k * loglam - statrs::function::factorial::ln_factorial(k as u64);
        if lhs <= rhs {
            return k as u64;
        }
    }
}

/// `F.iso_noise(img, color_shift, intensity)` with the noise drawn from `rng` (all Poisson draws, then all
/// normal draws, in raster order).
pub fn iso_noise(img: &mut RgbImage, color_shift: f64, intensity: f64, rng: &mut CounterRng) {
    let inv255 = (1.0f64 / 255.0) as f32;
    let w = img.width() as usize;
    if w == 0 {
        return;
    }
    let rgb: Vec<[f32; 3]> = img.pixels().map(|p| p.0.map(|v| v as f32 * inv255)).collect();
    let mut hls = vec![[0.0f32; 3]; rgb.len()];
    for (src, dst) in rgb.chunks(w).zip(hls.chunks_mut(w)) {
        rgb_to_hls_row(src, dst);
    }
    let n = hls.len() as f64;
    if n == 0.0 {
        return;
    }
    // cv2.meanStdDev: one pass in f64, std = sqrt(max(E[L²] − E[L]², 0))
    let (s, sq) = hls.iter().fold((0.0f64, 0.0f64), |(s, sq), p| (s + p[1] as f64, sq + p[1] as f64 * p[1] as f64));
    let mean = s / n;
    let std = (sq / n - mean * mean).max(0.0).sqrt();
    let lambda = std * intensity * 255.0;
    let lum_noise: Vec<u64> = hls.iter().map(|_| poisson(rng, lambda)).collect();
    let hue_sigma = color_shift * 360.0 * intensity;
    for p in hls.iter_mut() {
        let mut hue = (p[0] as f64 + rng.next_normal() * hue_sigma) as f32;
        if hue < 0.0 {
            hue += 360.0;
        }
        if hue > 360.0 {
            hue -= 360.0;
        }
        p[0] = hue;
    }
    for (p, &k) in hls.iter_mut().zip(&lum_noise) {
        p[1] = (p[1] as f64 + (k as f64 / 255.0) * (1.0f32 - p[1]) as f64) as f32;
    }
    let mut out = vec![[0.0f32; 3]; hls.len()];
    for (src, dst) in hls.chunks(w).zip(out.chunks_mut(w)) {
        hls_to_rgb_row(src, dst);
    }
    for (dst, p) in img.pixels_mut().zip(&out) {
        dst.0 = p.map(|v| (v * 255.0) as u8);
    }
}

/// `GaussNoise(var_limit=(10, 50))` with the variance given: add N(0, var) per pixel and channel in f64, clip to
/// [0, 255], truncate.
pub fn gauss_noise(img: &mut RgbImage, var: f64, rng: &mut CounterRng) {
    let sigma = var.sqrt();
    let dst: &mut [u8] = img;
    for p in dst.iter_mut() {
        let v = *p as f64 + sigma * rng.next_normal();
        *p = v.clamp(0.0, 255.0) as u8;
    }
}
