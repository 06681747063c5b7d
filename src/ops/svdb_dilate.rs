//! SVDB dilation (docs/model.md §4.4, `shaders/svdb_dilate.wgsl`): BEV cells predicted foreground
//! (`sigmoid(logit) > float32(fg_threshold)`) that hold no voxel become new voxels `(0, 0, y, x)` with
//! the learned feature `add_features [C]`, appended in place after the existing voxels.
//!
//! The threshold test: the f32 sigmoid `1 / (1 + exp(-x))` (PyTorch's formula) is monotone in `x`, so
//! the host finds once the least f32 logit whose sigmoid, with a correctly rounded `exp`, exceeds the
//! f32 threshold ([`logit_bound`]), and the shader compares logits with it. That is the sigmoid's exact
//! decision on every device, where a device `exp` a few ulp off would flip cells right at the
//! threshold. (PyTorch's vectorised CPU `exp` is within 1 ulp, so a logit within an ulp or two of the
//! bound may still differ from the original; NaN logits are background, as `NaN > t` is false.)
//!
//! Order of the new voxels: raster order `y * X + x`. The original (`SVDB.expand_indices` in
//! `mmdet3d/models/middle_encoders/voxel_generation.py`) takes `torch.nonzero(fg_mask)` of the
//! `[B, 1, Y, X]` mask (row-major, so raster order), sets z = 0, drops those that coincide with an
//! existing voxel (`torch.unique(cat(indices, new), return_counts)`, keeping new cells whose count is 1),
//! and concatenates `[existing; new]` with features `[existing; add_features repeated]`. Existing voxels
//! keep their order and features.
//!
//! The existing count may be a GPU counter; the new count stays on the GPU ([`SvdbDilate::count`]),
//! and new voxels beyond the buffers' capacity are counted, not written ([`SvdbDilate::stats`]).

use super::compact::Compact;
use super::matmul::idx;
use super::scan::{CountSource, Passes};
use super::{check_f32, Count};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Shader, Tensor};
pub use crate::types::svdb_dilate::DilateStats;
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "svdb_dilate", parts: &[include_str!("../../shaders/svdb_dilate.wgsl")] };

const OP: &str = "svdb_dilate";

shader_params! {
    /// `svdb_dilate.wgsl`'s uniform: the count, capacity, channels and BEV grid, the offsets, and the
    /// foreground logit bound.
    pub struct Params {
        pub count_off: u32,
        pub cap: u32,
        pub channels: u32,
        pub ny: u32,
        pub nx: u32,
        pub coords_off: u32,
        pub feat_off: u32,
        pub bound: f32,
        pub logits_off: u32,
        pub add_off: u32,
        pub _p0: u32,
        pub _p1: u32,
    }
}

/// A prepared dilation over a `[Y, X]` BEV of voxels of `channels` features, buffers of `capacity` rows.
#[derive(Debug)]
pub struct SvdbDilate {
    channels: usize,
    hw: [usize; 2],
    capacity: usize,
    bound: f32,
    compact: Compact,
    occ: Tensor,
    flags: Tensor,
    new_cells: Tensor,
    fg_mask: Tensor,
    stats: Tensor,
}

impl SvdbDilate {
    /// `threshold` is `svdb.fg_threshold`, rounded to f32 as the original's comparison does.
    pub fn new(gpu: &Gpu, channels: usize, hw: [usize; 2], capacity: usize, threshold: f64) -> Result<SvdbDilate> {
        if channels == 0 || hw.contains(&0) || capacity == 0 {
            return shape_err(OP, format!("{channels} channels on a {hw:?} grid, capacity {capacity}"));
        }
        let cells = hw[0] * hw[1];
        idx(OP, capacity * channels.max(4))?;
        idx(OP, cells * channels)?;
        Ok(SvdbDilate {
            channels,
            hw,
            capacity,
            bound: logit_bound(threshold as f32),
            compact: Compact::new(gpu, cells)?,
            occ: gpu.zeros(&[cells], DType::U32)?,
            flags: gpu.zeros(&[cells], DType::U32)?,
            new_cells: gpu.zeros(&[cells], DType::U32)?,
            fg_mask: gpu.zeros(&[hw[0], hw[1]], DType::U32)?,
            stats: gpu.zeros(&[5], DType::U32)?,
        })
    }

    /// `[Y, X]` u32: 1 where `sigmoid(logit) > threshold` (the original's `fg_mask`).
    pub fn fg_mask(&self) -> &Tensor {
        &self.fg_mask
    }
    /// `[1]` u32 on the GPU: the voxel count after the dilation.
    pub fn count(&self) -> Tensor {
        self.stats.view(0, &[1]).expect("stats holds 5 counters")
    }
    /// `[5]` u32, see [`DilateStats`] (in its field order).
    pub fn stats(&self) -> &Tensor {
        &self.stats
    }
    pub fn read_stats(&self, gpu: &Gpu) -> Result<DilateStats> {
        let w: Vec<u32> = gpu.download(&self.stats)?;
        Ok(DilateStats { voxels: w[0], added: w[1], foreground: w[2], over_capacity: w[3], off_grid: w[4] })
    }

