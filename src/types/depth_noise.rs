//! How the depth-noise corruption changes a camera's depth distribution.

/// What a corrupted pixel's distribution becomes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthNoiseMode {
    /// 1 at one uniformly random bin, 0 elsewhere.
    OneHot = 0,
    /// Independent uniform values in (0, 1] per bin, divided by their sum.
    Random = 1,
}
