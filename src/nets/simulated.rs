//! A simulated query source, for tests and for running the pipeline without trained networks:
//! keys from a fixed smooth seeded embedding of normalised surface coordinates, and per-pixel queries = key(true
//! surface point under the pixel, from the renderer's xyz image) + Gaussian noise σ per member, with an optional
//! fraction of wrong correspondences (the key of a random other surface sample), and mask logits ±L from the true
//! (amodal) mask.
//!
//! The embedding is random Fourier features: x̂ = (x − c)/r (c, r the model's bounding sphere), six frequencies
//! b_i ~ N(0, f²·I₃) drawn from a seed, and k(x̂) = A·(cos 2π b_i·x̂, sin 2π b_i·x̂)_{i=1..6} ∈ ℝ¹². Then
//! k(x)·k(x') = A²·Σ_i cos 2π b_i·(x̂ − x̂') — a shift-invariant kernel peaked at x = x' with ‖k‖² = 6A² — so the
//! softmax over surface samples concentrates around the true point, as a trained SurfEmb does. Issue 3's SIREN
//! keys replace it for real networks.

use crate::correspondence::EMB_DIM;
use crate::rng::CounterRng;
use crate::Result;
use nalgebra::Vector3;

/// Stream word of the simulated source's noise draws: [member, detection, NOISE_STREAM].
pub const NOISE_STREAM: u32 = 0x51a0_0001;

/// Random-Fourier-feature keys of one object.
#[derive(Clone, Debug)]
pub struct FourierKeys {
    /// Six frequencies (cycles per bounding-sphere radius).
    pub freqs: [[f64; 3]; 6],
    /// Amplitude A.
    pub amplitude: f64,
    /// Bounding-sphere centre, mm.
    pub center_mm: Vector3<f64>,
    /// Bounding-sphere radius, mm.
    pub radius_mm: f64,
}

impl FourierKeys {
    /// Frequencies ~ N(0, freq_scale²) from `seed`; defaults used by the tests: amplitude 2.5, freq_scale 0.8.
    pub fn new(seed: u64, center_mm: Vector3<f64>, radius_mm: f64, amplitude: f64, freq_scale: f64) -> Result<Self> {
        if !(radius_mm.is_finite() && radius_mm > 0.0) {
            return Err(crate::Error::invalid("simulated keys radius_mm", format!("{radius_mm}")));
        }
        let mut rng = CounterRng::new(seed, [0x51a0_0002, 0, 0]);
        let freqs = std::array::from_fn(|_| std::array::from_fn(|_| rng.next_normal() * freq_scale));
        Ok(FourierKeys { freqs, amplitude, center_mm, radius_mm })
    }

    /// The key of a model-frame point.
    pub fn key(&self, x_mm: [f32; 3]) -> [f32; EMB_DIM] {
        let x = (Vector3::new(x_mm[0] as f64, x_mm[1] as f64, x_mm[2] as f64) - self.center_mm) / self.radius_mm;
        let mut k = [0.0f32; EMB_DIM];
        for (i, b) in self.freqs.iter().enumerate() {
            let ph = std::f64::consts::TAU * (b[0] * x.x + b[1] * x.y + b[2] * x.z);
            k[2 * i] = (self.amplitude * ph.cos()) as f32;
            k[2 * i + 1] = (self.amplitude * ph.sin()) as f32;
        }
        k
    }

    /// Keys of many points, m × 12 flat.
    pub fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        points_mm.iter().flat_map(|p| self.key(*p)).collect()
    }
}

/// How the simulated network output is made.
#[derive(Clone, Copy, Debug)]
pub struct SimulatedConfig {
    /// Gaussian noise σ added to every query channel.
    pub sigma: f64,
    /// Fraction of object pixels whose query is the key of a random other surface sample.
    pub outlier_fraction: f64,
    /// |mask logit| (positive inside the mask).
    pub mask_logit: f32,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for SimulatedConfig {
    fn default() -> Self {
        SimulatedConfig { sigma: 0.0, outlier_fraction: 0.0, mask_logit: 4.0, seed: 0 }
    }
}

/// Queries (res²×12) and mask logits (res²) for one member and crop from a render of the object alone:
/// `xyz_mm` the model coordinate under each pixel, `mask` where the object is. `samples_mm` supplies the wrong
/// correspondences. Deterministic in (cfg.seed, member, detection).
pub fn simulate_net_output(
    xyz_mm: &[[f32; 3]],
    mask: &[bool],
    keys: &FourierKeys,
    samples_mm: &[[f32; 3]],
    cfg: &SimulatedConfig,
    member: u32,
    detection: u32,
) -> Result<(Vec<f32>, Vec<f32>)> {
    if xyz_mm.len() != mask.len() {
        return Err(crate::Error::shape("simulated xyz vs mask", &[mask.len()], &[xyz_mm.len()]));
    }
    let mut rng = CounterRng::new(cfg.seed, [member, detection, NOISE_STREAM]);
    let mut q = vec![0.0f32; xyz_mm.len() * EMB_DIM];
    let mut logits = vec![0.0f32; xyz_mm.len()];
    for (p, (x, &inside)) in xyz_mm.iter().zip(mask).enumerate() {
        logits[p] = if inside { cfg.mask_logit } else { -cfg.mask_logit };
        let base = if inside {
            if cfg.outlier_fraction > 0.0 && rng.next_f64() < cfg.outlier_fraction && !samples_mm.is_empty() {
                keys.key(samples_mm[rng.below(samples_mm.len() as u32) as usize])
            } else {
                keys.key(*x)
            }
        } else {
            [0.0; EMB_DIM]
        };
        for k in 0..EMB_DIM {
            let noise = if cfg.sigma > 0.0 { rng.next_normal() * cfg.sigma } else { 0.0 };
            q[p * EMB_DIM + k] = base[k] + noise as f32;
        }
    }
    Ok((q, logits))
}

impl crate::hypotheses::KeyFn for FourierKeys {
    fn keys(&self, points_mm: &[[f32; 3]]) -> Vec<f32> {
        FourierKeys::keys(self, points_mm)
    }
}
