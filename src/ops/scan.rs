//! Exclusive prefix sum of u32 (`shaders/scan.wgsl`): multi-level reduce-then-scan (block sums,
//! a scan of the block sums, a down-sweep that adds them back), with the total written to its own u32.
//!
//! No workgroup waits for another, so it runs on devices without forward-progress guarantees
//! (lavapipe). The element count is read by the shaders from a u32 in a GPU buffer ([`Count`]), so a
//! count produced on the GPU needs no host round trip: a first kernel then writes the workgroup counts
//! of every later dispatch from it, and those dispatch indirectly. Sums wrap modulo 2^32.

use std::cell::RefCell;

use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Grid, Kernel, Shader, Tensor};

/// Workgroup-wide scans on subgroup operations (prelude; `override SG`).
pub const WORKGROUP_SCAN_SUBGROUP: &str = include_str!("../../shaders/workgroup_scan_subgroup.wgsl");
/// Workgroup-wide scans in workgroup memory only (prelude for devices without subgroups).
pub const WORKGROUP_SCAN: &str = include_str!("../../shaders/workgroup_scan.wgsl");

const SCAN_WGSL: &str = include_str!("../../shaders/scan.wgsl");
pub const SHADER: Shader = Shader { name: "scan", parts: &[WORKGROUP_SCAN_SUBGROUP, SCAN_WGSL] };
pub const SHADER_PORTABLE: Shader = Shader { name: "scan.portable", parts: &[WORKGROUP_SCAN, SCAN_WGSL] };

shader_params! {
    /// `scan.wgsl`'s uniform (also compact.wgsl's): the count's offset, its length map (`ceil(count / n_div) *
    /// n_mul`), the level's divisor, the offsets, whether vals are given, and the count's clamp.
    pub struct Params {
        pub count_off: u32,
        pub n_div: u32,
        pub n_mul: u32,
        pub level_div: u32,
        pub src_off: u32,
        pub dst_off: u32,
        pub aux_off: u32,
        pub val_off: u32,
        pub has_vals: u32,
        pub cap: u32,
    }
}

shader_params! {
    /// The uniform of `scan.wgsl`'s `dispatch_args`: the count, its clamp, and up to `MAX_ARGS` grids
    /// `(n_div, n_mul, per_wg, 0)` to write.
    pub struct ArgsParams { pub count_off: u32, pub cap: u32, pub n_entries: u32, pub max_dim: u32, pub entries: [[u32; 4]; 32] }
}

/// Workgroup size of the scan kernels.
const WG: u32 = 256;
/// Elements per block: one workgroup of `WG` invocations, 16 contiguous elements each.
pub const BLOCK: usize = 4096;

/// How many elements a prepared operation processes.
#[derive(Clone, Copy, Debug)]
pub enum Count<'a> {
    /// Known on the host when the kernels are prepared; the grids are sized for exactly this many.
    Host(usize),
    /// Read when the kernels run from the first element of this u32 tensor (e.g. a counter an earlier
    /// kernel wrote, with no host sync); the grids are then indirect, their sizes written on the GPU
    /// by a first `dispatch_args` kernel. Values above the prepared capacity are clamped to it.
    Device(&'a Tensor),
}

/// A [`Count`] as the shaders see it: a u32 in a GPU buffer, the host value when known, and the
/// capacity the shaders clamp it to. For device counts, the grids are indirect: [`CountSource::grid`]
/// collects the workgroup counts the kernels need and [`CountSource::finish`] puts a first kernel in
/// front that computes them from the count on the GPU (no host sync, no idle workgroups).
#[derive(Debug)]
pub(crate) struct CountSource {
    pub tensor: Tensor,
    pub host: Option<usize>,
    pub cap: usize,
    /// Device counts: the dispatch arguments' buffer (4 u32 per entry) and the entries
    /// `(n_div, n_mul, per_wg)`: `ceil(ceil(min(count, cap) / n_div) * n_mul / per_wg)` workgroups.
    indirect: Option<(Tensor, RefCell<Vec<[u32; 3]>>)>,
}

/// Distinct indirect grids one set of passes may use (the `dispatch_args` uniform holds this many).
const MAX_ARGS: usize = 32;

