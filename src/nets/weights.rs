//! A member's weights on the host, in SurfEmb's structure, and the state-dict ↔ weights mapping with SurfEmb's key
//! names (spec surfemb.md §1.5). Files: safetensors (read and written) and PyTorch `.ckpt` zip archives (read, via
//! [`super::torch_ckpt`]). Every tensor is checked for its key, its shape and finite values.

mod safetensors_io;
mod shape;

pub use super::state_dict::{StateDict, Tensor};
use crate::{Error, Result};
use safetensors_io::regular_file;
pub use safetensors_io::{read_safetensors, write_safetensors};
pub use shape::{NetShape, MAX_SIREN_HIDDEN, SURFEMB_BASE_CH, SURFEMB_SIREN_HIDDEN, WIDTH_DIVISORS};
use std::path::Path;

/// BatchNorm's epsilon in torchvision's ResNet18.
pub const BN_EPS: f64 = 1e-5;
/// Channels of one decoder head: mask logit + 12-D query.
pub const HEAD_CHANNELS: usize = 13;
/// Query/key embedding dimension.
pub const EMB_DIM: usize = 12;
/// SIREN ω₀ of the first and hidden layers.
pub const SIREN_OMEGA: f32 = 30.0;
/// SurfEmb's SIREN hidden width (documentation of w = 1; a member's own is [`MemberWeights::siren_hidden`]).
pub const SIREN_HIDDEN: usize = SURFEMB_SIREN_HIDDEN;

/// A 2-D convolution (square kernel), weights `[cout, cin, k, k]` as PyTorch stores them.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv {
    /// Output channels.
    pub cout: usize,
    /// Input channels.
    pub cin: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
    /// `[cout, cin, k, k]` row-major.
    pub w: Vec<f32>,
    /// `[cout]` (zeros for the bias-free encoder convs).
    pub b: Vec<f32>,
}

/// BatchNorm in eval mode: y = γ (x − μ)/√(σ² + ε) + β.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    /// γ.
    pub gamma: Vec<f32>,
    /// β.
    pub beta: Vec<f32>,
    /// Running mean μ.
    pub mean: Vec<f32>,
    /// Running variance σ².
    pub var: Vec<f32>,
}

/// An encoder convolution (no bias) followed by BatchNorm.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvBn {
    /// The convolution.
    pub conv: Conv,
    /// Its BatchNorm.
    pub bn: BatchNorm,
}

impl ConvBn {
    /// The convolution with BN folded in (eps 1e-5, in f64): w' = w·γ/√(σ²+ε), b' = β − μ·γ/√(σ²+ε).
    pub fn folded(&self) -> Conv {
        let c = &self.conv;
        let per = c.cin * c.k * c.k;
        let mut w = c.w.clone();
        let mut b = vec![0f32; c.cout];
        for o in 0..c.cout {
            let s = self.bn.gamma[o] as f64 / (self.bn.var[o] as f64 + BN_EPS).sqrt();
            for v in &mut w[o * per..(o + 1) * per] {
                *v = (*v as f64 * s) as f32;
            }
            b[o] = (self.bn.beta[o] as f64 + (c.b[o] as f64 - self.bn.mean[o] as f64) * s) as f32;
        }
        Conv { w, b, ..c.clone() }
    }
}

/// torchvision's BasicBlock: conv3×3(s)+BN+ReLU, conv3×3+BN, + identity or downsample (1×1 s2 + BN), ReLU.
#[derive(Clone, Debug, PartialEq)]
pub struct BasicBlock {
    /// First conv (carries the stride).
    pub conv1: ConvBn,
    /// Second conv.
    pub conv2: ConvBn,
    /// Projection of the identity when the shape changes.
    pub downsample: Option<ConvBn>,
}

/// The ResNet18 encoder up to layer4.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderWeights {
    /// conv1 7×7/2 (3→64w) + bn1.
    pub conv1: ConvBn,
    /// layer1..layer4, two BasicBlocks each.
    pub layers: [[BasicBlock; 2]; 4],
}

/// One SurfEmb decoder without its final 1×1 head (see [`Head`]).
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderWeights {
    /// layer0_1x1 .. layer4_1x1 (ReLU after each).
    pub skip: [Conv; 5],
    /// conv_up3, conv_up2, conv_up1, conv_up0 (3×3, ReLU).
    pub up: [Conv; 4],
    /// conv_original_size (3×3 128w→64w, ReLU).
    pub original_size: Conv,
}

