//! The hypothesis grid on the device (pool.wgsl): network outputs (mask plane, then queries, per member and crop,
//! the layout `nets::ForwardOutput` writes) pooled into the cells of a [`GpuBatch`] whose items address a
//! [`SurfaceSet`]. The f64 reference is [`super::downsample`]; f32 sums over 9 pixels differ from it by rounding
//! only (tests/it/correspondence_pool.rs: ≤ 1e-6 relative).

use super::batch::{BatchParams, GpuItem, MAX_HYPOTHESES_PER_ITEM};
use super::grid::downsample_intrinsics;
use super::{CellTerms, GpuBatch, SelectMode, SurfaceSet, EMB_DIM};
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Intrinsics, Result};

/// f32 per pixel of a network output block: 1 mask logit + 12 query components.
pub const OUTPUT_FLOATS_PER_PX: usize = 1 + EMB_DIM;

/// One (member, detection) item whose grid is pooled on the device.
#[derive(Clone, Copy, Debug)]
pub struct PooledItem {
    /// Object index in the [`SurfaceSet`].
    pub object: usize,
    /// Member index in the [`SurfaceSet`].
    pub member: usize,
    /// First f32 of the item's output block (res² mask logits, then res² × 12 queries) in the outputs buffer.
    pub out_off: usize,
    /// Crop side of the output, px.
    pub res_px: usize,
    /// Pooling factor (SurfEmb: 3; 1 gives one cell per pixel).
    pub scale: usize,
    /// Crop intrinsics (the grid's are derived from them).
    pub k_crop: Intrinsics,
    /// Model diameter, mm (depth-range pruning).
    pub diameter_mm: f64,
    /// Hypotheses to sample.
    pub n_hyp: usize,
    /// `CounterRng::key()` of the item's sampling stream.
    pub rng_key: [u32; 4],
    /// 4th-point selection or SurfEmb's random branch.
    pub mode: SelectMode,
    /// Exponent of the sampling weights (SurfEmb: 1.5).
    pub alpha: f64,
    /// Minimum 2D spread of the first three cells, as a fraction of the grid side (SurfEmb: 0.1).
    pub dist_2d_min: f64,
}

impl GpuBatch {
    /// A batch over `surfaces` whose cells the pooling kernel writes from `outputs`, recorded into `encoder`
    /// (cells poisoned with NaN first). Items are checked against the surfaces and the outputs' length.
    pub fn pooled(
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        surfaces: &SurfaceSet,
        outputs: &GpuBuffer<f32>,
        items: &[PooledItem],
    ) -> Result<GpuBatch> {
        if items.is_empty() {
            return Err(Error::invalid("pooled batch", "no items"));
        }
        let (mut recs, mut n_cells, mut n_hyp_total, mut max_hyp, mut max_cells) = (vec![], 0usize, 0usize, 0, 0);
        for (i, it) in items.iter().enumerate() {
            let what = |f: &str| format!("pooled item {i} {f}");
            let (point_off, m, key_off) = surfaces.offsets(it.object, it.member)?;
            if it.scale == 0 || it.scale > it.res_px {
                return Err(Error::invalid(what("scale"), format!("{} for a crop of {} px", it.scale, it.res_px)));
            }
            let block = it.res_px * it.res_px * OUTPUT_FLOATS_PER_PX;
            if it.out_off.checked_add(block).is_none_or(|end| end > outputs.len()) {
                return Err(Error::invalid(
                    what("output block"),
                    format!("{}..+{block} outside the {} f32 of the outputs", it.out_off, outputs.len()),
                ));
            }
            if it.k_crop.skew != 0.0 {
                return Err(Error::invalid(what("K_crop"), "skewed intrinsics are not supported by the kernels"));
            }
            if !(it.diameter_mm.is_finite() && it.diameter_mm > 0.0) {
                return Err(Error::invalid(what("diameter_mm"), format!("{}", it.diameter_mm)));
            }
            if !(it.alpha.is_finite() && it.alpha > 0.0) {
                return Err(Error::invalid(what("alpha"), format!("{}", it.alpha)));
            }
            if it.n_hyp > MAX_HYPOTHESES_PER_ITEM {
                return Err(Error::invalid(what("hypotheses"), format!("{} > {MAX_HYPOTHESES_PER_ITEM}", it.n_hyp)));
            }
            let side = it.res_px / it.scale;
            let k = downsample_intrinsics(&it.k_crop, it.scale)?;
            recs.push(GpuItem {
                key_off: key_off as u32,
                m: m as u32,
                point_off: point_off as u32,
                cell_off: n_cells as u32,
                side: side as u32,
                hyp_off: n_hyp_total as u32,
                n_hyp: it.n_hyp as u32,
                mode: it.mode.code(),
                out_off: it.out_off as u32,
                res: it.res_px as u32,
                scale: it.scale as u32,
                _pad0: 0,
                k: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
                rng_key: it.rng_key,
                diameter_alpha_spread: [it.diameter_mm as f32, it.alpha as f32, it.dist_2d_min as f32, 0.0],
            });
            n_cells += side * side;
            n_hyp_total += it.n_hyp;
            max_hyp = max_hyp.max(it.n_hyp);
            max_cells = max_cells.max(side * side);
        }
        if outputs.len() > u32::MAX as usize || n_cells > u32::MAX as usize {
            return Err(Error::invalid("pooled batch", "more than 2³² output floats or cells"));
        }
        let poison =
            CellTerms { q: [f32::NAN; EMB_DIM], l_plus: f32::NAN, l_minus: f32::NAN, p_mask: f32::NAN, _pad0: 0.0 };
        let cells = GpuBuffer::filled(ctx, "batch cells (pooled)", n_cells, poison)?;
        let surf = (surfaces.keys.buffer.clone(), surfaces.points.buffer.clone(), surfaces.normals.buffer.clone());
        let batch = GpuBatch::with_cells(ctx, recs, cells, surf, max_hyp, max_cells)?;
        record_pool(ctx, encoder, &batch, outputs)?;
        Ok(batch)
    }
}

