//! SurfEmb's photometric augmentation (spec surfemb-training.md §1.6): albumentations 1.1.0 ops on uint8 RGB,
//! computed with OpenCV's integer and float semantics so a trained member sees the pixels SurfEmb's did.
//!
//! Takes an `image::RgbImage` and a [`CounterRng`]; gives the image changed in place. [`pre_crop`] runs on the
//! AABB of the rotated crop in the full image (§1.2 step 3), [`post_crop`] on the 224² crop (step 8). Every op
//! has its own gate; the order is albumentations' `Compose` order. Families: [`blur`] (GaussianBlur, Unsharpen),
//! [`noise`] (ISONoise, GaussNoise, the Poisson sampler), [`debayer`] (DebayerArtefacts), [`clahe`],
//! [`dropout`] (CoarseDropout), [`color`] (ColorJitter), and the OpenCV colour conversions they need
//! ([`convert`]: grey, HSV, HLS; [`lab`]: CIE L*a*b*).
//!
//! Where OpenCV's result depends on the CPU (SIMD width, fused multiply-add), the code follows what the
//! opencv-python wheels run on an x86-64 CPU with AVX2 and FMA (their dispatched AVX2 kernels, GCC-contracted
//! sums): the likely setup of SurfEmb's training and the one tests/data/augment was made on. Each such place
//! says so. Randomness comes from the caller's [`CounterRng`], not numpy's, so the draws have the same
//! distributions but not the same values.

pub mod blur;
pub mod clahe;
pub mod color;
pub mod convert;
pub mod debayer;
pub mod dropout;
pub mod lab;
pub mod noise;

use crate::rng::CounterRng;
use image::RgbImage;

/// Whether training augments at all (tests and ablations switch it off).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AugmentConfig {
    /// Run the photometric ops; when false both stages leave the image untouched and draw nothing.
    pub enabled: bool,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig { enabled: true }
    }
}

impl AugmentConfig {
    /// [`pre_crop`] when enabled.
    pub fn pre_crop(&self, img: &mut RgbImage, aabb: [u32; 4], rng: &mut CounterRng) {
        if self.enabled {
            pre_crop(img, aabb, rng);
        }
    }

    /// [`post_crop`] when enabled.
    pub fn post_crop(&self, img: &mut RgbImage, rng: &mut CounterRng) {
        if self.enabled {
            post_crop(img, rng);
        }
    }
}

/// One op that fired, with the parameters it drew (for tests and debugging).
#[derive(Clone, Debug, PartialEq)]
pub enum Applied {
    /// GaussianBlur, first (`second == false`) or last in the pre-crop list; ksize 1 is the identity.
    GaussianBlur {
        /// Kernel size, 1 or 3.
        ksize: usize,
        /// Which of the two GaussianBlur entries.
        second: bool,
    },
    /// ISONoise.
    IsoNoise {
        /// Hue shift scale c ~ U(0.01, 0.05).
        color_shift: f64,
        /// Intensity i ~ U(0.1, 0.5).
        intensity: f64,
    },
    /// GaussNoise.
    GaussNoise {
        /// Variance in uint8² ~ U(10, 50).
        var: f64,
    },
    /// DebayerArtefacts.
    Debayer {
        /// Channel permutation π.
        perm: [usize; 3],
        /// `COLOR_BAYER_BG2BGR_EA` instead of the bilinear `COLOR_BAYER_BG2BGR`.
        edge_aware: bool,
    },
    /// Unsharpen.
    Unsharpen {
        /// Kernel size 3, 5 or 7 (σ = k/3).
        ksize: usize,
        /// Strength a ~ U(0, 2).
        strength: f64,
    },
    /// CLAHE on L of Lab.
    Clahe {
        /// Clip limit ~ U(1, 4).
        clip_limit: f64,
    },
    /// CoarseDropout.
    CoarseDropout {
        /// The 8 holes, `[x0, y0, x1, y1]` exclusive.
        holes: Vec<[u32; 4]>,
    },
    /// ColorJitter.
    ColorJitter {
        /// The four adjustments in the order they ran.
        ops: [color::Jitter; 4],
    },
}

/// albumentations' gate: the op runs when `random() < p`.
fn gate(rng: &mut CounterRng, p: f64) -> bool {
    rng.next_f64() < p
}

/// `random.uniform(a, b)`.
pub(crate) fn uniform(rng: &mut CounterRng, a: f64, b: f64) -> f64 {
    a + (b - a) * rng.next_f64()
}

/// `random.randint(a, b)`, both ends included (a ≤ b).
pub(crate) fn randint(rng: &mut CounterRng, a: u32, b: u32) -> u32 {
    a + rng.below(b - a + 1)
}

/// The pre-crop ops (§1.6a) inside `aabb` = `[x0, y0, x1, y1)` of the full image. Statistics (ISONoise's std(L),
/// CLAHE's tiles) and borders (blur, demosaic) are those of the region alone, as OpenCV sees the numpy slice.
/// A box that leaves the image is clipped; an empty box changes nothing and draws nothing.
pub fn pre_crop(img: &mut RgbImage, aabb: [u32; 4], rng: &mut CounterRng) {
    pre_crop_traced(img, aabb, rng);
}

