//! SurfEmb's networks in burn (CPU: the `flex` backend; chosen by measurement, benches/README.md): the query
//! U-Net (ResNet18 encoder, one decoder and 13-channel head per object, bilinear ×2 with align_corners = false)
//! and the SIREN key nets, at any [`NetShape`]. One [`BurnMember`] serves both training (parameters on an
//! autodiff device, BatchNorm in train mode) and the CPU inference backend (`nets::cpu_backend`, built on it).
//!
//! Takes a [`MemberWeights`] (any file [`super::weights::load_member`] reads, or a fresh
//! [`super::init::init_member_with`]); gives it back ([`BurnMember::to_weights`]) for posemble's safetensors
//! writer. Parameters are kept flat under their SurfEmb state-dict names, so the optimizer, checkpoints and the
//! file formats all see the same keys. Inputs are NCHW crops normalised as [`super::normalize_rgb`] does; the
//! output is `[B, 13, H, W]`: channel 0 the mask logit, channels 1..13 the query.

mod infer;
mod layers;

pub use infer::FoldedMember;
pub use layers::BnMode;

use super::state_dict::{StateDict, Tensor as HostTensor};
use super::weights::{MemberWeights, NetShape, EMB_DIM, SIREN_OMEGA};
use crate::{Error, Result};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use layers::{BnLayer, ConvLayer};
use std::collections::BTreeMap;
use std::path::Path;

/// Which optimizer group a parameter belongs to (SurfEmb: `cnn` at lr 1e-4, `mlps` at 3e-5) or whether it is a
/// buffer (BatchNorm running statistics: never given a gradient).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ParamGroup {
    /// Encoder, decoders and heads.
    Cnn,
    /// The SIREN key nets.
    Mlp,
    /// BatchNorm running mean and variance.
    Buffer,
}

/// One parameter or buffer, flat, under its state-dict key.
#[derive(Clone)]
pub struct Param {
    /// SurfEmb's state-dict key.
    pub key: String,
    /// PyTorch's shape.
    pub shape: Vec<usize>,
    /// Optimizer group.
    pub group: ParamGroup,
    /// The values, flat (reshaped where used).
    pub value: Tensor<1>,
}

#[derive(Clone)]
struct Block {
    conv1: ConvLayer,
    bn1: BnLayer,
    conv2: ConvLayer,
    bn2: BnLayer,
    down: Option<(ConvLayer, BnLayer)>,
}

#[derive(Clone)]
struct Decoder {
    skip: Vec<ConvLayer>,
    up: Vec<ConvLayer>,
    original_size: ConvLayer,
    last: ConvLayer,
}

/// One member's query net and key nets as burn tensors.
#[derive(Clone)]
pub struct BurnMember {
    params: Vec<Param>,
    shape: NetShape,
    device: Device,
    conv1: ConvLayer,
    bn1: BnLayer,
    blocks: Vec<Block>,
    decoders: Vec<Decoder>,
    sirens: Vec<[(usize, usize); 4]>,
}

/// Builds the layer list from a state dict, taking each key once.
struct Builder<'a> {
    sd: &'a StateDict,
    params: Vec<Param>,
    index: BTreeMap<String, usize>,
    device: &'a Device,
}

impl Builder<'_> {
    fn take(&mut self, key: &str, group: ParamGroup) -> Result<usize> {
        if let Some(&i) = self.index.get(key) {
            return Ok(i);
        }
        let t = self.sd.get(key).ok_or_else(|| Error::invalid("burn member", format!("missing tensor {key}")))?;
        let value = Tensor::<1>::from_data(TensorData::new(t.data.clone(), [t.data.len()]), self.device);
        self.params.push(Param { key: key.to_string(), shape: t.shape.clone(), group, value });
        self.index.insert(key.to_string(), self.params.len() - 1);
        Ok(self.params.len() - 1)
    }

    fn conv(&mut self, prefix: &str, bias: bool, stride: usize) -> Result<ConvLayer> {
        let w = self.take(&format!("{prefix}.weight"), ParamGroup::Cnn)?;
        let s = &self.params[w].shape;
        let shape = [s[0], s[1], s[2], s[3]];
        let b = if bias { Some(self.take(&format!("{prefix}.bias"), ParamGroup::Cnn)?) } else { None };
        Ok(ConvLayer { w, b, shape, stride, pad: shape[2] / 2 })
    }

    fn bn(&mut self, prefix: &str) -> Result<BnLayer> {
        let gamma = self.take(&format!("{prefix}.weight"), ParamGroup::Cnn)?;
        Ok(BnLayer {
            gamma,
            beta: self.take(&format!("{prefix}.bias"), ParamGroup::Cnn)?,
            mean: self.take(&format!("{prefix}.running_mean"), ParamGroup::Buffer)?,
            var: self.take(&format!("{prefix}.running_var"), ParamGroup::Buffer)?,
            c: self.params[gamma].shape[0],
        })
    }
}