impl CountSource {
    pub fn new(gpu: &Gpu, op: &'static str, count: Count, capacity: usize) -> Result<CountSource> {
        match count {
            Count::Host(n) => {
                if n > capacity {
                    return shape_err(op, format!("count {n} exceeds the prepared capacity {capacity}"));
                }
                Ok(CountSource { tensor: gpu.upload(&[n as u32], &[1])?, host: Some(n), cap: capacity, indirect: None })
            }
            Count::Device(t) => {
                if t.dtype() != DType::U32 || t.numel() == 0 {
                    return shape_err(
                        op,
                        format!(
                            "the count must be a u32 tensor of at least one element, got {:?} {:?}",
                            t.dtype(),
                            t.shape()
                        ),
                    );
                }
                let args = gpu.zeros(&[4 * MAX_ARGS], DType::U32)?;
                Ok(CountSource {
                    tensor: t.clone(),
                    host: None,
                    cap: capacity,
                    indirect: Some((args, RefCell::default())),
                })
            }
        }
    }

    /// The largest count the kernels may see: the host value, else the capacity.
    pub fn bound(&self) -> usize {
        self.host.unwrap_or(self.cap)
    }

    /// The grid of `ceil(ceil(count / n_div) * n_mul / per_wg)` workgroups.
    pub fn grid(&self, gpu: &Gpu, n_div: usize, n_mul: usize, per_wg: usize) -> Result<Grid> {
        match (&self.indirect, self.host) {
            (Some((args, entries)), _) => {
                let e = [n_div as u32, n_mul as u32, per_wg.min(u32::MAX as usize) as u32];
                let mut entries = entries.borrow_mut();
                let j = entries.iter().position(|x| *x == e).unwrap_or(entries.len());
                if j == MAX_ARGS {
                    return Err(crate::Error::Invalid(format!("more than {MAX_ARGS} distinct indirect grids")));
                }
                if j == entries.len() {
                    entries.push(e);
                }
                Ok(Grid::Indirect { buffer: args.shared_buffer().clone(), offset: 16 * j as u64 })
            }
            (None, Some(n)) => gpu.grid((n.div_ceil(n_div) * n_mul).div_ceil(per_wg) as u64),
            (None, None) => unreachable!("a host count always has its value"),
        }
    }

    /// `list` behind the kernel that writes its indirect dispatch arguments (device counts), as [`Passes`].
    pub fn finish(self, gpu: &Gpu, list: Vec<Kernel>) -> Result<Passes> {
        let mut all = Vec::new();
        let mut keep = vec![self.tensor.clone()];
        if let Some((args, entries)) = &self.indirect {
            let entries = entries.borrow();
            let max_dim = gpu.limits().max_compute_workgroups_per_dimension;
            let mut p = ArgsParams {
                count_off: self.tensor.offset() as u32,
                cap: self.cap as u32,
                n_entries: entries.len() as u32,
                max_dim,
                entries: [[0; 4]; MAX_ARGS],
            };
            for (slot, e) in p.entries.iter_mut().zip(entries.iter()) {
                *slot = [e[0], e[1], e[2], 0];
            }
            let pl = pipeline(gpu, (&SHADER, &SHADER_PORTABLE), WG, "dispatch_args", &[])?;
            all.push(gpu.kernel("dispatch_args", pl, &p, &[&self.tensor, args], gpu.grid(1)?)?);
            keep.push(args.clone());
        }
        all.extend(list);
        Ok(Passes::new(all, keep))
    }
}

/// The kernels of a multi-pass operation, in order, with the small buffers they own. Record them with
/// `gpu.run(&passes.kernels())`, alone or among other kernels.
#[derive(Debug)]
pub struct Passes {
    pub list: Vec<Kernel>,
    /// Buffers the kernels read (e.g. a host count), kept alive with them.
    _keep: Vec<Tensor>,
}

impl Passes {
    pub(crate) fn new(list: Vec<Kernel>, keep: Vec<Tensor>) -> Passes {
        Passes { list, _keep: keep }
    }
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.list.iter().collect()
    }
    /// The kernels of `parts`, in order, as one set of passes (keeping every part's buffers).
    pub(crate) fn chain(parts: Vec<Passes>) -> Passes {
        let (mut list, mut keep) = (Vec::new(), Vec::new());
        for p in parts {
            list.extend(p.list);
            keep.extend(p._keep);
        }
        Passes { list, _keep: keep }
    }
}

/// The subgroup size to build the workgroup scans on for a workgroup of `wg`, or `None` for the portable prelude.
pub(crate) fn subgroup_variant(gpu: &Gpu, wg: u32) -> Option<u32> {
    gpu.subgroup_size().filter(|&s| s >= 4 && wg.is_multiple_of(s) && wg / s <= 64)
}

