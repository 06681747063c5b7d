//! GPU hash table from u32 keys (linearised `(z, y, x)` voxel keys) to u32 values
//! (`shaders/hash_table.wgsl`): open addressing with linear probing, keys claimed with
//! `atomicCompareExchangeWeak`, lock-free (no invocation waits for another).
//!
//! - Capacity: the next power of two at or above `2 * max_elements` (load factor at most 1/2).
//! - [`EMPTY`] (`0xFFFFFFFF`) marks a free slot and is not a valid key: [`HashTable::insert`] skips
//!   such entries and counts them in [`HashTable::status`]; looking it up gives [`EMPTY`].
//! - Duplicate keys keep the smallest of their values, whatever the order of the invocations, so the
//!   table's content is deterministic. A stored value of [`EMPTY`] is indistinguishable from absence.
//! - Lookups of absent keys return [`EMPTY`].
//!
//! Per frame: [`HashTable::clear`], then inserts, then lookups, all recorded without host syncs; the
//! element counts may come from GPU counters ([`Count::Device`]).

use super::scan::{check_distinct, check_len, check_u32, CountSource};
use super::{Count, Passes};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};

pub const SHADER: Shader = Shader { name: "hash_table", parts: &[include_str!("../../shaders/hash_table.wgsl")] };

shader_params! {
    /// `hash_table.wgsl`'s uniform: the count's offset and clamp, the slot mask (capacity - 1) and the offsets.
    pub struct Params {
        pub count_off: u32,
        pub cap: u32,
        pub mask: u32,
        pub keys_off: u32,
        pub vals_off: u32,
        pub out_off: u32,
        pub status_off: u32,
    }
}

/// The free-slot marker, the value of absent keys, and the one key that cannot be stored.
pub const EMPTY: u32 = u32::MAX;

/// A prepared table for up to `max_elements` insertions per clear.
#[derive(Debug)]
pub struct HashTable {
    max_elements: usize,
    capacity: usize,
    keys: Tensor,
    values: Tensor,
    status: Tensor,
}

impl HashTable {
    /// Allocates the table (2 x capacity u32). It starts unusable until [`HashTable::clear`] runs.
    pub fn new(gpu: &Gpu, max_elements: usize) -> Result<HashTable> {
        const OP: &str = "hash_table";
        let capacity = (2 * max_elements.max(1)).next_power_of_two();
        if capacity > 1 << 31 {
            return shape_err(OP, format!("{max_elements} elements need more than 2^31 slots"));
        }
        Ok(HashTable {
            max_elements,
            capacity,
            keys: gpu.zeros(&[capacity], DType::U32)?,
            values: gpu.zeros(&[capacity], DType::U32)?,
            status: gpu.zeros(&[1], DType::U32)?,
        })
    }

    pub fn max_elements(&self) -> usize {
        self.max_elements
    }
    /// Slots in the table (a power of two).
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// The slots' keys ([`EMPTY`] where free) and values, for inspection.
    pub fn slots(&self) -> (&Tensor, &Tensor) {
        (&self.keys, &self.values)
    }
    /// One u32: how many inserted entries since the last clear had the reserved key [`EMPTY`] (and were skipped).
    pub fn status(&self) -> &Tensor {
        &self.status
    }

    fn params(&self, count: &CountSource, cap: usize, keys_off: usize, vals_off: usize, out_off: usize) -> Params {
        Params {
            count_off: count.tensor.offset() as u32,
            cap: cap as u32,
            mask: (self.capacity - 1) as u32,
            keys_off: keys_off as u32,
            vals_off: vals_off as u32,
            out_off: out_off as u32,
            status_off: self.status.offset() as u32,
        }
    }

    /// Empties every slot and zeroes the status.
    pub fn clear(&self, gpu: &Gpu) -> Result<Kernel> {
        let pl = gpu.pipeline(&SHADER, "clear", &[])?;
        let p = Params {
            mask: (self.capacity - 1) as u32,
            status_off: self.status.offset() as u32,
            ..bytemuck::Zeroable::zeroed()
        };
        let grid = gpu.grid(self.capacity.div_ceil(256) as u64)?;
        gpu.kernel("hash_table.clear", pl, &p, &[&self.keys, &self.values, &self.status], grid)
    }

    /// Inserts `(keys[i], values[i])` for `i < n`; at most `max_elements` entries per clear (larger
    /// device counts are clamped to it). `n = 0` inserts nothing. u32 tensors of at least `n` (for
    /// [`Count::Device`]: `max_elements`) elements.
    pub fn insert(&self, gpu: &Gpu, keys: &Tensor, values: &Tensor, count: Count) -> Result<Passes> {
        const OP: &str = "hash_table.insert";
        let count = CountSource::new(gpu, OP, count, self.max_elements)?;
        check_u32(OP, &[("keys", keys), ("values", values)])?;
        let n = count.bound();
        check_len(OP, &[("keys", keys), ("values", values)], n)?;
        check_distinct(OP, &[("keys", keys), ("status", &self.status), ("table", &self.keys)])?;
        check_distinct(OP, &[("values", values), ("status", &self.status), ("table", &self.values)])?;
        let pl = gpu.pipeline(&SHADER, "insert", &[])?;
        let p = self.params(&count, self.max_elements, keys.offset(), values.offset(), 0);
        let tensors = [&self.keys, &self.values, &count.tensor, keys, values, &self.status];
        let k = gpu.kernel(OP, pl, &p, &tensors, count.grid(gpu, 1, 1, 256)?)?;
        count.finish(gpu, vec![k])
    }

    /// `out[i]` = the value stored for `queries[i]`, or [`EMPTY`] when absent, for `i < n`. `n = 0`
    /// looks up nothing. u32 tensors of at least `n` elements; a [`Count::Device`] is clamped to
    /// the length of `queries`.
    pub fn lookup(&self, gpu: &Gpu, queries: &Tensor, out: &Tensor, count: Count) -> Result<Passes> {
        const OP: &str = "hash_table.lookup";
        let cap = queries.numel();
        let count = CountSource::new(gpu, OP, count, cap)?;
        check_u32(OP, &[("queries", queries), ("out", out)])?;
        let n = count.bound();
        check_len(OP, &[("out", out)], n)?;
        check_distinct(OP, &[("queries", queries), ("out", out), ("table", &self.keys), ("values", &self.values)])?;
        let pl = gpu.pipeline(&SHADER, "lookup", &[])?;
        let p = self.params(&count, cap, queries.offset(), 0, out.offset());
        let tensors = [&self.keys, &self.values, &count.tensor, queries, out];
        let k = gpu.kernel(OP, pl, &p, &tensors, count.grid(gpu, 1, 1, 256)?)?;
        count.finish(gpu, vec![k])
    }
}
