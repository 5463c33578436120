//! Convolution launcher (src/nets/conv.wgsl): records one implicit-GEMM convolution of `n_img` images into a
//! command encoder, with the fused epilogue (bias, residual, ReLU or sin(ω·)) and the output layouts the nets need.
//! Weights live on the device as [`GpuConv`] (BatchNorm already folded).

use super::weights::Conv;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::layout::{gpu_twin, TwinLayout};
use crate::gpu::pipeline::Binding;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};

/// Which convolution kernel runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ConvKernel {
    /// 64×64 register-tiled implicit GEMM (the default).
    #[default]
    Tiled,
    /// One output per thread (comparison baseline).
    Naive,
}

/// The fused activation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// Identity.
    None,
    /// max(x, 0).
    Relu,
    /// sin(ω·x) (SIREN).
    Sine(f32),
}

/// Where outputs go within each image's slice of the output buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutLayout {
    /// CHW, channels written at `c_offset..c_offset + cout` of an image of `img_stride` elements.
    Chw {
        /// First channel written.
        c_offset: u32,
        /// Elements per image in the output buffer.
        img_stride: u32,
    },
    /// Pixel-major (`p·cout + m`), images of `cout·P` elements (SIREN keys: m×12).
    PixelMajor,
    /// Channel 0 as a P-plane, then channels 1.. pixel-major: mask logits (H×W) then queries (H×W×12).
    Head,
}

/// A convolution's weights on the device: `w` is `[cout, cin·k·k]`, `b` is `[cout]`.
pub struct GpuConv {
    /// Output channels.
    pub cout: usize,
    /// Input channels.
    pub cin: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub pad: usize,
    /// Weights.
    pub w: GpuBuffer<f32>,
    /// Bias.
    pub b: GpuBuffer<f32>,
}

impl GpuConv {
    /// Uploads a (folded) convolution of any channel counts; the buffers must match them.
    pub fn upload(ctx: &GpuContext, c: &Conv, label: &str) -> Result<Self> {
        if c.w.len() != c.cout * c.cin * c.k * c.k || c.b.len() != c.cout {
            return Err(Error::shape(
                format!("{label} weights [cout·cin·k·k, cout]"),
                &[c.cout * c.cin * c.k * c.k, c.cout],
                &[c.w.len(), c.b.len()],
            ));
        }
        Ok(GpuConv {
            cout: c.cout,
            cin: c.cin,
            k: c.k,
            stride: c.stride,
            pad: c.pad,
            w: GpuBuffer::from_slice(ctx, &format!("{label}.w"), &c.w)?,
            b: GpuBuffer::from_slice(ctx, &format!("{label}.b"), &c.b)?,
        })
    }

    /// Output side for an input side.
    pub fn out_size(&self, n: usize) -> usize {
        (n + 2 * self.pad - self.k) / self.stride + 1
    }

    /// Device bytes of the weights.
    pub fn bytes(&self) -> u64 {
        self.w.bytes() + self.b.bytes()
    }

    /// Multiply-adds for one image of `h_in`×`w_in`.
    pub fn macs(&self, h_in: usize, w_in: usize) -> u64 {
        (self.out_size(h_in) * self.out_size(w_in) * self.cout * self.cin * self.k * self.k) as u64
    }
}

/// Output rows (channels) per workgroup of the tiled kernel: conv.wgsl's `TM` (a tile size, not a channel count).
pub const TILE_M: usize = 64;
/// Output columns (images × pixels) per workgroup of the tiled kernel, conv.wgsl's `TN`; also the naive kernel's
/// pixels per workgroup (its `@workgroup_size`).
pub const TILE_N: usize = 64;

/// conv.wgsl's `Params`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    cin: u32,
    h_in: u32,
    w_in: u32,
    cout: u32,
    h_out: u32,
    w_out: u32,
    ksize: u32,
    stride: u32,
    pad: u32,
    act: u32,
    omega: f32,
    out_layout: u32,
    in_img_stride: u32,
    out_img_stride: u32,
    out_c_offset: u32,
    has_res: u32,
    res_img_stride: u32,
    img_base: u32,
    n_img: u32,
    grid_x: u32,
}