/// The pipeline for `entry`, built on the subgroup prelude where the device allows it.
pub(crate) fn pipeline(
    gpu: &Gpu,
    (subgroup, portable): (&Shader, &Shader),
    wg: u32,
    entry: &str,
    constants: &[(&str, f64)],
) -> Result<std::sync::Arc<wgpu::ComputePipeline>> {
    match subgroup_variant(gpu, wg) {
        Some(sg) => {
            let mut c = constants.to_vec();
            c.push(("SG", sg as f64));
            gpu.pipeline(subgroup, entry, &c)
        }
        None => gpu.pipeline(portable, entry, constants),
    }
}

/// Levels of a scan of `len` elements: 1 when it fits one block.
fn levels_for(len: usize) -> usize {
    let (mut levels, mut m) = (1, len);
    while m > BLOCK {
        m = m.div_ceil(BLOCK);
        levels += 1;
    }
    levels
}

/// A scan job inside this crate: the length is `ceil(count / n_div) * n_mul`.
pub(crate) struct Job<'a> {
    pub count: &'a CountSource,
    pub n_div: usize,
    pub n_mul: usize,
    pub src: &'a Tensor,
    pub dst: &'a Tensor,
    pub total: Option<&'a Tensor>,
    /// For a compaction: level 0 counts nonzero elements, there are at least two levels, and the
    /// level-0 down-sweep is left to the caller (it reads [`Scan::block_offsets`]).
    pub flags: bool,
}

impl Job<'_> {
    /// Whether the caller's tensors start on 4-element boundaries (the shaders then move vec4s).
    pub fn aligned(&self) -> bool {
        [self.src, self.dst].iter().all(|t| t.offset() % 4 == 0)
    }

    /// The largest length the kernels may see.
    fn max_len(&self) -> usize {
        self.count.bound().div_ceil(self.n_div) * self.n_mul
    }

    /// The shader's `Params` for a kernel of level `level` (see scan.wgsl).
    pub fn params(&self, level: usize, src: &Tensor, dst: &Tensor, aux: &Tensor, vals: Option<&Tensor>) -> Params {
        Params {
            count_off: self.count.tensor.offset() as u32,
            n_div: self.n_div as u32,
            n_mul: self.n_mul as u32,
            level_div: (BLOCK as u64).pow(level as u32).min(u32::MAX as u64) as u32,
            src_off: src.offset() as u32,
            dst_off: dst.offset() as u32,
            aux_off: aux.offset() as u32,
            val_off: vals.map_or(0, |v| v.offset() as u32),
            has_vals: vals.is_some() as u32,
            cap: self.count.cap.min(u32::MAX as usize) as u32,
        }
    }
}

/// A prepared exclusive scan of up to `capacity` u32 elements: the block-sum scratch of every level.
#[derive(Debug)]
pub struct Scan {
    capacity: usize,
    /// Level k >= 1: (block sums of level k - 1, their exclusive scan).
    levels: Vec<(Tensor, Tensor)>,
    /// Where the total goes when the caller does not want it.
    scratch_total: Tensor,
}

