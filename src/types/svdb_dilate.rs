//! What one SVDB dilation saw.

/// The counters of one dilation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DilateStats {
    /// Voxels after the dilation (at most the capacity).
    pub voxels: u32,
    /// Foreground cells that had no voxel (the original's `num_added`, before any capacity cut).
    pub added: u32,
    /// Foreground cells.
    pub foreground: u32,
    /// New voxels that did not fit the capacity.
    pub over_capacity: u32,
    /// Existing voxels off the `b = 0, z = 0` BEV plane (ignored for the occupancy).
    pub off_grid: u32,
}
