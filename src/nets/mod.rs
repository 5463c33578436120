//! Ensemble networks (spec surfemb.md §1–2): SurfEmb's ResNet18 U-Net query net and SIREN key net for N members,
//! all weights resident on the device, evaluated by WGSL kernels.
//!
//! Takes: member weights ([`weights::load_member`]: SurfEmb `.ckpt` or safetensors with SurfEmb's key names, or
//! [`init::init_member`]), crops normalised as SurfEmb does ([`normalize_rgb`]: RGB/255, ImageNet mean/std, CHW
//! float32, square side divisible by 32), each with its object index (the position of the object's id in the
//! sorted list of model ids), and surface points normalised by the object's bounding sphere
//! ([`key_net::normalize_points`]).
//!
//! Gives, per member and crop ([`Ensemble::forward`] → [`ForwardOutput`]): one device buffer of `N × B × 13·H·W`
//! floats where member m's crop b occupies `[(m·B + b)·13HW, (m·B + b + 1)·13HW)`: first the **mask logits** as an H×W plane
//! (row-major, index `v·W + u`), then the **queries** as H×W×12 (pixel-major, index `(v·W + u)·12 + j`); and, on
//! request, the same as host vectors ([`CropOutput`]). Keys ([`Ensemble::keys`]): per member a device buffer of
//! m×12 floats (point-major, index `i·12 + j`), also readable to the host; many (member, object, points) passes
//! in one encoder and one readback with [`Ensemble::keys_many`].
//!
//! One [`Ensemble::forward`] records every layer of every member and crop into a single command encoder (one
//! dispatch per layer per member per run of crops that share an object), with no host round trip in between;
//! crops are grouped by object and processed in chunks small enough that each activation fits one storage
//! binding and the workspace fits the memory budget ([`Ensemble::with_memory_budget`], default 1 GiB;
//! [`Ensemble::memory_estimate`] says how a call will be split); intermediate buffers ([`query_net::Workspace`],
//! about 83 MB per 224² crop at w = 1) are reused across members, chunks and calls.
//!
//! Widths: every member has its own width multiplier w ∈ {1, ½, ¼, ⅛} and SIREN hidden width
//! ([`weights::NetShape`], read from its tensors); members of different widths may share one ensemble (the
//! workspace is sized for the widest; every kernel takes its channel counts from the layer it runs). SurfEmb's 4-rotation test-time
//! ensemble runs on the device too ([`Ensemble::forward_rotation_ensemble_device`], kernels in [`rotate`]).
//! Keys of an object's surface samples are computed once per member and kept on the device
//! ([`Ensemble::cache_keys`], [`Ensemble::cached_keys`], [`Ensemble::read_cached_keys`]).
//! The f64 reference of every layer and of both nets is [`cpu`].

pub mod backend;
pub mod burn_net;
pub mod conv;
pub mod cpu;
pub mod cpu_backend;
pub mod init;
pub mod key_net;
mod outputs;
pub mod query_net;
pub mod resample;
pub mod rotate;
pub mod simulated;
pub mod state_dict;
pub mod torch_ckpt;
pub mod weights;

pub use backend::{MemberOutputs, NetsBackend, Networks};
pub use conv::ConvKernel;
pub use cpu::{rotate_back_hwc, rotate_chw};
pub use key_net::KeyNet;
pub use outputs::{Crop, CropOutput, ForwardOutput, KeyJob};
pub use query_net::QueryNet;
pub use weights::MemberWeights;

use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};
use query_net::{check_res, chunk_for, Workspace};
use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use weights::HEAD_CHANNELS;

