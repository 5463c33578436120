//! Which backend runs the networks: WGSL on the GPU ([`Ensemble`]) or burn on the CPU ([`CpuEnsemble`]).
//! `auto` picks the CPU backend where the adapter itself is a CPU (lavapipe, llvmpipe: WGSL networks there run
//! hundreds of times below the CPU's GEMM rate) and WGSL everywhere else. Both give the same host outputs, so
//! the engine calls [`Networks`] and never asks which it is.

use super::cpu_backend::CpuEnsemble;
use super::{Crop, KeyJob};
use super::{CropOutput, Ensemble, ForwardOutput, MemberWeights};
use crate::gpu::GpuContext;
use crate::Result;

/// The user's choice (`--nets-backend`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetsBackend {
    /// CPU where the adapter is a CPU device, WGSL otherwise.
    #[default]
    Auto,
    /// WGSL compute shaders on the adapter.
    Wgsl,
    /// burn's flex backend on the CPU.
    Cpu,
}

impl NetsBackend {
    /// Parses "auto", "wgsl" or "cpu".
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "auto" => Ok(NetsBackend::Auto),
            "wgsl" => Ok(NetsBackend::Wgsl),
            "cpu" => Ok(NetsBackend::Cpu),
            other => Err(crate::Error::invalid("--nets-backend", format!("{other:?}: must be auto, wgsl or cpu"))),
        }
    }

    /// The backend this choice runs on `ctx`'s adapter: Wgsl or Cpu, never Auto.
    pub fn resolve(self, ctx: &GpuContext) -> NetsBackend {
        match self {
            NetsBackend::Auto if ctx.adapter.get_info().device_type == wgpu::DeviceType::Cpu => NetsBackend::Cpu,
            NetsBackend::Auto => NetsBackend::Wgsl,
            other => other,
        }
    }

    /// "wgsl" or "cpu" ("auto" before [`Self::resolve`]).
    pub fn name(self) -> &'static str {
        match self {
            NetsBackend::Auto => "auto",
            NetsBackend::Wgsl => "wgsl",
            NetsBackend::Cpu => "cpu",
        }
    }
}

/// A forward's outputs where its backend made them.
pub enum MemberOutputs {
    /// WGSL: one device buffer, member-major.
    Device(ForwardOutput),
    /// CPU backend: `[member][crop]` on the host.
    Host(Vec<Vec<CropOutput>>),
}

/// An ensemble's networks on one of the two backends.
// Built once per engine; boxing the WGSL ensemble would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum Networks {
    /// WGSL, weights resident on the device.
    Wgsl(Ensemble),
    /// burn on the CPU.
    Cpu(CpuEnsemble),
}

impl From<Ensemble> for Networks {
    fn from(e: Ensemble) -> Self {
        Networks::Wgsl(e)
    }
}

impl From<CpuEnsemble> for Networks {
    fn from(e: CpuEnsemble) -> Self {
        Networks::Cpu(e)
    }
}

impl Networks {
    /// `members` on the backend `choice` resolves to on `ctx`.
    pub fn new(ctx: &GpuContext, members: &[MemberWeights], choice: NetsBackend) -> Result<Self> {
        Ok(match choice.resolve(ctx) {
            NetsBackend::Cpu => Networks::Cpu(CpuEnsemble::new(members)?),
            _ => Networks::Wgsl(Ensemble::new(ctx, members)?),
        })
    }

    /// Loads member files or folders of them ([`super::weights::member_paths`], [`super::weights::load_member`])
    /// onto the backend `choice` resolves to.
    pub fn load(ctx: &GpuContext, paths: &[impl AsRef<std::path::Path>], choice: NetsBackend) -> Result<Self> {
        let paths = super::weights::member_paths(paths)?;
        let ws = paths.iter().map(super::weights::load_member).collect::<Result<Vec<_>>>()?;
        Self::new(ctx, &ws, choice)
    }

    /// Which backend this is.
    pub fn backend(&self) -> NetsBackend {
        match self {
            Networks::Wgsl(_) => NetsBackend::Wgsl,
            Networks::Cpu(_) => NetsBackend::Cpu,
        }
    }

    /// Members.
    pub fn len(&self) -> usize {
        match self {
            Networks::Wgsl(e) => e.len(),
            Networks::Cpu(e) => e.len(),
        }
    }

    /// True without members.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Objects per member.
    pub fn n_objects(&self) -> usize {
        match self {
            Networks::Wgsl(e) => e.n_objects(),
            Networks::Cpu(e) => e.n_objects(),
        }
    }

    /// Every member on every crop, on the host: `[member][crop]`; with `rotation_ensemble`, SurfEmb's
    /// 4-rotation test-time ensemble.
    pub fn forward_host(
        &self,
        ctx: &GpuContext,
        crops: &[Crop],
        rotation_ensemble: bool,
    ) -> Result<Vec<Vec<CropOutput>>> {
        match (self, rotation_ensemble) {
            (Networks::Wgsl(e), true) => e.forward_rotation_ensemble(ctx, crops),
            (Networks::Wgsl(e), false) => e.forward(ctx, crops)?.read(ctx),
            (Networks::Cpu(e), true) => e.forward_rotation_ensemble(crops),
            (Networks::Cpu(e), false) => e.forward(crops),
        }
    }

    /// Every member on every crop, where the backend leaves them: on the device for WGSL (nothing read back), on
    /// the host for the CPU backend.
    pub fn forward_outputs(&self, ctx: &GpuContext, crops: &[Crop], rotation_ensemble: bool) -> Result<MemberOutputs> {
        Ok(match (self, rotation_ensemble) {
            (Networks::Wgsl(e), true) => MemberOutputs::Device(e.forward_rotation_ensemble_device(ctx, crops)?),
            (Networks::Wgsl(e), false) => MemberOutputs::Device(e.forward(ctx, crops)?),
            (Networks::Cpu(e), true) => MemberOutputs::Host(e.forward_rotation_ensemble(crops)?),
            (Networks::Cpu(e), false) => MemberOutputs::Host(e.forward(crops)?),
        })
    }

    /// Keys of object `obj`'s surface samples (normalised, n×3) for every member, on the host: `[member]` n×12.
    /// The WGSL backend also keeps them in its device cache ([`Ensemble::cache_keys`]).
    pub fn object_keys(&mut self, ctx: &GpuContext, obj: usize, points: &[f32]) -> Result<Vec<Vec<f32>>> {
        match self {
            Networks::Wgsl(e) => {
                e.cache_keys(ctx, obj, points)?;
                (0..e.len()).map(|m| e.read_cached_keys(ctx, m, obj)).collect()
            }
            Networks::Cpu(e) => (0..e.len()).map(|m| e.keys(m, obj, points)).collect(),
        }
    }

    /// Keys of several (member, object, points) jobs, n×12 each: one submission and one readback on WGSL.
    pub fn keys_many(&self, ctx: &GpuContext, jobs: &[KeyJob]) -> Result<Vec<Vec<f32>>> {
        match self {
            Networks::Wgsl(e) => e.keys_many(ctx, jobs),
            Networks::Cpu(e) => jobs.iter().map(|j| e.keys(j.member, j.object, j.points)).collect(),
        }
    }

    /// Member `member`'s keys of object `obj` for normalised points (n×3), not cached: n×12.
    pub fn member_keys(&self, ctx: &GpuContext, member: usize, obj: usize, points: &[f32]) -> Result<Vec<f32>> {
        match self {
            Networks::Wgsl(e) => e.keys[member][obj].keys(ctx, e.kernel, points)?.read(ctx),
            Networks::Cpu(e) => e.keys(member, obj, points),
        }
    }
}
