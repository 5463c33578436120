//! What goes into and comes out of the networks: crops, host and device outputs (the layout every later stage
//! reads), and key-net jobs.

use super::weights::HEAD_CHANNELS;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::Result;

/// One crop to run: its object index and its normalised CHW input (3·res² floats).
#[derive(Clone, Copy, Debug)]
pub struct Crop<'a> {
    /// Object index (decoder / head).
    pub object: usize,
    /// Normalised CHW input.
    pub input: &'a [f32],
}

/// One key-net pass of a batch (`Ensemble::keys_many`).
#[derive(Clone, Copy, Debug)]
pub struct KeyJob<'a> {
    /// Member.
    pub member: usize,
    /// Object index.
    pub object: usize,
    /// Normalised points, n×3 row-major.
    pub points: &'a [f32],
}

/// One member's output for one crop, on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct CropOutput {
    /// H×W mask logits, row-major.
    pub mask_logits: Vec<f32>,
    /// H×W×12 queries, pixel-major.
    pub query: Vec<f32>,
}

/// The device outputs of a forward: one buffer, member-major ([`Self::block_offset`]), so the estimator binds every
/// member's output of an image as one storage buffer.
pub struct ForwardOutput {
    /// Crop side.
    pub res: usize,
    /// Crops.
    pub n_crops: usize,
    /// Members.
    pub n_members: usize,
    /// N × B blocks of 13·res² floats (mask plane, then res²×12 queries): member m's crop c at
    /// [`Self::block_offset`]`(m, c)`.
    pub data: GpuBuffer<f32>,
}

impl ForwardOutput {
    /// First f32 of member `m`'s output for crop `c` in [`Self::data`].
    pub fn block_offset(&self, m: usize, c: usize) -> usize {
        (m * self.n_crops + c) * HEAD_CHANNELS * self.res * self.res
    }

    /// Reads everything back: `[member][crop]`.
    pub fn read(&self, ctx: &GpuContext) -> Result<Vec<Vec<CropOutput>>> {
        let p = self.res * self.res;
        let v = self.data.read(ctx)?;
        let blocks: Vec<CropOutput> = v
            .chunks_exact(HEAD_CHANNELS * p)
            .map(|c| CropOutput { mask_logits: c[..p].to_vec(), query: c[p..].to_vec() })
            .collect();
        let mut it = blocks.into_iter();
        Ok((0..self.n_members).map(|_| it.by_ref().take(self.n_crops).collect()).collect())
    }
}
