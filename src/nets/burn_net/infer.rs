//! The query net's inference-only forward for the CPU backend: every eval-mode BatchNorm folded into the
//! convolution before it (w' = w·γ/√(var+ε), b' = β − μ·γ/√(var+ε), computed once in f64 when the member is
//! loaded), so that a conv + BN + ReLU is one convolution with a bias and one ReLU instead of six passes, and the
//! bilinear ×2 as burn's one-op `interpolate` (align_corners = false, PyTorch's clamped source coordinate)
//! instead of the slice-built one that training differentiates. Same inputs, outputs and errors as
//! [`BurnMember::forward`] in [`BnMode::Eval`](super::BnMode::Eval); training never runs this path.
//!
//! The decoders have no BatchNorm: their tensors are shared with the [`BurnMember`] (burn tensors are
//! reference-counted), so a folded member costs one extra copy of the encoder only.

use super::layers::{self, BnLayer, ConvLayer, BN_EPS};
use super::{to_vec, BurnMember};
use crate::{Error, Result};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};

/// A convolution with its weight reshaped (and, after a BatchNorm, folded) once.
#[derive(Clone)]
struct Conv {
    w: Tensor<4>,
    b: Option<Tensor<1>>,
    stride: usize,
    pad: usize,
}

impl Conv {
    fn run(&self, x: Tensor<4>) -> Tensor<4> {
        layers::conv(x, self.w.clone(), self.b.clone(), self.stride, self.pad)
    }
}

#[derive(Clone)]
struct Block {
    conv1: Conv,
    conv2: Conv,
    down: Option<Conv>,
}

#[derive(Clone)]
struct Decoder {
    skip: Vec<Conv>,
    up: Vec<Conv>,
    original_size: Conv,
    last: Conv,
}

/// One member's query net with its BatchNorms folded, for inference only.
#[derive(Clone)]
pub struct FoldedMember {
    conv1: Conv,
    blocks: Vec<Block>,
    decoders: Vec<Decoder>,
    device: Device,
}

impl FoldedMember {
    /// Folds `m`'s encoder BatchNorms (running statistics) into its convolutions. Errors: a tensor that cannot be
    /// read back from the device.
    pub fn new(m: &BurnMember) -> Result<Self> {
        let conv1 = fold(m, &m.conv1, &m.bn1)?;
        let blocks = m
            .blocks
            .iter()
            .map(|b| {
                Ok(Block {
                    conv1: fold(m, &b.conv1, &b.bn1)?,
                    conv2: fold(m, &b.conv2, &b.bn2)?,
                    down: b.down.as_ref().map(|(c, bn)| fold(m, c, bn)).transpose()?,
                })
            })
            .collect::<Result<_>>()?;
        let decoders = m
            .decoders
            .iter()
            .map(|d| Decoder {
                skip: d.skip.iter().map(|c| plain(m, c)).collect(),
                up: d.up.iter().map(|c| plain(m, c)).collect(),
                original_size: plain(m, &d.original_size),
                last: plain(m, &d.last),
            })
            .collect();
        Ok(FoldedMember { conv1, blocks, decoders, device: m.device.clone() })
    }

    /// Objects (decoders).
    pub fn n_objects(&self) -> usize {
        self.decoders.len()
    }

    /// The device the tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn encoder(&self, x: Tensor<4>) -> [Tensor<4>; 5] {
        let l0 = relu(self.conv1.run(x));
        let mut cur = layers::maxpool3s2(l0.clone());
        let mut outs = vec![l0];
        for (i, blk) in self.blocks.iter().enumerate() {
            let t = relu(blk.conv1.run(cur.clone()));
            let y = blk.conv2.run(t);
            let idn = match &blk.down {
                Some(d) => d.run(cur),
                None => cur,
            };
            cur = relu(y + idn);
            if i % 2 == 1 {
                outs.push(cur.clone());
            }
        }
        let [a, b, c, d, e]: [Tensor<4>; 5] = outs.try_into().unwrap_or_else(|_| unreachable!("five stages"));
        [a, b, c, d, e]
    }

    fn decoder(&self, skips: &[Tensor<4>; 5], obj: usize) -> Tensor<4> {
        let d = &self.decoders[obj];
        let mut x = relu(d.skip[4].run(skips[4].clone()));
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            let u = upsample2(x);
            let s = relu(d.skip[l].run(skips[l].clone()));
            x = relu(d.up[i].run(Tensor::cat(vec![u, s], 1)));
        }
        x = relu(d.original_size.run(upsample2(x)));
        d.last.run(x)
    }

    /// The query net on `x` (`[B, 3, H, W]`, H and W divisible by 32), crop b through the decoder of
    /// `objects[b]`: `[B, 13, H, W]`, as [`BurnMember::forward`] in eval mode gives it.
    pub fn forward(&self, x: Tensor<4>, objects: &[usize]) -> Result<Tensor<4>> {
        super::check_query_input(&x, objects, self.decoders.len())?;
        let skips = self.encoder(x);
        Ok(super::decode_per_object(&skips, objects, &self.device, |sk, o| self.decoder(sk, o)))
    }
}

/// Bilinear ×2 of H and W with align_corners = false as one burn op: source coordinate (o + ½)/2 − ½ clamped
/// at 0, the same weights (¼, ¾) and edge replication as [`layers::upsample2`], summed in another order.
pub(crate) fn upsample2(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let opts = InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([2 * h, 2 * w]);
    interpolate(x, opts.with_align_corners(false))
}

/// A BatchNorm-free convolution: the member's own tensors, reshaped.
fn plain(m: &BurnMember, c: &ConvLayer) -> Conv {
    let w = m.params[c.w].value.clone().reshape(c.shape);
    Conv { w, b: c.b.map(|b| m.params[b].value.clone()), stride: c.stride, pad: c.pad }
}

/// The convolution `c` followed by eval-mode BatchNorm `bn` as one convolution with a bias, folded in f64.
fn fold(m: &BurnMember, c: &ConvLayer, bn: &BnLayer) -> Result<Conv> {
    let read = |i: usize| to_vec(&m.params[i].value);
    let (w, gamma, beta, mean, var) = (read(c.w)?, read(bn.gamma)?, read(bn.beta)?, read(bn.mean)?, read(bn.var)?);
    let cout = c.shape[0];
    if [gamma.len(), beta.len(), mean.len(), var.len()].iter().any(|&n| n != cout) || w.len() % cout != 0 {
        return Err(Error::invalid(
            "batchnorm fold",
            format!("conv of {} outputs, BatchNorm of {} channels", cout, gamma.len()),
        ));
    }
    let per = w.len() / cout;
    let mut wf = Vec::with_capacity(w.len());
    let mut bf = Vec::with_capacity(cout);
    for o in 0..cout {
        let s = gamma[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
        wf.extend(w[o * per..(o + 1) * per].iter().map(|&v| (v as f64 * s) as f32));
        bf.push((beta[o] as f64 - mean[o] as f64 * s) as f32);
    }
    let n = wf.len();
    Ok(Conv {
        w: Tensor::<1>::from_data(TensorData::new(wf, [n]), &m.device).reshape(c.shape),
        b: Some(Tensor::<1>::from_data(TensorData::new(bf, [cout]), &m.device)),
        stride: c.stride,
        pad: c.pad,
    })
}
