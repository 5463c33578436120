//! The query net on the device: SurfEmb's ResNet18 U-Net (spec surfemb.md §1) with BatchNorm folded at upload,
//! recorded as one dispatch per layer for a chunk of crops into a caller's command encoder, over a reusable
//! [`Workspace`] of activation buffers sized so that every binding stays within the device's limit. Every channel
//! count comes from the member's weights ([`NetShape`]: width multiplier w, stem 64·w channels); a workspace sized
//! for stem width B serves every member of stem width ≤ B (activations scale linearly with the width).

use super::conv::{record_conv, Activation, ConvCall, ConvKernel, GpuConv, OutLayout};
use super::resample::{record_resample, Resample, ResampleCall};
use super::weights::{MemberWeights, NetShape, HEAD_CHANNELS, SURFEMB_SIREN_HIDDEN};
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
    /// Per object: (decoder index, conv_last 64w→13).
    pub heads: Vec<(usize, GpuConv)>,
    /// The member's widths (checked at upload).
    pub shape: NetShape,
}

/// Activation buffers for `chunk` crops of side `res` and stem width up to `base_ch`, reused across members,
/// chunks and calls.
pub struct Workspace {
    /// Crop side.
    pub res: usize,
    /// Crops per chunk.
    pub chunk: usize,
    /// The widest stem (64·w channels) the buffers hold.
    pub base_ch: usize,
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

/// Elements per crop of each workspace buffer, from the channel counts of stem width `base_ch` ([`NetShape`]).
struct Plan {
    input: usize,
    skips: [usize; 5],
    /// pool, tmp, blk, idn: layer1's map, the largest inside the encoder's stages.
    stage: usize,
    s4: usize,
    cat: [usize; 4],
    ups: [usize; 4],
    full: usize,
    orig: usize,
    out: usize,
}

impl Plan {
    fn new(res: usize, base_ch: usize) -> Self {
        let sh = NetShape { base_ch, siren_hidden: SURFEMB_SIREN_HIDDEN };
        let s = |l: usize| (res >> l) * (res >> l); // pixels at 1/2^l
        let (skip, up) = (sh.skip_ch(), sh.up_ch());
        Plan {
            input: 3 * s(0),
            skips: std::array::from_fn(|l| skip[l] * s(l + 1)),
            stage: sh.layer_ch()[0] * s(2),
            s4: skip[4] * s(5),
            // cat_l at 1/2^(l+1): the upsampled map + skip l = conv_up(3−l)'s input.
            cat: std::array::from_fn(|l| up[3 - l].0 * s(l + 1)),
            // ups[i] = conv_up(3−i)'s output at 1/2^(4−i).
            ups: std::array::from_fn(|i| up[i].1 * s(4 - i)),
            full: up[3].1 * s(0),
            orig: sh.original_size_ch().1 * s(0),
            out: HEAD_CHANNELS * s(0),
        }
    }

    fn total(&self) -> usize {
        let arrays = self.skips.iter().chain(&self.cat).chain(&self.ups).sum::<usize>();
        self.input + arrays + 4 * self.stage + self.s4 + self.full + self.orig + self.out
    }

    fn largest(&self) -> usize {
        let arrays = self.skips.iter().chain(&self.cat).chain(&self.ups).copied();
        arrays.chain([self.input, self.stage, self.s4, self.full, self.orig, self.out]).max().unwrap_or(0)
    }
}

/// Largest activation of one crop in elements at stem width `base_ch` (the ×2-upsampled 128w-channel map at full
/// resolution).
pub fn max_activation_elems(res: usize, base_ch: usize) -> usize {
    Plan::new(res, base_ch).largest()
}

impl Workspace {
    /// Allocates buffers for `chunk` crops of side `res`, for members of stem width ≤ `base_ch`.
    pub fn new(ctx: &GpuContext, res: usize, chunk: usize, base_ch: usize) -> Result<Self> {
        let p = Plan::new(res, base_ch);
        let buf = |label: &str, per: usize| GpuBuffer::<f32>::zeroed(ctx, label, per * chunk);
        let skips = (0..5).map(|l| buf(&format!("ws.layer{l}"), p.skips[l])).collect::<Result<_>>()?;
        let cat = (0..4).map(|l| buf(&format!("ws.cat{l}"), p.cat[l])).collect::<Result<_>>()?;
        let ups = (0..4).map(|i| buf(&format!("ws.up{}", 3 - i), p.ups[i])).collect::<Result<_>>()?;
        Ok(Workspace {
            res,
            chunk,
            base_ch,
            input: buf("ws.input", p.input)?,
            skips,
            pool: buf("ws.pool", p.stage)?,
            tmp: buf("ws.tmp", p.stage)?,
            blk: buf("ws.blk", p.stage)?,
            idn: buf("ws.idn", p.stage)?,
            s4: buf("ws.s4", p.s4)?,
            cat,
            ups,
            full: buf("ws.full", p.full)?,
            orig: buf("ws.orig", p.orig)?,
            out: buf("ws.out", p.out)?,
        })
    }