/// [`pre_crop`], also returning which ops fired.
pub fn pre_crop_traced(img: &mut RgbImage, aabb: [u32; 4], rng: &mut CounterRng) -> Vec<Applied> {
    let (w, h) = img.dimensions();
    let (x0, y0) = (aabb[0].min(w), aabb[1].min(h));
    let (x1, y1) = (aabb[2].min(w), aabb[3].min(h));
    if x1 <= x0 || y1 <= y0 {
        return Vec::new();
    }
    let mut region = image::imageops::crop_imm(img, x0, y0, x1 - x0, y1 - y0).to_image();
    let applied = pre_crop_region(&mut region, rng);
    image::imageops::replace(img, &region, x0 as i64, y0 as i64);
    applied
}

/// The seven pre-crop ops on a whole image, in albumentations' order with their effective probabilities.
fn pre_crop_region(img: &mut RgbImage, rng: &mut CounterRng) -> Vec<Applied> {
    let mut applied = Vec::new();
    for second in [false, true] {
        if second {
            // ops 2–6 sit between the two GaussianBlur entries
            middle_ops(img, rng, &mut applied);
        }
        if gate(rng, 0.5) {
            let ksize = blur::draw_blur_ksize(rng);
            if ksize > 1 {
                *img = blur::gaussian_blur(img, ksize, 0.0);
            }
            applied.push(Applied::GaussianBlur { ksize, second });
        }
    }
    applied
}

/// ISONoise, GaussNoise, DebayerArtefacts, Unsharpen, CLAHE.
fn middle_ops(img: &mut RgbImage, rng: &mut CounterRng, applied: &mut Vec<Applied>) {
    if gate(rng, 0.5) {
        let color_shift = uniform(rng, 0.01, 0.05);
        let intensity = uniform(rng, 0.1, 0.5);
        noise::iso_noise(img, color_shift, intensity, rng);
        applied.push(Applied::IsoNoise { color_shift, intensity });
    }
    if gate(rng, 0.5) {
        let var = uniform(rng, 10.0, 50.0);
        noise::gauss_noise(img, var, rng);
        applied.push(Applied::GaussNoise { var });
    }
    // SurfEmb's custom ops: albumentations' p = 0.5 gate, then `if np.random.rand() > p: return img`
    if gate(rng, 0.5) && rng.next_f64() <= 0.5 {
        let perm = permutation3(rng);
        let edge_aware = rng.below(2) == 1;
        debayer::debayer_artefacts(img, perm, edge_aware);
        applied.push(Applied::Debayer { perm, edge_aware });
    }
    if gate(rng, 0.5) && rng.next_f64() <= 0.5 {
        let ksize = 2 * randint(rng, 1, 3) as usize + 1;
        let strength = uniform(rng, 0.0, 2.0);
        blur::unsharpen(img, ksize, strength);
        applied.push(Applied::Unsharpen { ksize, strength });
    }
    if gate(rng, 0.5) {
        let clip_limit = uniform(rng, 1.0, 4.0);
        clahe::clahe_rgb(img, clip_limit);
        applied.push(Applied::Clahe { clip_limit });
    }
}

/// `np.random.permutation(3)`: uniform over the 6 orders (Fisher–Yates).
fn permutation3(rng: &mut CounterRng) -> [usize; 3] {
    let mut p = [0, 1, 2];
    for i in (1..3).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        p.swap(i, j);
    }
    p
}

/// The post-crop ops (§1.6b) on the crop: CoarseDropout (p 0.5), then ColorJitter (p 0.5).
pub fn post_crop(img: &mut RgbImage, rng: &mut CounterRng) {
    post_crop_traced(img, rng);
}

/// [`post_crop`], also returning which ops fired.
pub fn post_crop_traced(img: &mut RgbImage, rng: &mut CounterRng) -> Vec<Applied> {
    let mut applied = Vec::new();
    if img.width() == 0 || img.height() == 0 {
        return applied;
    }
    if gate(rng, 0.5) {
        let holes = dropout::coarse_dropout(img, rng);
        applied.push(Applied::CoarseDropout { holes });
    }
    if gate(rng, 0.5) {
        let ops = color::color_jitter(img, rng);
        applied.push(Applied::ColorJitter { ops });
    }
    applied
}

/// OpenCV's `borderInterpolate` for `BORDER_REFLECT_101` (…cb|abcd|cb…), any offset, any length ≥ 1.
pub(crate) fn reflect101(mut p: i64, len: usize) -> usize {
    let n = len as i64;
    if n == 1 {
        return 0;
    }
    while p < 0 || p >= n {
        p = if p < 0 { -p } else { 2 * (n - 1) - p };
    }
    p as usize
}

/// `saturate_cast<uchar>(float)`: round half to even, then clamp.
#[inline]
pub(crate) fn sat_u8_f32(v: f32) -> u8 {
    v.round_ties_even().clamp(0.0, 255.0) as u8
}
