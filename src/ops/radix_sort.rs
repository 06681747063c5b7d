//! Stable LSD radix sort of u32 keys with u32 values (`shaders/radix_sort.wgsl`, scanning with
//! `shaders/scan.wgsl`).
//!
//! Each pass is reduce-then-scan: per-tile digit histograms in `[digit][tile]` order, their exclusive
//! scan (the global position of every tile's first key of every digit), then a scatter in which each
//! workgroup ranks its keys stably. No workgroup waits for another. Only the low `key_bits` bits are
//! sorted on (keys with equal low bits keep their input order); the keys themselves are moved whole.
//!
//! The element count is read by the shaders from a u32 ([`Count`]), so a sort of a GPU-produced number
//! of elements needs no host sync (its grids are then indirect); the ping-pong buffers are allocated
//! once for the capacity.
//!
//! Stability of the tile-local ranking rests on invocation order being key order; with subgroups it
//! assumes subgroups are contiguous runs of `local_invocation_index` (see `workgroup_scan_subgroup.wgsl`),
//! and the tests check it on the device they run on, with and without subgroups.

use super::scan::{check_distinct, check_len, check_u32, pipeline, CountSource, Job, Scan};
use super::scan::{WORKGROUP_SCAN, WORKGROUP_SCAN_SUBGROUP};
use super::{Count, Passes};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};

const RADIX_WGSL: &str = include_str!("../../shaders/radix_sort.wgsl");
pub const SHADER: Shader = Shader { name: "radix_sort", parts: &[WORKGROUP_SCAN_SUBGROUP, RADIX_WGSL] };
pub const SHADER_PORTABLE: Shader = Shader { name: "radix_sort.portable", parts: &[WORKGROUP_SCAN, RADIX_WGSL] };

shader_params! {
    /// `radix_sort.wgsl`'s uniform: the count's offset and clamp, the digit's shift and mask, and the
    /// source and destination offsets of keys and values.
    pub struct Params {
        pub count_off: u32,
        pub cap: u32,
        pub shift: u32,
        pub mask: u32,
        pub src_off: u32,
        pub src_val_off: u32,
        pub dst_off: u32,
        pub dst_val_off: u32,
    }
}

const WG: u32 = 256;
/// Keys per tile of the 4-bit and the 8-bit kernels.
const TILE4: usize = 4096;
const TILE8: usize = 2048;

/// Workgroup memory of scatter8 with the portable prelude (the larger of the two).
const WG_MEM8: u64 = 16384 + 1024 + 5120;

/// The digit width used by [`RadixSort::new`]: on lavapipe 4-bit digits (8 passes for 32 bits) cost
/// less CPU time than 8-bit ones (4 passes) at 1M and 8M pairs (see `benches/radix_sort.rs`): the
/// 8-bit scatter's local split through workgroup memory and the 8-bit histogram's workgroup atomics
/// cost about as much as the four passes they save. Discrete GPUs usually favour 8-bit digits (CUB,
/// GPUSorting); that is unmeasured here.
pub const DEFAULT_DIGIT_BITS: u32 = 4;

/// A prepared radix sort of up to `capacity` (key, value) pairs on the low `key_bits` bits of the keys.
#[derive(Debug)]
pub struct RadixSort {
    capacity: usize,
    key_bits: u32,
    digit_bits: u32,
    alt_keys: Tensor,
    alt_vals: Tensor,
    hist: Tensor,
    offsets: Tensor,
    scan: Scan,
}

impl RadixSort {
    /// A sort on the low `key_bits` (1..=32) bits with [`DEFAULT_DIGIT_BITS`] bits per pass.
    pub fn new(gpu: &Gpu, capacity: usize, key_bits: u32) -> Result<RadixSort> {
        RadixSort::with_digit_bits(gpu, capacity, key_bits, DEFAULT_DIGIT_BITS)
    }

