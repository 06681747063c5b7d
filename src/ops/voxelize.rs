//! Hard voxelization with the mean VFE (docs/model.md §3.1–3.2, `shaders/voxelize.wgsl`), built from
//! the crate's sort and compaction so that it is deterministic (bit-identical runs) and needs no host
//! sync:
//!
//! 1. every point gets its linear voxel key `(z * Gy + y) * Gx + x`, or an invalid key (sorting last)
//!    when any of its features is not finite (a NaN intensity would poison its voxel's mean), outside the open range `min < p < max`, or its
//!    `floor((p - min) / voxel_size)` (f32) falls outside the grid (mmcv's CPU voxelizer rejects those);
//! 2. a stable radix sort of (key, point index) groups the points by voxel, in input order within each;
//! 3. the segment heads are compacted (one entry per distinct voxel, their number on the GPU);
//! 4. a second stable radix sort orders the voxels by their first point (first appearance);
//! 5. the first `max_voxels` voxels get their coordinates, point count (at most `max_points_per_voxel`,
//!    the first ones in input order) and the mean of those points' features; later voxels are dropped
//!    and counted, as are the points beyond `max_points_per_voxel`.
//!
//! This is mmcv's CPU `hard_voxelize` order (spconv's CUDA voxelizer keeps arbitrary points when a
//! voxel overflows). The voxel count stays on the GPU in [`Voxelize::count`] for later
//! [`Count::Device`] passes; [`Voxelize::stats`] holds every counter ([`VoxelStats`]).

use super::matmul::idx;
use super::radix_sort::RadixSort;
use super::scan::{CountSource, Passes};
use super::{compact::Compact, Count};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Shader, Tensor};
pub use crate::types::voxelize::{VoxelStats, VoxelizeDesc, STATS};

pub const SHADER: Shader = Shader { name: "voxelize", parts: &[include_str!("../../shaders/voxelize.wgsl")] };

const OP: &str = "voxelize";

shader_params! {
    /// `voxelize.wgsl`'s uniform: the count and point capacity, features, the per-voxel and voxel limits,
    /// the grid, the key of an out-of-grid point, the points' offset, and the range and voxel size.
    pub struct Params {
        pub count_off: u32,
        pub cap: u32,
        pub features: u32,
        pub max_points: u32,
        pub max_voxels: u32,
        pub gx: u32,
        pub gy: u32,
        pub gz: u32,
        pub invalid_key: u32,
        pub pts_off: u32,
        pub _p0: u32,
        pub _p1: u32,
        pub range_min: [f32; 4],
        pub range_max: [f32; 4],
        pub voxel_size: [f32; 4],
    }
}

/// A prepared voxelizer for up to `max_points` points: its sorts, scratch and outputs.
#[derive(Debug)]
pub struct Voxelize {
    desc: VoxelizeDesc,
    max_points: usize,
    key_sort: RadixSort,
    first_sort: RadixSort,
    compact: Compact,
    keys: Tensor,
    idx: Tensor,
    flags: Tensor,
    seg_start: Tensor,
    first: Tensor,
    order: Tensor,
    coords: Tensor,
    features: Tensor,
    num_points: Tensor,
    stats: Tensor,
}

/// Bits of the largest value `v`.
fn bits_for(v: usize) -> u32 {
    (usize::BITS - v.leading_zeros()).max(1)
}

