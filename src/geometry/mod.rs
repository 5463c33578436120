//! Camera and pose geometry: intrinsics, rigid poses (x_cam = R·x_model + t, mm), projection, square crops with
//! their K_crop, rotation representations, symmetry sets, meshes with surface sampling. Pure CPU, f64.

pub mod camera;
pub mod crop;
pub mod diameter;
pub mod mesh;
pub mod pose;
pub mod rotation;
pub mod symmetry;

pub use camera::Intrinsics;
pub use mesh::Mesh;
pub use pose::Pose;
pub use symmetry::{ContinuousSymmetry, Symmetries};
