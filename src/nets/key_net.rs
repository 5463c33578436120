//! The key net on the device: SurfEmb's SIREN 3→h→h→h→12 (spec surfemb.md §2; SurfEmb's h is 256, a member's is
//! read from its weights), each layer a 1×1
//! "convolution" over a 1×n image of points through the tiled GEMM kernel with the sin(ω·) epilogue; the last
//! layer writes keys pixel-major, i.e. n×12 row-major. Points are split into chunks that fit one binding.

use super::conv::{record_conv, Activation, ConvCall, ConvKernel, GpuConv, OutLayout, TILE_N};
use super::weights::{Conv, SirenWeights, EMB_DIM, SIREN_OMEGA};
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};

/// One object's SIREN on the device.
pub struct KeyNet {
    /// net.0 .. net.3 as 1×1 convolutions.
    pub layers: Vec<GpuConv>,
}

/// Normalises model points (mm) by the object's bounding sphere, as SurfEmb does: (x − centre)/radius.
pub fn normalize_points(points_mm: &[[f64; 3]], center_mm: [f64; 3], radius_mm: f64) -> Vec<f32> {
    points_mm.iter().flat_map(|p| (0..3).map(move |i| ((p[i] - center_mm[i]) / radius_mm) as f32)).collect()
}

impl KeyNet {
    /// Uploads a SIREN of any hidden width (its layers are checked to chain 3→h→h→h→12 first).
    pub fn upload(ctx: &GpuContext, s: &SirenWeights, label: &str) -> Result<Self> {
        s.check(label)?;
        let layers = s
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let c = Conv { cout: l.out_f, cin: l.in_f, k: 1, stride: 1, pad: 0, w: l.w.clone(), b: l.b.clone() };
                GpuConv::upload(ctx, &c, &format!("{label}.net{i}"))
            })
            .collect::<Result<_>>()?;
        Ok(KeyNet { layers })
    }

    /// Device bytes of the weights.
    pub fn bytes(&self) -> u64 {
        self.layers.iter().map(|l| l.bytes()).sum()
    }

    /// The hidden width h (net.0's outputs).
    pub fn hidden(&self) -> usize {
        self.layers.first().map_or(0, |l| l.cout)
    }

    /// Multiply-adds per point.
    pub fn macs_per_point(&self) -> u64 {
        self.layers.iter().map(|l| (l.cin * l.cout) as u64).sum()
    }

    /// Keys (n×12 row-major, on the device) of normalised points (n×3 row-major).
    pub fn keys(&self, ctx: &GpuContext, kernel: ConvKernel, points: &[f32]) -> Result<GpuBuffer<f32>> {
        let out = GpuBuffer::<f32>::zeroed(ctx, "keys", points.len() / 3 * EMB_DIM)?;
        self.keys_into(ctx, kernel, points, &out)?;
        Ok(out)
    }

    /// [`Self::keys`] into a caller's buffer of exactly n×12 floats (tests poison it first).
    pub fn keys_into(&self, ctx: &GpuContext, kernel: ConvKernel, points: &[f32], out: &GpuBuffer<f32>) -> Result<()> {
        let n = check_points(points)?;
        if out.len() != n * EMB_DIM {
            return Err(Error::shape(format!("key-net output {}", out.label()), &[n, EMB_DIM], &[out.len()]));
        }
        if n == 0 {
            return Ok(());
        }
        let scratch = KeyScratch::new(ctx, self.width(), n)?;
        ctx.checked("key net", || -> Result<()> {
            let mut enc = crate::gpu::launch::encoder(ctx, "keys");
            let _inputs = self.record_keys(ctx, &mut enc, kernel, points, out, 0, &scratch)?;
            ctx.submit([enc.finish()]);
            Ok(())
        })?
    }

    /// The widest activation per point (the hidden width; the 12-D output where h < 12).
    pub(crate) fn width(&self) -> usize {
        self.layers.iter().map(|l| l.cout).max().unwrap_or(EMB_DIM)
    }

    /// Records the keys of `points` (checked by [`check_points`]) into `out` from float `out_off` on, chunk by
    /// chunk through `scratch` (any net of width ≤ its width). Returns the staged input buffers, which must live
    /// until the encoder is submitted.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn record_keys(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        kernel: ConvKernel,
        points: &[f32],
        out: &GpuBuffer<f32>,
        out_off: usize,
        scratch: &KeyScratch,
    ) -> Result<Vec<GpuBuffer<f32>>> {
        let n = points.len() / 3;
        if self.width() > scratch.width || out_off + n * EMB_DIM > out.len() {
            return Err(Error::invalid("key-net scratch", "smaller than the net or the output"));
        }
        let (h0, h1, kc) = (&scratch.h0, &scratch.h1, &scratch.kc);
        let mut inputs = Vec::new();
        for start in (0..n).step_by(scratch.chunk) {
            let len = scratch.chunk.min(n - start);
            // Channel-major [3, len] for the 1×1 convolution.
            let mut cm = vec![0f32; 3 * len];
            for (i, p) in points[start * 3..(start + len) * 3].chunks_exact(3).enumerate() {
                for c in 0..3 {
                    cm[c * len + i] = p[c];
                }
            }
            inputs.push(GpuBuffer::from_slice(ctx, "siren input", &cm)?);
            let x = inputs.last().ok_or_else(|| Error::invalid("keys", "no input"))?;
            let bufs = [&x.buffer, &h0.buffer, &h1.buffer, &h0.buffer, &kc.buffer];
            for (i, l) in self.layers.iter().enumerate() {
                let last = i + 1 == self.layers.len();
                record_conv(
                    ctx,
                    enc,
                    kernel,
                    &ConvCall {
                        conv: l,
                        x: bufs[i],
                        h_in: 1,
                        w_in: len,
                        in_img_stride: l.cin * len,
                        img_base: 0,
                        n_img: 1,
                        y: bufs[i + 1],
                        layout: if last {
                            OutLayout::PixelMajor
                        } else {
                            OutLayout::Chw { c_offset: 0, img_stride: (l.cout * len) as u32 }
                        },
                        act: if last { Activation::None } else { Activation::Sine(SIREN_OMEGA) },
                        residual: None,
                    },
                )?;
            }
            enc.copy_buffer_to_buffer(
                &kc.buffer,
                0,
                &out.buffer,
                ((out_off + start * EMB_DIM) * 4) as u64,
                (len * EMB_DIM * 4) as u64,
            );
        }
        Ok(inputs)
    }
}

