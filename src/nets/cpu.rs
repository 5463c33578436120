//! The f64 reference of every layer kind and of both nets, straight from the definitions (PyTorch semantics):
//! convolution, BatchNorm applied separately (so the GPU's folding is checked too), ReLU, max-pool 3×3/2 pad 1
//! (−∞ padding), bilinear ×2 upsampling with align_corners = false, channel concatenation, SIREN sine layers.
//! Activations are CHW ([`Act`]). Every channel count comes from the weights, so any width ([`super::weights::NetShape`])
//! runs. Slow by design; tests use small crops.

use super::weights::{BasicBlock, BatchNorm, Conv, ConvBn, DecoderWeights, EncoderWeights, Linear, MemberWeights};
use super::weights::{SirenWeights, EMB_DIM, HEAD_CHANNELS, SIREN_OMEGA};

/// A CHW activation in f64.
#[derive(Clone, Debug, PartialEq)]
pub struct Act {
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// `[c, h, w]` row-major.
    pub data: Vec<f64>,
}

impl Act {
    /// Zeros.
    pub fn zeros(c: usize, h: usize, w: usize) -> Self {
        Act { c, h, w, data: vec![0.0; c * h * w] }
    }

    /// From f32 CHW values.
    pub fn from_f32(c: usize, h: usize, w: usize, v: &[f32]) -> Self {
        Act { c, h, w, data: v.iter().map(|&x| x as f64).collect() }
    }
}

/// Convolution with zero padding (PyTorch's Conv2d), bias added.
pub fn conv2d(x: &Act, conv: &Conv) -> Act {
    let (k, s, p) = (conv.k, conv.stride, conv.pad);
    let ho = (x.h + 2 * p - k) / s + 1;
    let wo = (x.w + 2 * p - k) / s + 1;
    let mut y = Act::zeros(conv.cout, ho, wo);
    for o in 0..conv.cout {
        let out = &mut y.data[o * ho * wo..(o + 1) * ho * wo];
        out.iter_mut().for_each(|v| *v = conv.b[o] as f64);
        for ci in 0..conv.cin {
            let inp = &x.data[ci * x.h * x.w..(ci + 1) * x.h * x.w];
            for ky in 0..k {
                for kx in 0..k {
                    let wv = conv.w[((o * conv.cin + ci) * k + ky) * k + kx] as f64;
                    for oy in 0..ho {
                        let iy = (oy * s + ky) as isize - p as isize;
                        if iy < 0 || iy >= x.h as isize {
                            continue;
                        }
                        let row = &inp[iy as usize * x.w..(iy as usize + 1) * x.w];
                        let orow = &mut out[oy * wo..(oy + 1) * wo];
                        for (ox, ov) in orow.iter_mut().enumerate() {
                            let ix = (ox * s + kx) as isize - p as isize;
                            if ix >= 0 && (ix as usize) < x.w {
                                *ov += wv * row[ix as usize];
                            }
                        }
                    }
                }
            }
        }
    }
    y
}

/// Eval-mode BatchNorm (eps 1e-5).
pub fn batch_norm(x: &mut Act, bn: &BatchNorm) {
    let hw = x.h * x.w;
    for c in 0..x.c {
        let s = bn.gamma[c] as f64 / (bn.var[c] as f64 + super::weights::BN_EPS).sqrt();
        for v in &mut x.data[c * hw..(c + 1) * hw] {
            *v = (*v - bn.mean[c] as f64) * s + bn.beta[c] as f64;
        }
    }
}

/// max(x, 0) in place.
pub fn relu(x: &mut Act) {
    x.data.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// Max-pool 3×3, stride 2, padding 1 (padding is −∞), as ResNet's.
pub fn maxpool3s2(x: &Act) -> Act {
    let (ho, wo) = ((x.h + 2 - 3) / 2 + 1, (x.w + 2 - 3) / 2 + 1);
    let mut y = Act::zeros(x.c, ho, wo);
    for c in 0..x.c {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut m = f64::NEG_INFINITY;
                for dy in 0..3 {
                    for dx in 0..3 {
                        let (iy, ix) = ((oy * 2 + dy) as isize - 1, (ox * 2 + dx) as isize - 1);
                        if iy >= 0 && ix >= 0 && (iy as usize) < x.h && (ix as usize) < x.w {
                            m = m.max(x.data[(c * x.h + iy as usize) * x.w + ix as usize]);
                        }
                    }
                }
                y.data[(c * ho + oy) * wo + ox] = m;
            }
        }
    }
    y
}

