//! posemble: 6D object pose estimation with calibrated deep-ensemble uncertainty.
//!
//! An [`Engine`] holds the ensemble (trained SurfEmb networks, [`nets`], or a [`SimulatedEnsemble`]) and the
//! prepared objects; [`Engine::estimate`] takes an RGB image, K, 2D detections and optionally depth, and gives per
//! detection the N member poses, the symmetry-aligned mean with standard deviations in every representation
//! ([`ensemble`]), and timings per stage. Stages, in data-flow order: crops ([`geometry`]) → member outputs
//! ([`nets`] or the simulated source) → correspondences ([`correspondence`]) → P3P, scoring, refinement
//! ([`hypotheses`]) → ensemble statistics ([`ensemble`]); over data sets: [`engine::runner`], the BOP metrics
//! ([`bop`]), calibration ([`calibration`]), plots ([`report`]), the debug view ([`debug`]), the benchmark
//! harness ([`mod@bench`]). Underneath: a wgpu runtime ([`gpu`]), I/O ([`io`]), a rasteriser ([`render`]) and
//! synthetic BOP scenes ([`synth`]).
//!
//! Conventions (stated once): x_cam = R·x_model + t; lengths in mm; R and K row-major in files; pixel (u, v)'s
//! centre is at (u, v) (OpenCV); the camera looks along +z with x right and y down.
//!
//! A 3-member ensemble on the shipped LM-O test image. The repository ships no trained weights, so this one is
//! SIMULATED (it fakes the networks from the true pose); with SurfEmb checkpoints, pass
//! `MemberSource::Networks { ensemble: posemble::nets::Networks::load(ctx, &paths, NetsBackend::Auto)?, .. }` instead.
//!
//! ```
//! use posemble::io::{bop::BopDataset, models::ModelSet};
//! use posemble::{gpu::GpuContext, Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
//!
//! let ctx = GpuContext::shared()?;
//! let models = ModelSet::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/models/lmo"))?;
//! let sim = SimulatedEnsemble { members: 3, sigma: 0.1, ..Default::default() };
//! let engine = Engine::new(ctx, &models, MemberSource::Simulated(sim), EngineConfig::quick())?;
//!
//! let scene = BopDataset::open(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/lmo"), "test")?.scene(2)?;
//! let gt = scene.gt.as_ref().unwrap()[&3].iter().find(|g| g.obj_id == 5).unwrap().pose;
//! let det = Detection { obj_id: 5, bbox_xywh_px: [376.0, 226.0, 60.0, 92.0], score: 1.0, gt_pose: Some(gt) };
//! let result = engine.estimate(&scene.read_rgb(3)?, &scene.camera(3)?.k, &[det], None)?;
//!
//! let stats = result.detections[0].ensemble.as_ref().expect("three member poses");
//! let t_std_mm = stats.std.translation_mm;
//! assert!((stats.mean_pose.t_mm - gt.t_mm).norm() < 30.0);
//! println!("t = {:?} ± {t_std_mm:?} mm in {:.2} s", stats.mean_pose.t_mm, result.timings.total_s);
//! # Ok::<(), posemble::Error>(())
//! ```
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
pub mod outputs;
pub mod render;
pub mod report;
pub mod rng;
pub mod synth;
pub mod train;
#[doc(hidden)]
pub mod twins;

pub use engine::{Detection, Engine, EngineConfig, MemberSource, SimulatedEnsemble};
pub use error::{Error, Result};
pub use geometry::{Intrinsics, Mesh, Pose};