/// ImageNet mean used by SurfEmb's `normalize`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet std used by SurfEmb's `normalize`.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// SurfEmb's input normalisation of an RGB crop: x/255, (x − mean)/std per channel, CHW float32.
pub fn normalize_rgb(img: &image::RgbImage) -> Vec<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut out = vec![0f32; 3 * w * h];
    for (x, y, p) in img.enumerate_pixels() {
        for c in 0..3 {
            out[(c * h + y as usize) * w + x as usize] = (p[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// The workspace budget when none is set: 1 GiB, or the device's largest buffer where that is smaller.
pub const DEFAULT_WORKSPACE_BUDGET_BYTES: u64 = 1 << 30;

/// What an ensemble holds on the device.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MemoryReport {
    /// Weight bytes per member (query net + key nets).
    pub weights_bytes_per_member: Vec<u64>,
    /// Bytes of the cached workspace (0 before the first forward).
    pub workspace_bytes: u64,
    /// Crops per chunk of the cached workspace.
    pub workspace_chunk: usize,
    /// Workspace bytes one crop of the cached workspace's side needs (0 before the first forward).
    pub workspace_bytes_per_crop: u64,
    /// The budget the workspace is held within ([`Ensemble::with_memory_budget`]).
    pub workspace_budget_bytes: u64,
    /// Chunks per member in the last forward (0 before the first).
    pub last_forward_chunks: usize,
    /// Bytes of the cached keys ([`Ensemble::cache_keys`]), all members and objects.
    pub key_cache_bytes: u64,
    /// The device's largest storage binding.
    pub max_binding_bytes: u64,
}

/// What a forward of `n_crops` crops of side `res` holds on the device ([`Ensemble::memory_estimate`]).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct MemoryEstimate {
    /// Crop side.
    pub res: usize,
    /// Crops per call (for the rotation ensemble: 4 per crop).
    pub n_crops: usize,
    /// Weights of all members (resident).
    pub weights_bytes: u64,
    /// Workspace per crop (activations, reused across members, chunks and calls).
    pub workspace_bytes_per_crop: u64,
    /// Crops per chunk: the most that fit the budget, one binding and the grid limits.
    pub chunk: usize,
    /// Chunks per member.
    pub chunks: usize,
    /// The workspace: `chunk × workspace_bytes_per_crop`.
    pub workspace_bytes: u64,
    /// Per call: the staged inputs and every member's outputs (13·res² floats per crop per member).
    pub io_bytes: u64,
    /// Everything: weights + workspace + io.
    pub total_bytes: u64,
}

/// One object's keys for every member, with the points they were computed from.
struct CachedKeys {
    points: Vec<f32>,
    members: Vec<GpuBuffer<f32>>,
}

/// N members, resident on the device.
pub struct Ensemble {
    /// Query nets, one per member.
    pub query: Vec<QueryNet>,
    /// Key nets: `[member][object]`.
    pub keys: Vec<Vec<KeyNet>>,
    /// Which convolution kernel runs.
    pub kernel: ConvKernel,
    n_objects: usize,
    /// The widest member's stem channels (64·w): the workspace's width.
    base_ch: usize,
    workspace: Mutex<Option<Workspace>>,
    max_chunk: Option<usize>,
    workspace_budget_bytes: Option<u64>,
    last_forward_chunks: AtomicUsize,
    key_cache: HashMap<usize, CachedKeys>,
    key_evaluations: u64,
}

impl Ensemble {
    /// Uploads members (all with the same object count; widths may differ). Each member's tensors are checked
    /// against its widths ([`MemberWeights::check_shape`]).
    pub fn new(ctx: &GpuContext, members: &[MemberWeights]) -> Result<Self> {
        let n_objects =
            members.first().map(|m| m.n_objects()).ok_or_else(|| Error::invalid("ensemble", "no members"))?;
        let mut query = Vec::new();
        let mut keys = Vec::new();
        for (i, m) in members.iter().enumerate() {
            if m.n_objects() != n_objects {
                return Err(Error::invalid(
                    "ensemble",
                    format!("member {i} has {} objects, member 0 has {n_objects}", m.n_objects()),
                ));
            }
            query.push(QueryNet::upload(ctx, m, &format!("member{i}"))?);
            keys.push(
                m.sirens
                    .iter()
                    .enumerate()
                    .map(|(o, s)| KeyNet::upload(ctx, s, &format!("member{i}.mlp{o}")))
                    .collect::<Result<_>>()?,
            );
        }
        let base_ch = query.iter().map(|q: &QueryNet| q.base_channels()).max().unwrap_or(0);
        Ok(Ensemble {
            query,
            keys,
            kernel: ConvKernel::Tiled,
            n_objects,
            base_ch,
            workspace: Mutex::new(None),
            max_chunk: None,
            workspace_budget_bytes: None,
            last_forward_chunks: AtomicUsize::new(0),
            key_cache: HashMap::new(),
            key_evaluations: 0,
        })
    }

    /// Loads members from weight files (`.ckpt` or `.safetensors`; directories expand to their files).
    pub fn load(ctx: &GpuContext, paths: &[impl AsRef<std::path::Path>]) -> Result<Self> {
        let members = weights::member_paths(paths)?.iter().map(weights::load_member).collect::<Result<Vec<_>>>()?;
        Self::new(ctx, &members)
    }

    /// Caps the crops per chunk (tests use it to run the chunked path on small inputs).
    pub fn with_max_chunk(mut self, chunk: usize) -> Self {
        self.max_chunk = Some(chunk.max(1));
        self
    }

    /// Holds the query net's workspace within `bytes` of device memory (default: [`DEFAULT_WORKSPACE_BUDGET_BYTES`]
    /// or the device's max buffer size, the smaller): forwards are split into chunks of crops that fit. A forward
    /// whose single crop does not fit is an error.
    pub fn with_memory_budget(mut self, bytes: u64) -> Self {
        self.workspace_budget_bytes = Some(bytes);
        self
    }

    /// Members.
    pub fn len(&self) -> usize {
        self.query.len()
    }

    /// True without members (never, after `new`).
    pub fn is_empty(&self) -> bool {
        self.query.is_empty()
    }

    /// Objects per member.
    pub fn n_objects(&self) -> usize {
        self.n_objects
    }

    /// The workspace budget in force on `ctx`'s device.
    pub fn workspace_budget_bytes(&self, ctx: &GpuContext) -> u64 {
        self.workspace_budget_bytes
            .unwrap_or_else(|| DEFAULT_WORKSPACE_BUDGET_BYTES.min(ctx.device.limits().max_buffer_size))
    }

    fn weights_bytes_per_member(&self) -> Vec<u64> {
        self.query.iter().zip(&self.keys).map(|(q, k)| q.bytes() + k.iter().map(|x| x.bytes()).sum::<u64>()).collect()
    }

    /// Device memory use.
    pub fn memory(&self, ctx: &GpuContext) -> MemoryReport {
        let ws = self.workspace.lock().unwrap_or_else(|p| p.into_inner());
        MemoryReport {
            weights_bytes_per_member: self.weights_bytes_per_member(),
            workspace_bytes: ws.as_ref().map_or(0, |w| w.bytes()),
            workspace_chunk: ws.as_ref().map_or(0, |w| w.chunk),
            workspace_bytes_per_crop: ws.as_ref().map_or(0, |w| Workspace::bytes_per_crop(w.res, w.base_ch)),
            workspace_budget_bytes: self.workspace_budget_bytes(ctx),
            last_forward_chunks: self.last_forward_chunks.load(Ordering::Relaxed),
            key_cache_bytes: self.key_cache.values().flat_map(|c| &c.members).map(|b| b.bytes()).sum(),
            max_binding_bytes: ctx.work_limits.max_binding_bytes,
        }
    }

    /// The most crops per chunk at side `res`: within the workspace budget, one binding per activation, the grid
    /// limits and [`Self::with_max_chunk`]. Errors when not even one crop fits the budget.
    fn chunk_cap(&self, ctx: &GpuContext, res: usize) -> Result<usize> {
        let per = Workspace::bytes_per_crop(res, self.base_ch);
        let budget = self.workspace_budget_bytes(ctx);
        if per > budget {
            return Err(Error::gpu(
                "query-net workspace",
                format!(
                    "one {res}² crop needs {per} bytes of workspace, above the memory budget of {budget} bytes; \
                     raise it (Ensemble::with_memory_budget) or use smaller crops"
                ),
            ));
        }
        Ok(chunk_for(ctx, res, self.base_ch)?.min((budget / per) as usize).min(self.max_chunk.unwrap_or(usize::MAX)))
    }

    /// What a forward of `n_crops` crops of side `res` holds on the device, and how it is split.
    pub fn memory_estimate(&self, ctx: &GpuContext, res: usize, n_crops: usize) -> Result<MemoryEstimate> {
        check_res(res)?;
        if n_crops == 0 {
            return Err(Error::invalid("memory estimate", "no crops"));
        }
        let chunk = self.chunk_cap(ctx, res)?.min(n_crops);
        let per = Workspace::bytes_per_crop(res, self.base_ch);
        let weights_bytes = self.weights_bytes_per_member().iter().sum::<u64>();
        let p = (res * res) as u64;
        let io_bytes = 4 * n_crops as u64 * p * (3 + HEAD_CHANNELS as u64 * self.len() as u64);
        Ok(MemoryEstimate {
            res,
            n_crops,
            weights_bytes,
            workspace_bytes_per_crop: per,
            chunk,
            chunks: n_crops.div_ceil(chunk),
            workspace_bytes: chunk as u64 * per,
            io_bytes,
            total_bytes: weights_bytes + chunk as u64 * per + io_bytes,
        })
    }

    /// FLOPs (2 per multiply-add) of one member on one `res`² crop: the mean over members (rounded down) when
    /// their widths differ, so that `len() · flops_per_crop` is the ensemble's total.
    pub fn flops_per_crop(&self, res: usize) -> u64 {
        (0..self.len()).map(|m| self.member_flops_per_crop(m, res)).sum::<u64>() / self.len().max(1) as u64
    }

    /// FLOPs of member `m` on one `res`² crop (0 for a member index out of range).
    pub fn member_flops_per_crop(&self, m: usize, res: usize) -> u64 {
        self.query.get(m).map_or(0, |q| 2 * (q.encoder_macs(res) + q.decoder_macs(res)))
    }

    /// The widths of member `m` ([`weights::NetShape`]), if it exists.
    pub fn member_shape(&self, m: usize) -> Option<weights::NetShape> {
        self.query.get(m).map(|q| q.shape)
    }

    /// Checks the crops (one square side divisible by 32, known objects, finite inputs) and returns the side.
    fn check_crops(&self, crops: &[Crop]) -> Result<usize> {
        let first = crops.first().ok_or_else(|| Error::invalid("forward", "no crops"))?;
        let res = ((first.input.len() / 3) as f64).sqrt() as usize;
        check_res(res)?;
        for (i, c) in crops.iter().enumerate() {
            if c.input.len() != 3 * res * res {
                return Err(Error::shape(format!("crop {i} input (3×H×W)"), &[3, res, res], &[c.input.len()]));
            }
            if c.object >= self.n_objects {
                return Err(Error::invalid(
                    "object index",
                    format!("crop {i}: {} ≥ {} objects", c.object, self.n_objects),
                ));
            }
            if let Some(j) = c.input.iter().position(|v| !v.is_finite()) {
                return Err(Error::invalid(format!("crop {i} input"), format!("non-finite value at flat index {j}")));
            }
        }
        Ok(res)
    }

    /// The crops' indices grouped by object (stable), so each decoder runs once per run of equal objects, and
    /// their inputs in that order in one upload buffer.
    fn sorted_inputs(ctx: &GpuContext, crops: &[Crop]) -> Result<(Vec<usize>, GpuBuffer<f32>)> {
        let mut order: Vec<usize> = (0..crops.len()).collect();
        order.sort_by_key(|&i| crops[i].object);
        let mut sorted = Vec::with_capacity(crops.iter().map(|c| c.input.len()).sum());
        for &i in &order {
            sorted.extend_from_slice(crops[i].input);
        }
        Ok((order, GpuBuffer::from_slice(ctx, "forward inputs", &sorted)?))
    }

    /// The cached workspace, reallocated when its side differs or its chunk is outside [needed, cap], and the
    /// chunk for `n_crops` crops of side `res`.
    fn workspace_for(
        &self,
        ctx: &GpuContext,
        res: usize,
        n_crops: usize,
    ) -> Result<(std::sync::MutexGuard<'_, Option<Workspace>>, usize)> {
        let cap = self.chunk_cap(ctx, res)?;
        let chunk = cap.min(n_crops);
        let mut guard = self.workspace.lock().unwrap_or_else(|p| p.into_inner());
        if guard.as_ref().is_none_or(|w| w.res != res || w.base_ch != self.base_ch || w.chunk < chunk || w.chunk > cap)
        {
            *guard = None; // free the old one first
            *guard = Some(Workspace::new(ctx, res, chunk, self.base_ch)?);
        }
        self.last_forward_chunks.store(n_crops.div_ceil(chunk), Ordering::Relaxed);
        Ok((guard, chunk))
    }

    /// Records member `m` over the staged crops (CHW, grouped by object: `objects[j]` is staged crop j's), chunk
    /// by chunk through the workspace; after each chunk `sink(enc, start, n)` copies `ws.out` (n head outputs of
    /// staged crops `start..start + n`) where they belong.
    #[allow(clippy::too_many_arguments)]
    fn record_member(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        m: usize,
        ws: &Workspace,
        staged: &GpuBuffer<f32>,
        objects: &[usize],
        chunk: usize,
        sink: &mut dyn FnMut(&mut wgpu::CommandEncoder, usize, usize),
    ) -> Result<()> {
        let net = &self.query[m];
        let in_bytes = (3 * ws.res * ws.res * 4) as u64;
        for start in (0..objects.len()).step_by(chunk) {
            let n = chunk.min(objects.len() - start);
            enc.copy_buffer_to_buffer(
                &staged.buffer,
                start as u64 * in_bytes,
                &ws.input.buffer,
                0,
                n as u64 * in_bytes,
            );
            net.record_encoder(ctx, enc, self.kernel, ws, n)?;
            let mut r = 0;
            while r < n {
                let obj = objects[start + r];
                let len = (r..n).take_while(|&j| objects[start + j] == obj).count();
                net.record_decoder(ctx, enc, self.kernel, ws, obj, r, len)?;
                r += len;
            }
            sink(enc, start, n);
        }
        Ok(())
    }

    /// Runs every member on every crop (all crops of one call share one side). One command encoder; the crops
    /// are split into chunks that fit the workspace budget ([`Self::memory_estimate`]).
    pub fn forward(&self, ctx: &GpuContext, crops: &[Crop]) -> Result<ForwardOutput> {
        let res = self.check_crops(crops)?;
        let per_out = HEAD_CHANNELS * res * res;
        let (order, staged) = Self::sorted_inputs(ctx, crops)?;
        let objects: Vec<usize> = order.iter().map(|&i| crops[i].object).collect();
        let b = crops.len();
        let data = GpuBuffer::<f32>::zeroed(ctx, "member outputs", self.len() * b * per_out)?;
        let (guard, chunk) = self.workspace_for(ctx, res, b)?;
        let ws = guard.as_ref().ok_or_else(|| Error::invalid("workspace", "missing"))?;
        ctx.checked("query-net forward", || -> Result<()> {
            let mut enc = crate::gpu::launch::encoder(ctx, "forward");
            let ob = (per_out * 4) as u64;
            for m in 0..self.len() {
                self.record_member(ctx, &mut enc, m, ws, &staged, &objects, chunk, &mut |enc, start, n| {
                    for j in 0..n {
                        let dst = (m * b + order[start + j]) as u64 * ob;
                        enc.copy_buffer_to_buffer(&ws.out.buffer, j as u64 * ob, &data.buffer, dst, ob);
                    }
                })?;
            }
            ctx.submit([enc.finish()]);
            Ok(())
        })??;
        Ok(ForwardOutput { res, n_crops: b, n_members: self.len(), data })
    }

    /// SurfEmb's 4-rotation test-time ensemble (`infer_cnn`, spec §4.2) on the device, in one command encoder:
    /// each crop rotated by 0°, 90°, 180° and 270° as `utils.rotate_batch` does (src/nets/rotate.wgsl), all
    /// 4B crops through every member, the outputs rotated back and averaged (mask logits and queries alike, not
    /// probabilities). Outputs as [`Self::forward`]'s, B crops per member. The workspace budget applies to 4B crops.
    pub fn forward_rotation_ensemble_device(&self, ctx: &GpuContext, crops: &[Crop]) -> Result<ForwardOutput> {
        let res = self.check_crops(crops)?;
        let b = crops.len();
        let per_out = HEAD_CHANNELS * res * res;
        let (order, staged) = Self::sorted_inputs(ctx, crops)?;
        // Sorted crop s's rotation k is staged crop 4s + k: groups of one object stay contiguous.
        let objects: Vec<usize> = order.iter().flat_map(|&i| [crops[i].object; 4]).collect();
        let rotated = GpuBuffer::<f32>::zeroed(ctx, "rotated inputs", 4 * b * 3 * res * res)?;
        let four = GpuBuffer::<f32>::zeroed(ctx, "rotated outputs", 4 * b * per_out)?;
        let mean = GpuBuffer::<f32>::zeroed(ctx, "rotation mean", b * per_out)?;
        let data = GpuBuffer::<f32>::zeroed(ctx, "member outputs", self.len() * b * per_out)?;
        let (guard, chunk) = self.workspace_for(ctx, res, 4 * b)?;
        let ws = guard.as_ref().ok_or_else(|| Error::invalid("workspace", "missing"))?;
        ctx.checked("rotation-ensemble forward", || -> Result<()> {
            let mut enc = crate::gpu::launch::encoder(ctx, "rotation forward");
            rotate::record_rotate_inputs(ctx, &mut enc, &staged.buffer, &rotated.buffer, 3, res, b, &ctx.work_limits)?;
            let ob = (per_out * 4) as u64;
            for m in 0..self.len() {
                self.record_member(ctx, &mut enc, m, ws, &rotated, &objects, chunk, &mut |enc, start, n| {
                    enc.copy_buffer_to_buffer(&ws.out.buffer, 0, &four.buffer, start as u64 * ob, n as u64 * ob);
                })?;
                rotate::record_rotation_average(ctx, &mut enc, &four.buffer, &mean.buffer, res, b, &ctx.work_limits)?;
                for (s, &i) in order.iter().enumerate() {
                    let dst = (m * b + i) as u64 * ob;
                    enc.copy_buffer_to_buffer(&mean.buffer, s as u64 * ob, &data.buffer, dst, ob);
                }
            }
            ctx.submit([enc.finish()]);
            Ok(())
        })??;
        Ok(ForwardOutput { res, n_crops: b, n_members: self.len(), data })
    }

    /// [`Self::forward_rotation_ensemble_device`], read back: `[member][crop]`.
    pub fn forward_rotation_ensemble(&self, ctx: &GpuContext, crops: &[Crop]) -> Result<Vec<Vec<CropOutput>>> {
        self.forward_rotation_ensemble_device(ctx, crops)?.read(ctx)
    }

    /// Keys of object `obj` for normalised points (n×3), one fresh device buffer (n×12) per member (not cached;
    /// see [`Self::cache_keys`]).
    pub fn keys(&self, ctx: &GpuContext, obj: usize, points: &[f32]) -> Result<Vec<GpuBuffer<f32>>> {
        if obj >= self.n_objects {
            return Err(Error::invalid("object index", format!("{obj} ≥ {} objects", self.n_objects)));
        }
        self.keys.iter().map(|k| k[obj].keys(ctx, self.kernel, points)).collect()
    }

    /// Keys of several (member, object, normalised points n×3) jobs, n×12 each on the host: every pass recorded
    /// into one encoder through shared scratch, one submission, one readback.
    pub fn keys_many(&self, ctx: &GpuContext, jobs: &[KeyJob]) -> Result<Vec<Vec<f32>>> {
        let mut offs = Vec::with_capacity(jobs.len());
        let (mut total, mut n_max, mut width) = (0, 0, weights::EMB_DIM);
        for (j, job) in jobs.iter().enumerate() {
            let net = self.keys.get(job.member).and_then(|k| k.get(job.object)).ok_or_else(|| {
                Error::invalid(
                    format!("key job {j}"),
                    format!(
                        "member {} object {}: ensemble has {} × {}",
                        job.member,
                        job.object,
                        self.len(),
                        self.n_objects
                    ),
                )
            })?;
            let n = key_net::check_points(job.points)?;
            offs.push((total, n));
            total += n * weights::EMB_DIM;
            n_max = n_max.max(n);
            width = width.max(net.width());
        }
        if total == 0 {
            return Ok(jobs.iter().map(|_| Vec::new()).collect());
        }
        let out = GpuBuffer::<f32>::zeroed(ctx, "batched keys", total)?;
        let scratch = key_net::KeyScratch::new(ctx, width, n_max)?;
        let mut enc = crate::gpu::launch::encoder(ctx, "batched keys");
        let mut staged = Vec::new();
        for (job, &(off, n)) in jobs.iter().zip(&offs) {
            if n > 0 {
                let net = &self.keys[job.member][job.object];
                staged.extend(net.record_keys(ctx, &mut enc, self.kernel, job.points, &out, off, &scratch)?);
            }
        }
        let got = crate::gpu::buffer::read_buffers(ctx, enc, &[(&out.buffer, out.bytes())], "batched keys")?;
        drop(staged);
        let all: Vec<f32> = bytemuck::pod_collect_to_vec(&got[0]);
        Ok(offs.iter().map(|&(o, n)| all[o..o + n * weights::EMB_DIM].to_vec()).collect())
    }

    /// Keys of object `obj`'s surface samples (normalised, n×3) for every member, computed once and kept on the
    /// device: a later call with the same points returns the cached buffers (n×12 per member) without running
    /// the key net; other points replace them.
    pub fn cache_keys(&mut self, ctx: &GpuContext, obj: usize, points_normalised: &[f32]) -> Result<&[GpuBuffer<f32>]> {
        if self.key_cache.get(&obj).is_none_or(|c| c.points != points_normalised) {
            let members = self.keys(ctx, obj, points_normalised)?;
            self.key_evaluations += members.len() as u64;
            self.key_cache.insert(obj, CachedKeys { points: points_normalised.to_vec(), members });
        }
        self.key_cache.get(&obj).map(|c| c.members.as_slice()).ok_or_else(|| Error::invalid("key cache", "missing"))
    }

    /// Member `member`'s cached keys of object `obj` (n×12 on the device), if [`Self::cache_keys`] made them.
    pub fn cached_keys(&self, member: usize, obj: usize) -> Option<&GpuBuffer<f32>> {
        self.key_cache.get(&obj).and_then(|c| c.members.get(member))
    }

    /// Member `member`'s cached keys of object `obj`, read to the host: n×12 row-major.
    pub fn read_cached_keys(&self, ctx: &GpuContext, member: usize, obj: usize) -> Result<Vec<f32>> {
        if member >= self.len() {
            return Err(Error::invalid("member index", format!("{member} ≥ {} members", self.len())));
        }
        self.cached_keys(member, obj)
            .ok_or_else(|| {
                Error::invalid("key cache", format!("keys of object {obj} are not cached; call Ensemble::cache_keys"))
            })?
            .read(ctx)
    }

    /// How many per-member key-net evaluations [`Self::cache_keys`] has run (a hit adds none).
    pub fn key_evaluations(&self) -> u64 {
        self.key_evaluations
    }

    /// Frees every cached key buffer.
    pub fn clear_key_cache(&mut self) {
        self.key_cache.clear();
    }
}
