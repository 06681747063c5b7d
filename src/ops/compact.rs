//! Stream compaction (`shaders/compact.wgsl` on top of `shaders/scan.wgsl`): keeps, in order, the
//! elements whose flag is nonzero and writes how many were kept to a u32 (which can drive later
//! passes through [`Count::Device`]).
//!
//! Kernels: the scan's level-0 reduce counting nonzero flags per block, the scan of those counts
//! (whose total is the kept count), then a down-sweep that writes each kept element to its rank.

use super::scan::WORKGROUP_SCAN_SUBGROUP;
use super::scan::{check_distinct, check_len, check_u32, pipeline, CountSource, Job, Scan, BLOCK, WORKGROUP_SCAN};
use super::{Count, Passes};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Shader, Tensor};

const SCAN_WGSL: &str = include_str!("../../shaders/scan.wgsl");
const COMPACT_WGSL: &str = include_str!("../../shaders/compact.wgsl");
pub const SHADER: Shader = Shader { name: "compact", parts: &[WORKGROUP_SCAN_SUBGROUP, SCAN_WGSL, COMPACT_WGSL] };
pub const SHADER_PORTABLE: Shader =
    Shader { name: "compact.portable", parts: &[WORKGROUP_SCAN, SCAN_WGSL, COMPACT_WGSL] };

/// A prepared compaction of up to `capacity` elements (the scan scratch it needs).
#[derive(Debug)]
pub struct Compact {
    scan: Scan,
}

impl Compact {
    pub fn new(gpu: &Gpu, capacity: usize) -> Result<Compact> {
        Ok(Compact { scan: Scan::new(gpu, capacity)? })
    }

    pub fn capacity(&self) -> usize {
        self.scan.capacity()
    }

    /// For `i < n` in order, where `flags[i] != 0`: appends `values[i]` (or `i` when `values` is
    /// `None`) to `out`, and writes the number appended to `kept[0]`. `n = 0` keeps nothing and writes
    /// `kept[0] = 0`. `flags` is u32; `values` and `out` are 4-byte elements of one dtype (f32 moves
    /// bit-exactly), or u32 for indices; `flags`, `values` and `out` hold at least `n` (for
    /// [`Count::Device`]: `capacity`) elements, and all are different buffers.
    pub fn kernels(
        &self,
        gpu: &Gpu,
        flags: &Tensor,
        values: Option<&Tensor>,
        out: &Tensor,
        kept: &Tensor,
        count: Count,
    ) -> Result<Passes> {
        const OP: &str = "compact";
        let cap = self.capacity();
        let count = CountSource::new(gpu, OP, count, cap)?;
        check_u32(OP, &[("flags", flags), ("kept", kept)])?;
        let out_dtype = values.map_or(DType::U32, |v| v.dtype());
        if out.dtype() != out_dtype || out_dtype.size() != 4 {
            return shape_err(OP, format!("out is {:?}; the values (or indices) are {out_dtype:?}", out.dtype()));
        }
        let n = count.bound();
        check_len(OP, &[("flags", flags), ("out", out)], n)?;
        if let Some(v) = values {
            check_len(OP, &[("values", v)], n)?;
            check_distinct(OP, &[("values", v), ("out", out), ("kept", kept)])?;
        }
        check_distinct(OP, &[("flags", flags), ("out", out), ("kept", kept)])?;
        if kept.numel() == 0 {
            return shape_err(OP, "kept must hold one element");
        }
        let job = Job { count: &count, n_div: 1, n_mul: 1, src: flags, dst: out, total: Some(kept), flags: true };
        let mut list = self.scan.build(gpu, &job)?;
        let offsets = self.scan.block_offsets();
        let vals = values.unwrap_or(flags);
        let aligned = job.aligned() && vals.offset().is_multiple_of(4);
        let pl =
            pipeline(gpu, (&SHADER, &SHADER_PORTABLE), 256, "compact_down", &[("ALIGNED", aligned as u32 as f64)])?;
        let p = job.params(0, flags, out, offsets, values);
        let tensors = [&count.tensor, flags, flags, out, offsets, vals, vals];
        list.push(gpu.kernel("compact.down0", pl, &p, &tensors, count.grid(gpu, 1, 1, BLOCK)?)?);
        count.finish(gpu, list)
    }
}
