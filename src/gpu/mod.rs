//! The GPU runtime: adapter choice, the device, tensors, the pipeline cache, recorded dispatches and timing.
//!
//! Work is prepared once as [`Kernel`]s (pipeline + bind group + grid) and then recorded, many per
//! command buffer, with [`Gpu::run`]; nothing on that path creates pipelines or bind groups.

mod disk_cache;
mod kernel;
mod memory;
mod params;
mod pipeline;
mod pool;
mod tensor;

pub use crate::shader_params;
pub use disk_cache::{PipelineCacheSetting, CACHE_DIR_ENV};
pub use kernel::{split_grid, Flops, Grid, Kernel, KernelTime, TimedRun};
pub use memory::{Allocation, MemoryReport, MemoryScope};
pub use params::{ParamsField, ParamsLayout, ShaderParams};
pub use pipeline::{PipelineCacheInfo, Shader, ACTIVATION};
pub use pool::{ActivationPool, PoolSummary};
pub use tensor::{DType, Element, Readback, Tensor};

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::error::{Error, Result};
use pipeline::PipelineCache;

/// Counters of one [`Gpu`]: submissions, host waits and the bytes of live storage tensors (with
/// each live buffer's scope label, see [`Gpu::scope`]).
#[derive(Debug, Default)]
pub(crate) struct Stats {
    pub submissions: AtomicU64,
    pub syncs: AtomicU64,
    pub live_bytes: AtomicU64,
    pub peak_bytes: AtomicU64,
    pub ledger: std::sync::Mutex<memory::Ledger>,
}

/// A snapshot of [`Gpu::counters`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuCounters {
    /// Command buffers submitted (kernel runs, downloads' copies).
    pub submissions: u64,
    /// Times the host waited for the device: every [`Gpu::sync`], so every download.
    pub syncs: u64,
    /// Bytes of the storage buffers alive now (tensors, download staging excluded).
    pub live_bytes: u64,
    /// The most `live_bytes` ever reached (since [`Gpu::reset_peak`]).
    pub peak_bytes: u64,
}

impl std::ops::Sub for GpuCounters {
    type Output = GpuCounters;
    /// The submissions and syncs between two snapshots (the later's memory figures kept).
    fn sub(self, earlier: GpuCounters) -> GpuCounters {
        GpuCounters { submissions: self.submissions - earlier.submissions, syncs: self.syncs - earlier.syncs, ..self }
    }
}

/// Environment variable that picks an adapter by (case-insensitive) substring of its name.
pub const ADAPTER_ENV: &str = "BEVDILATION_ADAPTER";

/// How to open the GPU.
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Substring of the adapter name to require; `None` reads [`ADAPTER_ENV`], then prefers
    /// discrete > integrated > virtual > CPU.
    pub adapter: Option<String>,
    /// Optional features not to request even when the adapter has them (to exercise the portable paths).
    pub disable: wgpu::Features,
    /// Where compiled pipelines persist between processes (Vulkan only).
    pub pipeline_cache: PipelineCacheSetting,
}

/// An open GPU device with its queue, capabilities and pipeline cache.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    features: wgpu::Features,
    limits: wgpu::Limits,
    subgroup_size: Option<u32>,
    pipelines: PipelineCache,
    stats: Arc<Stats>,
    pool: pool::PoolSlot,
}

/// Features used when present; everything also runs without them.
const OPTIONAL_FEATURES: wgpu::Features =
    wgpu::Features::SUBGROUP.union(wgpu::Features::TIMESTAMP_QUERY).union(wgpu::Features::SHADER_F16);

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::PRIMARY;
    // Validation layers are not wanted in an inference engine; wgpu's own validation stays on.
    desc.flags = wgpu::InstanceFlags::empty();
    wgpu::Instance::new(desc.with_env())
}

fn type_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

impl Gpu {
    /// Opens the preferred adapter (see [`GpuOptions`]).
    pub fn new() -> Result<Gpu> {
        Gpu::with_options(&GpuOptions::default())
    }

