//! The simulated member source: stand-in networks whose outputs are faked from a render at the true pose, kept
//! apart from the engine so the trained-network path reads without it.

use super::{DetectionSkip, Engine};
use crate::Pose;

/// A stand-in for trained networks (there are no trained weights in the repository): each member's query image is
/// its own random smooth key function ([`FourierKeys`](crate::nets::simulated::FourierKeys)) evaluated at
/// the true surface point under each pixel, plus Gaussian noise σ and a fraction of wrong correspondences; mask
/// logits come from the true visible mask. It therefore needs each detection's true pose
/// ([`Detection::gt_pose`](super::Detection::gt_pose)). Results are labelled SIMULATED.
#[derive(Clone, Copy, Debug)]
pub struct SimulatedEnsemble {
    /// Number of members.
    pub members: usize,
    /// Query noise σ (keys have amplitude ~`key_amplitude`).
    pub sigma: f64,
    /// Fraction of object pixels whose query is another surface point's key.
    pub outlier_fraction: f64,
    /// Amplitude of the random keys.
    pub key_amplitude: f64,
    /// Spatial frequency scale of the random keys (per bounding-sphere radius).
    pub key_freq_scale: f64,
    /// Seed of keys and noise.
    pub seed: u64,
}

impl Default for SimulatedEnsemble {
    fn default() -> Self {
        SimulatedEnsemble {
            members: 10,
            sigma: 0.3,
            outlier_fraction: 0.1,
            key_amplitude: 2.5,
            key_freq_scale: 0.8,
            seed: 0,
        }
    }
}

impl Engine<'_> {
    /// Why the simulated source cannot render `obj_id` at its true pose `gt` (a pose the renderer refuses:
    /// its model centre not in front of the camera), as a detection's reason.
    pub(super) fn simulated_pose_problem(&self, obj_id: u32, gt: &Pose) -> std::result::Result<(), DetectionSkip> {
        let Some(o) = self.objects.get(&obj_id) else { return Ok(()) };
        let z_mm = gt.transform_vec(&o.mesh.center_mm).z;
        if z_mm > 0.0 {
            Ok(())
        } else {
            Err(DetectionSkip::TruePoseBehindCamera { z_mm })
        }
    }
}
