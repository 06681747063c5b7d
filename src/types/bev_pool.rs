//! The sizes of a lift-splat and its BEV grid.

use crate::error::{shape_err, Error, Result};

/// The BEV grid, `(lower, upper, step)` per axis (`camera.bev_grid`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevGrid {
    pub x: [f64; 3],
    pub y: [f64; 3],
    pub z: [f64; 3],
}

impl BevGrid {
    /// Cells per axis `[X, Y, Z]`: `(upper - lower) / step`, rounded.
    pub fn size(&self) -> [usize; 3] {
        [self.x, self.y, self.z].map(|a| ((a[1] - a[0]) / a[2]).round().max(0.0) as usize)
    }
}

/// Sizes of a lift-splat.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevPoolDesc {
    /// Network input `[H_in, W_in]`.
    pub input_hw: [usize; 2],
    /// Camera feature map `[h, w]`.
    pub feature_hw: [usize; 2],
    /// `(d0, d1, step)` of `camera.depth_bins`.
    pub depth_bins: [f64; 3],
    pub grid: BevGrid,
    /// Context channels `C`.
    pub channels: usize,
}

impl BevPoolDesc {
    /// `D = len(arange(d0, d1, step)) = ceil((d1 - d0) / step)`.
    pub fn depth_count(&self) -> usize {
        let [d0, d1, s] = self.depth_bins;
        ((d1 - d0) / s).ceil().max(0.0) as usize
    }

    pub(crate) fn validate(&self) -> Result<()> {
        const OP: &str = "bev_pool";
        let [d0, d1, s] = self.depth_bins;
        let axes = [self.grid.x, self.grid.y, self.grid.z];
        if !(s > 0.0 && d1 > d0 && d0.is_finite() && d1.is_finite())
            || axes.iter().any(|a| !(a[2] > 0.0 && a[1] > a[0] && a[0].is_finite() && a[1].is_finite()))
        {
            return Err(Error::Invalid(format!("{OP}: bad depth bins or grid in {self:?}")));
        }
        let [gx, gy, gz] = self.grid.size();
        if self.input_hw.contains(&0) || self.feature_hw.contains(&0) || self.channels == 0 || gx * gy == 0 {
            return shape_err(OP, format!("empty size in {self:?}"));
        }
        if gz != 1 {
            return shape_err(OP, format!("the z axis must have one cell, {self:?} gives {gz}"));
        }
        Ok(())
    }
}
