//! Top-k of f32 scores (docs/model.md §6.2, the head's proposals; `shaders/top_k.wgsl`): the `k`
//! largest scores in descending order, ties broken by the lower index, as u32 indices and f32 values.
//!
//! Select, then sort: each score has a 32-bit key whose ascending order is the scores' descending
//! order; a histogram of the keys' top 12 bits finds the bin holding the k-th largest, every score in
//! that bin or above is compacted (in index order), and only those candidates go through the stable
//! radix sort; the first `k` are gathered. Ties (even a whole array of equal scores, which makes every
//! score a candidate) stay in index order. Order of special values: NaN first (as `torch.topk`, which
//! ranks NaN above every number), then `+inf`, the numbers, `-inf`; `-0.0` ties with `+0.0` and every
//! NaN with every other NaN.
//!
//! Counts: with a host count, `k > n` is an error. With a device count (e.g. a GPU counter) below `k`,
//! the entries past it are `u32::MAX` with value `-inf`.

use super::compact::Compact;
use super::matmul::idx;
use super::radix_sort::RadixSort;
use super::scan::{CountSource, Passes};
use super::{check_f32, Count};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Shader, Tensor};

pub const SHADER: Shader = Shader { name: "top_k", parts: &[include_str!("../../shaders/top_k.wgsl")] };

const OP: &str = "top_k";

shader_params! {
    /// `top_k.wgsl`'s uniform: the count, capacity, `k` and the offsets.
    pub struct Params {
        pub count_off: u32,
        pub cap: u32,
        pub k: u32,
        pub scores_off: u32,
        pub indices_off: u32,
        pub values_off: u32,
        pub _p0: u32,
        pub _p1: u32,
    }
}
/// The largest `k` (`num_proposals` is 200).
pub const MAX_K: usize = 1024;
/// Index of the entries past a device count.
pub const NONE: u32 = u32::MAX;

/// A prepared top-k of up to `capacity` scores.
#[derive(Debug)]
pub struct TopK {
    capacity: usize,
    k: usize,
    sort: RadixSort,
    compact: Compact,
    hist: Tensor,
    /// `[4]` u32: the threshold bin, the candidate count.
    sel: Tensor,
    flags: Tensor,
    cand: Tensor,
    keys: Tensor,
    idx: Tensor,
}

/// Histogram bins (the keys' top 12 bits) and scores per histogram workgroup.
const BINS: usize = 4096;
const TILE: usize = 4096;

impl TopK {
    pub fn new(gpu: &Gpu, capacity: usize, k: usize) -> Result<TopK> {
        if k == 0 || k > MAX_K {
            return shape_err(OP, format!("k must be 1..={MAX_K}, got {k}"));
        }
        let n = capacity.max(1);
        Ok(TopK {
            capacity,
            k,
            sort: RadixSort::new(gpu, capacity, 32)?,
            compact: Compact::new(gpu, capacity)?,
            hist: gpu.zeros(&[BINS], DType::U32)?,
            sel: gpu.zeros(&[4], DType::U32)?,
            flags: gpu.zeros(&[n], DType::U32)?,
            cand: gpu.zeros(&[n], DType::U32)?,
            keys: gpu.zeros(&[n], DType::U32)?,
            idx: gpu.zeros(&[n], DType::U32)?,
        })
    }

    pub fn k(&self) -> usize {
        self.k
    }

    /// `indices [k]` u32 and `values [k]` f32 of the top `k` of `scores[0..count]` (a flat f32 tensor of
    /// at least `count` elements; for [`Count::Device`], clamped to the capacity).
    pub fn kernels(
        &self,
        gpu: &Gpu,
        scores: &Tensor,
        count: Count,
        indices: &Tensor,
        values: &Tensor,
    ) -> Result<Passes> {
        check_f32(OP, &[scores, values])?;
        if indices.dtype() != DType::U32 || indices.numel() != self.k || values.numel() != self.k {
            return shape_err(
                OP,
                format!(
                    "indices must be {} u32 and values {} f32, got {:?} and {:?}",
                    self.k,
                    self.k,
                    indices.shape(),
                    values.shape()
                ),
            );
        }
        match count {
            Count::Host(n) if n < self.k => {
                return shape_err(OP, format!("k = {} exceeds the {n} scores", self.k));
            }
            Count::Host(n) if n > scores.numel() || n > self.capacity => {
                return shape_err(OP, format!("count {n}: {} scores, capacity {}", scores.numel(), self.capacity));
            }
            Count::Device(_) if scores.numel() < self.capacity => {
                return shape_err(
                    OP,
                    format!("{} scores for a device count of capacity {}", scores.numel(), self.capacity),
                );
            }
            _ => {}
        }
        for t in [scores, indices, values] {
            idx(OP, t.offset() + t.numel())?;
        }
        let src = CountSource::new(gpu, OP, count, self.capacity)?;
        let p = Params {
            count_off: src.tensor.offset() as u32,
            cap: self.capacity as u32,
            k: self.k as u32,
            scores_off: scores.offset() as u32,
            indices_off: indices.offset() as u32,
            values_off: values.offset() as u32,
            _p0: 0,
            _p1: 0,
        };
        let ct = src.tensor.clone();
        let pl = |e: &str| gpu.pipeline(&SHADER, e, &[]);
        let (hist, sel) = (&self.hist, &self.sel);
        let clear = gpu.kernel("top_k.clear", pl("clear")?, &p, &[hist], gpu.grid(BINS.div_ceil(256) as u64)?)?;
        let tensors = [&ct, scores, hist];
        let histk = gpu.kernel("top_k.hist", pl("hist_main")?, &p, &tensors, src.grid(gpu, 1, 1, TILE)?)?;
        let select = gpu.kernel("top_k.select", pl("select_main")?, &p, &[hist, sel], gpu.grid(1)?)?;
        let tensors = [&ct, scores, sel, &self.flags];
        let flags = gpu.kernel("top_k.flags", pl("flags_main")?, &p, &tensors, src.grid(gpu, 1, 1, 256)?)?;
        let front = src.finish(gpu, vec![clear, histk, select, flags])?;
        let n_cand = self.sel.view(1, &[1])?;
        let compact = self.compact.kernels(gpu, &self.flags, None, &self.cand, &n_cand, count)?;
        let c_src = CountSource::new(gpu, OP, Count::Device(&n_cand), self.capacity)?;
        let tensors = [sel, scores, &self.cand, &self.keys, &self.idx];
        let cands = gpu.kernel("top_k.cands", pl("cands")?, &p, &tensors, c_src.grid(gpu, 1, 1, 256)?)?;
        let cands = c_src.finish(gpu, vec![cands])?;
        let sort = self.sort.kernels(gpu, &self.keys, &self.idx, Count::Device(&n_cand))?;
        let tensors = [sel, scores, &self.idx, indices, values];
        let gather = gpu.kernel("top_k.gather", pl("gather")?, &p, &tensors, gpu.grid(self.k.div_ceil(256) as u64)?)?;
        Ok(Passes::chain(vec![front, compact, cands, sort, Passes::new(vec![gather], vec![ct])]))
    }
}
