//! Max-pool 3×3/2 and bilinear ×2 launchers (src/nets/resample.wgsl): one thread per output element over
//! images × channels × pixels, on a grid split by `gpu::split::workgroup_grid`.

use crate::gpu::launch::{self, Groups};
use crate::gpu::layout::{gpu_twin, TwinLayout};
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::Result;

/// resample.wgsl's `Params`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    c: u32,
    h_in: u32,
    w_in: u32,
    h_out: u32,
    w_out: u32,
    n_img: u32,
    in_img_stride: u32,
    out_img_stride: u32,
    out_c_offset: u32,
    img_base: u32,
    _pad0: u32,
    _pad1: u32,
}

/// The Rust twins of resample.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<TwinLayout> {
    vec![gpu_twin!(
        Params,
        "nets/resample.wgsl",
        "Params",
        [c, h_in, w_in, h_out, w_out, n_img, in_img_stride, out_img_stride, out_c_offset, img_base, _pad0, _pad1]
    )]
}

/// Which resampling op.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Resample {
    /// 3×3, stride 2, padding 1 (−∞).
    MaxPool,
    /// Bilinear ×2, align_corners = false.
    Upsample2,
}

/// One resampling of `n_img` CHW images (from `img_base` on) of `c` channels (`h_in`×`w_in`) from `x` into channels
/// `out_c_offset..` of `y`, whose images hold `out_img_stride` elements.
pub struct ResampleCall<'a> {
    /// The op.
    pub op: Resample,
    /// Input.
    pub x: &'a wgpu::Buffer,
    /// Output.
    pub y: &'a wgpu::Buffer,
    /// Channels.
    pub c: usize,
    /// Input height.
    pub h_in: usize,
    /// Input width.
    pub w_in: usize,
    /// First image.
    pub img_base: usize,
    /// Images.
    pub n_img: usize,
    /// First output channel.
    pub out_c_offset: usize,
    /// Elements per output image.
    pub out_img_stride: usize,
}

impl ResampleCall<'_> {
    /// Output side for an input side.
    pub fn out_size(op: Resample, n: usize) -> usize {
        match op {
            Resample::MaxPool => (n + 2 - 3) / 2 + 1,
            Resample::Upsample2 => 2 * n,
        }
    }
}

/// Records `call` into `enc`.
pub fn record_resample(ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, call: &ResampleCall) -> Result<()> {
    let (h_out, w_out) = (ResampleCall::out_size(call.op, call.h_in), ResampleCall::out_size(call.op, call.w_in));
    let p = Params {
        c: call.c as u32,
        h_in: call.h_in as u32,
        w_in: call.w_in as u32,
        h_out: h_out as u32,
        w_out: w_out as u32,
        n_img: call.n_img as u32,
        in_img_stride: (call.c * call.h_in * call.w_in) as u32,
        out_img_stride: call.out_img_stride as u32,
        out_c_offset: call.out_c_offset as u32,
        img_base: call.img_base as u32,
        _pad0: 0,
        _pad1: 0,
    };
    let (name, entry) = match call.op {
        Resample::MaxPool => ("nets/resample.maxpool", "maxpool"),
        Resample::Upsample2 => ("nets/resample.upsample", "upsample"),
    };
    let k = ctx.pipelines.kernel(
        &ctx.device,
        name,
        crate::gpu::shaders::NETS_RESAMPLE,
        entry,
        &[Binding::StorageRead, Binding::StorageReadWrite, Binding::Uniform],
    );
    let total = (call.n_img * call.c * h_out * w_out) as u32;
    let bufs = [call.x.into(), call.y.into()];
    launch::record(ctx, enc, &k, name, &bufs, &p, Groups::Linear(total.div_ceil(64)))
}
