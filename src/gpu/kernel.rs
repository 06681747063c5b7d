//! Prepared dispatches ([`Kernel`]), grid splitting, recording many dispatches into one command
//! buffer, and per-dispatch GPU timing.

use std::sync::atomic::Ordering;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use super::{Gpu, ShaderParams, Tensor};
use crate::error::{Error, Result};

/// How many workgroups a kernel launches.
#[derive(Clone, Debug)]
pub enum Grid {
    /// A fixed grid, already within `max_compute_workgroups_per_dimension` (see [`split_grid`]).
    Direct([u32; 3]),
    /// Three u32 workgroup counts read from `buffer` at `offset` when the dispatch runs.
    Indirect { buffer: Arc<wgpu::Buffer>, offset: u64 },
}

/// Splits `n` workgroups into an `[x, y, z]` grid with every side at most `max_dim`; shaders
/// recover the linear index as `id.x + nwg.x * (id.y + nwg.y * id.z)` and skip indices `>= n`.
pub fn split_grid(n: u64, max_dim: u32) -> Result<[u32; 3]> {
    let m = max_dim as u64;
    if n <= m {
        return Ok([n as u32, 1, 1]);
    }
    let y = n.div_ceil(m);
    if y <= m {
        // Spread evenly so the wasted tail stays below one row.
        let x = n.div_ceil(y);
        return Ok([x as u32, y as u32, 1]);
    }
    let z = n.div_ceil(m * m);
    if z > m {
        return Err(Error::Limit {
            op: "dispatch",
            msg: format!("{n} workgroups"),
            name: "max_compute_workgroups_per_dimension^3",
            limit: m * m * m,
        });
    }
    let y = n.div_ceil(m * z);
    Ok([m as u32, y as u32, z as u32])
}

/// The arithmetic a kernel executes, for profiles: 2 x multiply-adds of its products (convolutions,
/// GEMMs, sparse convolutions, deformable sampling, scans); kernels that only move, compare or
/// normalise data are [`Flops::Uncounted`].
#[derive(Clone, Debug, Default)]
pub enum Flops {
    #[default]
    Uncounted,
    /// A fixed count, known when the kernel is prepared.
    Fixed(u64),
    /// `per_row` times the u32 row count the GPU holds at element 0 of `rows` when the kernel runs
    /// (data-dependent sizes: active sparse sites), at most `max_rows`; reading it is a host sync,
    /// for profiles only.
    PerRow { per_row: u64, rows: Tensor, max_rows: u64 },
}

/// A dispatch prepared once: pipeline, bind group (params uniform at binding 0, then the tensors'
/// buffers at bindings 1..), and grid. Recording it creates nothing. A kernel binding pooled tensors
/// gets its bind group when the pool places them (see [`super::ActivationPool`]).
pub struct Kernel {
    pub label: String,
    pipeline: Arc<wgpu::ComputePipeline>,
    uniform: wgpu::Buffer,
    pub(crate) tensors: Vec<Tensor>,
    bind_group: OnceLock<wgpu::BindGroup>,
    grid: Grid,
    flops: Flops,
    /// Identifies the kernel to an open pool (which notes the kernels made while it is open).
    pub(crate) alive: Arc<()>,
}

impl std::fmt::Debug for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Kernel({}, {:?})", self.label, self.grid)
    }
}

impl Kernel {
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    /// The arithmetic this kernel executes (see [`Flops`]).
    pub fn flops(&self) -> &Flops {
        &self.flops
    }
    /// Sets the kernel's [`Flops`] (launchers of arithmetic-heavy ops do).
    pub fn with_flops(mut self, flops: Flops) -> Kernel {
        self.flops = flops;
        self
    }
    fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, self.bind_group.get(), &[]);
        match &self.grid {
            Grid::Direct([x, y, z]) => pass.dispatch_workgroups(*x, *y, *z),
            Grid::Indirect { buffer, offset } => pass.dispatch_workgroups_indirect(buffer, *offset),
        }
    }
    fn is_empty(&self) -> bool {
        matches!(self.grid, Grid::Direct(g) if g.contains(&0))
    }
}

/// GPU time of one kernel.
#[derive(Clone, Debug)]
pub struct KernelTime {
    pub label: String,
    pub ms: f64,
    /// True when measured with GPU timestamps; false when by host wall clock around a lone submission.
    pub timestamp: bool,
}

impl Gpu {
    /// A linear grid of `n` workgroups, split to respect the adapter's per-dimension limit.
    pub fn grid(&self, n: u64) -> Result<Grid> {
        Ok(Grid::Direct(split_grid(n, self.limits().max_compute_workgroups_per_dimension)?))
    }

