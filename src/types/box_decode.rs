//! The BEV grid geometry of the head's box decoding.

/// The BEV grid geometry and the filter range of the decoding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geometry {
    pub nx: usize,
    pub ny: usize,
    /// `out_size_factor` (8).
    pub scale: f32,
    /// Voxel size `[x, y]` and the point-cloud range minimum `[x, y]`.
    pub voxel: [f32; 2],
    pub min: [f32; 2],
    /// `post_center_range`: min xyz, max xyz.
    pub range: [f32; 6],
}

impl Geometry {
    /// The world `(x, y)` of a proposal with centre offset `(cx, cy)` at `cell = y * X + x`.
    pub fn world(&self, cx: f32, cy: f32, cell: usize) -> (f32, f32) {
        let gx = (cell % self.nx) as f32 + 0.5;
        let gy = (cell / self.nx) as f32 + 0.5;
        ((cx + gx) * self.scale * self.voxel[0] + self.min[0], (cy + gy) * self.scale * self.voxel[1] + self.min[1])
    }
}
