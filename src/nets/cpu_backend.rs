//! The CPU inference backend: the ensemble's networks (both nets, SurfEmb's 4-rotation test-time ensemble, the
//! key cache's work) run through burn's `flex` CPU backend ([`super::burn_net`]) instead of WGSL. It exists
//! because a CPU "GPU" (lavapipe/llvmpipe) runs the WGSL networks at well under 1 GFLOP/s, while this path
//! runs them as multithreaded GEMMs. Same inputs and outputs as [`super::Ensemble`]'s host-side calls, so the
//! engine only chooses ([`super::Networks`]); everything after the networks stays where it is.

use super::burn_net::{to_vec, BurnMember, FoldedMember};
use super::cpu::{rotate_inputs, rotation_average};
use super::weights::{load_member, MemberWeights, NetShape, EMB_DIM, HEAD_CHANNELS};
use super::{Crop, CropOutput};
use crate::{Error, Result};
use burn::tensor::{Device, Tensor, TensorData};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Crops per forward call: bounds the live activations (≈ 100 MB per 224² crop at w = 1).
pub const CPU_CHUNK_CROPS: usize = 8;

/// N members on the CPU: each as loaded (its key nets) and with its BatchNorms folded into the convolutions
/// (its query net; [`FoldedMember`], computed once here).
pub struct CpuEnsemble {
    members: Vec<BurnMember>,
    folded: Vec<FoldedMember>,
    member_threads: usize,
}

/// Members run at once by default: two, so that one member's single-threaded stretches inside burn-flex's
/// convolution (its NHWC copy and weight re-layout) overlap the other's multithreaded GEMMs.
pub const CPU_MEMBER_THREADS: usize = 2;

impl CpuEnsemble {
    /// The members, converted once. Errors: no members, members with different object counts, or a member
    /// whose tensors do not form a network.
    pub fn new(members: &[MemberWeights]) -> Result<Self> {
        let first = members.first().ok_or_else(|| Error::invalid("cpu ensemble", "no members"))?;
        if let Some((i, m)) = members.iter().enumerate().find(|(_, m)| m.n_objects() != first.n_objects()) {
            return Err(Error::invalid(
                format!("member {i}"),
                format!("{} objects, member 0 has {}", m.n_objects(), first.n_objects()),
            ));
        }
        let device = Device::flex();
        let members: Vec<BurnMember> =
            members.iter().map(|m| BurnMember::from_weights(m, &device)).collect::<Result<_>>()?;
        let folded = members.iter().map(FoldedMember::new).collect::<Result<_>>()?;
        Ok(CpuEnsemble { members, folded, member_threads: CPU_MEMBER_THREADS })
    }

    /// Loads members from files or folders of them ([`load_member`]: safetensors or SurfEmb `.ckpt`).
    pub fn load(paths: &[impl AsRef<Path>]) -> Result<Self> {
        let ws = super::weights::member_paths(paths)?.iter().map(load_member).collect::<Result<Vec<_>>>()?;
        Self::new(&ws)
    }

    /// Runs up to `n` (≥ 1) members at once (default [`CPU_MEMBER_THREADS`]); the outputs do not depend on it.
    pub fn with_member_threads(mut self, n: usize) -> Self {
        self.member_threads = n.max(1);
        self
    }

    /// Members.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// True without members (never, after [`Self::new`]).
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Objects per member.
    pub fn n_objects(&self) -> usize {
        self.members[0].n_objects()
    }

    /// Member `m`'s widths.
    pub fn member_shape(&self, m: usize) -> Option<NetShape> {
        self.members.get(m).map(|x| x.shape())
    }

    /// Runs every member on every crop (one side for all): `[member][crop]`, laid out as
    /// [`super::ForwardOutput::read`] gives them (mask plane, then H×W×12 queries pixel-major).
    pub fn forward(&self, crops: &[Crop]) -> Result<Vec<Vec<CropOutput>>> {
        let res = check_crops(crops)?;
        let inputs: Vec<&[f32]> = crops.iter().map(|c| c.input).collect();
        let objects: Vec<usize> = crops.iter().map(|c| c.object).collect();
        self.per_member(|m| run_member(m, &inputs, &objects, res))
    }