impl Voxelize {
    pub fn new(gpu: &Gpu, desc: &VoxelizeDesc, max_points: usize) -> Result<Voxelize> {
        if desc.features < 3 {
            return shape_err(OP, format!("points need x, y, z: {} features", desc.features));
        }
        if desc.max_points_per_voxel == 0 || desc.max_voxels == 0 {
            return shape_err(OP, "max_points_per_voxel and max_voxels must be positive");
        }
        if desc.grid_xyz.contains(&0) || desc.cells() >= u32::MAX as usize {
            return shape_err(OP, format!("grid {:?} is empty or has 2^32 cells or more", desc.grid_xyz));
        }
        for a in 0..3 {
            let (lo, hi, s) = (desc.range_min[a], desc.range_max[a], desc.voxel_size[a]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi && s.is_finite() && s > 0.0) {
                return shape_err(OP, format!("axis {a}: range [{lo}, {hi}] with voxel size {s}"));
            }
        }
        idx(OP, max_points.max(1) * desc.features)?;
        idx(OP, desc.max_voxels * desc.features.max(4))?;
        let n = max_points.max(1);
        let u32s = |len: usize| gpu.zeros(&[len.max(1)], DType::U32);
        Ok(Voxelize {
            desc: desc.clone(),
            max_points,
            // The invalid key (cells) must sort last: sort on enough bits to hold it.
            key_sort: RadixSort::new(gpu, max_points, bits_for(desc.cells()))?,
            first_sort: RadixSort::new(gpu, max_points, bits_for(n - 1))?,
            compact: Compact::new(gpu, max_points)?,
            keys: u32s(n)?,
            idx: u32s(n)?,
            flags: u32s(n)?,
            seg_start: u32s(n)?,
            first: u32s(n)?,
            order: u32s(n)?,
            coords: gpu.zeros(&[desc.max_voxels, 4], DType::I32)?,
            features: gpu.zeros(&[desc.max_voxels, desc.features], DType::F32)?,
            num_points: gpu.zeros(&[desc.max_voxels], DType::U32)?,
            stats: gpu.zeros(&[STATS], DType::U32)?,
        })
    }

    pub fn desc(&self) -> &VoxelizeDesc {
        &self.desc
    }
    pub fn max_points(&self) -> usize {
        self.max_points
    }
    /// `[max_voxels, 4]` i32 `(b = 0, z, y, x)`; rows at and after the voxel count are zero.
    pub fn coords(&self) -> &Tensor {
        &self.coords
    }
    /// `[max_voxels, F]` f32: the mean of each voxel's kept points' features.
    pub fn features(&self) -> &Tensor {
        &self.features
    }
    /// `[max_voxels]` u32: kept points per voxel (1..=max_points_per_voxel).
    pub fn num_points(&self) -> &Tensor {
        &self.num_points
    }
    /// `[1]` u32 on the GPU: the voxel count (a view of the first counter of [`Voxelize::stats`]).
    pub fn count(&self) -> Tensor {
        self.stats.view(0, &[1]).expect("stats holds STATS counters")
    }
    /// `[STATS]` u32 counters, see [`VoxelStats::from_words`].
    pub fn stats(&self) -> &Tensor {
        &self.stats
    }
    /// Downloads the counters (a host sync: for tests and reports, not the frame path).
    pub fn read_stats(&self, gpu: &Gpu) -> Result<VoxelStats> {
        Ok(VoxelStats::from_words(&gpu.download::<u32>(&self.stats)?))
    }

    fn params(&self, count_off: usize, pts_off: usize) -> Params {
        let d = &self.desc;
        let vec4 = |v: [f32; 3]| [v[0], v[1], v[2], 0.0];
        Params {
            count_off: count_off as u32,
            cap: self.max_points as u32,
            features: d.features as u32,
            max_points: d.max_points_per_voxel.min(u32::MAX as usize) as u32,
            max_voxels: d.max_voxels as u32,
            gx: d.grid_xyz[0] as u32,
            gy: d.grid_xyz[1] as u32,
            gz: d.grid_xyz[2] as u32,
            invalid_key: d.cells() as u32,
            pts_off: pts_off as u32,
            _p0: 0,
            _p1: 0,
            range_min: vec4(d.range_min),
            range_max: vec4(d.range_max),
            voxel_size: vec4(d.voxel_size),
        }
    }

