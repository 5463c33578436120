//! Scoring of every kept hypothesis on the GPU (src/hypotheses/score.wgsl): one workgroup per hypothesis
//! splats all m surface samples into a per-cell z-buffer in workgroup memory and sums SurfEmb's mask and
//! correspondence terms (§4.9).

use crate::correspondence::batch::BatchParams;
use crate::correspondence::GpuBatch;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::GpuContext;
use crate::{Error, Result};

/// Largest grid (cells) the score kernel's workgroup z-buffer holds (74², a 224 crop down-sampled by 3).
pub const MAX_CELLS: usize = 5476;

/// Writes `batch.scores` (needs `batch.hyps`, `batch.logz`; one submission).
pub fn score_gpu(ctx: &GpuContext, batch: &GpuBatch) -> Result<()> {
    launch::submit_recorded(ctx, "hypotheses score", |enc| record_score(ctx, enc, batch))
}

/// Records the kernel that writes `batch.scores` (after `batch.hyps` and `batch.logz`) into `encoder`.
pub fn record_score(ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, batch: &GpuBatch) -> Result<()> {
    if batch.max_hyp == 0 {
        return Ok(());
    }
    if batch.max_cells > MAX_CELLS {
        return Err(Error::invalid("score grid", format!("{} cells > {MAX_CELLS}", batch.max_cells)));
    }
    let need = (MAX_CELLS * 4 + 256 * 12 + 16) as u32;
    let have = ctx.device.limits().max_compute_workgroup_storage_size;
    if need > have {
        return Err(Error::gpu("hypotheses score", format!("needs {need} B of workgroup memory, device has {have}")));
    }
    let lim = ctx.work_limits.max_workgroups_per_dim as usize;
    if batch.max_hyp > lim || batch.len() > lim {
        return Err(Error::invalid("score batch", format!("{}×{} workgroups > {lim}", batch.max_hyp, batch.len())));
    }
    use Binding::*;
    let k = ctx.pipelines.kernel(
        &ctx.device,
        "hypotheses/score",
        crate::gpu::shaders::HYPOTHESES_SCORE,
        "main",
        &[StorageRead, StorageRead, StorageRead, StorageRead, StorageRead, StorageRead, StorageReadWrite, Uniform],
    );
    launch::record(
        ctx,
        encoder,
        &k,
        "hypotheses score",
        &[
            Bind::whole(&batch.items.buffer),
            Bind::whole(&batch.cells.buffer),
            Bind::whole(&batch.keys),
            Bind::whole(&batch.logz.buffer),
            Bind::whole(&batch.points),
            Bind::whole(&batch.hyps.buffer),
            Bind::whole(&batch.scores.buffer),
        ],
        &BatchParams::new(batch.len(), 0),
        Groups::Xy(batch.max_hyp as u32, batch.len() as u32),
    )
}