/// PyTorch's source coordinate and weights for align_corners = false, scale 2: src = (dst + ½)/2 − ½ clamped at 0,
/// i0 = ⌊src⌋, i1 = min(i0 + 1, n − 1), λ = src − i0.
pub fn upsample_coord(dst: usize, n_in: usize) -> (usize, usize, f64) {
    let src = ((dst as f64 + 0.5) * 0.5 - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(n_in - 1);
    let i1 = (i0 + 1).min(n_in - 1);
    (i0, i1, src - i0 as f64)
}

/// Bilinear ×2 upsampling, align_corners = false (nn.Upsample(scale_factor=2, mode='bilinear')).
pub fn upsample2(x: &Act) -> Act {
    let (ho, wo) = (x.h * 2, x.w * 2);
    let mut y = Act::zeros(x.c, ho, wo);
    for c in 0..x.c {
        let at = |yy: usize, xx: usize| x.data[(c * x.h + yy) * x.w + xx];
        for oy in 0..ho {
            let (y0, y1, ly) = upsample_coord(oy, x.h);
            for ox in 0..wo {
                let (x0, x1, lx) = upsample_coord(ox, x.w);
                let top = at(y0, x0) * (1.0 - lx) + at(y0, x1) * lx;
                let bot = at(y1, x0) * (1.0 - lx) + at(y1, x1) * lx;
                y.data[(c * ho + oy) * wo + ox] = top * (1.0 - ly) + bot * ly;
            }
        }
    }
    y
}

/// torch.cat([a, b], dim=channels).
pub fn concat(a: &Act, b: &Act) -> Act {
    assert!(a.h == b.h && a.w == b.w, "concat of {}×{} and {}×{}", a.h, a.w, b.h, b.w);
    let mut data = a.data.clone();
    data.extend_from_slice(&b.data);
    Act { c: a.c + b.c, h: a.h, w: a.w, data }
}

fn conv_bn(x: &Act, c: &ConvBn) -> Act {
    let mut y = conv2d(x, &c.conv);
    batch_norm(&mut y, &c.bn);
    y
}

/// torchvision's BasicBlock.
pub fn basic_block(x: &Act, b: &BasicBlock) -> Act {
    let mut t = conv_bn(x, &b.conv1);
    relu(&mut t);
    let mut y = conv_bn(&t, &b.conv2);
    let idn = b.downsample.as_ref().map(|d| conv_bn(x, d));
    let idn = idn.as_ref().unwrap_or(x);
    y.data.iter_mut().zip(&idn.data).for_each(|(v, i)| *v += i);
    relu(&mut y);
    y
}

/// The encoder: layer0 (conv1+bn+relu), layer1 (max-pool + 2 blocks), layer2..layer4.
pub fn encoder(x: &Act, e: &EncoderWeights) -> [Act; 5] {
    let mut l0 = conv_bn(x, &e.conv1);
    relu(&mut l0);
    let mut outs = vec![l0.clone()];
    let mut cur = maxpool3s2(&l0);
    for stage in &e.layers {
        for b in stage {
            cur = basic_block(&cur, b);
        }
        outs.push(cur.clone());
    }
    [outs[0].clone(), outs[1].clone(), outs[2].clone(), outs[3].clone(), outs[4].clone()]
}

fn convrelu(x: &Act, c: &Conv) -> Act {
    let mut y = conv2d(x, c);
    relu(&mut y);
    y
}

/// One decoder and head on the encoder's outputs: 13 channels at the input resolution.
pub fn decoder(skips: &[Act; 5], d: &DecoderWeights, conv_last: &Conv) -> Act {
    let mut x = convrelu(&skips[4], &d.skip[4]);
    for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
        x = upsample2(&x);
        let s = convrelu(&skips[l], &d.skip[l]);
        x = convrelu(&concat(&x, &s), &d.up[i]);
    }
    x = upsample2(&x);
    x = convrelu(&x, &d.original_size);
    conv2d(&x, conv_last)
}

/// The query net of `member` for object `obj` on a normalised CHW input: (13, H, W).
pub fn query_net(member: &MemberWeights, obj: usize, x: &Act) -> Act {
    let skips = encoder(x, &member.encoder);
    let h = &member.heads[obj];
    decoder(&skips, &member.decoders[h.decoder], &h.conv_last)
}

fn linear(x: &[f64], l: &Linear) -> Vec<f64> {
    (0..l.out_f).map(|o| l.b[o] as f64 + (0..l.in_f).map(|i| l.w[o * l.in_f + i] as f64 * x[i]).sum::<f64>()).collect()
}

