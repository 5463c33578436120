//! GaussianBlur and SurfEmb's Unsharpen, as OpenCV computes them on uint8: the bit-exact Gaussian kernel
//! (`getGaussianKernelBitExact`), quantised to 8 fractional bits with error diffusion, a separable fixed-point
//! pass with `BORDER_REFLECT_101`, and `addWeighted` with float rounding.
//!
//! No crate matches this: imageproc's `gaussian_blur_f32` derives the size from σ, works in f32 and clamps at
//! the border, so it differs from OpenCV at every border pixel and at many interior ones by one level.

use super::{randint, reflect101, sat_u8_f32};
use crate::rng::CounterRng;
use image::RgbImage;

/// albumentations' `GaussianBlur(blur_limit=(1, 3))` size: `randint(1, 3)`, and an even draw becomes 3.
pub fn draw_blur_ksize(rng: &mut CounterRng) -> usize {
    let k = randint(rng, 1, 3) as usize;
    if k % 2 == 0 {
        (k + 1) % 4
    } else {
        k
    }
}

/// OpenCV's `getGaussianKernelBitExact(n, sigma)` in f64: fixed binomial kernels for σ ≤ 0 and n ≤ 7, otherwise
/// exp(−x²/(2σ²)) normalised, with σ = 0.15·n + 0.35 when σ ≤ 0.
pub fn gaussian_kernel_f64(n: usize, sigma: f64) -> Vec<f64> {
    if sigma <= 0.0 {
        match n {
            1 => return vec![1.0],
            3 => return vec![0.25, 0.5, 0.25],
            5 => return vec![0.0625, 0.25, 0.375, 0.25, 0.0625],
            7 => return vec![0.03125, 0.109375, 0.21875, 0.28125, 0.21875, 0.109375, 0.03125],
            _ => {}
        }
    }
    let sigma_x = if sigma > 0.0 { sigma } else { (n as f64).mul_add(0.15, 0.35) };
    let scale2x = -0.5 * 0.25 / (sigma_x * sigma_x);
    let half = (n - 1) / 2;
    let mut values = Vec::with_capacity(half);
    let mut sum = 0.0;
    let mut x = 1 - n as i64;
    for _ in 0..half {
        let t = ((x * x) as f64 * scale2x).exp();
        values.push(t);
        sum += t;
        x += 2;
    }
    sum *= 2.0;
    sum += 1.0;
    if n % 2 == 0 {
        sum += 1.0;
    }
    let mut kernel = vec![0.0; n];
    for (i, v) in values.iter().enumerate() {
        kernel[i] = v / sum;
        kernel[n - 1 - i] = v / sum;
    }
    kernel[half] = 1.0 / sum;
    if n % 2 == 0 {
        kernel[half + 1] = kernel[half];
    }
    kernel
}

/// The 8-bit fixed-point kernel OpenCV's uint8 GaussianBlur uses (`getGaussianKernelFixedPoint_ED`): entries
/// sum to exactly 256; rounding errors are carried from the outside in and the centre takes the rest.
pub fn gaussian_kernel_q8(n: usize, sigma: f64) -> Vec<u32> {
    assert!(n % 2 == 1, "fixed-point Gaussian kernel needs an odd size, got {n}");
    let k = gaussian_kernel_f64(n, sigma);
    let mut q = vec![0u32; n];
    let half = n / 2;
    let mut err = 0.0f64;
    let mut sum = 0i64;
    for i in 0..half {
        let adj = k[i] * 256.0 + err;
        let v = adj.round_ties_even() as i64;
        err = adj - v as f64;
        q[i] = v as u32;
        q[n - 1 - i] = v as u32;
        sum += v;
    }
    q[half] = (256 - 2 * sum) as u32;
    q
}

/// `cv2.GaussianBlur(img, (k, k), sigma)` on uint8 RGB with `BORDER_REFLECT_101`: horizontal then vertical
/// fixed-point pass, `(Σ kᵧ Σ kₓ p + 2¹⁵) >> 16`. ksize 1 is a copy.
pub fn gaussian_blur(img: &RgbImage, ksize: usize, sigma: f64) -> RgbImage {
    if ksize <= 1 {
        return img.clone();
    }
    let k = gaussian_kernel_q8(ksize, sigma);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let r = (ksize / 2) as i64;
    let src = img.as_raw();
    let mut rows = vec![0u32; w * h * 3];
    let xs: Vec<Vec<usize>> =
        (0..w).map(|x| (0..ksize).map(|i| reflect101(x as i64 + i as i64 - r, w)).collect()).collect();
    for y in 0..h {
        let row = &src[y * w * 3..(y + 1) * w * 3];
        for (x, taps) in xs.iter().enumerate() {
            for c in 0..3 {
                rows[(y * w + x) * 3 + c] = taps.iter().zip(&k).map(|(&xi, &kq)| kq * row[xi * 3 + c] as u32).sum();
            }
        }
    }
    let mut out = RgbImage::new(w as u32, h as u32);
    let dst: &mut [u8] = &mut out;
    for y in 0..h {
        let ys: Vec<usize> = (0..ksize).map(|j| reflect101(y as i64 + j as i64 - r, h)).collect();
        for i in 0..w * 3 {
            let s: u32 = ys.iter().zip(&k).map(|(&yj, &kq)| kq * rows[yj * w * 3 + i]).sum();
            dst[y * w * 3 + i] = ((s + (1 << 15)) >> 16).min(255) as u8;
        }
    }
    out
}

/// `cv2.addWeighted(a, alpha, b, beta, 0)` for one uint8 pair: the SIMD path of an FMA build,
/// `round_half_even(fma(a, alpha, b·beta))` in f32, saturated.
#[inline]
pub fn add_weighted_u8(a: u8, alpha: f32, b: u8, beta: f32) -> u8 {
    sat_u8_f32((a as f32).mul_add(alpha, b as f32 * beta))
}

/// SurfEmb's `Unsharpen`: `addWeighted(I, 1 + a, GaussianBlur_k,σ=k/3(I), −a, 0)`, the blur rounded to uint8
/// first as in the Python code.
pub fn unsharpen(img: &mut RgbImage, ksize: usize, strength: f64) {
    let blurred = gaussian_blur(img, ksize, ksize as f64 / 3.0);
    let alpha = (1.0 + strength) as f32;
    let beta = (-strength) as f32;
    let dst: &mut [u8] = img;
    for (p, &b) in dst.iter_mut().zip(blurred.as_raw()) {
        *p = add_weighted_u8(*p, alpha, b, beta);
    }
}
