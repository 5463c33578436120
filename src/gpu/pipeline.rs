//! Compiled compute pipelines, built once per context and shared (wgpu's `repeated_compute` pattern).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// A compute pipeline with the bind-group layout it was built with.
pub struct Kernel {
    /// The pipeline.
    pub pipeline: wgpu::ComputePipeline,
    /// Layout of bind group 0.
    pub layout: wgpu::BindGroupLayout,
}

/// Kernels by name; the first request compiles, later ones reuse.
#[derive(Default)]
pub struct PipelineCache {
    kernels: Mutex<HashMap<&'static str, Arc<Kernel>>>,
}

/// What a kernel binds in group 0, in binding order.
#[derive(Clone, Copy, Debug)]
pub enum Binding {
    /// A read-only storage buffer.
    StorageRead,
    /// A read-write storage buffer.
    StorageReadWrite,
    /// A uniform buffer.
    Uniform,
}

impl PipelineCache {
    /// The kernel `name`, compiling `source`'s `entry` with an explicit layout the first time. `source` is a
    /// kernel file as embedded (its `// requires:` files are prepended here, on a miss only, by
    /// [`crate::gpu::shaders::resolve`]).
    pub fn kernel(
        &self,
        device: &wgpu::Device,
        name: &'static str,
        source: &str,
        entry: &str,
        bindings: &[Binding],
    ) -> Arc<Kernel> {
        let mut map = self.kernels.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(k) = map.get(name) {
            return k.clone();
        }
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match b {
                        Binding::StorageRead => wgpu::BufferBindingType::Storage { read_only: true },
                        Binding::StorageReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                        Binding::Uniform => wgpu::BufferBindingType::Uniform,
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let layout =
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(name), entries: &entries });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(name),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(name),
            source: wgpu::ShaderSource::Wgsl(crate::gpu::shaders::resolve(source).into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(name),
            layout: Some(&pl),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        let k = Arc::new(Kernel { pipeline, layout });
        map.insert(name, k.clone());
        k
    }

    /// How many kernels are compiled (tests check reuse).
    pub fn len(&self) -> usize {
        self.kernels.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// True when nothing is compiled yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