impl BurnMember {
    /// The member's tensors on `device` (for training, an autodiff device: [`Self::require_grad`] then marks the
    /// trainable ones). Errors: a member whose shapes do not form a valid [`NetShape`] network.
    pub fn from_weights(weights: &MemberWeights, device: &Device) -> Result<Self> {
        let shape = weights.check_shape()?;
        let sd = weights.to_state_dict();
        let mut b = Builder { sd: &sd, params: Vec::new(), index: BTreeMap::new(), device };
        let conv1 = b.conv("cnn.layer0.0", false, 2)?;
        let bn1 = b.bn("cnn.layer0.1")?;
        let mut blocks = Vec::new();
        for l in 0..4 {
            for blk in 0..2 {
                let p = if l == 0 { format!("cnn.layer1.1.{blk}") } else { format!("cnn.layer{}.{blk}", l + 1) };
                let stride = if l > 0 && blk == 0 { 2 } else { 1 };
                let down = if sd.contains_key(&format!("{p}.downsample.0.weight")) {
                    Some((b.conv(&format!("{p}.downsample.0"), false, stride)?, b.bn(&format!("{p}.downsample.1"))?))
                } else {
                    None
                };
                blocks.push(Block {
                    conv1: b.conv(&format!("{p}.conv1"), false, stride)?,
                    bn1: b.bn(&format!("{p}.bn1"))?,
                    conv2: b.conv(&format!("{p}.conv2"), false, 1)?,
                    bn2: b.bn(&format!("{p}.bn2"))?,
                    down,
                });
            }
        }
        let mut decoders = Vec::new();
        for i in 0..weights.n_objects() {
            let skip =
                (0..5).map(|l| b.conv(&format!("cnn.decoder{i}_layer{l}_1x1.0"), true, 1)).collect::<Result<_>>()?;
            let up = ["conv_up3", "conv_up2", "conv_up1", "conv_up0"]
                .iter()
                .map(|n| b.conv(&format!("cnn.decoder{i}_{n}.0"), true, 1))
                .collect::<Result<_>>()?;
            decoders.push(Decoder {
                skip,
                up,
                original_size: b.conv(&format!("cnn.decoder{i}_conv_original_size.0"), true, 1)?,
                last: b.conv(&format!("cnn.decoder{i}_conv_last"), true, 1)?,
            });
        }
        let mut sirens = Vec::new();
        for i in 0..weights.sirens.len() {
            let mut l4 = [(0, 0); 4];
            for (l, slot) in l4.iter_mut().enumerate() {
                let p = if l < 3 { format!("mlps.{i}.net.{l}.linear") } else { format!("mlps.{i}.net.3") };
                *slot =
                    (b.take(&format!("{p}.weight"), ParamGroup::Mlp)?, b.take(&format!("{p}.bias"), ParamGroup::Mlp)?);
            }
            sirens.push(l4);
        }
        if let Some(k) = sd.keys().find(|k| !b.index.contains_key(*k)) {
            return Err(Error::invalid("burn member", format!("state-dict key {k} has no layer")));
        }
        let params = b.params;
        Ok(BurnMember { params, shape, device: device.clone(), conv1, bn1, blocks, decoders, sirens })
    }

    /// Marks every parameter of the Cnn and Mlp groups as requiring a gradient (the device must be an autodiff
    /// device).
    pub fn require_grad(mut self) -> Self {
        for p in &mut self.params {
            if p.group != ParamGroup::Buffer {
                p.value = p.value.clone().require_grad();
            }
        }
        self
    }