/// An object's output head: the 1×1 conv 64w→13 on its decoder (channel 0 mask logit, 1..12 query). In
/// single-decoder checkpoints each object's head is the 13 rows of the shared conv_last that SurfEmb's
/// `infer_cnn` selects (channel i and n_objs + 12i + [0, 12)).
#[derive(Clone, Debug, PartialEq)]
pub struct Head {
    /// Index into [`MemberWeights::decoders`].
    pub decoder: usize,
    /// The 1×1 conv 64w→13.
    pub conv_last: Conv,
}

/// A dense layer `y = W x + b`, `W` is `[out, in]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    /// Outputs.
    pub out_f: usize,
    /// Inputs.
    pub in_f: usize,
    /// `[out, in]` row-major.
    pub w: Vec<f32>,
    /// `[out]`.
    pub b: Vec<f32>,
}

/// SIREN 3→h→h→h→12 (SurfEmb: h = 256): three sine layers sin(ω(Wx+b)), ω = 30, then a linear layer.
#[derive(Clone, Debug, PartialEq)]
pub struct SirenWeights {
    /// net.0, net.1, net.2 (sine) and net.3 (linear).
    pub layers: [Linear; 4],
}

/// One ensemble member: a shared encoder, decoders, one head and one SIREN per object. Its widths (width multiplier
/// w and SIREN hidden width, [`NetShape`]) are those of its tensors: [`Self::net_shape`], checked by
/// [`Self::check_shape`].
#[derive(Clone, Debug, PartialEq)]
pub struct MemberWeights {
    /// The ResNet18 encoder.
    pub encoder: EncoderWeights,
    /// Decoder bodies (one per object, or one shared in single-decoder checkpoints).
    pub decoders: Vec<DecoderWeights>,
    /// Heads by object index (the sorted-model-id position, spec §1.5).
    pub heads: Vec<Head>,
    /// SIRENs by object index.
    pub sirens: Vec<SirenWeights>,
}

impl MemberWeights {
    /// Number of objects.
    pub fn n_objects(&self) -> usize {
        self.heads.len()
    }

    /// Parameter count as stored on the device (BN folded).
    pub fn parameter_count(&self) -> usize {
        let conv = |c: &Conv| c.w.len() + c.b.len();
        let cbn = |c: &ConvBn| conv(&c.conv);
        let mut n = cbn(&self.encoder.conv1);
        for l in &self.encoder.layers {
            for b in l {
                n += cbn(&b.conv1) + cbn(&b.conv2) + b.downsample.as_ref().map_or(0, cbn);
            }
        }
        for d in &self.decoders {
            n += d.skip.iter().chain(&d.up).map(conv).sum::<usize>() + conv(&d.original_size);
        }
        n += self.heads.iter().map(|h| conv(&h.conv_last)).sum::<usize>();
        n += self.sirens.iter().flat_map(|s| &s.layers).map(|l| l.w.len() + l.b.len()).sum::<usize>();
        n
    }
}

/// SurfEmb's (w = 1) input/output channels of the five skip projections (layer0..layer4); a member's own are
/// [`NetShape::skip_ch`].
pub const SKIP_CH: [usize; 5] = [64, 64, 128, 256, 512];
/// SurfEmb's (w = 1) (cin, cout) of conv_up3, conv_up2, conv_up1, conv_up0; a member's own are [`NetShape::up_ch`].
pub const UP_CH: [(usize, usize); 4] = [(768, 512), (640, 256), (320, 256), (320, 128)];
/// Names of the up convs in checkpoint order.
const UP_NAMES: [&str; 4] = ["conv_up3", "conv_up2", "conv_up1", "conv_up0"];
/// SurfEmb's (w = 1) output channels of ResNet18's layer1..layer4; a member's own are [`NetShape::layer_ch`].
pub const LAYER_CH: [usize; 4] = [64, 128, 256, 512];

/// Reads tensors from a state dict by key, checking shape and finiteness, and remembers which were used.
/// A sink of (key, shape, values) while writing a state dict.
type Put<'a> = dyn FnMut(String, Vec<usize>, &[f32]) + 'a;

struct Reader<'a> {
    sd: &'a StateDict,
    path: &'a Path,
    used: std::collections::BTreeSet<String>,
    /// What the expected shapes follow from (the inferred widths), appended to shape errors.
    context: String,
}

