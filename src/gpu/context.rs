//! Adapter choice and the device: a hardware adapter when there is one, else Mesa lavapipe;
//! `POSEMBLE_ADAPTER=<substring>` forces one. The device gets the adapter's own limits.

use crate::{Error, Result};
use std::sync::{Arc, Mutex, OnceLock};

/// The default memory budget of one render or depth batch (device textures and buffers plus the host copies of
/// the readback), bytes: 2 GiB. wgpu cannot query free device memory, and a lavapipe "device" is host memory, so
/// the budget keeps a render from growing into an allocation abort; `POSEMBLE_GPU_BUDGET_MIB` overrides it.
pub const DEFAULT_MEMORY_BUDGET_BYTES: u64 = 2 << 30;

/// The environment variable that overrides [`DEFAULT_MEMORY_BUDGET_BYTES`] (MiB, 1..=1 048 576).
pub const MEMORY_BUDGET_ENV: &str = "POSEMBLE_GPU_BUDGET_MIB";

/// The limits the splitting code obeys. They start as the device's and may be lowered (tests use that to run
/// the split path on small inputs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WorkLimits {
    /// Largest storage-buffer binding, bytes.
    pub max_binding_bytes: u64,
    /// Largest workgroup count along one dispatch dimension.
    pub max_workgroups_per_dim: u32,
    /// Alignment of a storage-buffer binding's offset, bytes.
    pub binding_offset_alignment: u32,
}

/// What `posemble info` reports about the chosen adapter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterReport {
    /// Adapter name, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)".
    pub name: String,
    /// Backend, e.g. "Vulkan".
    pub backend: String,
    /// Device type, e.g. "Cpu" or "DiscreteGpu".
    pub device_type: String,
    /// Driver and its version.
    pub driver: String,
    /// Driver details.
    pub driver_info: String,
    /// Every adapter that was found, by name.
    pub adapters_found: Vec<String>,
    /// The limits that matter to posemble's kernels.
    pub limits: serde_json::Value,
    /// Optional features the device was created with.
    pub features: Vec<String>,
}

/// One GPU: instance, adapter, device and queue.
pub struct GpuContext {
    /// The wgpu instance.
    pub instance: wgpu::Instance,
    /// The chosen adapter.
    pub adapter: wgpu::Adapter,
    /// The device, created with the adapter's own limits.
    pub device: wgpu::Device,
    /// Its queue; crate-internal so that every submission and upload goes through the counted methods
    /// ([`GpuContext::submit`], [`GpuContext::write_buffer`]).
    pub(crate) queue: wgpu::Queue,
    /// The adapter's description.
    pub info: wgpu::AdapterInfo,
    /// The splitting limits (initially the device's).
    pub work_limits: WorkLimits,
    /// Compiled pipelines, built once per context.
    pub pipelines: super::PipelineCache,
    /// Most bytes one render or depth batch may take ([`GpuContext::check_memory`]).
    pub memory_budget_bytes: u64,
    adapters_found: Vec<String>,
    /// Errors no error scope caught (wgpu's default handler would panic on them); [`GpuContext::checked`] turns
    /// them into errors.
    uncaptured: Arc<Mutex<Vec<String>>>,
    counters: super::counters::TransferCounters,
}

const INSTALL_HINT: &str = "install Mesa's CPU Vulkan driver (lavapipe): \
    `sudo apt-get install -y mesa-vulkan-drivers libvulkan1` on Debian/Ubuntu";

fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

impl GpuContext {
    /// Creates a context on the best adapter (or the one `POSEMBLE_ADAPTER` names).
    pub fn new() -> Result<Self> {
        pollster::block_on(Self::new_async(std::env::var("POSEMBLE_ADAPTER").ok().as_deref()))
    }

