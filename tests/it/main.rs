//! The one integration-test binary: every test module shares one GPU device (see gpu_shared.rs).

mod bop_eval;
mod bop_io;
mod calibration;
mod cli;
mod common;
mod debug_view;
mod engine;
mod ensemble;
mod geometry;
mod gpu;
mod gpu_shared;
mod hypotheses;
mod io_models;
mod nets;
mod p3p;
mod render;
mod shaders;
mod synth;
mod uncertainty;
