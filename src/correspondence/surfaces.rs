//! The surfaces every batch of an engine reads, on the device once: all objects' surface samples and normals
//! and every member's keys of them, each in one buffer. Items address them by offset (`Item.point_off`,
//! `Item.key_off`), so a batch of any detections × members uploads no surface data.

use super::EMB_DIM;
use crate::gpu::{GpuBuffer, GpuContext};
use crate::{Error, Result};

/// One object's host data for a [`SurfaceSet`].
pub struct SurfaceInput<'a> {
    /// The m surface samples, model frame, mm.
    pub points_mm: &'a [[f32; 3]],
    /// Their unit normals.
    pub normals: &'a [[f32; 3]],
    /// Per member, m × 12 keys of the samples.
    pub keys: Vec<&'a [f32]>,
}

/// Surface samples, normals and keys of several objects and members, on the device.
pub struct SurfaceSet {
    /// (x, y, z, 0) per sample, objects one after another.
    pub points: GpuBuffer<[f32; 4]>,
    /// Unit normals, as `points`.
    pub normals: GpuBuffer<[f32; 4]>,
    /// 12 f32 per key: object 0's members 0..N, then object 1's, …
    pub keys: GpuBuffer<f32>,
    /// Per object: (first sample, m, first key of member 0).
    offsets: Vec<(usize, usize, usize)>,
    members: usize,
}

impl SurfaceSet {
    /// Validates and uploads `objects` (every object needs the same number of members, at least one).
    pub fn new(ctx: &GpuContext, objects: &[SurfaceInput]) -> Result<Self> {
        let members = objects.first().map_or(0, |o| o.keys.len());
        let (mut pts, mut nrm, mut keys, mut offsets) = (vec![], vec![], vec![], vec![]);
        for (oi, o) in objects.iter().enumerate() {
            let m = o.points_mm.len();
            let what = |f: &str| format!("surface set object {oi} {f}");
            if m == 0 {
                return Err(Error::invalid(what("surface samples"), "no samples (m = 0)"));
            }
            if o.normals.len() != m {
                return Err(Error::shape(what("normals"), &[m, 3], &[o.normals.len()]));
            }
            if o.keys.len() != members || members == 0 {
                return Err(Error::shape(what("members"), &[members.max(1)], &[o.keys.len()]));
            }
            if let Some(j) = o.points_mm.iter().chain(o.normals).position(|p| !p.iter().all(|v| v.is_finite())) {
                return Err(Error::invalid(what("points/normals"), format!("non-finite value at sample {}", j % m)));
            }
            offsets.push((pts.len(), m, keys.len() / EMB_DIM));
            pts.extend(o.points_mm.iter().map(|p| [p[0], p[1], p[2], 0.0]));
            nrm.extend(o.normals.iter().map(|p| [p[0], p[1], p[2], 0.0]));
            for (mi, k) in o.keys.iter().enumerate() {
                if k.len() != m * EMB_DIM {
                    return Err(Error::shape(what(&format!("member {mi} keys")), &[m, EMB_DIM], &[k.len()]));
                }
                if let Some(j) = k.iter().position(|v| !v.is_finite()) {
                    return Err(Error::invalid(what(&format!("member {mi} keys")), format!("non-finite at {j}")));
                }
                keys.extend_from_slice(k);
            }
        }
        Ok(SurfaceSet {
            points: GpuBuffer::from_slice(ctx, "surface points", &pts)?,
            normals: GpuBuffer::from_slice(ctx, "surface normals", &nrm)?,
            keys: GpuBuffer::from_slice(ctx, "surface keys", &keys)?,
            offsets,
            members,
        })
    }

    /// Objects.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    /// True without objects.
    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// Members per object.
    pub fn members(&self) -> usize {
        self.members
    }

    /// (first sample, m, first key) of `object`'s `member`, or an error naming the index out of range.
    pub fn offsets(&self, object: usize, member: usize) -> Result<(usize, usize, usize)> {
        let &(p, m, k) = self
            .offsets
            .get(object)
            .ok_or_else(|| Error::invalid("surface set object", format!("{object} of {}", self.offsets.len())))?;
        if member >= self.members {
            return Err(Error::invalid("surface set member", format!("{member} of {}", self.members)));
        }
        Ok((p, m, k + member * m))
    }
}
