//! Sparse → dense BEV scatter (docs/model.md §4.1 `dense(encoder_bev)`, §4.6, `shaders/bev_scatter.wgsl`):
//! rows `[N, C]` at coords `[N, 4]` `(b, z, y, x)` on the `b = 0, z = 0` plane become `[C, Y, X]`, zeros
//! elsewhere. The row count may be a GPU counter ([`Count::Device`]).
//!
//! Nothing out of range is written: rows whose coordinates are off the grid (or `b, z != 0`) are
//! counted in [`BevScatter::stats`]`[0]`; when several rows share a cell the lowest row wins (so the
//! result does not depend on scheduling) and the others are counted in `stats[1]`. The occupancy map
//! ([`BevScatter::occupancy`], `[Y, X]` u32: the winning row, or `u32::MAX` for an empty cell) is left
//! for later passes.

use super::matmul::idx;
use super::scan::{CountSource, Passes};
use super::{check_f32, Count};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Shader, Tensor};
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "bev_scatter", parts: &[include_str!("../../shaders/bev_scatter.wgsl")] };

const OP: &str = "bev_scatter";

shader_params! {
    /// `bev_scatter.wgsl`'s uniform.
    pub struct Params {
        pub count_off: u32,
        pub cap: u32,
        pub channels: u32,
        pub ny: u32,
        pub nx: u32,
        pub rows_off: u32,
        pub coords_off: u32,
        pub dense_off: u32,
    }
}

/// A prepared scatter of up to `capacity` rows of `channels` features onto a `[Y, X]` grid.
#[derive(Debug)]
pub struct BevScatter {
    channels: usize,
    hw: [usize; 2],
    capacity: usize,
    occupancy: Tensor,
    stats: Tensor,
}

impl BevScatter {
    pub fn new(gpu: &Gpu, channels: usize, hw: [usize; 2], capacity: usize) -> Result<BevScatter> {
        if channels == 0 || hw.contains(&0) {
            return shape_err(OP, format!("{channels} channels on a {hw:?} grid"));
        }
        idx(OP, channels * hw[0] * hw[1])?;
        idx(OP, capacity * channels.max(4))?;
        Ok(BevScatter {
            channels,
            hw,
            capacity,
            occupancy: gpu.zeros(&[hw[0], hw[1]], DType::U32)?,
            stats: gpu.zeros(&[2], DType::U32)?,
        })
    }

    /// `[Y, X]` u32: the row at each cell, `u32::MAX` where none.
    pub fn occupancy(&self) -> &Tensor {
        &self.occupancy
    }
    /// `[2]` u32: rows with coordinates off the grid, rows that lost their cell to a lower row.
    pub fn stats(&self) -> &Tensor {
        &self.stats
    }

    /// `dense [C, Y, X] = 0`, then row `r < count` of `rows [>= count, C]` f32 at `coords [>= count, 4]`
    /// i32 goes to `dense[:, y, x]`. A [`Count::Device`] is clamped to the prepared capacity.
    pub fn kernels(&self, gpu: &Gpu, rows: &Tensor, coords: &Tensor, count: Count, dense: &Tensor) -> Result<Passes> {
        let (c, [ny, nx]) = (self.channels, self.hw);
        check_f32(OP, &[rows, dense])?;
        if rows.shape().len() != 2 || rows.shape()[1] != c {
            return shape_err(OP, format!("rows must be [N, {c}], got {:?}", rows.shape()));
        }
        if coords.dtype() != DType::I32 || coords.shape().len() != 2 || coords.shape()[1] != 4 {
            return shape_err(OP, format!("coords must be [N, 4] i32, got {:?} {:?}", coords.dtype(), coords.shape()));
        }
        if dense.shape() != [c, ny, nx] {
            return shape_err(OP, format!("dense must be [{c}, {ny}, {nx}], got {:?}", dense.shape()));
        }
        let n = match count {
            Count::Host(n) => n,
            Count::Device(_) => self.capacity,
        };
        if n > self.capacity || rows.shape()[0] < n || coords.shape()[0] < n {
            return shape_err(
                OP,
                format!(
                    "count {n} (capacity {}) with {} rows and {} coords",
                    self.capacity,
                    rows.shape()[0],
                    coords.shape()[0]
                ),
            );
        }
        for t in [rows, coords, dense] {
            idx(OP, t.offset() + t.numel())?;
        }
        let src = CountSource::new(gpu, OP, count, self.capacity)?;
        let p = Params {
            count_off: src.tensor.offset() as u32,
            cap: self.capacity as u32,
            channels: c as u32,
            ny: ny as u32,
            nx: nx as u32,
            rows_off: rows.offset() as u32,
            coords_off: coords.offset() as u32,
            dense_off: dense.offset() as u32,
        };
        let (occ, stats, ct) = (&self.occupancy, &self.stats, &src.tensor.clone());
        let clear = gpu.kernel(
            format!("{OP}.clear"),
            gpu.pipeline(&SHADER, "clear", &[])?,
            &p,
            &[occ, stats, dense],
            gpu.grid((c * ny * nx).div_ceil(256) as u64)?,
        )?;
        let occupy = gpu.kernel(
            format!("{OP}.occupy"),
            gpu.pipeline(&SHADER, "occupy", &[])?,
            &p,
            &[occ, stats, ct, coords],
            src.grid(gpu, 1, 1, 256)?,
        )?;
        let scatter = gpu.kernel(
            format!("{OP}.scatter"),
            gpu.pipeline(&SHADER, "scatter", &[])?,
            &p,
            &[occ, stats, ct, coords, rows, dense],
            src.grid(gpu, 1, c, 256)?,
        )?;
        let mut passes = src.finish(gpu, vec![occupy, scatter])?;
        // The clear needs no count: put it first.
        passes.list.insert(0, clear);
        Ok(passes)
    }
}

/// Data moves unchanged.
pub const TOL: Tol = Tol { abs: 0.0, rel: 0.0 };