    /// `f` on every member, up to `member_threads` at once, in member order.
    fn per_member<T: Send>(&self, f: impl Fn(&FoldedMember) -> Result<T> + Sync) -> Result<Vec<T>> {
        let n = self.folded.len();
        let workers = self.member_threads.min(n);
        if workers <= 1 {
            return self.folded.iter().map(f).collect();
        }
        let next = AtomicUsize::new(0);
        let mut slots: Vec<Option<Result<T>>> = (0..n).map(|_| None).collect();
        let done = std::thread::scope(|s| {
            let handles: Vec<_> = (0..workers)
                .map(|_| {
                    s.spawn(|| {
                        let mut got = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            if i >= n {
                                return got;
                            }
                            got.push((i, f(&self.folded[i])));
                        }
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join()).collect::<Vec<_>>()
        });
        for got in done {
            let got = got.map_err(|_| Error::invalid("cpu ensemble", "a member's forward thread panicked"))?;
            for (i, r) in got {
                slots[i] = Some(r);
            }
        }
        slots.into_iter().map(|r| r.unwrap_or_else(|| unreachable!("every member ran"))).collect()
    }

    /// SurfEmb's 4-rotation test-time ensemble: each crop at 0°, 90°, 180°, 270° through every member, the
    /// outputs rotated back and averaged (mask logits and queries alike), exactly as the WGSL path and
    /// [`super::cpu::rotation_average`] define it.
    pub fn forward_rotation_ensemble(&self, crops: &[Crop]) -> Result<Vec<Vec<CropOutput>>> {
        let res = check_crops(crops)?;
        let p = res * res;
        let rotated: Vec<Vec<f32>> = crops.iter().map(|c| rotate_inputs(c.input, 3, res)).collect();
        let inputs: Vec<&[f32]> = rotated.iter().flat_map(|r| r.chunks_exact(3 * p)).collect();
        let objects: Vec<usize> = crops.iter().flat_map(|c| [c.object; 4]).collect();
        self.per_member(|m| {
            let outs = run_member(m, &inputs, &objects, res)?;
            let flat: Vec<f32> = outs.iter().flat_map(|o| o.mask_logits.iter().chain(&o.query).copied()).collect();
            let avg = rotation_average(&flat, res);
            Ok(avg
                .chunks_exact(HEAD_CHANNELS * p)
                .map(|c| CropOutput {
                    mask_logits: c[..p].iter().map(|&v| v as f32).collect(),
                    query: c[p..].iter().map(|&v| v as f32).collect(),
                })
                .collect())
        })
    }

    /// Member `member`'s keys of object `obj` for normalised points (n×3 row-major): n×12 row-major.
    pub fn keys(&self, member: usize, obj: usize, points: &[f32]) -> Result<Vec<f32>> {
        let m = self
            .members
            .get(member)
            .ok_or_else(|| Error::invalid("member index", format!("{member} ≥ {} members", self.members.len())))?;
        if points.len() % 3 != 0 {
            return Err(Error::invalid("key points", format!("{} floats is not n×3", points.len())));
        }
        let n = points.len() / 3;
        if n == 0 {
            return Ok(Vec::new());
        }
        let x = Tensor::<1>::from_data(TensorData::new(points.to_vec(), [n * 3]), m.device()).reshape([n, 3]);
        let k = to_vec(&m.keys(obj, x)?)?;
        debug_assert_eq!(k.len(), n * EMB_DIM);
        Ok(k)
    }
}

fn check_crops(crops: &[Crop]) -> Result<usize> {
    let first = crops.first().ok_or_else(|| Error::invalid("crops", "none"))?;
    let res = ((first.input.len() / 3) as f64).sqrt() as usize;
    for (i, c) in crops.iter().enumerate() {
        if c.input.len() != 3 * res * res || res == 0 || res % 32 != 0 {
            return Err(Error::invalid(
                format!("crop {i}"),
                format!("{} floats: every crop must be 3×res² with one res divisible by 32", c.input.len()),
            ));
        }
        if let Some(j) = c.input.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("crop {i}"), format!("non-finite input {} at index {j}", c.input[j])));
        }
    }
    Ok(res)
}

/// One member over all inputs, in chunks of [`CPU_CHUNK_CROPS`].
fn run_member(m: &FoldedMember, inputs: &[&[f32]], objects: &[usize], res: usize) -> Result<Vec<CropOutput>> {
    let p = res * res;
    let mut out = Vec::with_capacity(inputs.len());
    for (chunk, objs) in inputs.chunks(CPU_CHUNK_CROPS).zip(objects.chunks(CPU_CHUNK_CROPS)) {
        let b = chunk.len();
        let data: Vec<f32> = chunk.iter().flat_map(|x| x.iter().copied()).collect();
        let x = Tensor::<1>::from_data(TensorData::new(data, [b * 3 * p]), m.device()).reshape([b, 3, res, res]);
        let y = m.forward(x, objs)?;
        let mask = to_vec(&y.clone().narrow(1, 0, 1))?;
        let query = to_vec(&y.narrow(1, 1, EMB_DIM).permute([0, 2, 3, 1]))?;
        for i in 0..b {
            out.push(CropOutput {
                mask_logits: mask[i * p..(i + 1) * p].to_vec(),
                query: query[i * p * EMB_DIM..(i + 1) * p * EMB_DIM].to_vec(),
            });
        }
    }
    Ok(out)
}
