//! The query net on the device: SurfEmb's ResNet18 U-Net (spec surfemb.md §1) with BatchNorm folded at upload,
//! recorded as one dispatch per layer for a chunk of crops into a caller's command encoder, over a reusable
//! [`Workspace`] of activation buffers sized so that every binding stays within the device's limit.

use super::conv::{record_conv, Activation, ConvCall, ConvKernel, GpuConv, OutLayout};
use super::resample::{record_resample, Resample, ResampleCall};
use super::weights::{MemberWeights, HEAD_CHANNELS, LAYER_CH, UP_CH};
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};

/// One BasicBlock on the device (folded convs).
pub struct GpuBlock {
    /// conv1 + bn1 (carries the stride).
    pub conv1: GpuConv,
    /// conv2 + bn2.
    pub conv2: GpuConv,
    /// downsample conv + BN.
    pub downsample: Option<GpuConv>,
}

/// One decoder body on the device.
pub struct GpuDecoder {
    /// layer0_1x1 .. layer4_1x1.
    pub skip: Vec<GpuConv>,
    /// conv_up3, conv_up2, conv_up1, conv_up0.
    pub up: Vec<GpuConv>,
    /// conv_original_size.
    pub original_size: GpuConv,
}

/// A member's query net, resident on the device.
pub struct QueryNet {
    /// conv1 + bn1.
    pub conv1: GpuConv,
    /// layer1..layer4 blocks (2 each).
    pub blocks: Vec<[GpuBlock; 2]>,
    /// Decoder bodies.
    pub decoders: Vec<GpuDecoder>,
    /// Per object: (decoder index, conv_last 64→13).
    pub heads: Vec<(usize, GpuConv)>,
}

/// Activation buffers for `chunk` crops of side `res`, reused across members, chunks and calls.
pub struct Workspace {
    /// Crop side.
    pub res: usize,
    /// Crops per chunk.
    pub chunk: usize,
    /// Input crops, CHW.
    pub input: GpuBuffer<f32>,
    /// layer0 .. layer4 outputs (the skips).
    pub skips: Vec<GpuBuffer<f32>>,
    pool: GpuBuffer<f32>,
    tmp: GpuBuffer<f32>,
    blk: GpuBuffer<f32>,
    idn: GpuBuffer<f32>,
    s4: GpuBuffer<f32>,
    cat: Vec<GpuBuffer<f32>>,
    ups: Vec<GpuBuffer<f32>>,
    full: GpuBuffer<f32>,
    orig: GpuBuffer<f32>,
    /// Head outputs: per crop 13·res² elements (mask plane, then res²×12 queries).
    pub out: GpuBuffer<f32>,
}

/// Largest activation of one crop in elements (the ×2-upsampled 128-channel map at full resolution).
pub fn max_activation_elems(res: usize) -> usize {
    128 * res * res
}

impl Workspace {
    /// Allocates buffers for `chunk` crops of side `res`.
    pub fn new(ctx: &GpuContext, res: usize, chunk: usize) -> Result<Self> {
        let s = |div: usize| (res / div) * (res / div);
        let buf = |label: &str, per: usize| GpuBuffer::<f32>::zeroed(ctx, label, per * chunk);
        let skips = vec![
            buf("ws.layer0", 64 * s(2))?,
            buf("ws.layer1", 64 * s(4))?,
            buf("ws.layer2", 128 * s(8))?,
            buf("ws.layer3", 256 * s(16))?,
            buf("ws.layer4", 512 * s(32))?,
        ];
        // cat_l at /2^(l+1): up channels + skip channels; ups[i] = conv_up outputs.
        let cat = vec![
            buf("ws.cat0", 320 * s(2))?,
            buf("ws.cat1", 320 * s(4))?,
            buf("ws.cat2", 640 * s(8))?,
            buf("ws.cat3", 768 * s(16))?,
        ];
        let ups = vec![
            buf("ws.up3", 512 * s(16))?,
            buf("ws.up2", 256 * s(8))?,
            buf("ws.up1", 256 * s(4))?,
            buf("ws.up0", 128 * s(2))?,
        ];
        Ok(Workspace {
            res,
            chunk,
            input: buf("ws.input", 3 * s(1))?,
            skips,
            pool: buf("ws.pool", 64 * s(4))?,
            tmp: buf("ws.tmp", 64 * s(4))?,
            blk: buf("ws.blk", 64 * s(4))?,
            idn: buf("ws.idn", 64 * s(4))?,
            s4: buf("ws.s4", 512 * s(32))?,
            cat,
            ups,
            full: buf("ws.full", max_activation_elems(res))?,
            orig: buf("ws.orig", 64 * s(1))?,
            out: buf("ws.out", HEAD_CHANNELS * s(1))?,
        })
    }

