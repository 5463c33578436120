//! The GPU runtime every kernel stands on: one [`GpuContext`] (instance, adapter, device, queue) chosen once,
//! a [`PipelineCache`] of compiled kernels, typed storage buffers with upload and readback ([`GpuBuffer`]),
//! and work splitting that keeps each dispatch within the device's workgroup-count and binding-size limits
//! ([`split`]). Kernels come from [`shaders`], embedded at compile time.

pub mod buffer;
pub mod context;
pub mod counters;
pub mod fill;
pub mod launch;
pub mod layout;
pub mod pipeline;
pub mod shaders;
pub mod split;

pub use buffer::GpuBuffer;
pub use context::{AdapterReport, GpuContext, WorkLimits};
pub use counters::GpuCounters;
pub use pipeline::PipelineCache;