    /// Prepares a dispatch of `pipeline` with `params` (the shader's `Params` struct) as its uniform
    /// and `tensors` bound whole, in order, from binding 1.
    pub fn kernel<P: ShaderParams>(
        &self,
        label: impl Into<String>,
        pipeline: Arc<wgpu::ComputePipeline>,
        params: &P,
        tensors: &[&Tensor],
        grid: Grid,
    ) -> Result<Kernel> {
        let label = label.into();
        // Uniform bindings are read in 16-byte rows: pad the struct to whole rows.
        let mut bytes = bytemuck::bytes_of(params).to_vec();
        bytes.resize(bytes.len().max(16).div_ceil(16) * 16, 0);
        let uniform = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: bytes.len() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&uniform, 0, &bytes);
        let kernel = Kernel {
            label,
            pipeline,
            uniform,
            tensors: tensors.iter().map(|&t| t.clone()).collect(),
            bind_group: OnceLock::new(),
            grid,
            flops: Flops::Uncounted,
            alive: Arc::new(()),
        };
        if kernel.tensors.iter().any(|t| t.storage().is_pending()) {
            self.register_pooled_kernel(&kernel.alive, &kernel.tensors);
        } else {
            self.bind(&kernel)?;
        }
        Ok(kernel)
    }

    /// Creates `k`'s bind group unless it has one (pooled tensors not placed yet get buffers of
    /// their own).
    pub(crate) fn bind(&self, k: &Kernel) -> Result<()> {
        if k.bind_group.get().is_some() {
            return Ok(());
        }
        let layout = k.pipeline.get_bind_group_layout(0);
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: k.uniform.as_entire_binding() }];
        let max = self.limits().max_storage_buffer_binding_size;
        for (i, t) in k.tensors.iter().enumerate() {
            let buffer = t.placed_buffer();
            let resource = match t.window() {
                Some((offset, size)) => wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer,
                    offset,
                    size: std::num::NonZeroU64::new(size),
                }),
                // A pool slot larger than one binding (made by a large tensor) holding a small one.
                None if buffer.size() > max && t.storage().bytes <= max => {
                    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer,
                        offset: 0,
                        size: std::num::NonZeroU64::new(t.storage().bytes),
                    })
                }
                None if buffer.size() > max => {
                    return Err(Error::Limit {
                        op: "binding",
                        msg: format!("{}: tensor {:?} bound whole ({} bytes)", k.label, t.shape(), buffer.size()),
                        name: "max_storage_buffer_binding_size (bind windows: Gpu::binding_window)",
                        limit: max,
                    })
                }
                None => buffer.as_entire_binding(),
            };
            entries.push(wgpu::BindGroupEntry { binding: i as u32 + 1, resource });
        }
        let bind_group = self.checked(
            || format!("binding the buffers of {}", k.label),
            || {
                self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: None,
                    layout: &layout,
                    entries: &entries,
                })
            },
        )?;
        let _ = k.bind_group.set(bind_group);
        Ok(())
    }

    /// Binds every kernel not bound yet (only kernels of an unfinished pool; a check per frame).
    fn bind_all(&self, kernels: &[&Kernel]) -> Result<()> {
        kernels.iter().try_for_each(|k| self.bind(k))
    }

    /// Records `kernels` in order into one compute pass of one command buffer and submits it.
    /// Later kernels see earlier kernels' writes.
    pub fn run(&self, kernels: &[&Kernel]) -> Result<()> {
        self.bind_all(kernels)?;
        self.checked(
            || "recording kernels".to_string(),
            || {
                let mut enc = self.device.create_command_encoder(&Default::default());
                {
                    let mut pass = enc.begin_compute_pass(&Default::default());
                    for k in kernels.iter().filter(|k| !k.is_empty()) {
                        k.record(&mut pass);
                    }
                }
                self.queue.submit([enc.finish()]);
                self.stats.submissions.fetch_add(1, Ordering::Relaxed);
            },
        )
    }

    /// Like [`Gpu::run`] (one command buffer, one submission, the same order) with one compute pass
    /// per segment between GPU timestamps when the adapter has them (`None` returned otherwise):
    /// per-stage times of the real frame, read later with [`TimedRun::read`].
    pub fn run_timed(&self, segments: &[&[&Kernel]]) -> Result<Option<TimedRun>> {
        if !self.has_timestamps() {
            let all: Vec<&Kernel> = segments.iter().flat_map(|s| s.iter().copied()).collect();
            return self.run(&all).map(|_| None);
        }
        segments.iter().try_for_each(|s| self.bind_all(s))?;
        // A query set holds at most 4096 queries: two per segment.
        if segments.len() > 2048 {
            return Err(Error::Invalid(format!("{} timed segments (at most 2048)", segments.len())));
        }
        let n = (segments.len() as u32 * 2).max(2);
        let queries = self.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("segment timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count: n,
        });
        let resolved =
            self.zeros_with_usage(&[n as usize * 2], super::DType::U32, wgpu::BufferUsages::QUERY_RESOLVE)?;
        self.checked(
            || "recording timed kernels".to_string(),
            || {
                let mut enc = self.device.create_command_encoder(&Default::default());
                for (i, seg) in segments.iter().enumerate() {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: None,
                        timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                            query_set: &queries,
                            beginning_of_pass_write_index: Some(2 * i as u32),
                            end_of_pass_write_index: Some(2 * i as u32 + 1),
                        }),
                    });
                    for k in seg.iter().filter(|k| !k.is_empty()) {
                        k.record(&mut pass);
                    }
                }
                if !segments.is_empty() {
                    enc.resolve_query_set(&queries, 0..segments.len() as u32 * 2, resolved.buffer(), 0);
                }
                self.queue.submit([enc.finish()]);
                self.stats.submissions.fetch_add(1, Ordering::Relaxed);
            },
        )?;
        Ok(Some(TimedRun { resolved, segments: segments.len() }))
    }

    /// Runs `kernels` once each and returns each one's GPU time: one pass per kernel between
    /// timestamp queries where the adapter has them, else host wall clock around a lone submission.
    pub fn run_profiled(&self, kernels: &[&Kernel]) -> Result<Vec<KernelTime>> {
        self.sync()?;
        if !self.has_timestamps() {
            let mut out = Vec::new();
            for k in kernels {
                let t = Instant::now();
                self.run(&[k])?;
                self.sync()?;
                out.push(KernelTime { label: k.label.clone(), ms: t.elapsed().as_secs_f64() * 1e3, timestamp: false });
            }
            return Ok(out);
        }
        self.bind_all(kernels)?;
        let mut out = Vec::new();
        // A query set holds at most 4096 queries: two per kernel.
        for chunk in kernels.chunks(2048) {
            let n = chunk.len() as u32 * 2;
            let queries = self.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("kernel timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: n,
            });
            let resolved =
                self.zeros_with_usage(&[n as usize * 2], super::DType::U32, wgpu::BufferUsages::QUERY_RESOLVE)?;
            self.checked(
                || "recording profiled kernels".to_string(),
                || {
                    let mut enc = self.device.create_command_encoder(&Default::default());
                    for (i, k) in chunk.iter().enumerate() {
                        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some(&k.label),
                            timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                                query_set: &queries,
                                beginning_of_pass_write_index: Some(2 * i as u32),
                                end_of_pass_write_index: Some(2 * i as u32 + 1),
                            }),
                        });
                        if !k.is_empty() {
                            k.record(&mut pass);
                        }
                    }
                    enc.resolve_query_set(&queries, 0..n, resolved.buffer(), 0);
                    self.queue.submit([enc.finish()]);
                    self.stats.submissions.fetch_add(1, Ordering::Relaxed);
                },
            )?;
            let words: Vec<u32> = self.download(&resolved)?;
            let period = self.queue.get_timestamp_period() as f64;
            for (i, k) in chunk.iter().enumerate() {
                let at = |j: usize| words[2 * j] as u64 | (words[2 * j + 1] as u64) << 32;
                let ticks = at(2 * i + 1).saturating_sub(at(2 * i));
                out.push(KernelTime { label: k.label.clone(), ms: ticks as f64 * period * 1e-6, timestamp: true });
            }
        }
        Ok(out)
    }
}