impl Reader<'_> {
    fn get(&mut self, key: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let t = self.sd.get(key).ok_or_else(|| Error::parse(self.path, key, "missing tensor"))?;
        if t.shape != shape {
            return Err(Error::shape(
                format!("{}: tensor {key}{}", self.path.display(), self.context),
                shape,
                &t.shape,
            ));
        }
        if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::parse(self.path, key, format!("non-finite value {} at flat index {i}", t.data[i])));
        }
        self.used.insert(key.to_string());
        Ok(t.data.clone())
    }

    fn has(&self, key: &str) -> bool {
        self.sd.contains_key(key)
    }

    fn conv(&mut self, prefix: &str, cout: usize, cin: usize, k: usize, stride: usize, bias: bool) -> Result<Conv> {
        let w = self.get(&format!("{prefix}.weight"), &[cout, cin, k, k])?;
        let b = if bias { self.get(&format!("{prefix}.bias"), &[cout])? } else { vec![0.0; cout] };
        Ok(Conv { cout, cin, k, stride, pad: k / 2, w, b })
    }

    fn bn(&mut self, prefix: &str, c: usize) -> Result<BatchNorm> {
        let bn = BatchNorm {
            gamma: self.get(&format!("{prefix}.weight"), &[c])?,
            beta: self.get(&format!("{prefix}.bias"), &[c])?,
            mean: self.get(&format!("{prefix}.running_mean"), &[c])?,
            var: self.get(&format!("{prefix}.running_var"), &[c])?,
        };
        if let Some(i) = bn.var.iter().position(|&v| v < 0.0) {
            return Err(Error::parse(self.path, format!("{prefix}.running_var"), format!("negative at {i}")));
        }
        Ok(bn)
    }

    fn conv_bn(&mut self, conv: &str, bn: &str, cout: usize, cin: usize, k: usize, stride: usize) -> Result<ConvBn> {
        Ok(ConvBn { conv: self.conv(conv, cout, cin, k, stride, false)?, bn: self.bn(bn, cout)? })
    }

    fn linear(&mut self, prefix: &str, out_f: usize, in_f: usize) -> Result<Linear> {
        Ok(Linear {
            out_f,
            in_f,
            w: self.get(&format!("{prefix}.weight"), &[out_f, in_f])?,
            b: self.get(&format!("{prefix}.bias"), &[out_f])?,
        })
    }
}

/// The encoder's key for layer `l` (0-based ResNet stage) block `b`: `cnn.layer1.1.{b}` for stage 0 (index 0 of
/// the U-Net's layer1 is the max-pool), `cnn.layer{l+1}.{b}` otherwise; `base` switches to `cnn.base_model.*`.
fn block_prefix(base: bool, l: usize, b: usize) -> String {
    match (base, l) {
        (true, _) => format!("cnn.base_model.layer{}.{b}", l + 1),
        (false, 0) => format!("cnn.layer1.1.{b}"),
        (false, _) => format!("cnn.layer{}.{b}", l + 1),
    }
}

/// The key whose shape[0] gives the SIREN hidden width.
const SIREN_WIDTH_KEY: &str = "mlps.0.net.0.linear.weight";

/// A width read from `key`'s shape[0] (`with` it as the stem width or the SIREN hidden width, checked by
/// [`NetShape::new`]); a missing tensor, an empty shape or a width not allowed is an error naming file and key.
fn infer_width(sd: &StateDict, path: &Path, key: &str, with: impl Fn(usize) -> Result<NetShape>) -> Result<NetShape> {
    let t = sd.get(key).ok_or_else(|| Error::parse(path, key, "missing tensor"))?;
    let n = t.shape.first().copied().ok_or_else(|| Error::parse(path, key, "tensor without dimensions"))?;
    with(n).map_err(|e| Error::parse(path, key, format!("shape {:?}: {e}", t.shape)))
}

/// Counts the keys `{prefix}{i}{suffix}` for i = 0, 1, …; a gap (e.g. decoder 0 and 2 present, 1 missing) is an
/// error naming the first missing key.
fn count_indexed(sd: &StateDict, path: &Path, prefix: &str, suffix: &str, what: &str) -> Result<usize> {
    let idx: std::collections::BTreeSet<usize> =
        sd.keys().filter_map(|k| k.strip_prefix(prefix)?.strip_suffix(suffix)?.parse().ok()).collect();
    let n = (0..).take_while(|i| idx.contains(i)).count();
    if let Some(&j) = idx.iter().find(|&&j| j >= n) {
        return Err(Error::parse(
            path,
            format!("{prefix}{n}{suffix}"),
            format!("missing tensor ({what} {n} absent but {what} {j} present)"),
        ));
    }
    Ok(n)
}

