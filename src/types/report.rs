//! What a frame lost on its way through the detector ([`FrameReport`]): the voxelizer's counters
//! (non-finite points, points outside the range, voxels over `max_voxels` and their points, points over
//! `max_points_per_voxel`), the sparse encoder's dropped output sites and the SVDB dilation's counters.
//!
//! The counters are copied on the GPU into the words just before the detections (the count of
//! non-finite outputs is the detections' own last word), so the report comes back in the frame's one
//! readback (`Detector::detect` fills `Detections::report`). Nothing is
//! dropped silently: a frame with more points than the detector's `max_points` is an error, not a
//! truncation, so it has no counter here.

use super::svdb_dilate::DilateStats;
use super::voxelize::{VoxelStats, STATS};

/// Words of the report before the encoder's per-map counters: voxelizer [`STATS`], then the encoder's
/// BEV site count, then the dilation's five counters; the dropped-site counters follow.
pub const FIXED_WORDS: usize = STATS + 1 + 5;

/// The counters of one frame, all from the GPU except `points`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameReport {
    /// Point rows the frame gave.
    pub points: u32,
    /// The voxelizer's counters (`voxels` is the number of voxels the encoder saw).
    pub voxels: VoxelStats,
    /// Sites of `lidar.encoder_bev` (BEV cells with LiDAR features).
    pub encoder_bev_sites: u32,
    /// Output sites the sparse encoder's strided convolutions dropped past their capacity (0 in a sound
    /// frame: the capacities are the worst case of their input).
    pub encoder_sites_dropped: u32,
    /// The SVDB dilation: voxels after it, cells added, foreground cells, added cells over capacity.
    pub dilation: DilateStats,
    /// Proposals whose decoded box or score came out NaN or infinite on the GPU (counted by the
    /// compaction over every proposal, kept or not: a NaN centre fails the range test and would vanish).
    pub non_finite_outputs: u32,
}

impl FrameReport {
    /// Parses the report words of a frame (layout in [`FIXED_WORDS`]) for a frame of `points` rows.
    pub fn from_words(points: u32, w: &[u32]) -> FrameReport {
        let word = |i: usize| w.get(i).copied().unwrap_or(0);
        let d = STATS + 1;
        FrameReport {
            points,
            voxels: VoxelStats::from_words(&(0..STATS).map(word).collect::<Vec<_>>()),
            encoder_bev_sites: word(STATS),
            encoder_sites_dropped: w.iter().skip(FIXED_WORDS).sum(),
            dilation: DilateStats {
                voxels: word(d),
                added: word(d + 1),
                foreground: word(d + 2),
                over_capacity: word(d + 3),
                off_grid: word(d + 4),
            },
            non_finite_outputs: 0,
        }
    }

    /// One line per degradation (points or voxels the model did not see), empty for a clean frame.
    pub fn warnings(&self) -> Vec<String> {
        let v = &self.voxels;
        let mut out = Vec::new();
        let mut say = |n: u32, what: &str| {
            if n > 0 {
                out.push(format!("{n} {what}"));
            }
        };
        say(v.non_finite, "points with a NaN or infinite value dropped");
        say(v.outside_range, "points outside point_cloud_range dropped");
        say(
            v.voxels_over_capacity,
            &format!("voxels over max_voxels dropped (holding {} points)", v.points_in_dropped_voxels),
        );
        say(v.points_over_max_per_voxel, "points over max_points_per_voxel left out of their voxel's mean");
        say(self.encoder_sites_dropped, "sparse encoder output sites dropped past capacity");
        say(self.dilation.over_capacity, "SVDB dilated voxels dropped past capacity");
        say(self.non_finite_outputs, "proposals with a NaN or infinite box or score: the outputs are not finite");
        out
    }
}
