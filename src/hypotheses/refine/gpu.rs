//! The refinement objective and gradient on the GPU (gpu.wgsl): items' images (queries and log Z per pixel) are
//! bound where they already are — the estimator's outputs buffer and log-partition batch ([`GpuObjectives::on_device`])
//! — or uploaded from the host ([`GpuObjectives::new`]); visible surfaces (points, keys) are uploaded once; then any
//! number of evaluations per dispatch, each (item, θ). The host computes R = exp(\[ω\]×)·R0 and J_l(ω) in f64 and passes them in f32; per-point terms
//! are summed in workgroup memory (`partial`), then across workgroups (`finish`). The f64 reference is
//! [`Objective::eval`].

use super::objective::{left_jacobian, Objective};
use crate::correspondence::EMB_DIM;
use crate::geometry::rotation::matrix_from_rotvec;
use crate::gpu::buffer::read_buffers;
use crate::gpu::launch::{self, Bind, Groups};
use crate::gpu::pipeline::Binding;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};
use nalgebra::{SVector, Vector3};

/// Surface points one `partial` workgroup sums (PTS_PER_GROUP in the kernel).
pub const PTS_PER_GROUP: usize = 2048;

/// An item record (`struct Problem` in the kernel).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct GpuProblem {
    /// First f32 of the item's res²×12 queries in the queries binding.
    q_off: u32,
    /// First pixel of the item's log Z in the log Z binding.
    logz_off: u32,
    /// Crop side, px.
    res: u32,
    /// First surface point.
    pt_off: u32,
    /// Surface points.
    n_pts: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    /// fx, fy, cx, cy.
    k: [f32; 4],
}

/// The uniform block (`struct Params` in the kernel).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct RefineParams {
    n_evals: u32,
    /// Chunks per evaluation (grid x of `partial`).
    n_chunks: u32,
    _pad0: u32,
    _pad1: u32,
}

/// One evaluation (`struct Eval`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct GpuEval {
    /// Rows of [R | t].
    rt: [[f32; 4]; 3],
    /// Rows of J_l(ω).
    jl: [[f32; 4]; 3],
    /// The problem (item) evaluated.
    problem: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

/// The Rust twins of refine.wgsl's structs.
pub(crate) fn gpu_twins() -> Vec<crate::gpu::layout::TwinLayout> {
    use crate::gpu::layout::gpu_twin;
    let f = "hypotheses/refine/gpu.wgsl";
    vec![
        gpu_twin!(GpuProblem, f, "Problem", [q_off, logz_off, res, pt_off, n_pts, _pad0, _pad1, _pad2, k]),
        gpu_twin!(GpuEval, f, "Eval", [rt, jl, problem, _pad0, _pad1, _pad2]),
        gpu_twin!(RefineParams, f, "Params", [n_evals, n_chunks, _pad0, _pad1]),
    ]
}

/// Bytes of an item's uploads from the host: queries (48 B per pixel), log Z (8 B), points (16 B), keys (48 B).
fn upload_bytes(res_px: usize, n_pts: usize, images_from_host: bool) -> [u64; 4] {
    let px = if images_from_host { (res_px * res_px) as u64 } else { 0 };
    let n = n_pts as u64;
    [px * 48, px * 8, n * 16, n * 48]
}

/// Splits items (by position; each `(res_px, n_pts)`) into consecutive groups whose uploads each fit one storage
/// binding. `images_from_host`: the images are uploaded too ([`GpuObjectives::new`]).
pub fn binding_groups(
    ctx: &GpuContext,
    items: impl Iterator<Item = (usize, usize)>,
    images_from_host: bool,
) -> Result<Vec<Vec<usize>>> {
    let max = ctx.work_limits.max_binding_bytes;
    let (mut groups, mut cur, mut sum) = (Vec::new(), Vec::new(), [0u64; 4]);
    for (i, (res, n)) in items.enumerate() {
        let b = upload_bytes(res, n, images_from_host);
        if b.iter().any(|&x| x > max) {
            return Err(Error::gpu("refine objective", format!("one item needs {b:?} B, binding limit {max} B")));
        }
        if !cur.is_empty() && (0..4).any(|j| sum[j] + b[j] > max) {
            groups.push(std::mem::take(&mut cur));
            sum = [0; 4];
        }
        cur.push(i);
        (0..4).for_each(|j| sum[j] += b[j]);
    }
    if !cur.is_empty() {
        groups.push(cur);
    }
    Ok(groups)
}