    /// Device bytes one crop of side `res` needs (what [`Workspace::new`] allocates per crop): at 224² about
    /// 83 MB, dominated by the full-resolution 128-channel upsample and the 64-channel `conv_original_size`.
    pub fn bytes_per_crop(res: usize) -> u64 {
        let s = |div: usize| (res / div) * (res / div);
        let elems = 3 * s(1) // input
            + 64 * s(2) + 64 * s(4) + 128 * s(8) + 256 * s(16) + 512 * s(32) // skips
            + 4 * 64 * s(4) // pool, tmp, blk, idn
            + 512 * s(32) // s4
            + 320 * s(2) + 320 * s(4) + 640 * s(8) + 768 * s(16) // cat
            + 512 * s(16) + 256 * s(8) + 256 * s(4) + 128 * s(2) // ups
            + max_activation_elems(res) + 64 * s(1) + HEAD_CHANNELS * s(1); // full, orig, out
        4 * elems as u64
    }

    /// Device bytes held.
    pub fn bytes(&self) -> u64 {
        let mut b = self.input.bytes() + self.pool.bytes() + self.tmp.bytes() + self.blk.bytes() + self.idn.bytes();
        b += self.s4.bytes() + self.full.bytes() + self.orig.bytes() + self.out.bytes();
        b += self.skips.iter().chain(&self.cat).chain(&self.ups).map(|x| x.bytes()).sum::<u64>();
        b
    }
}

/// The largest chunk of crops whose biggest activation fits one binding.
pub fn chunk_for(ctx: &GpuContext, res: usize) -> Result<usize> {
    let per = (max_activation_elems(res) * 4) as u64;
    let n = ctx.work_limits.max_binding_bytes / per;
    if n == 0 {
        return Err(Error::gpu(
            "query net",
            format!(
                "one {res}² crop needs a {per}-byte activation, above the {}-byte binding limit",
                ctx.work_limits.max_binding_bytes
            ),
        ));
    }
    Ok(n.min(ctx.work_limits.max_workgroups_per_dim as u64) as usize)
}

/// Checks a crop side: positive and divisible by 32.
pub fn check_res(res: usize) -> Result<()> {
    if res == 0 || res % 32 != 0 {
        return Err(Error::invalid("crop size", format!("{res} px: the U-Net needs a positive multiple of 32")));
    }
    Ok(())
}

impl QueryNet {
    /// Uploads a member's query net, folding BatchNorm (eps 1e-5) into the encoder's convolutions.
    pub fn upload(ctx: &GpuContext, m: &MemberWeights, label: &str) -> Result<Self> {
        let e = &m.encoder;
        let conv1 = GpuConv::upload(ctx, &e.conv1.folded(), &format!("{label}.conv1"))?;
        let mut blocks = Vec::new();
        for (l, stage) in e.layers.iter().enumerate() {
            let mut bs = Vec::new();
            for (b, blk) in stage.iter().enumerate() {
                let p = format!("{label}.layer{}.{b}", l + 1);
                bs.push(GpuBlock {
                    conv1: GpuConv::upload(ctx, &blk.conv1.folded(), &format!("{p}.conv1"))?,
                    conv2: GpuConv::upload(ctx, &blk.conv2.folded(), &format!("{p}.conv2"))?,
                    downsample: match &blk.downsample {
                        Some(d) => Some(GpuConv::upload(ctx, &d.folded(), &format!("{p}.downsample"))?),
                        None => None,
                    },
                });
            }
            let [a, b]: [GpuBlock; 2] = bs.try_into().map_err(|_| Error::invalid("encoder", "block count"))?;
            blocks.push([a, b]);
        }
        let mut decoders = Vec::new();
        for (i, d) in m.decoders.iter().enumerate() {
            let p = format!("{label}.decoder{i}");
            decoders.push(GpuDecoder {
                skip: d
                    .skip
                    .iter()
                    .enumerate()
                    .map(|(l, c)| GpuConv::upload(ctx, c, &format!("{p}.layer{l}_1x1")))
                    .collect::<Result<_>>()?,
                up: d
                    .up
                    .iter()
                    .enumerate()
                    .map(|(l, c)| GpuConv::upload(ctx, c, &format!("{p}.up{l}")))
                    .collect::<Result<_>>()?,
                original_size: GpuConv::upload(ctx, &d.original_size, &format!("{p}.conv_original_size"))?,
            });
        }
        let heads = m
            .heads
            .iter()
            .enumerate()
            .map(|(i, h)| Ok((h.decoder, GpuConv::upload(ctx, &h.conv_last, &format!("{label}.head{i}"))?)))
            .collect::<Result<_>>()?;
        Ok(QueryNet { conv1, blocks, decoders, heads })
    }

