//! The stages of a frame, which the detector's kernels are grouped by and the profile reports.

/// A stage of the frame, in execution order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stage {
    /// Image normalisation, ResNet stem and stages.
    ImageBackbone,
    /// CustomFPN: laterals, top-down sums, output conv.
    Fpn,
    /// LiDAR depth maps, their input net, the depth net and the depth softmax.
    DepthNet,
    /// The lift-splat BEV pooling.
    BevPool,
    Voxelization,
    /// `pts_middle_encoder` up to the BEV sites (maps and convolutions).
    SparseEncoder,
    Svdb,
    Sbdb,
    /// The DAL head's convolutions, query gathers, fusion and prediction layers.
    Head,
    /// Heatmap peak suppression, top-k proposals, box decoding, range filter and compaction.
    Decode,
}

impl Stage {
    pub const ALL: [Stage; 10] = [
        Stage::ImageBackbone,
        Stage::Fpn,
        Stage::DepthNet,
        Stage::BevPool,
        Stage::Voxelization,
        Stage::SparseEncoder,
        Stage::Svdb,
        Stage::Sbdb,
        Stage::Head,
        Stage::Decode,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::ImageBackbone => "image backbone",
            Stage::Fpn => "FPN",
            Stage::DepthNet => "depth net",
            Stage::BevPool => "BEV pool",
            Stage::Voxelization => "voxelization",
            Stage::SparseEncoder => "sparse encoder",
            Stage::Svdb => "SVDB",
            Stage::Sbdb => "SBDB",
            Stage::Head => "head",
            Stage::Decode => "decode",
        }
    }

    /// Whether a head kernel (by label) belongs to [`Stage::Decode`]: the peak suppression, the
    /// top-k selection (its sort and scans) and the box decoding and compaction.
    pub fn is_decode_kernel(label: &str) -> bool {
        ["local_max", "top_k", "radix_sort", "scan", "compact", "box_decode.decode", "box_decode.compact"]
            .iter()
            .any(|p| label.starts_with(p))
    }
}