    /// Device bytes one crop of side `res` needs at stem width `base_ch` (what [`Workspace::new`] allocates per
    /// crop): at 224² and w = 1 (64) about 83 MB, dominated by the full-resolution 128w-channel upsample and the
    /// 64w-channel `conv_original_size`; nearly proportional to w.
    pub fn bytes_per_crop(res: usize, base_ch: usize) -> u64 {
        4 * Plan::new(res, base_ch).total() as u64
    }

    /// Device bytes held.
    pub fn bytes(&self) -> u64 {
        self.buffers().map(|x| x.bytes()).sum()
    }

    /// Every buffer.
    fn buffers(&self) -> impl Iterator<Item = &GpuBuffer<f32>> {
        let single = [&self.input, &self.pool, &self.tmp, &self.blk, &self.idn, &self.s4, &self.full, &self.orig];
        single.into_iter().chain([&self.out]).chain(&self.skips).chain(&self.cat).chain(&self.ups)
    }

    /// Writes `value` into every element of every buffer: tests poison the workspace with NaN, so that a kernel
    /// reading an element that no earlier kernel of the same net wrote shows in the outputs.
    pub fn fill(&self, ctx: &GpuContext, value: f32) -> Result<()> {
        for b in self.buffers() {
            b.write(ctx, 0, &vec![value; b.len()])?;
        }
        Ok(())
    }
}

/// The largest chunk of crops whose biggest activation (at stem width `base_ch`) fits one binding.
pub fn chunk_for(ctx: &GpuContext, res: usize, base_ch: usize) -> Result<usize> {
    let per = (max_activation_elems(res, base_ch) * 4) as u64;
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
    /// Uploads a member's query net, folding BatchNorm (eps 1e-5) into the encoder's convolutions. The member's
    /// tensors are checked against its widths first ([`MemberWeights::check_shape`]).
    pub fn upload(ctx: &GpuContext, m: &MemberWeights, label: &str) -> Result<Self> {
        let shape = m.check_shape().map_err(|e| e.context(label))?;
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
        Ok(QueryNet { conv1, blocks, decoders, heads, shape })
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

    /// The stem's channels, 64·w.
    pub fn base_channels(&self) -> usize {
        self.shape.base_ch
    }

    /// Errors when `ws` is narrower than this net (its buffers would be overrun).
    fn check_workspace(&self, ws: &Workspace) -> Result<()> {
        if ws.base_ch < self.base_channels() {
            return Err(Error::invalid(
                "query-net workspace",
                format!("sized for {} stem channels, the net has {}", ws.base_ch, self.base_channels()),
            ));
        }
        Ok(())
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
        self.check_workspace(ws)?;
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
        let c0 = self.conv1.cout;
        record_resample(
            ctx,
            enc,
            &ResampleCall {
                op: Resample::MaxPool,
                x: &ws.skips[0].buffer,
                y: &ws.pool.buffer,
                c: c0,
                h_in: r / 2,
                w_in: r / 2,
                img_base: 0,
                n_img: n,
                out_c_offset: 0,
                out_img_stride: c0 * (r / 4) * (r / 4),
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
            debug_assert_eq!(b1.conv2.cout, self.shape.layer_ch()[l]);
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
        self.check_workspace(ws)?;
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
            OutLayout::Chw { c_offset: 0, img_stride: (d.skip[4].cout * s4 * s4) as u32 },
            Activation::Relu,
        )?;
        let mut x = &ws.s4;
        let mut xc = d.skip[4].cout;
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            let s_in = r >> (l + 2);
            let s = r >> (l + 1);
            let cat = &ws.cat[l];
            // The concatenation [upsampled x (xc), skip l] is conv_up's input (checked at upload).
            let (ci, co) = (d.up[i].cin, d.up[i].cout);
            debug_assert_eq!(ci, xc + d.skip[l].cout);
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
        up(enc, x, xc, r / 2, &ws.full, xc * r * r)?;
        conv(
            enc,
            &d.original_size,
            &ws.full,
            r,
            &ws.orig,
            OutLayout::Chw { c_offset: 0, img_stride: (d.original_size.cout * r * r) as u32 },
            Activation::Relu,
        )?;
        conv(enc, head, &ws.orig, r, &ws.out, OutLayout::Head, Activation::None)
    }
}