/// Checks normalised points (n×3 row-major, finite) and gives n.
pub(crate) fn check_points(points: &[f32]) -> Result<usize> {
    if points.len() % 3 != 0 {
        return Err(Error::shape("key-net points", &[points.len() / 3, 3], &[points.len()]));
    }
    if let Some(i) = points.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid("key-net points", format!("non-finite coordinate at flat index {i}")));
    }
    Ok(points.len() / 3)
}

/// The activations one key-net chunk passes through, shared by every pass recorded into one encoder (commands run
/// in order, so a later pass may reuse them).
pub(crate) struct KeyScratch {
    h0: GpuBuffer<f32>,
    h1: GpuBuffer<f32>,
    kc: GpuBuffer<f32>,
    /// Points per chunk.
    chunk: usize,
    /// Floats per point of `h0`/`h1`.
    width: usize,
}

impl KeyScratch {
    /// Scratch for nets up to `width` wide over at most `n_max` points per pass (chunks fit one binding).
    pub(crate) fn new(ctx: &GpuContext, width: usize, n_max: usize) -> Result<Self> {
        let lim = &ctx.work_limits;
        let chunk = ((lim.max_binding_bytes / (width as u64 * 4)) as usize)
            .min(lim.max_workgroups_per_dim as usize * TILE_N)
            .min(n_max)
            .max(1);
        Ok(KeyScratch {
            h0: GpuBuffer::<f32>::zeroed(ctx, "siren h0", width * chunk)?,
            h1: GpuBuffer::<f32>::zeroed(ctx, "siren h1", width * chunk)?,
            kc: GpuBuffer::<f32>::zeroed(ctx, "siren keys chunk", EMB_DIM * chunk)?,
            chunk,
            width,
        })
    }
}
