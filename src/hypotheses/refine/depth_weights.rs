//! Depth refinement's pixel weights w = ‖q‖·σ(mask logit) (§4.11) on the device (depth_weights.wgsl), for every
//! item of an image in one dispatch, read from the estimator's outputs buffer: only the res² weights come back
//! (the median of §4.11 is taken on the host), not the 13·res² outputs. The f64 reference is
//! [`depth_weights_cpu`].

use crate::correspondence::pool::OUTPUT_FLOATS_PER_PX;
use crate::correspondence::{NetOutput, EMB_DIM};
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};

/// One item (`struct DepthItem` in the kernel).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct GpuDepthItem {
    out_off: u32,
    n_px: u32,
    w_off: u32,
    _pad0: u32,
}

/// The uniform block (`struct DepthParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct DepthParams {
    n_items: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

/// The Rust twins of depth_weights.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    use crate::gpu::layout::gpu_twin;
    let f = "hypotheses/refine/depth_weights.wgsl";
    vec![
        gpu_twin!(GpuDepthItem, f, "DepthItem", [out_off, n_px, w_off, _pad0]),
        gpu_twin!(DepthParams, f, "DepthParams", [n_items, _pad0, _pad1, _pad2]),
    ]
}

/// ‖q‖·σ(ℓ) per pixel of one host output, in f64 (the reference of the kernel).
pub fn depth_weights_cpu(net: &NetOutput) -> Result<Vec<f64>> {
    let n = net.res_px * net.res_px;
    if net.queries.len() != n * EMB_DIM || net.mask_logits.len() != n {
        return Err(Error::shape("depth refinement net output", &[net.res_px, net.res_px], &[net.mask_logits.len()]));
    }
    Ok((0..n)
        .map(|p| {
            let q = &net.queries[p * EMB_DIM..(p + 1) * EMB_DIM];
            let norm = q.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
            norm / (1.0 + (-(net.mask_logits[p] as f64)).exp())
        })
        .collect())
}

/// The weights of every `(out_off, res_px)` output block of `outputs`, one res² vector per item: one dispatch,
/// one submission, one readback. The output buffer is poisoned (NaN) first.
pub fn depth_weights(ctx: &GpuContext, outputs: &GpuBuffer<f32>, blocks: &[(usize, usize)]) -> Result<Vec<Vec<f32>>> {
    if blocks.is_empty() {
        return Ok(Vec::new());
    }
    let mut items = Vec::with_capacity(blocks.len());
    let (mut total, mut max_px) = (0usize, 0usize);
    for (i, &(off, res)) in blocks.iter().enumerate() {
        let n = res * res;
        if res == 0 || off + n * OUTPUT_FLOATS_PER_PX > outputs.len() {
            return Err(Error::invalid(
                format!("depth weights item {i}"),
                format!("a {res}-px block at {off} is outside the {}-float outputs", outputs.len()),
            ));
        }
        let u = |v: usize| u32::try_from(v).map_err(|_| Error::invalid(format!("depth weights item {i}"), "> u32"));
        items.push(GpuDepthItem { out_off: u(off)?, n_px: u(n)?, w_off: u(total)?, _pad0: 0 });
        total += n;
        max_px = max_px.max(n);
    }
    let lim = ctx.work_limits.max_workgroups_per_dim as usize;
    if items.len() > lim || max_px.div_ceil(64) > lim {
        return Err(Error::invalid("depth weights", format!("{} items of ≤ {max_px} px exceed the grid", items.len())));
    }
    let items_buf = GpuBuffer::from_slice(ctx, "depth weight items", &items)?;
    let weights = GpuBuffer::filled(ctx, "depth weights", total, f32::NAN)?;
    let src = crate::gpu::shaders::HYPOTHESES_DEPTH_WEIGHTS;
    let layout = [Binding::StorageRead, Binding::StorageRead, Binding::StorageReadWrite, Binding::Uniform];
    let k = ctx.pipelines.kernel(&ctx.device, "hypotheses/refine depth weights", src, "main", &layout);
    let mut enc = launch::encoder(ctx, "depth weights");
    let bufs = [Bind::whole(&items_buf.buffer), Bind::whole(&outputs.buffer), Bind::whole(&weights.buffer)];
    let grid = Groups::Xy(max_px.div_ceil(64) as u32, items.len() as u32);
    let params = DepthParams { n_items: items.len() as u32, _pad0: 0, _pad1: 0, _pad2: 0 };
    launch::record(ctx, &mut enc, &k, "depth weights", &bufs, &params, grid)?;
    let got = crate::gpu::buffer::read_buffers(ctx, enc, &[(&weights.buffer, weights.bytes())], "depth weights")?;
    let all: Vec<f32> = bytemuck::pod_collect_to_vec(&got[0]);
    Ok(items.iter().map(|it| all[it.w_off as usize..(it.w_off + it.n_px) as usize].to_vec()).collect())
}
