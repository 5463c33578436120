//! posemble: 6D object pose estimation with calibrated deep-ensemble uncertainty.
//!
//! The ground floor: a GPU runtime on wgpu ([`gpu`]), pose geometry ([`geometry`]), model and BOP dataset I/O
//! ([`io`]), a wgpu rasteriser that renders depth, object coordinates, masks and shaded RGB ([`render`]), and
//! synthetic BOP-format scenes with exact ground truth ([`synth`]). On the CPU: ensemble statistics over member
//! poses ([`ensemble`]), their calibration over a data set ([`calibration`]) and PNG plots ([`report`]).
//!
//! Conventions (stated once): x_cam = R·x_model + t; lengths in mm; R and K row-major in files; pixel (u, v)'s
//! centre is at (u, v) (OpenCV); the camera looks along +z with x right and y down.
//!
//! Render a shipped BOP model at a pose and count its pixels:
//!
//! ```
//! use posemble::render::{GpuMesh, RenderItem, RenderOptions, Renderer};
//! use posemble::{gpu::GpuContext, Intrinsics, Pose};
//!
//! let model = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/lmo/obj_000005.ply");
//! let mesh = posemble::io::models::load_mesh(model)?;
//! let ctx = GpuContext::shared()?;
//! let gpu_mesh = GpuMesh::new(ctx, &mesh, "obj 5")?;
//! let k = Intrinsics::new(572.4114, 573.57043, 325.2611, 242.04899)?;
//! let pose = Pose::from_bop(&[1., 0., 0., 0., -1., 0., 0., 0., -1.], &[0., 0., 900.])?;
//! let item = RenderItem { mesh: &gpu_mesh, pose, instance_id: 1, albedo: [0.8; 3] };
//! let out = Renderer::new(ctx)?.render(ctx, &[item], &k, 640, 480, &RenderOptions::default())?;
//! assert!(out.count(1) > 1000);
//! # Ok::<(), posemble::Error>(())
//! ```
#![deny(missing_docs)]

pub mod bench;
pub mod bop;
pub mod calibration;
pub mod correspondence;
pub mod debug;
pub mod engine;
pub mod ensemble;
mod error;
pub mod geometry;
pub mod gpu;
pub mod hypotheses;
pub mod io;
pub mod nets;
pub mod render;
pub mod report;
pub mod rng;
pub mod synth;

pub use engine::{Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
pub use error::{Error, Result};
pub use geometry::{Intrinsics, Mesh, Pose};
