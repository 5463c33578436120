//! Why a detection has no ensemble estimate: an enum, so callers match on the case; it displays (and serialises,
//! into run files) as the sentence users read.

use std::fmt;

/// Why a detection was skipped or has no ensemble statistics.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum DetectionSkip {
    /// The box has a non-finite number or a width or height ≤ 0 (for a GT crop: the instance is not visible).
    DegenerateBox(String),
    /// The detection's object is not one of the engine's.
    UnknownObject {
        /// The BOP object id.
        obj_id: u32,
    },
    /// The simulated source needs the detection's true pose and it has none.
    NoTruePose,
    /// The simulated source cannot render the true pose (its model centre is not in front of the camera).
    TruePoseBehindCamera {
        /// The model centre's camera z, mm.
        z_mm: f64,
    },
    /// The crop could not be made (the box lies outside the image…).
    NoCrop(String),
    /// Fewer members gave a pose than the statistics need.
    TooFewMemberPoses {
        /// Members with a pose.
        with_pose: usize,
        /// Members.
        members: usize,
    },
    /// The ensemble statistics failed.
    Statistics(String),
}

impl fmt::Display for DetectionSkip {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            DetectionSkip::DegenerateBox(why) => write!(f, "{why}"),
            DetectionSkip::UnknownObject { obj_id } => write!(f, "obj_id {obj_id} is not one of the engine's objects"),
            DetectionSkip::NoTruePose => write!(f, "the simulated ensemble needs the detection's true pose"),
            DetectionSkip::TruePoseBehindCamera { z_mm } => write!(
                f,
                "the true pose puts the model's centre behind the camera (z = {z_mm:.1} mm): the simulated ensemble \
                 cannot render it"
            ),
            DetectionSkip::NoCrop(why) => write!(f, "no crop: {why}"),
            DetectionSkip::TooFewMemberPoses { with_pose, members } => {
                write!(f, "{with_pose} of {members} members gave a pose: too few for statistics")
            }
            DetectionSkip::Statistics(why) => write!(f, "ensemble statistics: {why}"),
        }
    }
}

impl serde::Serialize for DetectionSkip {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}