    /// Device bytes of the weights.
    pub fn bytes(&self) -> u64 {
        let mut b = self.conv1.bytes();
        for s in &self.blocks {
            for blk in s {
                b += blk.conv1.bytes() + blk.conv2.bytes() + blk.downsample.as_ref().map_or(0, |d| d.bytes());
            }
        }
        for d in &self.decoders {
            b += d.skip.iter().chain(&d.up).map(|c| c.bytes()).sum::<u64>() + d.original_size.bytes();
        }
        b + self.heads.iter().map(|h| h.1.bytes()).sum::<u64>()
    }

    /// Multiply-adds of the encoder on one `res`² crop.
    pub fn encoder_macs(&self, res: usize) -> u64 {
        let mut m = self.conv1.macs(res, res);
        let mut s = res / 4;
        for stage in &self.blocks {
            for blk in stage {
                m += blk.conv1.macs(s, s);
                let so = blk.conv1.out_size(s);
                m += blk.conv2.macs(so, so) + blk.downsample.as_ref().map_or(0, |d| d.macs(s, s));
                s = so;
            }
        }
        m
    }

    /// Multiply-adds of one decoder + head on one `res`² crop.
    pub fn decoder_macs(&self, res: usize) -> u64 {
        let d = &self.decoders[0];
        let mut m = d.skip[4].macs(res / 32, res / 32);
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            let s = res >> (l + 1);
            m += d.skip[l].macs(s, s) + d.up[i].macs(s, s);
        }
        m + d.original_size.macs(res, res) + self.heads[0].1.macs(res, res)
    }

    /// Records the encoder on images `0..n` of `ws.input`.
    pub fn record_encoder(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        k: ConvKernel,
        ws: &Workspace,
        n: usize,
    ) -> Result<()> {
        let r = ws.res;
        let chw = |c: usize, s: usize| OutLayout::Chw { c_offset: 0, img_stride: (c * s * s) as u32 };
        let conv = |enc: &mut wgpu::CommandEncoder,
                    c: &GpuConv,
                    x: &GpuBuffer<f32>,
                    s_in: usize,
                    y: &GpuBuffer<f32>,
                    res: Option<&GpuBuffer<f32>>,
                    act: Activation| {
            let so = c.out_size(s_in);
            record_conv(
                ctx,
                enc,
                k,
                &ConvCall {
                    conv: c,
                    x: &x.buffer,
                    h_in: s_in,
                    w_in: s_in,
                    in_img_stride: c.cin * s_in * s_in,
                    img_base: 0,
                    n_img: n,
                    y: &y.buffer,
                    layout: chw(c.cout, so),
                    act,
                    residual: res.map(|b| &b.buffer),
                },
            )
        };
        conv(enc, &self.conv1, &ws.input, r, &ws.skips[0], None, Activation::Relu)?;
        record_resample(
            ctx,
            enc,
            &ResampleCall {
                op: Resample::MaxPool,
                x: &ws.skips[0].buffer,
                y: &ws.pool.buffer,
                c: 64,
                h_in: r / 2,
                w_in: r / 2,
                img_base: 0,
                n_img: n,
                out_c_offset: 0,
                out_img_stride: 64 * (r / 4) * (r / 4),
            },
        )?;
        let mut s = r / 4;
        for (l, stage) in self.blocks.iter().enumerate() {
            let input = if l == 0 { &ws.pool } else { &ws.skips[l] };
            let b0 = &stage[0];
            conv(enc, &b0.conv1, input, s, &ws.tmp, None, Activation::Relu)?;
            let so = b0.conv1.out_size(s);
            let idn = match &b0.downsample {
                Some(d) => {
                    conv(enc, d, input, s, &ws.idn, None, Activation::None)?;
                    &ws.idn
                }
                None => input,
            };
            conv(enc, &b0.conv2, &ws.tmp, so, &ws.blk, Some(idn), Activation::Relu)?;
            let b1 = &stage[1];
            conv(enc, &b1.conv1, &ws.blk, so, &ws.tmp, None, Activation::Relu)?;
            conv(enc, &b1.conv2, &ws.tmp, so, &ws.skips[l + 1], Some(&ws.blk), Activation::Relu)?;
            debug_assert_eq!(b1.conv2.cout, LAYER_CH[l]);
            s = so;
        }
        Ok(())
    }

    /// Records object `obj`'s decoder and head on images `base..base + n` of the workspace (after the encoder),
    /// writing `ws.out`.
    #[allow(clippy::too_many_arguments)]
    pub fn record_decoder(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        k: ConvKernel,
        ws: &Workspace,
        obj: usize,
        base: usize,
        n: usize,
    ) -> Result<()> {
        let (di, head) = self.heads.get(obj).ok_or_else(|| {
            Error::invalid("object index", format!("{obj}: the net has {} objects", self.heads.len()))
        })?;
        let d = &self.decoders[*di];
        let r = ws.res;
        let conv = |enc: &mut wgpu::CommandEncoder,
                    c: &GpuConv,
                    x: &GpuBuffer<f32>,
                    s: usize,
                    y: &GpuBuffer<f32>,
                    layout: OutLayout,
                    act: Activation| {
            record_conv(
                ctx,
                enc,
                k,
                &ConvCall {
                    conv: c,
                    x: &x.buffer,
                    h_in: s,
                    w_in: s,
                    in_img_stride: c.cin * s * s,
                    img_base: base,
                    n_img: n,
                    y: &y.buffer,
                    layout,
                    act,
                    residual: None,
                },
            )
        };
        let up = |enc: &mut wgpu::CommandEncoder,
                  x: &GpuBuffer<f32>,
                  c: usize,
                  s: usize,
                  y: &GpuBuffer<f32>,
                  stride: usize| {
            let call = ResampleCall {
                op: Resample::Upsample2,
                x: &x.buffer,
                y: &y.buffer,
                c,
                h_in: s,
                w_in: s,
                img_base: base,
                n_img: n,
                out_c_offset: 0,
                out_img_stride: stride,
            };
            record_resample(ctx, enc, &call)
        };
        let s4 = r / 32;
        conv(
            enc,
            &d.skip[4],
            &ws.skips[4],
            s4,
            &ws.s4,
            OutLayout::Chw { c_offset: 0, img_stride: (512 * s4 * s4) as u32 },
            Activation::Relu,
        )?;
        let mut x = &ws.s4;
        let mut xc = 512;
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            let s_in = r >> (l + 2);
            let s = r >> (l + 1);
            let cat = &ws.cat[l];
            let (ci, co) = UP_CH[i];
            up(enc, x, xc, s_in, cat, ci * s * s)?;
            conv(
                enc,
                &d.skip[l],
                &ws.skips[l],
                s,
                cat,
                OutLayout::Chw { c_offset: xc as u32, img_stride: (ci * s * s) as u32 },
                Activation::Relu,
            )?;
            conv(
                enc,
                &d.up[i],
                cat,
                s,
                &ws.ups[i],
                OutLayout::Chw { c_offset: 0, img_stride: (co * s * s) as u32 },
                Activation::Relu,
            )?;
            x = &ws.ups[i];
            xc = co;
        }
        up(enc, x, xc, r / 2, &ws.full, 128 * r * r)?;
        conv(
            enc,
            &d.original_size,
            &ws.full,
            r,
            &ws.orig,
            OutLayout::Chw { c_offset: 0, img_stride: (64 * r * r) as u32 },
            Activation::Relu,
        )?;
        conv(enc, head, &ws.orig, r, &ws.out, OutLayout::Head, Activation::None)
    }
}