    /// Dilates the `count` voxels of `coords [cap, 4]` i32 / `features [cap, C]` f32 (in place: new
    /// voxels go to rows `count..`) with `logits [Y, X]` f32 and `add_features [C]` (or `[1, C]`) f32.
    pub fn kernels(
        &self,
        gpu: &Gpu,
        logits: &Tensor,
        coords: &Tensor,
        features: &Tensor,
        count: Count,
        add_features: &Tensor,
    ) -> Result<Passes> {
        let (c, [ny, nx], cap) = (self.channels, self.hw, self.capacity);
        check_f32(OP, &[logits, features, add_features])?;
        if logits.shape() != [ny, nx] {
            return shape_err(OP, format!("logits must be [{ny}, {nx}], got {:?}", logits.shape()));
        }
        if coords.dtype() != DType::I32 || coords.shape() != [cap, 4] {
            return shape_err(
                OP,
                format!("coords must be [{cap}, 4] i32, got {:?} {:?}", coords.dtype(), coords.shape()),
            );
        }
        if features.shape() != [cap, c] {
            return shape_err(OP, format!("features must be [{cap}, {c}], got {:?}", features.shape()));
        }
        if add_features.numel() != c {
            return shape_err(OP, format!("add_features must hold {c} values, got {:?}", add_features.shape()));
        }
        if let Count::Host(n) = count {
            if n > cap {
                return shape_err(OP, format!("count {n} exceeds the capacity {cap}"));
            }
        }
        for t in [logits, coords, features, add_features] {
            idx(OP, t.offset() + t.numel())?;
        }
        let n_src = CountSource::new(gpu, OP, count, cap)?;
        let p = Params {
            count_off: n_src.tensor.offset() as u32,
            cap: cap as u32,
            channels: c as u32,
            ny: ny as u32,
            nx: nx as u32,
            coords_off: coords.offset() as u32,
            feat_off: features.offset() as u32,
            bound: self.bound,
            logits_off: logits.offset() as u32,
            add_off: add_features.offset() as u32,
            _p0: 0,
            _p1: 0,
        };
        let pl = |e: &str| gpu.pipeline(&SHADER, e, &[]);
        let cells = ny * nx;
        let (st, occ, ct) = (&self.stats, &self.occ, &n_src.tensor.clone());
        let clear =
            gpu.kernel("svdb_dilate.clear", pl("clear")?, &p, &[st, occ], gpu.grid(cells.div_ceil(256) as u64)?)?;
        let mark =
            gpu.kernel("svdb_dilate.mark", pl("mark")?, &p, &[st, occ, ct, coords], n_src.grid(gpu, 1, 1, 256)?)?;
        let tensors = [st, occ, logits, &self.fg_mask, &self.flags];
        let flags =
            gpu.kernel("svdb_dilate.flags", pl("flags_main")?, &p, &tensors, gpu.grid(cells.div_ceil(256) as u64)?)?;
        let front = n_src.finish(gpu, vec![clear, mark, flags])?;
        let added = self.stats.view(1, &[1])?;
        let compact = self.compact.kernels(gpu, &self.flags, None, &self.new_cells, &added, Count::Host(cells))?;
        let a_src = CountSource::new(gpu, OP, Count::Device(&added), cells)?;
        let tensors = [st, &self.new_cells, ct, add_features, coords, features];
        let append = gpu.kernel("svdb_dilate.append", pl("append")?, &p, &tensors, a_src.grid(gpu, 1, c, 256)?)?;
        let finish = gpu.kernel("svdb_dilate.finish", pl("finish")?, &p, &[st, ct], gpu.grid(1)?)?;
        let back = a_src.finish(gpu, vec![append, finish])?;
        Ok(Passes::chain(vec![front, compact, back]))
    }
}

/// The least f32 `x` with `1 / (1 + exp(-x)) > threshold` in f32 arithmetic (the sigmoid is monotone
/// there), or NaN when no x passes (so that no comparison does). NaN thresholds pass nothing.
pub fn logit_bound(threshold: f32) -> f32 {
    let passes = |x: f32| 1.0f32 / (1.0 + (-x).exp()) > threshold;
    // f32 in increasing order as integers: -inf .. -0 = 0 = +0 .. +inf.
    let key = |x: f32| if x.is_sign_negative() { -((x.to_bits() & 0x7fff_ffff) as i64) } else { x.to_bits() as i64 };
    let value = |k: i64| if k < 0 { f32::from_bits((-k) as u32 | 0x8000_0000) } else { f32::from_bits(k as u32) };
    let (mut lo, mut hi) = (key(f32::NEG_INFINITY), key(f32::INFINITY));
    if !passes(f32::INFINITY) {
        return f32::NAN;
    }
    if passes(f32::NEG_INFINITY) {
        return f32::NEG_INFINITY;
    }
    // passes(value(hi)) and !passes(value(lo)).
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if passes(value(mid)) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    value(hi)
}

/// Comparisons and copies only.
pub const TOL: Tol = Tol { abs: 0.0, rel: 0.0 };
