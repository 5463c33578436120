//! Everything the correspondence and hypothesis kernels read for a batch of (member, detection) items, uploaded
//! once: an item table, the cells of every grid, keys, surface points and normals; plus the buffers the stages
//! write (log Z, cell CDF, draws, hypotheses, scores), poisoned at creation so an unwritten element is visible.

use super::{Grid, EMB_DIM};
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};

/// Most hypotheses of one (member, detection) item the kernels take (65 535, WebGPU's guaranteed workgroups per
/// dispatch dimension).
pub const MAX_HYPOTHESES_PER_ITEM: usize = 65_535;

/// How the 4th correspondence is used when P3P gives several poses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SelectMode {
    /// The pose with the smallest reprojection error of the 4th correspondence (posemble's default).
    #[default]
    FourthPoint,
    /// A uniformly random pose, as SurfEmb's `np.random.randint(len(rvecs))` does (for comparison).
    RandomBranch,
}

impl SelectMode {
    /// The kernels' code (`Item.mode`).
    pub(crate) fn code(self) -> u32 {
        match self {
            SelectMode::FourthPoint => 0,
            SelectMode::RandomBranch => 1,
        }
    }
}

/// One (member, detection) item: its grid, its object's keys and surface samples, and sampling settings.
#[derive(Clone, Copy, Debug)]
pub struct BatchItem<'a> {
    /// The member's down-sampled grid for this crop.
    pub grid: &'a Grid,
    /// m × 12 keys of the object's surface samples.
    pub keys: &'a [f32],
    /// The m surface samples, model frame, mm.
    pub points_mm: &'a [[f32; 3]],
    /// Their unit normals.
    pub normals: &'a [[f32; 3]],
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

impl BatchItem<'_> {
    /// Number of surface samples.
    pub fn m(&self) -> usize {
        self.points_mm.len()
    }

    /// Checks shapes and values; `i` names the item in errors.
    pub fn validate(&self, i: usize) -> Result<()> {
        let m = self.points_mm.len();
        let what = |f: &str| format!("batch item {i} {f}");
        if m == 0 {
            return Err(Error::invalid(what("surface samples"), "no samples (m = 0)"));
        }
        if self.keys.len() != m * EMB_DIM {
            return Err(Error::shape(what("keys"), &[m, EMB_DIM], &[self.keys.len()]));
        }
        if self.normals.len() != m {
            return Err(Error::shape(what("normals"), &[m, 3], &[self.normals.len()]));
        }
        if self.grid.cells.len() != self.grid.side * self.grid.side || self.grid.side == 0 {
            return Err(Error::shape(what("grid cells"), &[self.grid.side, self.grid.side], &[self.grid.cells.len()]));
        }
        if self.grid.k_s.skew != 0.0 {
            return Err(Error::invalid(what("K_s"), "skewed intrinsics are not supported by the hypothesis kernels"));
        }
        if !(self.diameter_mm.is_finite() && self.diameter_mm > 0.0) {
            return Err(Error::invalid(what("diameter_mm"), format!("{}", self.diameter_mm)));
        }
        if !(self.alpha.is_finite() && self.alpha > 0.0) {
            return Err(Error::invalid(what("alpha"), format!("{}", self.alpha)));
        }
        if self.n_hyp > MAX_HYPOTHESES_PER_ITEM {
            return Err(Error::invalid(
                what("hypotheses"),
                format!("{} > {MAX_HYPOTHESES_PER_ITEM} per item", self.n_hyp),
            ));
        }
        if let Some(j) = self.keys.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(what("keys"), format!("non-finite value at flat index {j}")));
        }
        if let Some(j) = self.points_mm.iter().chain(self.normals).position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(Error::invalid(what("points/normals"), format!("non-finite value at sample {}", j % m)));
        }
        Ok(())
    }
}

