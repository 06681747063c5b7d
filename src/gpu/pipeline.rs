//! Shader sources and the pipeline cache: each (shader, entry point, override constants) is compiled once.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::disk_cache::DiskCache;
use super::Gpu;
use crate::error::Result;

/// Shared activation functions (`fn activate(x, ACT)`), prepended to shaders that fuse an epilogue.
pub const ACTIVATION: &str = include_str!("../../shaders/activation.wgsl");

/// A WGSL program: the concatenation of `parts` (shared preludes first, then the operator's file).
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    pub name: &'static str,
    pub parts: &'static [&'static str],
}

impl Shader {
    pub fn source(&self) -> String {
        self.parts.concat()
    }
}

type Key = (&'static str, String, Vec<(String, u64)>);

#[derive(Default)]
pub(super) struct PipelineCache {
    modules: Mutex<HashMap<&'static str, Arc<wgpu::ShaderModule>>>,
    pipelines: Mutex<HashMap<Key, Arc<wgpu::ComputePipeline>>>,
    /// The driver's compiled pipelines kept between processes, where the backend has them.
    pub(super) disk: Option<DiskCache>,
}

impl PipelineCache {
    pub(super) fn new(disk: Option<DiskCache>) -> PipelineCache {
        PipelineCache { disk, ..Default::default() }
    }
}

/// What the persistent pipeline cache did in this process (see [`Gpu::pipeline_cache`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PipelineCacheInfo {
    pub path: std::path::PathBuf,
    /// Bytes of driver data loaded from the file (0: started empty).
    pub loaded_bytes: usize,
    /// Why an existing file was ignored (it is replaced at the next save).
    pub rejected: Option<String>,
}

impl Gpu {
    /// The names of the shaders compiled on this device so far (the registry test checks that the
    /// self-checks reach every shader).
    pub fn compiled_shaders(&self) -> Vec<&'static str> {
        let mut names: Vec<&'static str> = self.pipelines.modules.lock().unwrap().keys().copied().collect();
        names.sort();
        names
    }

    /// The compute pipeline for `entry` of `shader` specialised by WGSL `override` `constants`,
    /// compiled on first use and shared afterwards.
    pub fn pipeline(
        &self,
        shader: &Shader,
        entry: &str,
        constants: &[(&str, f64)],
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut consts: Vec<(String, u64)> = constants.iter().map(|(k, v)| (k.to_string(), v.to_bits())).collect();
        consts.sort();
        let key = (shader.name, entry.to_string(), consts);
        if let Some(p) = self.pipelines.pipelines.lock().unwrap().get(&key) {
            return Ok(p.clone());
        }
        let module = {
            let mut modules = self.pipelines.modules.lock().unwrap();
            match modules.get(shader.name) {
                Some(m) => m.clone(),
                None => {
                    let src = shader.source();
                    let m = Arc::new(self.checked(
                        || format!("compiling shader {}", shader.name),
                        || {
                            self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                                label: Some(shader.name),
                                source: wgpu::ShaderSource::Wgsl(src.into()),
                            })
                        },
                    )?);
                    modules.insert(shader.name, m.clone());
                    m
                }
            }
        };
        let pipeline = Arc::new(self.checked(
            || format!("creating pipeline {}::{entry} with {constants:?}", shader.name),
            || {
                self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(shader.name),
                    layout: None,
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants,
                        // Kernels initialise the workgroup memory they read.
                        zero_initialize_workgroup_memory: false,
                    },
                    cache: self.pipelines.disk.as_ref().map(|d| &d.cache),
                })
            },
        )?);
        self.pipelines.pipelines.lock().unwrap().insert(key, pipeline.clone());
        Ok(pipeline)
    }
}

impl Gpu {
    /// The persistent pipeline cache, or `None` when it is off or the backend has none.
    pub fn pipeline_cache(&self) -> Option<PipelineCacheInfo> {
        self.pipelines.disk.as_ref().map(|d| PipelineCacheInfo {
            path: d.path.clone(),
            loaded_bytes: d.loaded_bytes,
            rejected: d.rejected.clone(),
        })
    }

    /// Saves the driver's compiled pipelines for the next process (call after the build or the
    /// first frame). Returns the bytes saved; `None` when there is no persistent cache or the
    /// driver gave no data.
    pub fn save_pipeline_cache(&self) -> Result<Option<usize>> {
        match &self.pipelines.disk {
            Some(d) => d.save(),
            None => Ok(None),
        }
    }
}