/// SIREN keys of normalised points (n×3 row-major) → n×12 row-major, at the SIREN's own hidden width.
pub fn siren(s: &SirenWeights, points: &[f32]) -> Vec<f64> {
    let mut out = Vec::with_capacity(points.len() / 3 * EMB_DIM);
    for p in points.chunks_exact(3) {
        let mut x: Vec<f64> = p.iter().map(|&v| v as f64).collect();
        for l in &s.layers[..3] {
            x = linear(&x, l).into_iter().map(|v| (SIREN_OMEGA as f64 * v).sin()).collect();
        }
        out.extend(linear(&x, &s.layers[3]));
    }
    out
}

/// Relative L2 error ‖a − b‖ / ‖b‖ (b the reference).
pub fn rel_l2(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "rel_l2 of different lengths");
    let num: f64 = a.iter().zip(b).map(|(&x, &y)| (x as f64 - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den.max(f64::MIN_POSITIVE)).sqrt()
}

// ---- the 4-rotation test-time ensemble (SurfEmb `infer_cnn`) --------------------------------------------------

/// Source pixel (row, col) of rotation k's output pixel (i, j), as SurfEmb's `rotate_batch` builds it:
/// k=1 `flip(x, rows).T`, k=2 `flip(x, both)`, k=3 `flip(x, cols).T`.
pub fn rot_src(i: usize, j: usize, n: usize, k: usize) -> (usize, usize) {
    match k {
        0 => (i, j),
        1 => (n - 1 - j, i),
        2 => (n - 1 - i, n - 1 - j),
        _ => (j, n - 1 - i),
    }
}

/// `rotate_batch_back`'s source pixel: k=1 `flip(o, cols).T`, k=2 `flip(o, both)`, k=3 `flip(o, rows).T`.
pub fn rot_back_src(i: usize, j: usize, n: usize, k: usize) -> (usize, usize) {
    match k {
        0 => (i, j),
        1 => (j, n - 1 - i),
        2 => (n - 1 - i, n - 1 - j),
        _ => (n - 1 - j, i),
    }
}

/// Rotation k of a CHW image of side n.
pub fn rotate_chw(x: &[f32], c: usize, n: usize, k: usize) -> Vec<f32> {
    let mut y = vec![0f32; c * n * n];
    for ch in 0..c {
        for i in 0..n {
            for j in 0..n {
                let (si, sj) = rot_src(i, j, n, k);
                y[(ch * n + i) * n + j] = x[(ch * n + si) * n + sj];
            }
        }
    }
    y
}

/// Inverse rotation k of an HWC map (c values per pixel) of side n.
pub fn rotate_back_hwc(x: &[f32], c: usize, n: usize, k: usize) -> Vec<f32> {
    let mut y = vec![0f32; c * n * n];
    for i in 0..n {
        for j in 0..n {
            let (si, sj) = rot_back_src(i, j, n, k);
            y[(i * n + j) * c..(i * n + j + 1) * c].copy_from_slice(&x[(si * n + sj) * c..(si * n + sj + 1) * c]);
        }
    }
    y
}

/// SurfEmb's `rotate_batch` of B CHW crops (`channels` × n × n each) → 4B crops, crop b's rotation k at 4b + k.
pub fn rotate_inputs(x: &[f32], channels: usize, n: usize) -> Vec<f32> {
    x.chunks_exact(channels * n * n)
        .flat_map(|crop| (0..4).flat_map(move |k| rotate_chw(crop, channels, n, k)))
        .collect()
}

/// `rotate_batch_back` and the mean of each group of four head outputs (13·n² each: the mask plane, then n²×12
/// queries) → B head outputs, in f64: logits and queries averaged alike, as SurfEmb does.
pub fn rotation_average(x: &[f32], n: usize) -> Vec<f64> {
    let p = n * n;
    let mut out = Vec::with_capacity(x.len() / 4);
    for four in x.chunks_exact(4 * HEAD_CHANNELS * p) {
        let mut acc = vec![0f64; HEAD_CHANNELS * p];
        for (k, o) in four.chunks_exact(HEAD_CHANNELS * p).enumerate() {
            let back = [rotate_back_hwc(&o[..p], 1, n, k), rotate_back_hwc(&o[p..], EMB_DIM, n, k)].concat();
            acc.iter_mut().zip(&back).for_each(|(a, &b)| *a += b as f64);
        }
        out.extend(acc.into_iter().map(|a| a / 4.0));
    }
    out
}
