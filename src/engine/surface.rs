//! What the engine prepared for one object, for callers that run the estimator on outputs of their own
//! ([`crate::outputs`], the Python binding): the surface samples and normals, each member's keys of them, and each
//! member's key function of arbitrary points (the simulated source's Fourier keys, or the key net).

use super::{normalised_points, Engine, MemberSource};
use crate::geometry::Symmetries;
use crate::{Error, Result};

/// One object's surface as the engine samples and keys it (borrowed from the engine).
#[derive(Clone, Copy, Debug)]
pub struct ObjectSurface<'a> {
    /// The m surface samples (model frame, mm).
    pub points_mm: &'a [[f32; 3]],
    /// Their unit normals.
    pub normals: &'a [[f32; 3]],
    /// Per member: m × 12 keys of `points_mm`.
    pub keys: &'a [Vec<f32>],
    /// Diameter, mm (models_info).
    pub diameter_mm: f64,
    /// Declared symmetries (models_info).
    pub symmetries: &'a Symmetries,
}

impl Engine<'_> {
    /// The surface the engine estimates `obj_id` against; None for an object the engine does not know.
    pub fn object_surface(&self, obj_id: u32) -> Option<ObjectSurface<'_>> {
        self.objects.get(&obj_id).map(|o| ObjectSurface {
            points_mm: &o.points_mm,
            normals: &o.normals,
            keys: &o.keys,
            diameter_mm: o.diameter_mm,
            symmetries: &o.symmetries,
        })
    }

    /// Member `member`'s keys (n × 12) of model-frame points of `obj_id`: what refinement asks of the key
    /// function (the simulated source's Fourier keys, or the member's key net on the normalised points).
    pub fn member_keys(&self, obj_id: u32, member: usize, points_mm: &[[f32; 3]]) -> Result<Vec<f32>> {
        let o = self
            .objects
            .get(&obj_id)
            .ok_or_else(|| Error::invalid("obj_id", format!("{obj_id} is not one of the engine's objects")))?;
        if member >= self.members() {
            return Err(Error::invalid("member", format!("{member} ≥ {} members", self.members())));
        }
        match &self.source {
            MemberSource::Simulated(_) => Ok(o.fourier[member].keys(points_mm)),
            MemberSource::Networks { ensemble, object_index, .. } => {
                let pts = normalised_points(points_mm, o.center_mm, o.radius_mm);
                ensemble.member_keys(self.ctx, member, object_index[&obj_id], &pts)
            }
        }
    }
}