/// One item whose images are already on the device: its queries start at float `q_off` of the queries buffer
/// (an estimator output block's queries follow its res² mask plane), its log Z at cell `logz_off` of the log Z
/// buffer (`[logZ, ·]` per pixel, as the log Z kernel writes it).
pub struct DeviceItem<'a> {
    /// Crop side, px.
    pub res_px: usize,
    /// First f32 of the res²×12 queries.
    pub q_off: usize,
    /// First cell of the res² log Z values.
    pub logz_off: usize,
    /// The visible surface.
    pub surface: &'a super::RefineSurface,
    /// Crop intrinsics.
    pub k: crate::Intrinsics,
    /// Rotation θ's ω perturbs.
    pub r0: nalgebra::Matrix3<f64>,
}

/// One evaluation's E and ∂E/∂θ, or why it has none.
pub type EvalResult = Result<(f64, SVector<f64, 6>)>;

/// Uploaded objectives, ready for batched evaluation.
pub struct GpuObjectives {
    problems: GpuBuffer<GpuProblem>,
    queries: wgpu::Buffer,
    logz: wgpu::Buffer,
    points: GpuBuffer<[f32; 4]>,
    keys: GpuBuffer<[f32; 4]>,
    r0: Vec<nalgebra::Matrix3<f64>>,
    n_chunks: usize,
    /// Keeps host-uploaded images alive (the buffers above may be clones of them).
    _uploaded: Option<(GpuBuffer<f32>, GpuBuffer<[f32; 2]>)>,
}

/// An item's record and surface, checked.
fn problem(
    i: usize,
    res: usize,
    surface: &super::RefineSurface,
    k: &crate::Intrinsics,
    q_off: usize,
    logz_off: usize,
    pt_off: usize,
) -> Result<GpuProblem> {
    let n = surface.points_mm.len();
    if n == 0 || res < 2 {
        return Err(Error::invalid(format!("refine objective item {i}"), "empty surface or image under 2×2"));
    }
    if surface.keys.len() != n * EMB_DIM {
        return Err(Error::shape(format!("refine objective item {i} keys"), &[n, EMB_DIM], &[surface.keys.len()]));
    }
    let u32_of = |v: usize, what: &str| {
        u32::try_from(v).map_err(|_| Error::invalid(format!("refine objective item {i}"), format!("{what} {v} > u32")))
    };
    Ok(GpuProblem {
        q_off: u32_of(q_off, "query offset")?,
        logz_off: u32_of(logz_off, "log Z offset")?,
        res: res as u32,
        pt_off: u32_of(pt_off, "point offset")?,
        n_pts: n as u32,
        _pad0: 0,
        _pad1: 0,
        _pad2: 0,
        k: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
    })
}