impl MemberWeights {
    /// Builds a member from a SurfEmb state dict (`cnn.*`, `mlps.*`; spec §1.5). `path` names the file in errors.
    /// Prefers the `cnn.layer*` encoder names and falls back to `cnn.base_model.*`; `fc` and
    /// `num_batches_tracked` are ignored; any other unexpected `cnn.`/`mlps.` key is an error.
    ///
    /// The widths are read from the tensors ([`NetShape`]): the width multiplier w from conv1's output channels
    /// (64·w, w ∈ {1, ½, ¼, ⅛}) and the SIREN hidden width from `mlps.0.net.0.linear.weight`; every other tensor
    /// must have the shape they imply (errors name the file, the key and the widths).
    pub fn from_state_dict(sd: &StateDict, path: &Path) -> Result<Self> {
        let mut r = Reader { sd, path, used: Default::default(), context: String::new() };
        let base = !r.has("cnn.layer0.0.weight") && r.has("cnn.base_model.conv1.weight");
        let (c1, b1) = if base {
            ("cnn.base_model.conv1".to_string(), "cnn.base_model.bn1".to_string())
        } else {
            ("cnn.layer0.0".to_string(), "cnn.layer0.1".to_string())
        };
        let mut shape = infer_width(sd, path, &format!("{c1}.weight"), |b| NetShape::new(b, SURFEMB_SIREN_HIDDEN))?;
        r.context = format!(" (width {}: {} stem channels in {c1}.weight)", shape.width_label(), shape.base_ch);
        let conv1 = r.conv_bn(&c1, &b1, shape.base_ch, 3, 7, 2)?;
        let mut blocks = Vec::new();
        let mut cin = shape.base_ch;
        for (l, c) in shape.layer_ch().into_iter().enumerate() {
            let mut stage = Vec::new();
            for b in 0..2 {
                let p = block_prefix(base, l, b);
                let s = if l > 0 && b == 0 { 2 } else { 1 };
                let bin = if b == 0 { cin } else { c };
                let conv1 = r.conv_bn(&format!("{p}.conv1"), &format!("{p}.bn1"), c, bin, 3, s)?;
                let conv2 = r.conv_bn(&format!("{p}.conv2"), &format!("{p}.bn2"), c, c, 3, 1)?;
                let downsample = if l > 0 && b == 0 {
                    Some(r.conv_bn(&format!("{p}.downsample.0"), &format!("{p}.downsample.1"), c, cin, 1, 2)?)
                } else {
                    None
                };
                stage.push(BasicBlock { conv1, conv2, downsample });
            }
            cin = c;
            blocks.push(<[BasicBlock; 2]>::try_from(stage).map_err(|_| Error::invalid("encoder", "block count"))?);
        }
        let layers = <[[BasicBlock; 2]; 4]>::try_from(blocks).map_err(|_| Error::invalid("encoder", "stage count"))?;
        let encoder = EncoderWeights { conv1, layers };

        let n_dec = count_indexed(sd, path, "cnn.decoder", "_conv_last.weight", "decoder")?;
        if n_dec == 0 {
            return Err(Error::parse(path, "cnn.decoder0_conv_last.weight", "missing tensor (no decoder)"));
        }
        let n_mlp = count_indexed(sd, path, "mlps.", ".net.3.weight", "SIREN")?;
        let mut decoders = Vec::new();
        let hc = shape.head_cin();
        let mut last = Vec::new();
        for i in 0..n_dec {
            let p = |n: &str| format!("cnn.decoder{i}_{n}");
            let mut skip = Vec::new();
            for (l, c) in shape.skip_ch().into_iter().enumerate() {
                skip.push(r.conv(&format!("{}.0", p(&format!("layer{l}_1x1"))), c, c, 1, 1, true)?);
            }
            let mut up = Vec::new();
            for (name, (ci, co)) in UP_NAMES.iter().zip(shape.up_ch()) {
                up.push(r.conv(&format!("{}.0", p(name)), co, ci, 3, 1, true)?);
            }
            let (oi, oo) = shape.original_size_ch();
            let original_size = r.conv(&format!("{}.0", p("conv_original_size")), oo, oi, 3, 1, true)?;
            // conv_last's channel count decides the layout: 13 per decoder, or 13·n_objs for a single decoder.
            let key = format!("{}.weight", p("conv_last"));
            let out_ch = sd.get(&key).map_or(0, |t| t.shape.first().copied().unwrap_or(0));
            let expect_ch = if n_dec == 1 && n_mlp > 1 { HEAD_CHANNELS * n_mlp } else { HEAD_CHANNELS };
            if out_ch != expect_ch {
                let got = sd.get(&key).map(|t| t.shape.clone()).unwrap_or_default();
                let what = format!("{}: tensor {key}{}", path.display(), r.context);
                return Err(Error::shape(what, &[expect_ch, hc, 1, 1], &got));
            }
            last.push(r.conv(&p("conv_last"), out_ch, hc, 1, 1, true)?);
            decoders.push(DecoderWeights {
                skip: skip.try_into().map_err(|_| Error::invalid("decoder", "skip count"))?,
                up: up.try_into().map_err(|_| Error::invalid("decoder", "up count"))?,
                original_size,
            });
        }
        let heads = if n_dec == 1 && n_mlp > 1 {
            // Single decoder: object i's head = rows [i] ++ [n + 12 i .. n + 12 i + 12) (SurfEmb's infer_cnn).
            let c = &last[0];
            (0..n_mlp)
                .map(|i| {
                    let rows: Vec<usize> =
                        std::iter::once(i).chain((0..EMB_DIM).map(|j| n_mlp + i * EMB_DIM + j)).collect();
                    let w = rows.iter().flat_map(|&r| c.w[r * hc..(r + 1) * hc].iter().copied()).collect();
                    let b = rows.iter().map(|&r| c.b[r]).collect();
                    Head { decoder: 0, conv_last: Conv { cout: HEAD_CHANNELS, w, b, ..c.clone() } }
                })
                .collect()
        } else {
            last.into_iter().enumerate().map(|(i, conv_last)| Head { decoder: i, conv_last }).collect::<Vec<_>>()
        };
        if n_mlp != heads.len() {
            return Err(Error::invalid(
                format!("{}", path.display()),
                format!("{} decoders but {n_mlp} SIRENs (mlps.*): one of each per object expected", heads.len()),
            ));
        }
        let mut sirens = Vec::new();
        if n_mlp > 0 {
            shape = infer_width(sd, path, SIREN_WIDTH_KEY, |h| NetShape::new(shape.base_ch, h))?;
            r.context = format!(" (SIREN hidden width {} in {SIREN_WIDTH_KEY})", shape.siren_hidden);
        }
        let [d0, d1, d2, d3] = shape.siren_dims();
        for i in 0..n_mlp {
            let p = |l: usize| format!("mlps.{i}.net.{l}.linear");
            sirens.push(SirenWeights {
                layers: [
                    r.linear(&p(0), d0.0, d0.1)?,
                    r.linear(&p(1), d1.0, d1.1)?,
                    r.linear(&p(2), d2.0, d2.1)?,
                    r.linear(&format!("mlps.{i}.net.3"), d3.0, d3.1)?,
                ],
            });
        }
        // Unexpected keys in our namespaces are errors (a typo or another architecture), except the duplicates.
        for k in sd.keys() {
            let ours = k.starts_with("cnn.") || k.starts_with("mlps.");
            let ignorable = k.ends_with("num_batches_tracked")
                || k.starts_with("cnn.base_model.")
                || (base && k.starts_with("cnn.layer"));
            if ours && !ignorable && !r.used.contains(k) {
                return Err(Error::parse(path, k.as_str(), "unexpected tensor (not part of SurfEmb's nets)"));
            }
        }
        Ok(MemberWeights { encoder, decoders, heads, sirens })
    }