impl Scan {
    /// Allocates the scratch for scans of up to `capacity` elements.
    pub fn new(gpu: &Gpu, capacity: usize) -> Result<Scan> {
        if capacity > u32::MAX as usize {
            return shape_err("scan", format!("capacity {capacity} does not fit u32 indices"));
        }
        // At least one level of block sums: compaction always runs reduce, top, down.
        let n_levels = levels_for(capacity).max(2);
        let mut levels = Vec::new();
        let mut len = capacity;
        for _ in 1..n_levels {
            len = len.div_ceil(BLOCK).max(1);
            levels.push((gpu.zeros(&[len], DType::U32)?, gpu.zeros(&[len], DType::U32)?));
        }
        Ok(Scan { capacity, levels, scratch_total: gpu.zeros(&[1], DType::U32)? })
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// `output[i] = input[0] + .. + input[i-1]` for `i < n` and `total[0] = input[0] + .. + input[n-1]`
    /// (wrapping). `n = 0` writes nothing but `total[0] = 0`. `input` and `output` must be u32 with at
    /// least `n` (for [`Count::Device`]: `capacity`) elements and different buffers; `total` a u32 tensor.
    pub fn kernels(&self, gpu: &Gpu, input: &Tensor, output: &Tensor, total: &Tensor, count: Count) -> Result<Passes> {
        const OP: &str = "scan";
        let count = CountSource::new(gpu, OP, count, self.capacity)?;
        check_u32(OP, &[("input", input), ("output", output), ("total", total)])?;
        let n = count.bound();
        check_len(OP, &[("input", input), ("output", output)], n)?;
        if total.numel() == 0 {
            return shape_err(OP, "total must hold one element");
        }
        check_distinct(OP, &[("input", input), ("output", output), ("total", total)])?;
        let job = Job { count: &count, n_div: 1, n_mul: 1, src: input, dst: output, total: Some(total), flags: false };
        let list = self.build(gpu, &job)?;
        count.finish(gpu, list)
    }

    /// The exclusive scan of the block sums of level 0 (the offsets a level-0 down-sweep adds).
    pub(crate) fn block_offsets(&self) -> &Tensor {
        &self.levels[0].1
    }

    /// The kernels of `job`: reduce levels 0..L-1, the top level, then the down-sweeps back to level 0.
    pub(crate) fn build(&self, gpu: &Gpu, job: &Job) -> Result<Vec<Kernel>> {
        let max_len = job.max_len();
        let mut n_levels = levels_for(max_len);
        if job.flags {
            n_levels = n_levels.max(2);
        }
        if max_len > self.capacity || n_levels - 1 > self.levels.len() {
            return shape_err("scan", format!("{max_len} elements exceed the prepared capacity {}", self.capacity));
        }
        let shaders = (&SHADER, &SHADER_PORTABLE);
        // Level k's input: the caller's source for k = 0, else the block sums of level k - 1.
        let data = |k: usize| if k == 0 { job.src } else { &self.levels[k - 1].0 };
        // Level k's output: the caller's destination for k = 0, else the scanned block sums of level k - 1.
        let out = |k: usize| if k == 0 { job.dst } else { &self.levels[k - 1].1 };
        let grid = |k: usize| job.count.grid(gpu, job.n_div, job.n_mul, BLOCK.pow(k as u32 + 1));
        let count = &job.count.tensor;
        let aligned = ("ALIGNED", job.aligned() as u32 as f64);
        let mut list = Vec::new();
        for k in 0..n_levels - 1 {
            let flags = ("FLAGS", (job.flags && k == 0) as u32 as f64);
            let pl = pipeline(gpu, shaders, WG, "reduce", &[flags, aligned])?;
            let sums = &self.levels[k].0;
            let p = job.params(k, data(k), sums, sums, None);
            list.push(gpu.kernel(format!("scan.reduce{k}"), pl, &p, &[count, data(k), data(k), sums], grid(k)?)?);
        }
        let top = n_levels - 1;
        let total = job.total.unwrap_or(&self.scratch_total);
        let pl = pipeline(gpu, shaders, WG, "top", &[aligned])?;
        let p = job.params(top, data(top), out(top), total, None);
        let tensors = [count, data(top), data(top), out(top), out(top), total];
        list.push(gpu.kernel(format!("scan.top{top}"), pl, &p, &tensors, gpu.grid(1)?)?);
        let last = if job.flags { 1 } else { 0 };
        for k in (last..n_levels - 1).rev() {
            let offsets = &self.levels[k].1;
            let pl = pipeline(gpu, shaders, WG, "down", &[aligned])?;
            let p = job.params(k, data(k), out(k), offsets, None);
            let tensors = [count, data(k), data(k), out(k), out(k), offsets];
            list.push(gpu.kernel(format!("scan.down{k}"), pl, &p, &tensors, grid(k)?)?);
        }
        Ok(list)
    }
}

pub(crate) fn check_u32(op: &'static str, ts: &[(&str, &Tensor)]) -> Result<()> {
    for (name, t) in ts {
        if t.dtype() != DType::U32 {
            return shape_err(op, format!("{name} must be u32, got {:?} of shape {:?}", t.dtype(), t.shape()));
        }
    }
    Ok(())
}

pub(crate) fn check_len(op: &'static str, ts: &[(&str, &Tensor)], n: usize) -> Result<()> {
    for (name, t) in ts {
        if t.numel() < n {
            return shape_err(op, format!("{name} has {} elements, fewer than the count {n}", t.numel()));
        }
    }
    Ok(())
}

/// Tensors bound together must be different buffers (a buffer may not be read and written by one dispatch).
pub(crate) fn check_distinct(op: &'static str, ts: &[(&str, &Tensor)]) -> Result<()> {
    for (i, (a, ta)) in ts.iter().enumerate() {
        for (b, tb) in &ts[i + 1..] {
            if ta.buffer() == tb.buffer() {
                return shape_err(op, format!("{a} and {b} share a buffer; they must not alias"));
            }
        }
    }
    Ok(())
}