    /// The kernels voxelizing the first `count` rows of `points [N, F]` f32 (`count` at most
    /// [`Voxelize::max_points`]; a [`Count::Device`] is clamped to it). Every run rewrites all outputs
    /// and counters. Zero points give zero voxels.
    pub fn kernels(&self, gpu: &Gpu, points: &Tensor, count: Count) -> Result<Passes> {
        let f = self.desc.features;
        if points.dtype() != DType::F32 || points.shape().len() != 2 || points.shape()[1] != f {
            return shape_err(
                OP,
                format!("points must be [N, {f}] f32, got {:?} {:?}", points.dtype(), points.shape()),
            );
        }
        let bound = match count {
            Count::Host(n) => n,
            Count::Device(_) => self.max_points,
        };
        if bound > self.max_points {
            return shape_err(OP, format!("{bound} points exceed the prepared {}", self.max_points));
        }
        if points.shape()[0] < bound {
            return shape_err(OP, format!("{} points given, the count is {bound}", points.shape()[0]));
        }
        idx(OP, points.offset() + points.numel())?;
        let n_src = CountSource::new(gpu, OP, count, self.max_points)?;
        let p = self.params(n_src.tensor.offset(), points.offset());
        let wg = |n: usize| gpu.grid(n.div_ceil(256) as u64);
        let pl = |entry: &str| gpu.pipeline(&SHADER, entry, &[("F", f as f64)]);
        let count_t = n_src.tensor.clone();
        let stats = &self.stats;

        let clear = gpu.kernel("voxelize.clear", pl("clear")?, &p, &[stats], wg(1)?)?;
        let tensors = [stats, &count_t, points, &self.keys, &self.idx];
        let keys = gpu.kernel("voxelize.keys", pl("keys")?, &p, &tensors, n_src.grid(gpu, 1, 1, 256)?)?;
        let tensors = [&count_t, &self.keys, &self.flags];
        let heads = gpu.kernel("voxelize.heads", pl("heads")?, &p, &tensors, n_src.grid(gpu, 1, 1, 256)?)?;
        let front = n_src.finish(gpu, vec![clear, keys])?;
        let sort_keys = self.key_sort.kernels(gpu, &self.keys, &self.idx, count)?;
        let heads = Passes::new(vec![heads], vec![count_t]);
        let distinct = self.stats.view(7, &[1])?;
        let compact = self.compact.kernels(gpu, &self.flags, None, &self.seg_start, &distinct, count)?;

        // Per distinct voxel: its first point, then the voxels in order of first appearance.
        let m_src = CountSource::new(gpu, OP, Count::Device(&distinct), self.max_points)?;
        let p = self.params(0, points.offset());
        let tensors = [stats, &self.seg_start, &self.idx, &self.first, &self.order];
        let firsts = gpu.kernel("voxelize.firsts", pl("firsts")?, &p, &tensors, m_src.grid(gpu, 1, 1, 256)?)?;
        let firsts = m_src.finish(gpu, vec![firsts])?;
        let sort_first = self.first_sort.kernels(gpu, &self.first, &self.order, Count::Device(&distinct))?;
        let m_src = CountSource::new(gpu, OP, Count::Device(&distinct), self.max_points)?;
        let tensors = [
            stats,
            &self.seg_start,
            &self.idx,
            &self.order,
            points,
            &self.coords,
            &self.features,
            &self.num_points,
            &self.keys,
        ];
        let voxels = gpu.kernel("voxelize.voxels", pl("voxels")?, &p, &tensors, m_src.grid(gpu, 1, 1, 256)?)?;
        let voxels = m_src.finish(gpu, vec![voxels])?;
        let tensors = [stats, &self.coords, &self.features, &self.num_points];
        let finish = gpu.kernel("voxelize.finish", pl("finish")?, &p, &tensors, wg(self.desc.max_voxels)?)?;
        let finish = Passes::new(vec![finish], vec![]);
        Ok(Passes::chain(vec![front, sort_keys, heads, compact, firsts, sort_first, voxels, finish]))
    }
}