/// The GPU item record (`struct Item` in src/correspondence/batch.wgsl; same names, same offsets).
/// Internal: public for the kernel tests and benches only.
#[doc(hidden)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuItem {
    /// First key (in keys of 12 f32) of the item's object and member.
    pub key_off: u32,
    /// Surface samples m.
    pub m: u32,
    /// First surface point / normal of the item's object.
    pub point_off: u32,
    /// First cell of the item's grid.
    pub cell_off: u32,
    /// Cells per side.
    pub side: u32,
    /// First hypothesis.
    pub hyp_off: u32,
    /// Hypotheses.
    pub n_hyp: u32,
    /// 0 fourth point, 1 random branch.
    pub mode: u32,
    /// First f32 of the item's network output (mask plane, then res²×12 queries) in the outputs buffer.
    pub out_off: u32,
    /// Crop side of that output, px.
    pub res: u32,
    /// Pooling factor from the output to the grid (SurfEmb: 3; 1 for per-pixel cells).
    pub scale: u32,
    /// Padding.
    pub _pad0: u32,
    /// fx_s, fy_s, cx_s, cy_s.
    pub k: [f32; 4],
    /// RNG key.
    pub rng_key: [u32; 4],
    /// diameter_mm, alpha, dist_2d_min, pad.
    pub diameter_alpha_spread: [f32; 4],
}

/// The uniform block of every batch kernel (`struct BatchParams` in src/correspondence/batch.wgsl).
/// Internal: public for the kernel tests and benches only.
#[doc(hidden)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BatchParams {
    /// Items in the batch.
    pub n_items: u32,
    /// Workgroups along x of a linearised grid.
    pub groups_x: u32,
    /// Must be 0: P3P's compensated arithmetic reads it so the compiler cannot fold it.
    pub opaque_zero: u32,
    /// Padding.
    pub _pad0: u32,
}

impl BatchParams {
    /// Params for `n_items` items and `groups_x` workgroups along x.
    pub fn new(n_items: usize, groups_x: u32) -> Self {
        BatchParams { n_items: n_items as u32, groups_x, opaque_zero: 0, _pad0: 0 }
    }
}

/// One hypothesis as the kernels write it.
/// Internal: public for the kernel tests and benches only.
#[doc(hidden)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuHyp {
    /// Rows of [R | t].
    pub rt: [[f32; 4]; 3],
    /// 0 kept, 1 invalid draw, 2 no P3P solution, 3 spread, 4 depth, 5 facing.
    pub status: u32,
    /// P3P solutions found.
    pub n_solutions: u32,
    /// Padding.
    pub _pad0: u32,
    /// Padding.
    pub _pad1: u32,
}

/// The uploaded batch and the buffers its stages write.
/// Internal: public for the kernel tests and benches only.
#[doc(hidden)]
pub struct GpuBatch {
    /// Item table.
    pub items: GpuBuffer<GpuItem>,
    /// The item records as uploaded.
    pub item_records: Vec<GpuItem>,
    /// All grids' cells.
    pub cells: GpuBuffer<super::CellTerms>,
    /// All keys (12 f32 each): the batch's own upload, or a [`super::SurfaceSet`]'s.
    pub keys: wgpu::Buffer,
    /// All surface points (x, y, z, 0).
    pub points: wgpu::Buffer,
    /// All normals (x, y, z, 0).
    pub normals: wgpu::Buffer,
    /// Per cell (log Z, log A) — written by `logz`.
    pub logz: GpuBuffer<[f32; 2]>,
    /// Per cell inclusive CDF of the cell weights — written by `sample`.
    pub cdf: GpuBuffer<f32>,
    /// Per hypothesis 4 × (cell, sample) — written by `sample`.
    pub draws: GpuBuffer<[u32; 2]>,
    /// Per hypothesis pose and status — written by `hypotheses::generate`.
    pub hyps: GpuBuffer<GpuHyp>,
    /// Per hypothesis (score, mask term, coord term, |V|) — written by `hypotheses::score`.
    pub scores: GpuBuffer<[f32; 4]>,
    /// Largest hypotheses per item (grid width of the per-hypothesis kernels).
    pub max_hyp: usize,
    /// Largest cells per item.
    pub max_cells: usize,
}