    /// The member back on the host, checked like a loaded file.
    pub fn to_weights(&self) -> Result<MemberWeights> {
        MemberWeights::from_state_dict(&self.state_dict()?, Path::new("<burn member>"))
    }

    /// Every parameter and buffer as a host state dict (SurfEmb's keys).
    pub fn state_dict(&self) -> Result<StateDict> {
        self.params
            .iter()
            .map(|p| Ok((p.key.clone(), HostTensor { shape: p.shape.clone(), data: to_vec(&p.value)? })))
            .collect()
    }

    /// The parameters and buffers, in a fixed order (for the optimizer and checkpoints).
    pub fn params(&self) -> &[Param] {
        &self.params
    }

    /// Mutable parameters (the optimizer replaces their values).
    pub fn params_mut(&mut self) -> &mut [Param] {
        &mut self.params
    }

    /// The widths.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    /// Objects (decoders and key nets).
    pub fn n_objects(&self) -> usize {
        self.decoders.len()
    }

    /// The device the tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn t1(&self, i: usize) -> Tensor<1> {
        self.params[i].value.clone()
    }

    fn t2(&self, i: usize) -> Tensor<2> {
        let s = &self.params[i].shape;
        self.params[i].value.clone().reshape([s[0], s[1]])
    }

    fn conv(&self, x: Tensor<4>, c: &ConvLayer) -> Tensor<4> {
        let w = self.params[c.w].value.clone().reshape(c.shape);
        layers::conv(x, w, c.b.map(|b| self.t1(b)), c.stride, c.pad)
    }

    fn conv_relu(&self, x: Tensor<4>, c: &ConvLayer) -> Tensor<4> {
        relu(self.conv(x, c))
    }

    fn bn(&mut self, x: Tensor<4>, b: &BnLayer, mode: BnMode) -> Tensor<4> {
        let (gamma, beta) = (self.t1(b.gamma), self.t1(b.beta));
        match mode {
            BnMode::Eval => {
                let mean = self.t1(b.mean).reshape([1, b.c, 1, 1]);
                let var = self.t1(b.var).reshape([1, b.c, 1, 1]);
                layers::bn_apply(x, mean, var, gamma, beta)
            }
            BnMode::Train { momentum } => {
                let (mean, var) = layers::batch_stats(&x);
                let [n, _, h, w] = x.dims();
                let count = (n * h * w) as f64;
                let unbiased = var.clone().detach().reshape([b.c]) * (count / (count - 1.0).max(1.0));
                let m = self.params[b.mean].value.clone() * (1.0 - momentum)
                    + mean.clone().detach().reshape([b.c]) * momentum;
                let v = self.params[b.var].value.clone() * (1.0 - momentum) + unbiased * momentum;
                self.params[b.mean].value = m.detach();
                self.params[b.var].value = v.detach();
                layers::bn_apply(x, mean, var, gamma, beta)
            }
        }
    }

    /// The encoder's five outputs (layer0 … layer4).
    fn encoder(&mut self, x: Tensor<4>, mode: BnMode) -> [Tensor<4>; 5] {
        let (c1, b1) = (self.conv1.clone(), self.bn1.clone());
        let y = self.conv(x, &c1);
        let l0 = relu(self.bn(y, &b1, mode));
        let mut cur = layers::maxpool3s2(l0.clone());
        let mut outs = vec![l0];
        let blocks = self.blocks.clone();
        for (i, blk) in blocks.iter().enumerate() {
            let t = self.conv(cur.clone(), &blk.conv1);
            let t = relu(self.bn(t, &blk.bn1, mode));
            let t = self.conv(t, &blk.conv2);
            let y = self.bn(t, &blk.bn2, mode);
            let idn = match &blk.down {
                Some((c, b)) => {
                    let d = self.conv(cur, c);
                    self.bn(d, b, mode)
                }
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
        let mut x = self.conv_relu(skips[4].clone(), &d.skip[4]);
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            x = layers::upsample2(x);
            let s = self.conv_relu(skips[l].clone(), &d.skip[l]);
            x = self.conv_relu(Tensor::cat(vec![x, s], 1), &d.up[i]);
        }
        x = self.conv_relu(layers::upsample2(x), &d.original_size);
        self.conv(x, &d.last)
    }

    /// The query net on `x` (`[B, 3, H, W]`, H and W divisible by 32), crop b through the decoder of
    /// `objects[b]`: `[B, 13, H, W]`. The encoder runs batched; the decoders run once per object on that object's
    /// crops (no BatchNorm there, so grouping changes nothing). In [`BnMode::Train`] the running statistics move.
    pub fn forward(&mut self, x: Tensor<4>, objects: &[usize], mode: BnMode) -> Result<Tensor<4>> {
        check_query_input(&x, objects, self.decoders.len())?;
        let skips = self.encoder(x, mode);
        Ok(decode_per_object(&skips, objects, &self.device, |sk, o| self.decoder(sk, o)))
    }

    /// SIREN keys of object `obj` for normalised points `[n, 3]`: `[n, 12]`.
    pub fn keys(&self, obj: usize, points: Tensor<2>) -> Result<Tensor<2>> {
        let s = self
            .sirens
            .get(obj)
            .ok_or_else(|| Error::invalid("object index", format!("{obj} ≥ {} key nets", self.sirens.len())))?;
        let mut x = points;
        for &(w, b) in &s[..3] {
            x = (layers::linear(x, self.t2(w), self.t1(b)) * SIREN_OMEGA as f64).sin();
        }
        let y = layers::linear(x, self.t2(s[3].0), self.t1(s[3].1));
        debug_assert_eq!(y.dims()[1], EMB_DIM);
        Ok(y)
    }
}