/// The timestamps of a [`Gpu::run_timed`] submission.
pub struct TimedRun {
    resolved: Tensor,
    segments: usize,
}

impl TimedRun {
    /// Each segment's GPU milliseconds (a download: a host sync, after the frame's own readback).
    pub fn read(&self, gpu: &Gpu) -> Result<Vec<f64>> {
        let words: Vec<u32> = gpu.download(&self.resolved)?;
        let period = gpu.queue.get_timestamp_period() as f64;
        let at = |j: usize| words[2 * j] as u64 | (words[2 * j + 1] as u64) << 32;
        Ok((0..self.segments).map(|i| at(2 * i + 1).saturating_sub(at(2 * i)) as f64 * period * 1e-6).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::split_grid;

    #[test]
    fn grids_cover_every_workgroup_within_the_limit() {
        for &(n, max) in &[
            (0u64, 65535u32),
            (1, 65535),
            (65535, 65535),
            (65536, 65535),
            (1 << 19, 100),
            (999_999, 100),
            (1_000_000, 100),
        ] {
            let [x, y, z] = split_grid(n, max).unwrap();
            assert!(x <= max && y <= max && z <= max, "{n}: {x} {y} {z}");
            let total = x as u64 * y as u64 * z as u64;
            // Every workgroup is covered; the waste stays below one row per z-layer.
            assert!(total >= n && total - n <= (x as u64 + y as u64) * z as u64, "{n}: {x} {y} {z}");
        }
        assert!(split_grid(100 * 100 * 100 + 1, 100).is_err());
    }
}
