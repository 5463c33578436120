//! The hypothesis grid (SurfEmb §4.4): a res × res crop output (queries res×res×12, mask logits res×res) pooled
//! 3×3 with stride 3 into side = ⌊res/3⌋ cells (the last rows/columns dropped), with K_s (fx/3, fy/3,
//! (c+½)/3 − ½) and per cell: q̄ (mean query), P_mask = σ(mean logit), L⁺ = 3×3 max (stride 1, pad 1, over cells)
//! of the 3×3 max of log σ(ℓ), and L⁻ the same for log σ(−ℓ).

use super::EMB_DIM;
use crate::{Error, Intrinsics, Result};

/// One member's network output for one square crop, row-major.
#[derive(Clone, Copy, Debug)]
pub struct NetOutput<'a> {
    /// Crop side, px.
    pub res_px: usize,
    /// res × res × 12 queries.
    pub queries: &'a [f32],
    /// res × res mask logits.
    pub mask_logits: &'a [f32],
}

/// What one cell carries into the correspondence and score kernels (the GPU layout: 16 f32).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CellTerms {
    /// Mean query over the 3×3 block.
    pub q: [f32; EMB_DIM],
    /// L⁺(u): pooled log σ(ℓ).
    pub l_plus: f32,
    /// L⁻(u): pooled log σ(−ℓ).
    pub l_minus: f32,
    /// P_mask(u) = σ(mean logit), the sampling weight's mask factor.
    pub p_mask: f32,
    /// Padding (0).
    pub _pad0: f32,
}

/// The down-sampled grid of one member and crop.
#[derive(Clone, Debug)]
pub struct Grid {
    /// Cells per side (74 for a 224 crop).
    pub side: usize,
    /// Intrinsics of the grid (cell (x, y) centred at (x, y)).
    pub k_s: Intrinsics,
    /// side² cells, flat index y·side + x.
    pub cells: Vec<CellTerms>,
}

/// log σ(x) without overflow.
pub fn log_sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        -(-x).exp().ln_1p()
    } else {
        x - x.exp().ln_1p()
    }
}

/// K_s for a grid down-sampled by `scale` from `k` (SurfEmb: +½, divide rows 0–1, −½).
pub fn downsample_intrinsics(k: &Intrinsics, scale: usize) -> Result<Intrinsics> {
    let s = scale as f64;
    let mut ks = Intrinsics::new(k.fx / s, k.fy / s, (k.cx + 0.5) / s - 0.5, (k.cy + 0.5) / s - 0.5)?;
    ks.skew = k.skew / s;
    Ok(ks)
}

/// Pools `net` (crop intrinsics `k_crop`) by `scale` (SurfEmb: 3) into the hypothesis grid. Errors: buffers whose
/// lengths do not match res, a scale of 0 or larger than res, non-finite values.
pub fn downsample(net: &NetOutput, k_crop: &Intrinsics, scale: usize) -> Result<Grid> {
    let r = net.res_px;
    if net.queries.len() != r * r * EMB_DIM {
        return Err(Error::shape("queries (res×res×12)", &[r, r, EMB_DIM], &[net.queries.len()]));
    }
    if net.mask_logits.len() != r * r {
        return Err(Error::shape("mask logits (res×res)", &[r, r], &[net.mask_logits.len()]));
    }
    if scale == 0 || scale > r {
        return Err(Error::invalid("down-sample scale", format!("{scale} for a crop of {r} px")));
    }
    if let Some(i) = net.queries.iter().chain(net.mask_logits).position(|v| !v.is_finite()) {
        return Err(Error::invalid("network output", format!("non-finite value at flat index {i}")));
    }
    let side = r / scale;
    let n = side * side;
    let mut cells = vec![CellTerms::default(); n];
    let mut lp = vec![0.0f64; n];
    let mut lm = vec![0.0f64; n];
    for cy in 0..side {
        for cx in 0..side {
            let c = cy * side + cx;
            let (mut sum_l, mut max_lp, mut max_lm) = (0.0f64, f64::NEG_INFINITY, f64::NEG_INFINITY);
            let mut q = [0.0f64; EMB_DIM];
            for dy in 0..scale {
                for dx in 0..scale {
                    let p = (cy * scale + dy) * r + cx * scale + dx;
                    let l = net.mask_logits[p] as f64;
                    sum_l += l;
                    max_lp = max_lp.max(log_sigmoid(l));
                    max_lm = max_lm.max(log_sigmoid(-l));
                    for (k, qk) in q.iter_mut().enumerate() {
                        *qk += net.queries[p * EMB_DIM + k] as f64;
                    }
                }
            }
            let area = (scale * scale) as f64;
            let mean_l = sum_l / area;
            cells[c].p_mask = (1.0 / (1.0 + (-mean_l).exp())) as f32;
            for (dst, src) in cells[c].q.iter_mut().zip(&q) {
                *dst = (src / area) as f32;
            }
            lp[c] = max_lp;
            lm[c] = max_lm;
        }
    }
    // The second max-pool (3×3, stride 1, pad 1) over cells.
    for cy in 0..side {
        for cx in 0..side {
            let (mut a, mut b) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
            for y in cy.saturating_sub(1)..(cy + 2).min(side) {
                for x in cx.saturating_sub(1)..(cx + 2).min(side) {
                    a = a.max(lp[y * side + x]);
                    b = b.max(lm[y * side + x]);
                }
            }
            cells[cy * side + cx].l_plus = a as f32;
            cells[cy * side + cx].l_minus = b as f32;
        }
    }
    Ok(Grid { side, k_s: downsample_intrinsics(k_crop, scale)?, cells })
}