/// Runs `decode` once per object on that object's crops (the encoder's `skips` selected by crop) and puts the
/// outputs back in crop order: one decoder call per object, not per crop. One object: no selection at all.
pub(crate) fn decode_per_object(
    skips: &[Tensor<4>; 5],
    objects: &[usize],
    device: &Device,
    mut decode: impl FnMut(&[Tensor<4>; 5], usize) -> Tensor<4>,
) -> Tensor<4> {
    if objects.iter().all(|&o| o == objects[0]) {
        return decode(skips, objects[0]);
    }
    let mut groups: BTreeMap<usize, Vec<i64>> = BTreeMap::new();
    for (i, &o) in objects.iter().enumerate() {
        groups.entry(o).or_default().push(i as i64);
    }
    let (mut outs, mut order) = (Vec::new(), Vec::new());
    for (&o, idx) in &groups {
        let sel = Tensor::<1, Int>::from_ints(idx.as_slice(), device);
        let sk = skips.clone().map(|s| s.select(0, sel.clone()));
        outs.push(decode(&sk, o));
        order.extend_from_slice(idx);
    }
    let mut inverse = vec![0i64; objects.len()];
    for (j, &i) in order.iter().enumerate() {
        inverse[i as usize] = j as i64;
    }
    Tensor::cat(outs, 0).select(0, Tensor::<1, Int>::from_ints(inverse.as_slice(), device))
}

/// The query net's input checks (shared by [`BurnMember::forward`] and [`FoldedMember::forward`]).
fn check_query_input(x: &Tensor<4>, objects: &[usize], n_decoders: usize) -> Result<()> {
    let [b, c, h, w] = x.dims();
    if c != 3 || b != objects.len() || b == 0 || h % 32 != 0 || w % 32 != 0 {
        return Err(Error::invalid(
            "query net input",
            format!("[{b}, {c}, {h}, {w}] for {} objects: needs [B ≥ 1, 3, 32·k, 32·k]", objects.len()),
        ));
    }
    if let Some(&o) = objects.iter().find(|&&o| o >= n_decoders) {
        return Err(Error::invalid("object index", format!("{o} ≥ {n_decoders} decoders")));
    }
    Ok(())
}

/// A tensor's values on the host.
pub(crate) fn to_vec<const D: usize>(t: &Tensor<D>) -> Result<Vec<f32>> {
    t.to_data().try_to_vec::<f32>().map_err(|e| Error::invalid("burn tensor", format!("{e:?}")))
}
