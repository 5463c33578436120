//! Reading and writing what the engine consumes and produces: meshes (PLY, OBJ), models_info.json with
//! symmetries, BOP datasets (cameras, GT, GT info, targets, images, depth, masks), default detections, BOP19
//! results CSV, and .npy arrays.

pub mod bop;
pub mod detections;
pub(crate) mod json_strict;
pub mod models;
pub mod models_info;
pub mod npy;
pub mod obj;
pub mod ply;
pub mod results_csv;

pub use models_info::ModelInfo;