impl GpuObjectives {
    /// Uploads `objs`, images included (errors on empty surfaces, images under 2×2 or wrong shapes).
    pub fn new(ctx: &GpuContext, objs: &[&Objective]) -> Result<Self> {
        if objs.is_empty() {
            return Err(Error::invalid("refine objective", "no items"));
        }
        let (mut recs, mut queries, mut logz, mut points, mut keys) = (vec![], vec![], vec![], vec![], vec![]);
        for (i, o) in objs.iter().enumerate() {
            let res = o.images.res_px;
            if o.images.queries.len() != res * res * EMB_DIM || o.images.logz.len() != res * res {
                return Err(Error::shape(format!("refine objective item {i}"), &[res, res], &[o.images.logz.len()]));
            }
            recs.push(problem(i, res, o.surface, &o.k, queries.len(), logz.len(), points.len())?);
            queries.extend_from_slice(o.images.queries);
            logz.extend(o.images.logz.iter().map(|&l| [l, 0.0]));
            points.extend(o.surface.points_mm.iter().map(|x| [x.x as f32, x.y as f32, x.z as f32, 0.0]));
            keys.extend(o.surface.keys.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]));
        }
        let q = GpuBuffer::from_slice(ctx, "refine queries", &queries)?;
        let l = GpuBuffer::from_slice(ctx, "refine log Z", &logz)?;
        let r0 = objs.iter().map(|o| o.r0).collect();
        Self::finish_upload(ctx, recs, (q.buffer.clone(), l.buffer.clone()), points, keys, r0, Some((q, l)))
    }

    /// Binds images already on the device (`queries`: f32s, `logz`: `[logZ, ·]` cells) and uploads the items'
    /// surfaces. Every item's image must lie inside the buffers.
    pub fn on_device(
        ctx: &GpuContext,
        queries: &GpuBuffer<f32>,
        logz: &GpuBuffer<[f32; 2]>,
        items: &[DeviceItem],
    ) -> Result<Self> {
        if items.is_empty() {
            return Err(Error::invalid("refine objective", "no items"));
        }
        let (mut recs, mut points, mut keys) = (vec![], vec![], vec![]);
        for (i, it) in items.iter().enumerate() {
            let px = it.res_px * it.res_px;
            if it.q_off + px * EMB_DIM > queries.len() || it.logz_off + px > logz.len() {
                return Err(Error::invalid(
                    format!("refine objective item {i}"),
                    format!(
                        "image of {} px at query {} / log Z {} is outside the buffers",
                        it.res_px, it.q_off, it.logz_off
                    ),
                ));
            }
            recs.push(problem(i, it.res_px, it.surface, &it.k, it.q_off, it.logz_off, points.len())?);
            points.extend(it.surface.points_mm.iter().map(|x| [x.x as f32, x.y as f32, x.z as f32, 0.0]));
            keys.extend(it.surface.keys.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]));
        }
        let r0 = items.iter().map(|it| it.r0).collect();
        Self::finish_upload(ctx, recs, (queries.buffer.clone(), logz.buffer.clone()), points, keys, r0, None)
    }

    fn finish_upload(
        ctx: &GpuContext,
        recs: Vec<GpuProblem>,
        images: (wgpu::Buffer, wgpu::Buffer),
        points: Vec<[f32; 4]>,
        keys: Vec<[f32; 4]>,
        r0: Vec<nalgebra::Matrix3<f64>>,
        uploaded: Option<(GpuBuffer<f32>, GpuBuffer<[f32; 2]>)>,
    ) -> Result<Self> {
        let max_pts = recs.iter().map(|r| r.n_pts as usize).max().unwrap_or(0);
        Ok(GpuObjectives {
            problems: GpuBuffer::from_slice(ctx, "refine problems", &recs)?,
            queries: images.0,
            logz: images.1,
            points: GpuBuffer::from_slice(ctx, "refine points", &points)?,
            keys: GpuBuffer::from_slice(ctx, "refine keys", &keys)?,
            r0,
            n_chunks: max_pts.div_ceil(PTS_PER_GROUP),
            _uploaded: uploaded,
        })
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.r0.len()
    }

    /// True without items (never, after `new`).
    pub fn is_empty(&self) -> bool {
        self.r0.is_empty()
    }

    /// E(θ) and ∂E/∂θ for each (item, θ), as [`Objective::eval`] gives them. The output buffers are made poisoned
    /// (NaN) each call; a non-finite result is an error in its evaluation's slot (one item's non-finite image or
    /// keys does not stop the others). The outer error is a bad request or a failed dispatch.
    pub fn eval(&self, ctx: &GpuContext, requests: &[(usize, SVector<f64, 6>)]) -> Result<Vec<EvalResult>> {
        if requests.is_empty() {
            return Ok(Vec::new());
        }
        let lim = ctx.work_limits.max_workgroups_per_dim as usize;
        if requests.len() > lim || self.n_chunks > lim {
            return Err(Error::invalid("refine objective", format!("{} evaluations > {lim}", requests.len())));
        }
        let mut evs = Vec::with_capacity(requests.len());
        for (e, (item, th)) in requests.iter().enumerate() {
            let r0 = self.r0.get(*item).ok_or_else(|| {
                Error::invalid(format!("refine evaluation {e}"), format!("item {item} ≥ {}", self.len()))
            })?;
            if !th.iter().all(|v| v.is_finite()) {
                return Err(Error::invalid(format!("refine evaluation {e}"), "non-finite θ"));
            }
            let w = Vector3::new(th[0], th[1], th[2]);
            let r = matrix_from_rotvec(&w) * r0;
            let jl = left_jacobian(&w);
            let row = |m: &nalgebra::Matrix3<f64>, i: usize, w: f64| {
                [m[(i, 0)] as f32, m[(i, 1)] as f32, m[(i, 2)] as f32, w as f32]
            };
            evs.push(GpuEval {
                rt: [row(&r, 0, th[3]), row(&r, 1, th[4]), row(&r, 2, th[5])],
                jl: [row(&jl, 0, 0.0), row(&jl, 1, 0.0), row(&jl, 2, 0.0)],
                problem: *item as u32,
                _pad0: 0,
                _pad1: 0,
                _pad2: 0,
            });
        }
        let n = requests.len();
        let evals = GpuBuffer::from_slice(ctx, "refine evals", &evs)?;
        let partials = GpuBuffer::filled(ctx, "refine partials", n * self.n_chunks * 2, [f32::NAN; 4])?;
        let result = GpuBuffer::filled(ctx, "refine result", n * 2, [f32::NAN; 4])?;
        let src = crate::gpu::shaders::HYPOTHESES_REFINE;
        use Binding::*;
        let layout = [
            StorageRead,
            StorageRead,
            StorageRead,
            StorageRead,
            StorageRead,
            StorageRead,
            StorageReadWrite,
            StorageReadWrite,
            Uniform,
        ];
        let bufs = [
            Bind::whole(&self.problems.buffer),
            Bind::whole(&self.queries),
            Bind::whole(&self.logz),
            Bind::whole(&self.points.buffer),
            Bind::whole(&self.keys.buffer),
            Bind::whole(&evals.buffer),
            Bind::whole(&partials.buffer),
            Bind::whole(&result.buffer),
        ];
        let params = RefineParams { n_evals: n as u32, n_chunks: self.n_chunks as u32, _pad0: 0, _pad1: 0 };
        // Both passes and the readback in one submission.
        let mut enc = launch::encoder(ctx, "refine objective");
        let k = ctx.pipelines.kernel(&ctx.device, "hypotheses/refine partial", src, "partial", &layout);
        let grid = Groups::Xy(self.n_chunks as u32, n as u32);
        launch::record(ctx, &mut enc, &k, "refine objective partial", &bufs, &params, grid)?;
        let k = ctx.pipelines.kernel(&ctx.device, "hypotheses/refine finish", src, "finish", &layout);
        launch::record(ctx, &mut enc, &k, "refine objective finish", &bufs, &params, Groups::Xy(n as u32, 1))?;
        let got = read_buffers(ctx, enc, &[(&result.buffer, result.bytes())], "refine objective")?;
        let out: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&got[0]);
        Ok((0..n)
            .map(|e| {
                let (a, b) = (out[2 * e], out[2 * e + 1]);
                let v = [a[0], a[1], a[2], a[3], b[0], b[1], b[2]];
                if !v.iter().all(|x| x.is_finite()) {
                    return Err(Error::gpu(
                        "refine objective",
                        format!("evaluation {e} unwritten or non-finite: {v:?}"),
                    ));
                }
                let g = SVector::<f64, 6>::from_iterator(v[1..].iter().map(|&x| x as f64));
                Ok((v[0] as f64, g))
            })
            .collect())
    }
}