/// Records the pooling kernel: `batch.cells` from `outputs` for every item.
pub fn record_pool(
    ctx: &GpuContext,
    encoder: &mut wgpu::CommandEncoder,
    batch: &GpuBatch,
    outputs: &GpuBuffer<f32>,
) -> Result<()> {
    use Binding::*;
    let kernel = ctx.pipelines.kernel(
        &ctx.device,
        "correspondence/pool",
        crate::gpu::shaders::CORRESPONDENCE_POOL,
        "main",
        &[StorageRead, StorageRead, StorageReadWrite, Uniform],
    );
    let gx = batch.max_cells.div_ceil(64) as u32;
    launch::record(
        ctx,
        encoder,
        &kernel,
        "correspondence pool",
        &[Bind::whole(&batch.items.buffer), Bind::whole(&outputs.buffer), Bind::whole(&batch.cells.buffer)],
        &BatchParams::new(batch.len(), gx),
        Groups::Xy(gx, batch.len() as u32),
    )
}

/// Checks and packs host outputs (per item: res² mask logits, res² × 12 queries) into one outputs buffer's
/// contents, and returns the offsets of the blocks; an error names block i as `name(i)`.
pub fn pack_outputs(blocks: &[super::NetOutput], name: impl Fn(usize) -> String) -> Result<(Vec<f32>, Vec<usize>)> {
    let mut data = Vec::new();
    let mut offsets = Vec::with_capacity(blocks.len());
    for (i, b) in blocks.iter().enumerate() {
        validate_output(b).map_err(|e| e.context(name(i)))?;
        offsets.push(data.len());
        data.extend_from_slice(b.mask_logits);
        data.extend_from_slice(b.queries);
    }
    Ok((data, offsets))
}

/// Checks one output: res² mask logits and res² × 12 queries, all finite.
pub fn validate_output(b: &super::NetOutput) -> Result<()> {
    let n = b.res_px * b.res_px;
    if b.mask_logits.len() != n {
        return Err(Error::shape("mask logits (res×res)", &[b.res_px, b.res_px], &[b.mask_logits.len()]));
    }
    if b.queries.len() != n * EMB_DIM {
        return Err(Error::shape("queries (res×res×12)", &[b.res_px, b.res_px, EMB_DIM], &[b.queries.len()]));
    }
    if let Some(j) = b.queries.iter().chain(b.mask_logits).position(|v| !v.is_finite()) {
        return Err(Error::invalid("network output", format!("non-finite value at flat index {j}")));
    }
    Ok(())
}