impl GpuBatch {
    /// Validates and uploads `items`.
    pub fn new(ctx: &GpuContext, items: &[BatchItem]) -> Result<GpuBatch> {
        if items.is_empty() {
            return Err(Error::invalid("batch", "no items"));
        }
        let (mut keys, mut points, mut normals, mut cells, mut recs) = (vec![], vec![], vec![], vec![], vec![]);
        let (mut n_hyp_total, mut max_hyp, mut max_cells) = (0usize, 0usize, 0usize);
        for (i, it) in items.iter().enumerate() {
            it.validate(i)?;
            let k = &it.grid.k_s;
            recs.push(GpuItem {
                key_off: points.len() as u32,
                m: it.m() as u32,
                point_off: points.len() as u32,
                cell_off: cells.len() as u32,
                side: it.grid.side as u32,
                hyp_off: n_hyp_total as u32,
                n_hyp: it.n_hyp as u32,
                mode: it.mode.code(),
                k: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
                rng_key: it.rng_key,
                diameter_alpha_spread: [it.diameter_mm as f32, it.alpha as f32, it.dist_2d_min as f32, 0.0],
                ..Default::default()
            });
            keys.extend_from_slice(it.keys);
            points.extend(it.points_mm.iter().map(|p| [p[0], p[1], p[2], 0.0]));
            normals.extend(it.normals.iter().map(|p| [p[0], p[1], p[2], 0.0]));
            cells.extend_from_slice(&it.grid.cells);
            n_hyp_total += it.n_hyp;
            max_hyp = max_hyp.max(it.n_hyp);
            max_cells = max_cells.max(it.grid.cells.len());
        }
        let surfaces = (
            GpuBuffer::from_slice(ctx, "batch keys", &keys)?.buffer,
            GpuBuffer::from_slice(ctx, "batch points", &points)?.buffer,
            GpuBuffer::from_slice(ctx, "batch normals", &normals)?.buffer,
        );
        Self::with_cells(ctx, recs, GpuBuffer::from_slice(ctx, "batch cells", &cells)?, surfaces, max_hyp, max_cells)
    }

    /// The batch around uploaded (or pooled-into) `cells`, with its output buffers poisoned.
    pub(crate) fn with_cells(
        ctx: &GpuContext,
        recs: Vec<GpuItem>,
        cells: GpuBuffer<super::CellTerms>,
        (keys, points, normals): (wgpu::Buffer, wgpu::Buffer, wgpu::Buffer),
        max_hyp: usize,
        max_cells: usize,
    ) -> Result<GpuBatch> {
        let n_cells = cells.len();
        let n_hyp_total: usize = recs.iter().map(|r| r.n_hyp as usize).sum();
        let nan = f32::NAN;
        Ok(GpuBatch {
            items: GpuBuffer::from_slice(ctx, "batch items", &recs)?,
            item_records: recs,
            cells,
            keys,
            points,
            normals,
            logz: GpuBuffer::filled(ctx, "batch log Z", n_cells, [nan; 2])?,
            cdf: GpuBuffer::filled(ctx, "batch cell cdf", n_cells, nan)?,
            draws: GpuBuffer::filled(ctx, "batch draws", n_hyp_total * 4, [0xdead_beef; 2])?,
            hyps: GpuBuffer::filled(
                ctx,
                "batch hypotheses",
                n_hyp_total,
                GpuHyp { status: 0xdead_beef, ..Default::default() },
            )?,
            scores: GpuBuffer::filled(ctx, "batch scores", n_hyp_total, [nan; 4])?,
            max_hyp,
            max_cells,
        })
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.item_records.len()
    }

    /// True without items (never, after `new`).
    pub fn is_empty(&self) -> bool {
        self.item_records.is_empty()
    }

    /// The hypothesis range of item `i` in the per-hypothesis buffers.
    pub fn hyp_range(&self, i: usize) -> std::ops::Range<usize> {
        let r = &self.item_records[i];
        r.hyp_off as usize..(r.hyp_off + r.n_hyp) as usize
    }

    /// The cell range of item `i`.
    pub fn cell_range(&self, i: usize) -> std::ops::Range<usize> {
        let r = &self.item_records[i];
        r.cell_off as usize..(r.cell_off + r.side * r.side) as usize
    }
}