    /// The process-wide shared context (tests and the CLI use one device).
    pub fn shared() -> Result<&'static GpuContext> {
        static CTX: OnceLock<std::result::Result<GpuContext, String>> = OnceLock::new();
        CTX.get_or_init(|| GpuContext::new().map_err(|e| e.to_string()))
            .as_ref()
            .map_err(|e| Error::NoAdapter(e.clone()))
    }

    /// Creates a context; `want` is a case-insensitive substring of the adapter name.
    pub async fn new_async(want: Option<&str>) -> Result<Self> {
        let desc = wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        }
        .with_env();
        let instance = wgpu::Instance::new(desc);
        let mut adapters = instance.enumerate_adapters(wgpu::Backends::all()).await;
        let adapters_found: Vec<String> = adapters
            .iter()
            .map(|a| format!("{} ({:?}, {:?})", a.get_info().name, a.get_info().device_type, a.get_info().backend))
            .collect();
        if adapters.is_empty() {
            return Err(Error::NoAdapter(format!("wgpu found no Vulkan adapter; {INSTALL_HINT}")));
        }
        let idx = match want.filter(|w| !w.is_empty()) {
            Some(w) => {
                let w_lc = w.to_lowercase();
                adapters.iter().position(|a| a.get_info().name.to_lowercase().contains(&w_lc)).ok_or_else(|| {
                    Error::NoAdapter(format!("POSEMBLE_ADAPTER={w:?} matches none of: {}", adapters_found.join("; ")))
                })?
            }
            None => (0..adapters.len()).min_by_key(|&i| rank(adapters[i].get_info().device_type)).unwrap_or(0),
        };
        let adapter = adapters.swap_remove(idx);
        let info = adapter.get_info();
        let optional = wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::SHADER_F16 | wgpu::Features::SUBGROUP;
        let limits = adapter.limits();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("posemble device"),
                required_features: adapter.features() & optional,
                required_limits: limits.clone(),
                ..Default::default()
            })
            .await
            .map_err(|e| Error::gpu("request_device", format!("{} on {}: {e}", info.name, info.backend)))?;
        // wgpu's default handler panics on an error outside every scope; record it instead, so the next
        // `checked` call reports it.
        let uncaptured: Arc<Mutex<Vec<String>>> = Arc::default();
        let sink = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            log::error!("uncaptured wgpu error: {e}");
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        let work_limits = WorkLimits {
            max_binding_bytes: limits.max_storage_buffer_binding_size.min(limits.max_buffer_size),
            max_workgroups_per_dim: limits.max_compute_workgroups_per_dimension,
            binding_offset_alignment: limits.min_storage_buffer_offset_alignment,
        };
        Ok(GpuContext {
            instance,
            adapter,
            device,
            queue,
            info,
            work_limits,
            pipelines: super::PipelineCache::default(),
            memory_budget_bytes: memory_budget_from_env()?,
            adapters_found,
            uncaptured,
            counters: Default::default(),
        })
    }

    /// The same device with lower splitting limits: for tests of the split path.
    pub fn with_work_limits(&self, limits: WorkLimits) -> WorkLimits {
        WorkLimits {
            max_binding_bytes: limits.max_binding_bytes.min(self.work_limits.max_binding_bytes),
            max_workgroups_per_dim: limits.max_workgroups_per_dim.min(self.work_limits.max_workgroups_per_dim),
            binding_offset_alignment: limits.binding_offset_alignment.max(self.work_limits.binding_offset_alignment),
        }
    }

    /// A report of the adapter and the limits that matter, for `posemble info`.
    pub fn report(&self) -> AdapterReport {
        let l = self.device.limits();
        AdapterReport {
            name: self.info.name.clone(),
            backend: format!("{:?}", self.info.backend),
            device_type: format!("{:?}", self.info.device_type),
            driver: self.info.driver.clone(),
            driver_info: self.info.driver_info.clone(),
            adapters_found: self.adapters_found.clone(),
            limits: serde_json::json!({
                "max_storage_buffer_binding_size": l.max_storage_buffer_binding_size,
                "max_buffer_size": l.max_buffer_size,
                "max_compute_workgroups_per_dimension": l.max_compute_workgroups_per_dimension,
                "max_compute_invocations_per_workgroup": l.max_compute_invocations_per_workgroup,
                "max_compute_workgroup_size": [l.max_compute_workgroup_size_x, l.max_compute_workgroup_size_y, l.max_compute_workgroup_size_z],
                "max_compute_workgroup_storage_size": l.max_compute_workgroup_storage_size,
                "max_storage_buffers_per_shader_stage": l.max_storage_buffers_per_shader_stage,
                "min_storage_buffer_offset_alignment": l.min_storage_buffer_offset_alignment,
                "max_texture_dimension_2d": l.max_texture_dimension_2d,
                "subgroup_size": [self.info.subgroup_min_size, self.info.subgroup_max_size],
            }),
            features: self.device.features().iter_names().map(|(n, _)| n.to_string()).collect(),
        }
    }

    /// Submits `commands` (counted in [`GpuContext::counters`]). All stage code submits through here.
    pub fn submit(&self, commands: impl IntoIterator<Item = wgpu::CommandBuffer>) {
        self.counters.submitted();
        self.queue.submit(commands);
    }

    /// `queue.write_buffer`, counted as an upload.
    pub fn write_buffer(&self, buffer: &wgpu::Buffer, offset_bytes: u64, data: &[u8]) {
        self.counters.uploaded(data.len() as u64);
        self.queue.write_buffer(buffer, offset_bytes, data);
    }

    /// A buffer created with `contents`, counted as an upload.
    pub fn buffer_init(&self, label: &str, contents: &[u8], usage: wgpu::BufferUsages) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        self.counters.uploaded(contents.len() as u64);
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage })
    }

    /// Records one readback of `bytes` (called by every map of a staging buffer).
    pub(crate) fn count_readback(&self, bytes: u64) {
        self.counters.read_back(bytes);
    }

    /// The context's transfer totals so far; take the difference of two snapshots with [`GpuCounters::since`](super::GpuCounters::since).
    pub fn counters(&self) -> super::GpuCounters {
        self.counters.snapshot()
    }

    /// Submits nothing new and waits until the queue is idle.
    pub fn wait(&self) -> Result<()> {
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| Error::gpu("poll", e.to_string()))?;
        Ok(())
    }

    /// Runs `f` inside a validation and an out-of-memory error scope and turns either error (or one that no
    /// scope caught since the last call) into `Error::Gpu` naming `op`.
    pub fn checked<T>(&self, op: &str, f: impl FnOnce() -> T) -> Result<T> {
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let out = f();
        // Scopes pop in reverse order of pushing.
        let oom_err = pollster::block_on(oom.pop());
        let validation_err = pollster::block_on(validation.pop());
        if let Some(e) = oom_err {
            return Err(Error::gpu(
                op,
                format!(
                    "out of GPU memory ({e}); the memory budget is {} ({MEMORY_BUDGET_ENV} lowers it)",
                    human_bytes(self.memory_budget_bytes)
                ),
            ));
        }
        if let Some(e) = validation_err {
            return Err(Error::gpu(op, e.to_string()));
        }
        let earlier: Vec<String> = self.uncaptured.lock().map(|mut v| std::mem::take(&mut *v)).unwrap_or_default();
        if !earlier.is_empty() {
            return Err(Error::gpu(op, format!("an earlier GPU operation failed: {}", earlier.join("; "))));
        }
        Ok(out)
    }

    /// Refuses work that needs more than [`GpuContext::memory_budget_bytes`], before anything is allocated:
    /// `what` names the work (e.g. "render size 8192×8192"), `bytes` is what it needs (None when that overflows
    /// u64), `detail` says what the bytes are.
    pub fn check_memory(&self, what: &str, bytes: Option<u64>, detail: &str) -> Result<()> {
        match bytes {
            Some(b) if b <= self.memory_budget_bytes => Ok(()),
            _ => Err(Error::invalid(
                what,
                format!(
                    "needs {} ({detail}), more than the GPU memory budget of {} (set {MEMORY_BUDGET_ENV} to change it)",
                    bytes.map_or("more than 2^64 bytes".to_string(), human_bytes),
                    human_bytes(self.memory_budget_bytes)
                ),
            )),
        }
    }
}

/// `bytes` as "N bytes (X.Y GiB)" or "(X.Y MiB)".
pub fn human_bytes(bytes: u64) -> String {
    let (v, unit) = if bytes >= 1 << 30 {
        (bytes as f64 / (1u64 << 30) as f64, "GiB")
    } else {
        (bytes as f64 / (1u64 << 20) as f64, "MiB")
    };
    format!("{bytes} bytes ({v:.1} {unit})")
}

/// [`DEFAULT_MEMORY_BUDGET_BYTES`], or `POSEMBLE_GPU_BUDGET_MIB` when set (1..=1 048 576 MiB, i.e. up to 1 TiB).
fn memory_budget_from_env() -> Result<u64> {
    match std::env::var(MEMORY_BUDGET_ENV) {
        Err(_) => Ok(DEFAULT_MEMORY_BUDGET_BYTES),
        Ok(s) => match s.trim().parse::<u64>() {
            Ok(mib) if (1..=1 << 20).contains(&mib) => Ok(mib << 20),
            _ => {
                Err(Error::invalid(MEMORY_BUDGET_ENV, format!("{s:?}: expected a whole number of MiB in 1..=1048576")))
            }
        },
    }
}
