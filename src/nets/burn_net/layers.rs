//! The layer kinds of SurfEmb's networks as burn tensor ops, differentiable (burn's autodiff) and shared by
//! training and the CPU inference backend: convolution, BatchNorm (eval or train mode), max-pool 3×3/2,
//! bilinear ×2 (align_corners = false), SIREN layers. NCHW activations, f32.

use burn::tensor::module::{conv2d, max_pool2d};
use burn::tensor::ops::{ConvOptions, MaxPoolOptions};
use burn::tensor::Tensor;

/// BatchNorm's epsilon (torchvision).
pub(crate) const BN_EPS: f64 = 1e-5;

/// A convolution: weight `[cout, cin, k, k]`, optional bias, stride, zero padding.
#[derive(Clone)]
pub(crate) struct ConvLayer {
    pub w: usize,
    pub b: Option<usize>,
    pub shape: [usize; 4],
    pub stride: usize,
    pub pad: usize,
}

/// A BatchNorm: indices of γ, β, running mean, running variance in the parameter list.
#[derive(Clone)]
pub(crate) struct BnLayer {
    pub gamma: usize,
    pub beta: usize,
    pub mean: usize,
    pub var: usize,
    pub c: usize,
}

/// How BatchNorm normalises.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum BnMode {
    /// Running statistics (inference, validation, or frozen BN in small-batch training).
    Eval,
    /// Batch statistics over (N, H, W) with the biased variance; the running statistics move by `momentum`
    /// towards the batch mean and the unbiased batch variance (PyTorch's train mode).
    Train {
        /// PyTorch's momentum (0.1).
        momentum: f64,
    },
}

pub(crate) fn conv(x: Tensor<4>, w: Tensor<4>, b: Option<Tensor<1>>, stride: usize, pad: usize) -> Tensor<4> {
    conv2d(x, w, b, ConvOptions::new([stride; 2], [pad; 2], [1, 1], 1))
}

/// Normalises `x` with per-channel `mean`/`var` (1-D, C), then scales by γ and shifts by β.
pub(crate) fn bn_apply(x: Tensor<4>, mean: Tensor<4>, var: Tensor<4>, gamma: Tensor<1>, beta: Tensor<1>) -> Tensor<4> {
    let c = gamma.dims()[0];
    (x - mean) / (var + BN_EPS).sqrt() * gamma.reshape([1, c, 1, 1]) + beta.reshape([1, c, 1, 1])
}

/// Batch mean and biased variance over (N, H, W), each `[1, C, 1, 1]`.
pub(crate) fn batch_stats(x: &Tensor<4>) -> (Tensor<4>, Tensor<4>) {
    let mean = x.clone().mean_dim(0).mean_dim(2).mean_dim(3);
    let var = (x.clone() - mean.clone()).square().mean_dim(0).mean_dim(2).mean_dim(3);
    (mean, var)
}

/// Max-pool 3×3, stride 2, padding 1 (−∞ padding), as ResNet's.
pub(crate) fn maxpool3s2(x: Tensor<4>) -> Tensor<4> {
    max_pool2d(x, MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]))
}

/// Bilinear ×2 along `dim` with align_corners = false: out[2i] = ¼·x[i−1] + ¾·x[i], out[2i+1] = ¾·x[i] +
/// ¼·x[i+1], the edges replicated, which is PyTorch's clamped source coordinate. Built from slices so that
/// burn's autodiff differentiates it.
fn upsample2_dim(x: Tensor<4>, dim: usize) -> Tensor<4> {
    let n = x.dims()[dim];
    let padded = Tensor::cat(vec![x.clone().narrow(dim, 0, 1), x.clone(), x.clone().narrow(dim, n - 1, 1)], dim);
    let prev = padded.clone().narrow(dim, 0, n);
    let mid = padded.clone().narrow(dim, 1, n);
    let next = padded.narrow(dim, 2, n);
    let even = prev * 0.25 + mid.clone() * 0.75;
    let odd = mid * 0.75 + next * 0.25;
    let mut shape = x.dims();
    shape[dim] *= 2;
    Tensor::stack::<5>(vec![even, odd], dim + 1).reshape(shape)
}

/// Bilinear ×2 upsampling of H and W, align_corners = false (`nn.Upsample(scale_factor=2, mode='bilinear')`).
pub(crate) fn upsample2(x: Tensor<4>) -> Tensor<4> {
    upsample2_dim(upsample2_dim(x, 2), 3)
}

/// A linear layer on row vectors: `x · wᵀ + b` with PyTorch's `[out, in]` weight.
pub(crate) fn linear(x: Tensor<2>, w: Tensor<2>, b: Tensor<1>) -> Tensor<2> {
    let out = b.dims()[0];
    x.matmul(w.transpose()) + b.reshape([1, out])
}