    /// The state dict with SurfEmb's names (`cnn.layer*` encoder names only, plus BN statistics, one decoder per
    /// head). Single-decoder members are written as one decoder per object (the body duplicated).
    pub fn to_state_dict(&self) -> StateDict {
        let mut sd = StateDict::new();
        let mut put = |k: String, shape: Vec<usize>, data: &[f32]| {
            sd.insert(k, Tensor { shape, data: data.to_vec() });
        };
        let conv = |put: &mut Put, p: &str, c: &Conv, bias: bool| {
            put(format!("{p}.weight"), vec![c.cout, c.cin, c.k, c.k], &c.w);
            if bias {
                put(format!("{p}.bias"), vec![c.cout], &c.b);
            }
        };
        let bn = |put: &mut Put, p: &str, b: &BatchNorm| {
            let n = b.gamma.len();
            put(format!("{p}.weight"), vec![n], &b.gamma);
            put(format!("{p}.bias"), vec![n], &b.beta);
            put(format!("{p}.running_mean"), vec![n], &b.mean);
            put(format!("{p}.running_var"), vec![n], &b.var);
        };
        let e = &self.encoder;
        conv(&mut put, "cnn.layer0.0", &e.conv1.conv, false);
        bn(&mut put, "cnn.layer0.1", &e.conv1.bn);
        for (l, stage) in e.layers.iter().enumerate() {
            for (b, blk) in stage.iter().enumerate() {
                let p = block_prefix(false, l, b);
                conv(&mut put, &format!("{p}.conv1"), &blk.conv1.conv, false);
                bn(&mut put, &format!("{p}.bn1"), &blk.conv1.bn);
                conv(&mut put, &format!("{p}.conv2"), &blk.conv2.conv, false);
                bn(&mut put, &format!("{p}.bn2"), &blk.conv2.bn);
                if let Some(d) = &blk.downsample {
                    conv(&mut put, &format!("{p}.downsample.0"), &d.conv, false);
                    bn(&mut put, &format!("{p}.downsample.1"), &d.bn);
                }
            }
        }
        for (i, h) in self.heads.iter().enumerate() {
            let d = &self.decoders[h.decoder];
            for (l, c) in d.skip.iter().enumerate() {
                conv(&mut put, &format!("cnn.decoder{i}_layer{l}_1x1.0"), c, true);
            }
            for (name, c) in UP_NAMES.iter().zip(&d.up) {
                conv(&mut put, &format!("cnn.decoder{i}_{name}.0"), c, true);
            }
            conv(&mut put, &format!("cnn.decoder{i}_conv_original_size.0"), &d.original_size, true);
            conv(&mut put, &format!("cnn.decoder{i}_conv_last"), &h.conv_last, true);
        }
        for (i, s) in self.sirens.iter().enumerate() {
            for (l, lin) in s.layers.iter().enumerate() {
                let p = if l < 3 { format!("mlps.{i}.net.{l}.linear") } else { format!("mlps.{i}.net.3") };
                put(format!("{p}.weight"), vec![lin.out_f, lin.in_f], &lin.w);
                put(format!("{p}.bias"), vec![lin.out_f], &lin.b);
            }
        }
        sd
    }
}