    /// Every adapter wgpu can see, in preference order.
    pub fn adapters() -> Vec<wgpu::AdapterInfo> {
        let mut all: Vec<_> = pollster::block_on(instance().enumerate_adapters(wgpu::Backends::PRIMARY))
            .into_iter()
            .map(|a| a.get_info())
            .collect();
        all.sort_by_key(|i| type_rank(i.device_type));
        all
    }

    pub fn with_options(opts: &GpuOptions) -> Result<Gpu> {
        let wanted = opts.adapter.clone().or_else(|| std::env::var(ADAPTER_ENV).ok()).filter(|s| !s.is_empty());
        let mut adapters = pollster::block_on(instance().enumerate_adapters(wgpu::Backends::PRIMARY));
        adapters.sort_by_key(|a| type_rank(a.get_info().device_type));
        let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
        let adapter = match &wanted {
            Some(w) => {
                let lw = w.to_lowercase();
                adapters.into_iter().find(|a| a.get_info().name.to_lowercase().contains(&lw)).ok_or_else(|| {
                    Error::NoAdapter(format!(" named like \"{w}\" ({ADAPTER_ENV}); adapters present: {names:?}"))
                })?
            }
            None => adapters.into_iter().next().ok_or_else(|| Error::NoAdapter(String::new()))?,
        };
        let info = adapter.get_info();
        let mut features = adapter.features() & OPTIONAL_FEATURES & !opts.disable;
        let cache_folder = opts.pipeline_cache.folder();
        if cache_folder.is_some() && adapter.features().contains(wgpu::Features::PIPELINE_CACHE) {
            features |= wgpu::Features::PIPELINE_CACHE;
        }
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("bevdilation"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Device(format!("{} ({:?}): {e}", info.name, info.backend)))?;
        // Kernels that exchange values across a subgroup need its size fixed and known.
        let subgroup_size = (features.contains(wgpu::Features::SUBGROUP)
            && info.subgroup_min_size == info.subgroup_max_size)
            .then_some(info.subgroup_min_size);
        let pipelines = PipelineCache::new(
            cache_folder
                .filter(|_| features.contains(wgpu::Features::PIPELINE_CACHE))
                .map(|folder| disk_cache::DiskCache::open(&device, &info, &folder)),
        );
        Ok(Gpu {
            device,
            queue,
            info,
            features,
            limits,
            subgroup_size,
            pipelines,
            stats: Arc::default(),
            pool: Default::default(),
        })
    }

    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }
    pub fn features(&self) -> wgpu::Features {
        self.features
    }
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }
    /// The subgroup size when the device has subgroups of one fixed size, else `None`.
    pub fn subgroup_size(&self) -> Option<u32> {
        self.subgroup_size
    }
    pub fn is_cpu(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Submissions, host syncs and storage memory so far (see [`GpuCounters`]).
    pub fn counters(&self) -> GpuCounters {
        let s = &self.stats;
        GpuCounters {
            submissions: s.submissions.load(Ordering::Relaxed),
            syncs: s.syncs.load(Ordering::Relaxed),
            live_bytes: s.live_bytes.load(Ordering::Relaxed),
            peak_bytes: s.peak_bytes.load(Ordering::Relaxed),
        }
    }

    /// Restarts the peak-memory watermark at the bytes alive now.
    pub fn reset_peak(&self) {
        self.stats.peak_bytes.store(self.stats.live_bytes.load(Ordering::Relaxed), Ordering::Relaxed);
    }

    /// Blocks until all submitted work has finished.
    pub fn sync(&self) -> Result<()> {
        self.stats.syncs.fetch_add(1, Ordering::Relaxed);
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu { context: "waiting for the device".into(), message: e.to_string() })
    }

    /// Runs `f` inside a validation error scope and turns a captured error into `Err`.
    pub(crate) fn checked<T>(&self, context: impl FnOnce() -> String, f: impl FnOnce() -> T) -> Result<T> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let value = f();
        let e1 = pollster::block_on(oom.pop());
        let e2 = pollster::block_on(scope.pop());
        match e1.or(e2) {
            None => Ok(value),
            Some(e) => Err(Error::Gpu { context: context(), message: e.to_string() }),
        }
    }
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Gpu({} {:?} {:?})", self.info.name, self.info.backend, self.info.device_type)
    }
}