/// The Rust twins of conv.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<TwinLayout> {
    vec![gpu_twin!(
        Params,
        "nets/conv.wgsl",
        "Params",
        [
            cin,
            h_in,
            w_in,
            cout,
            h_out,
            w_out,
            ksize,
            stride,
            pad,
            act,
            omega,
            out_layout,
            in_img_stride,
            out_img_stride,
            out_c_offset,
            has_res,
            res_img_stride,
            img_base,
            n_img,
            grid_x
        ]
    )]
}

/// One convolution over images `img_base..img_base + n_img` of the bound buffers.
pub struct ConvCall<'a> {
    /// Weights.
    pub conv: &'a GpuConv,
    /// Input, CHW images of `in_img_stride` elements.
    pub x: &'a wgpu::Buffer,
    /// Input height.
    pub h_in: usize,
    /// Input width.
    pub w_in: usize,
    /// Elements per input image.
    pub in_img_stride: usize,
    /// First image.
    pub img_base: usize,
    /// Number of images.
    pub n_img: usize,
    /// Output buffer.
    pub y: &'a wgpu::Buffer,
    /// Output layout.
    pub layout: OutLayout,
    /// Activation after bias (and residual).
    pub act: Activation,
    /// Residual added before the activation: CHW images of the output's shape (cout·P elements each).
    pub residual: Option<&'a wgpu::Buffer>,
}

/// Records `call` into `enc` with `kernel`. Errors (naming the kernel) when the grid exceeds the device's
/// workgroup counts.
pub fn record_conv(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    kernel: ConvKernel,
    call: &ConvCall,
) -> Result<()> {
    let c = call.conv;
    let (h_out, w_out) = (c.out_size(call.h_in), c.out_size(call.w_in));
    let np = h_out * w_out;
    let (out_layout, out_img_stride, out_c_offset) = match call.layout {
        OutLayout::Chw { c_offset, img_stride } => (0, img_stride, c_offset),
        OutLayout::PixelMajor => (1, (c.cout * np) as u32, 0),
        OutLayout::Head => (2, (c.cout * np) as u32, 0),
    };
    let (act, omega) = match call.act {
        Activation::None => (0, 0.0),
        Activation::Relu => (1, 0.0),
        Activation::Sine(w) => (2, w),
    };
    let p = Params {
        cin: c.cin as u32,
        h_in: call.h_in as u32,
        w_in: call.w_in as u32,
        cout: c.cout as u32,
        h_out: h_out as u32,
        w_out: w_out as u32,
        ksize: c.k as u32,
        stride: c.stride as u32,
        pad: c.pad as u32,
        act,
        omega,
        out_layout,
        in_img_stride: call.in_img_stride as u32,
        out_img_stride,
        out_c_offset,
        has_res: call.residual.is_some() as u32,
        res_img_stride: (c.cout * np) as u32,
        img_base: call.img_base as u32,
        n_img: call.n_img as u32,
        grid_x: 0,
    };
    let max = ctx.work_limits.max_workgroups_per_dim as usize;
    // Tiled: column tiles over images × pixels on an (x, z) grid; naive: pixels × channels × images.
    let (entry, name, gx, gy, gz) = match kernel {
        ConvKernel::Tiled => {
            let tiles = (np * call.n_img).div_ceil(TILE_N);
            let gz = tiles.div_ceil(max).max(1);
            ("tiled", "nets/conv.tiled", tiles.div_ceil(gz), c.cout.div_ceil(TILE_M), gz)
        }
        ConvKernel::Naive => ("naive", "nets/conv.naive", np.div_ceil(TILE_N), c.cout, call.n_img),
    };
    let p = Params { grid_x: gx as u32, ..p };
    let k = ctx.pipelines.kernel(
        &ctx.device,
        name,
        crate::gpu::shaders::NETS_CONV,
        entry,
        &[
            Binding::StorageRead,
            Binding::StorageRead,
            Binding::StorageRead,
            Binding::StorageRead,
            Binding::StorageReadWrite,
            Binding::Uniform,
        ],
    );
    // Without a residual the kernel never reads binding 3; the bias stands in for it.
    let res = call.residual.unwrap_or(&c.b.buffer);
    let bufs = [Bind::whole(call.x), (&c.w.buffer).into(), (&c.b.buffer).into(), res.into(), call.y.into()];
    let grid = Groups::Xyz(gx as u32, gy as u32, gz as u32);
    launch::record(ctx, enc, &k, name, &bufs, &p, grid)
}