/// Reads a state dict from a `.safetensors` file or a PyTorch checkpoint (zip), chosen by the file's magic bytes.
pub fn read_state_dict(path: impl AsRef<Path>) -> Result<StateDict> {
    let path = path.as_ref();
    let mut head = [0u8; 4];
    {
        use std::io::Read;
        let (mut f, _) = regular_file(path)?;
        let n = f.read(&mut head).map_err(|e| Error::io(path, e))?;
        if n < 4 {
            return Err(Error::parse(
                path,
                "magic",
                format!("file has {n} bytes: neither safetensors nor a checkpoint"),
            ));
        }
    }
    if &head == b"PK\x03\x04" {
        Ok(super::torch_ckpt::read_checkpoint(path)?.state_dict)
    } else if head[..2] == [0x80, 0x02] || head[..2] == [0x80, 0x04] {
        Err(Error::parse(path, "magic", "legacy (pre-1.6, non-zip) torch.save format is not supported; re-save it"))
    } else {
        read_safetensors(path)
    }
}

/// Loads one member from a checkpoint or safetensors file.
pub fn load_member(path: impl AsRef<Path>) -> Result<MemberWeights> {
    let path = path.as_ref();
    MemberWeights::from_state_dict(&read_state_dict(path)?, path)
}

/// The weight files of an ensemble: a directory's `*.ckpt` and `*.safetensors` (sorted by name) or the paths as
/// given.
pub fn member_paths(paths: &[impl AsRef<Path>]) -> Result<Vec<std::path::PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        let p = p.as_ref();
        if p.is_dir() {
            let mut v: Vec<_> = std::fs::read_dir(p)
                .map_err(|e| Error::io(p, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "ckpt" || x == "safetensors"))
                .collect();
            v.sort();
            if v.is_empty() {
                return Err(Error::parse(p, "members", "directory holds no .ckpt or .safetensors file"));
            }
            out.extend(v);
        } else {
            out.push(p.to_path_buf());
        }
    }
    if out.is_empty() {
        return Err(Error::invalid("ensemble", "no weight files given"));
    }
    Ok(out)
}