    /// A sort with `digit_bits` (4 or 8) bits per pass; a last pass of 4 bits or fewer uses the 4-bit kernels.
    pub fn with_digit_bits(gpu: &Gpu, capacity: usize, key_bits: u32, digit_bits: u32) -> Result<RadixSort> {
        const OP: &str = "radix_sort";
        if !(1..=32).contains(&key_bits) {
            return shape_err(OP, format!("key_bits must be 1..=32, got {key_bits}"));
        }
        if digit_bits != 4 && digit_bits != 8 {
            return shape_err(OP, format!("digit_bits must be 4 or 8, got {digit_bits}"));
        }
        // scatter8 keeps a tile of (key, value) pairs (16 KiB) and its tables in workgroup memory.
        let wg_mem = gpu.limits().max_compute_workgroup_storage_size as u64;
        if digit_bits == 8 && wg_mem < WG_MEM8 {
            return Err(crate::Error::Limit {
                op: OP,
                msg: format!("8-bit digits need {WG_MEM8} bytes of workgroup memory"),
                name: "max_compute_workgroup_storage_size (use 4-bit digits)",
                limit: wg_mem,
            });
        }
        if capacity > u32::MAX as usize / 2 {
            return shape_err(OP, format!("capacity {capacity} is too large for u32 indices"));
        }
        let n = capacity.max(1);
        // The larger histogram of the two kernel families: 16 digits per 4096 keys or 256 per 2048.
        let hist_len = (n.div_ceil(TILE4) * 16).max(if digit_bits == 8 { n.div_ceil(TILE8) * 256 } else { 0 });
        Ok(RadixSort {
            capacity,
            key_bits,
            digit_bits,
            alt_keys: gpu.zeros(&[n], DType::U32)?,
            alt_vals: gpu.zeros(&[n], DType::U32)?,
            hist: gpu.zeros(&[hist_len], DType::U32)?,
            offsets: gpu.zeros(&[hist_len], DType::U32)?,
            scan: Scan::new(gpu, hist_len)?,
        })
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The digit width of each pass, low bits first.
    pub fn pass_bits(&self) -> Vec<u32> {
        let mut out = Vec::new();
        let mut done = 0;
        while done < self.key_bits {
            let b = self.digit_bits.min(self.key_bits - done);
            out.push(b);
            done += b;
        }
        out
    }

    /// Sorts `keys[0..n]` and `values[0..n]` in place by `keys & (2^key_bits - 1)`, stably (equal keys keep
    /// their order, which the values show). `n = 0` does nothing. Both are u32 tensors of at least `n`
    /// (for [`Count::Device`]: `capacity`) elements in different buffers. After an odd number of passes
    /// a final copy brings the result back from the internal buffers.
    pub fn kernels(&self, gpu: &Gpu, keys: &Tensor, values: &Tensor, count: Count) -> Result<Passes> {
        const OP: &str = "radix_sort";
        let count = CountSource::new(gpu, OP, count, self.capacity)?;
        check_u32(OP, &[("keys", keys), ("values", values)])?;
        let n = count.bound();
        check_len(OP, &[("keys", keys), ("values", values)], n)?;
        check_distinct(OP, &[("keys", keys), ("values", values)])?;
        let shaders = (&SHADER, &SHADER_PORTABLE);
        // The internal buffers start at 0: the caller's offsets decide whether vec4 views can be used.
        let aligned =
            [("ALIGNED", (keys.offset().is_multiple_of(4) && values.offset().is_multiple_of(4)) as u32 as f64)];
        let c = &count.tensor;
        let (cap, count_off) = (self.capacity as u32, c.offset() as u32);
        let bufs = [(keys, values), (&self.alt_keys, &self.alt_vals)];
        let mut list: Vec<Kernel> = Vec::new();
        let mut shift = 0;
        let pass_bits = self.pass_bits();
        for (pass, &bits) in pass_bits.iter().enumerate() {
            let ((sk, sv), (dk, dv)) = (bufs[pass % 2], bufs[1 - pass % 2]);
            let wide = bits > 4;
            let (tile, radix, hist, scatter) =
                if wide { (TILE8, 256, "hist8", "scatter8") } else { (TILE4, 16, "hist4", "scatter4") };
            let mask = if bits == 32 { u32::MAX } else { (1u32 << bits) - 1 };
            let p = Params {
                count_off,
                cap,
                shift,
                mask,
                src_off: sk.offset() as u32,
                src_val_off: sv.offset() as u32,
                dst_off: dk.offset() as u32,
                dst_val_off: dv.offset() as u32,
            };
            let grid = count.grid(gpu, 1, 1, tile)?;
            let label = format!("radix_sort.{pass}");
            let pl = pipeline(gpu, shaders, WG, hist, &aligned)?;
            list.push(gpu.kernel(format!("{label}.{hist}"), pl, &p, &[c, sk, sk, &self.hist], grid.clone())?);
            let job = Job {
                count: &count,
                n_div: tile,
                n_mul: radix,
                src: &self.hist,
                dst: &self.offsets,
                total: None,
                flags: false,
            };
            list.extend(self.scan.build(gpu, &job)?);
            let pl = pipeline(gpu, shaders, WG, scatter, &aligned)?;
            let tensors = [c, sk, sk, &self.offsets, sv, sv, dk, dv];
            list.push(gpu.kernel(format!("{label}.{scatter}"), pl, &p, &tensors, grid)?);
            shift += bits;
        }
        if pass_bits.len() % 2 == 1 {
            // The result is in the internal buffers: copy keys, then values, back.
            let pl = pipeline(gpu, shaders, WG, "copy", &aligned)?;
            for (name, src, dst) in [("keys", &self.alt_keys, keys), ("values", &self.alt_vals, values)] {
                let p = Params {
                    count_off,
                    cap,
                    src_off: src.offset() as u32,
                    dst_off: dst.offset() as u32,
                    ..bytemuck::Zeroable::zeroed()
                };
                let grid = count.grid(gpu, 1, 1, TILE4)?;
                list.push(gpu.kernel(
                    format!("radix_sort.copy.{name}"),
                    pl.clone(),
                    &p,
                    &[c, src, src, dst, dst],
                    grid,
                )?);
            }
        }
        count.finish(gpu, list)
    }
}
