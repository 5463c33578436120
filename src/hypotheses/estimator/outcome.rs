//! What happened to one (member, detection) item when it has no pose, no refined pose or no depth-refined pose:
//! enums, so callers match on the case; each displays (and serialises, into run files) as the sentence users read.

use std::fmt;

macro_rules! display_as_string {
    ($t:ty) => {
        impl serde::Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                s.collect_str(self)
            }
        }
    };
}

/// Why an item has no best hypothesis.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum NoPose {
    /// The configuration asked for 0 hypotheses.
    NoHypotheses,
    /// Every cell weighs 0 (empty mask or all-zero correspondence weights): nothing can be drawn.
    NoCellWeight,
    /// P3P solved none of the sampled sets.
    NoP3pSolution,
    /// Every solved hypothesis failed the spread, depth-range or facing test.
    AllPruned {
        /// Solved hypotheses.
        solved: usize,
    },
    /// No kept hypothesis projects a surface sample into the grid (every score −∞).
    NoProjection,
}

impl fmt::Display for NoPose {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            NoPose::NoHypotheses => write!(f, "no hypotheses requested"),
            NoPose::NoCellWeight => {
                write!(f, "no cell has sampling weight (empty mask or all-zero correspondence weights)")
            }
            NoPose::NoP3pSolution => write!(f, "P3P found no pose for any sampled set"),
            NoPose::AllPruned { solved } => {
                write!(f, "all {solved} solved hypotheses were pruned (spread, depth range or facing)")
            }
            NoPose::NoProjection => {
                write!(f, "no kept hypothesis projects any surface sample into the grid (score −∞)")
            }
        }
    }
}
display_as_string!(NoPose);

/// Why an item has no refined pose (the hypothesis stands).
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum RefineNote {
    /// The item has no hypothesis to start from.
    NoPose,
    /// The set-up or the optimisation failed (the message says where).
    Skipped(String),
    /// BFGS ended too far from its start to be a local refinement ([`super::local_step_problem`]).
    Rejected(String),
}

impl fmt::Display for RefineNote {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            RefineNote::NoPose => write!(f, "no pose to refine"),
            RefineNote::Skipped(why) => write!(f, "refinement skipped: {why}"),
            RefineNote::Rejected(why) => write!(f, "refinement rejected: {why}"),
        }
    }
}
display_as_string!(RefineNote);

/// Why an item has no depth-refined pose.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum DepthNote {
    /// The detection came without depth.
    NoDepth,
    /// The item has no pose to start from.
    NoPose,
    /// No pixel has weight (the pose is kept, counted as failed).
    NoWeight,
    /// The render or the refinement failed.
    Skipped(String),
}

impl fmt::Display for DepthNote {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            DepthNote::NoDepth => write!(f, "no depth for this detection"),
            DepthNote::NoPose => write!(f, "no pose to refine"),
            DepthNote::NoWeight => write!(f, "no pixel with weight (pose kept, counted as failed)"),
            DepthNote::Skipped(why) => write!(f, "depth refinement skipped: {why}"),
        }
    }
}
display_as_string!(DepthNote);
