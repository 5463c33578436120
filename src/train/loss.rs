//! SurfEmb's training loss (spec surfemb-training.md §2) on burn tensors: the mask BCE over every pixel plus
//! InfoNCE over 1 positive and `n_neg` surface negatives per sampled pixel, raw dot products, no temperature.
//! Also the same loss in f64 on the host ([`reference_loss`]), written straight from the definition, for tests.

use burn::tensor::{Int, Tensor};

/// The per-pixel BCE is capped at this value, as PyTorch's `binary_cross_entropy` clamps its logs at −100.
pub const BCE_CAP: f64 = 100.0;

/// softplus(x) = log(1 + eˣ), computed without overflow: max(x, 0) + log1p(e^{−|x|}), with max(x, 0) written as
/// (x + |x|)/2 so that autodiff gives the true derivative ½ at x = 0 (a clamp would give 1).
fn softplus(x: Tensor<2>) -> Tensor<2> {
    (x.clone() + x.clone().abs()) * 0.5 + x.abs().neg().exp().log1p()
}

/// Mean over all pixels of BCE(σ(ℓ), m) = m·softplus(−ℓ) + (1 − m)·softplus(ℓ), each term capped at
/// [`BCE_CAP`]. `logits` and `target` are `[B, P]` (target ∈ {0, 1}). SurfEmb takes σ first and clamps the log,
/// which leaves no gradient once σ(ℓ) rounds to 1 (ℓ ≳ 16.6 in f32); the softplus form keeps it up to the cap.
pub fn mask_bce(logits: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let pos = softplus(logits.clone().neg()).clamp_max(BCE_CAP);
    let neg = softplus(logits).clamp_max(BCE_CAP);
    (target.clone() * pos + (target.neg() + 1.0) * neg).mean()
}

/// InfoNCE of one crop: `queries` `[n, 12]` at the positive pixels, `keys_pos` `[n, 12]` the keys of their
/// (noisy) object coordinates, `keys_neg` `[m, 12]` the keys of the crop's negatives. Logits z = [q·k⁺, q·k⁻₁ …
/// q·k⁻ₘ]; the loss is the mean over the n pixels of logsumexp(z) − z₀ (the positive at index 0).
pub fn info_nce(queries: Tensor<2>, keys_pos: Tensor<2>, keys_neg: Tensor<2>) -> Tensor<1> {
    let z0 = (queries.clone() * keys_pos).sum_dim(1); // [n, 1]
    let zn = queries.matmul(keys_neg.transpose()); // [n, m]
    let z = Tensor::cat(vec![z0.clone(), zn], 1);
    let max = z.clone().max_dim(1).detach();
    let lse = (z - max.clone()).exp().sum_dim(1).log() + max;
    (lse - z0).mean()
}

/// The queries of one crop's output `[13, H, W]` (channel 0 the mask logit) at pixels `(y, x)`: `[n, 12]`.
pub fn gather_queries(out: Tensor<3>, pixels_yx: &[[u32; 2]]) -> Tensor<2> {
    let [c, h, w] = out.dims();
    let q = out.narrow(0, 1, c - 1).reshape([c - 1, h * w]);
    let idx: Vec<i64> = pixels_yx.iter().map(|&[y, x]| y as i64 * w as i64 + x as i64).collect();
    let device = q.device();
    q.select(1, Tensor::<1, Int>::from_ints(idx.as_slice(), &device)).transpose()
}

/// One crop's inputs to [`reference_loss`], host side.
pub struct ReferenceCrop<'a> {
    /// `[13·H·W]` network output, channel-major.
    pub out: &'a [f64],
    /// H·W mask targets (0 or 1).
    pub target: &'a [f64],
    /// Positive pixels (y, x).
    pub positives: &'a [[u32; 2]],
    /// `[n, 12]` keys of the positives.
    pub keys_pos: &'a [f64],
    /// `[m, 12]` keys of the negatives.
    pub keys_neg: &'a [f64],
}

/// (mask BCE, InfoNCE) in f64 straight from the definitions, over crops of side `w`×`h`: the BCE averaged over
/// every pixel of every crop, InfoNCE over every positive of every crop.
pub fn reference_loss(crops: &[ReferenceCrop], h: usize, w: usize) -> (f64, f64) {
    let p = h * w;
    let sp = |x: f64| if x > 30.0 { x } else { x.exp().ln_1p() };
    let (mut bce, mut nce, mut n_bce, mut n_nce) = (0.0, 0.0, 0usize, 0usize);
    for c in crops {
        for i in 0..p {
            let l = c.out[i];
            bce += c.target[i] * sp(-l).min(BCE_CAP) + (1.0 - c.target[i]) * sp(l).min(BCE_CAP);
            n_bce += 1;
        }
        for (j, &[y, x]) in c.positives.iter().enumerate() {
            let q: Vec<f64> = (0..12).map(|k| c.out[(1 + k) * p + y as usize * w + x as usize]).collect();
            let dot = |keys: &[f64], r: usize| (0..12).map(|k| q[k] * keys[r * 12 + k]).sum::<f64>();
            let mut z = vec![dot(c.keys_pos, j)];
            z.extend((0..c.keys_neg.len() / 12).map(|r| dot(c.keys_neg, r)));
            let m = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            nce += m + z.iter().map(|v| (v - m).exp()).sum::<f64>().ln() - z[0];
            n_nce += 1;
        }
    }
    (bce / n_bce.max(1) as f64, nce / n_nce.max(1) as f64)
}
