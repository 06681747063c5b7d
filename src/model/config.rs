//! The model configuration (`configs/*.json`): a serde model of the schema, validated, with every
//! size the engine needs derived from it (docs/model.md §0 and the module tree of each block).
//!
//! `Config::load(path)` / `Config::from_json(text)` parse, validate and derive. Every inconsistency
//! found is reported at once in one [`Error::Config`], each line naming the fields involved.
//! The raw fields are public as written in the JSON; [`Config::derived`] holds the computed sizes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
pub use crate::types::mamba::MambaSizes;

/// Widths of `img_view_transformer.lidar_input_net` (fixed in the original, not configured).
pub const LIDAR_INPUT_NET_WIDTHS: [usize; 3] = [8, 32, 64];
/// The 8 position-embedding inputs of the SVDB Mamba module (`pos_embed.0` is Linear(8 → C)).
pub const POS_EMBED_INPUTS: usize = 8;
/// ResNet bottleneck expansion.
pub const RESNET_EXPANSION: usize = 4;
/// Output sizes of the DAL head's regression branches, in `prediction_heads.0` order; `heatmap`
/// (the number of classes) follows them.
pub const HEAD_BRANCHES: [(&str, usize); 5] = [("center", 2), ("height", 1), ("dim", 3), ("rot", 2), ("vel", 2)];

/// The explicit limits on a config's sizes, checked before any size is derived from them, so that no
/// product of configured numbers can wrap (every derived size stays far inside 64 bits) and an absurd
/// size is an error naming its field and limit instead of an allocation failure later.
pub mod limits {
    /// Any channel count or width (`*_channels`, `base_width`, `head_conv`, `dcn_groups`), also
    /// the ResNet's derived stage widths.
    pub const CHANNELS: usize = 1 << 14;
    /// Levels or stages of any list (`stages`, `stage_blocks`, `out_stages`, `*_strides`, `*blocks`).
    pub const LEVELS: usize = 16;
    /// Blocks per level, layers of a stack (`sbdb.num_layers`, `head.*_fuse_layers`).
    pub const BLOCKS: usize = 256;
    /// `classes`.
    pub const CLASSES: usize = 1024;
    /// `camera.names` (the camera kernels' limit).
    pub const CAMERAS: usize = crate::ops::depth_map::MAX_CAMERAS;
    /// `lidar.point_features`.
    pub const POINT_FEATURES: usize = 64;
    /// `lidar.max_points_per_voxel`.
    pub const POINTS_PER_VOXEL: usize = 1024;
    /// Points a frame may hold (`frame::MAX_POINTS`).
    pub const POINTS: usize = 1 << 24;
    /// `lidar.max_voxels` (no more voxels than points a frame may hold).
    pub const VOXELS: usize = POINTS;
    /// Cells along one axis of the LiDAR voxel grid or the camera BEV grid.
    pub const GRID_AXIS: usize = 1 << 14;
    /// Cells of the LiDAR sparse grid `(Gz + 1) * Gy * Gx` (voxel keys are u32, one value kept invalid).
    pub const GRID_CELLS: usize = u32::MAX as usize - 1;
    /// Either side of an image (`src_size_hw`, `input_size_hw`, the test-time resize).
    pub const IMAGE_SIDE: usize = 1 << 14;
    /// Depth bins `len(arange(d0, d1, step))`.
    pub const DEPTH_BINS: usize = 4096;
    /// Any stride, downsampling factor, padding, kernel size or small factor (`expand`, `mlp_ratio`,
    /// `d_conv`, `feature_downsample`, `out_size_factor`, `nms_kernel`).
    pub const FACTOR: usize = 256;
    /// `svdb.mamba.d_state`.
    pub const D_STATE: usize = 1024;
    /// `head.num_proposals`.
    pub const PROPOSALS: usize = 1 << 16;
    /// `svdb.pos_embed_period`.
    pub const PERIOD: usize = 1 << 20;
}

/// The whole model configuration, as in `configs/*.json`. Build it with [`Config::load`] or
/// [`Config::from_json`]: deserializing it directly skips the validation and leaves
/// [`Config::derived`] empty.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub name: String,
    pub classes: Vec<String>,
    pub lidar: LidarConfig,
    pub camera: CameraConfig,
    pub svdb: SvdbConfig,
    pub sbdb: SbdbConfig,
    pub head: HeadConfig,
    /// Sizes computed from the fields above; filled by [`Config::from_json`].
    #[serde(skip)]
    pub derived: Derived,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LidarConfig {
    pub point_features: usize,
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]` in metres.
    pub point_cloud_range: [f64; 6],
    /// `[x, y, z]` in metres.
    pub voxel_size: [f64; 3],
    pub max_points_per_voxel: usize,
    pub max_voxels: usize,
    /// Room for this many points per frame in a detector built for the config (a frame with more is
    /// refused); absent: [`DEFAULT_MAX_POINTS`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_points: Option<usize>,
    pub encoder: EncoderConfig,
}

/// The point capacity of a config without `lidar.max_points`: a nuScenes frame of ten sweeps and its
/// key sweep holds about 380 000 points.
pub const DEFAULT_MAX_POINTS: usize = 500_000;

impl LidarConfig {
    /// `max_points`, else [`DEFAULT_MAX_POINTS`].
    pub fn max_points(&self) -> usize {
        self.max_points.unwrap_or(DEFAULT_MAX_POINTS)
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Output width of `conv_input`.
    pub base_channels: usize,
    pub stages: Vec<StageConfig>,
    pub output_channels: usize,
}

/// One stage of the sparse encoder: `basic_blocks` SparseBasicBlocks at `channels`, then (every
/// stage but the last) a stride-2 SparseConv3d to `down_channels` with `down_padding_zyx`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    pub channels: usize,
    pub basic_blocks: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub down_channels: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub down_padding_zyx: Option<[usize; 3]>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub names: Vec<String>,
    pub src_size_hw: [usize; 2],
    pub input_size_hw: [usize; 2],
    pub resize_test: f64,
    pub mean_rgb: [f64; 3],
    pub std_rgb: [f64; 3],
    pub backbone: BackboneConfig,
    pub fpn_channels: usize,
    pub feature_downsample: usize,
    /// `[d0, d1, step]`: the bins are `arange(d0, d1, step)`.
    pub depth_bins: [f64; 3],
    pub bev_channels: usize,
    pub bev_grid: BevGridConfig,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneConfig {
    pub stem_channels: usize,
    pub base_width: usize,
    pub stage_blocks: Vec<usize>,
    pub out_stages: Vec<usize>,
}

/// `[min, max, step]` per axis of the camera (LSS) BEV grid.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BevGridConfig {
    pub x: [f64; 3],
    pub y: [f64; 3],
    pub z: [f64; 3],
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SvdbConfig {
    pub fg_threshold: f64,
    pub img_encoder_blocks: Vec<usize>,
    pub img_encoder_strides: Vec<usize>,
    pub mamba: MambaConfig,
    pub pos_embed_period: usize,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MambaConfig {
    pub d_state: usize,
    pub d_conv: usize,
    pub expand: usize,
    pub rms_norm_eps: f64,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SbdbConfig {
    pub num_layers: usize,
    pub blocks: Vec<usize>,
    pub strides: Vec<usize>,
    pub channels: usize,
    pub dcn_groups: usize,
    pub mlp_ratio: usize,
    pub img_encoder_blocks: Vec<usize>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HeadConfig {
    pub hidden_channels: usize,
    pub num_proposals: usize,
    pub nms_kernel: usize,
    pub nms_skip_classes: Vec<usize>,
    pub dense_fuse_layers: usize,
    pub sparse_fuse_layers: usize,
    pub head_conv: usize,
    pub out_size_factor: usize,
    pub post_center_range: [f64; 6],
}

/// Every size computed from a [`Config`]. Spatial triples are `[z, y, x]` (`zyx`), pairs `[h, w]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Derived {
    /// LiDAR voxel grid `G = round((max - min) / voxel_size)`, `[x, y, z]` order as in the JSON.
    pub lidar_grid_xyz: [usize; 3],
    /// spconv's sparse shape `[Gz + 1, Gy, Gx]`.
    pub sparse_shape: [usize; 3],
    /// The sparse encoder, stage by stage.
    pub encoder: Vec<EncoderStage>,
    /// Spatial size after `conv_out` (z = 2 for valid configs) and after `conv_out_to_bev` (z = 1).
    pub conv_out_zyx: [usize; 3],
    pub bev_zyx: [usize; 3],
    /// How much the sparse encoder shrinks x and y: `2^(stages - 1)` (8).
    pub bev_downsample: usize,
    /// BEV size `X = Gx / 8`, `Y = Gy / 8`.
    pub bev_x: usize,
    pub bev_y: usize,
    /// Cells of the camera BEV grid, `[x, y, z]`.
    pub camera_grid_xyz: [usize; 3],
    /// `D = len(arange(d0, d1, step))`.
    pub depth_bins: usize,
    /// Camera feature map `h = H_in / 8`, `w = W_in / 8`.
    pub feat_h: usize,
    pub feat_w: usize,
    /// Test-time image preparation: scale `s = W_in / W_src + resize_test`, resized `(W_r, H_r)`
    /// as `int(W_src * s), int(H_src * s)`, crop origin `x0 = int((W_r - W_in) / 2)`, `y0 = H_r - H_in`.
    pub resize_scale: f64,
    pub resized_wh: [usize; 2],
    pub crop_xy: [usize; 2],
    /// ResNet stages (all of them, as built by the original).
    pub resnet: Vec<ResNetStage>,
    /// Input widths of the FPN laterals (the outputs of `out_stages`).
    pub fpn_in: Vec<usize>,
    /// `depth_net.0` input (FPN + 64 LiDAR-depth channels) and `depth_net.6` output (D + bev_channels).
    pub depth_net_in: usize,
    pub depth_net_out: usize,
    /// Hilbert curve rank `r = ceil(log2(max(X, Y)))`.
    pub hilbert_rank: u32,
    /// LiDAR feature width after the sparse encoder (= SVDB width C).
    pub lidar_channels: usize,
    pub mamba: MambaSizes,
    /// `fg_pred`: input `C + bev_channels`, hidden `(C + bev_channels) / 2`.
    pub fg_in: usize,
    pub fg_hidden: usize,
    /// The SVDB image DEDBackbone (over the camera BEV).
    pub svdb_img: BevEncoder,
    /// The SBDB cascade's image Lighting_ConvNet.
    pub sbdb_img: BevEncoder,
    /// Each SBDB layer's LiDAR encoder.
    pub sbdb_layers: Vec<BevEncoder>,
    pub dcn: DcnSizes,
    pub head: HeadSizes,
}

/// One sparse-encoder stage.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EncoderStage {
    pub channels: usize,
    pub basic_blocks: usize,
    /// Spatial size of this stage's SubM blocks.
    pub zyx: [usize; 3],
    /// The stride-2 SparseConv3d that ends the stage, if any.
    pub down: Option<EncoderDown>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct EncoderDown {
    pub channels: usize,
    pub padding_zyx: [usize; 3],
    /// Output spatial size `(n + 2p - 3) / 2 + 1` per axis.
    pub out_zyx: [usize; 3],
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct ResNetStage {
    /// Bottleneck width `base_width * 2^i`; output `planes * 4`.
    pub planes: usize,
    pub in_channels: usize,
    pub out_channels: usize,
    pub blocks: usize,
    /// Stride of the first bottleneck's 3x3 conv (1 for stage 0, else 2).
    pub stride: usize,
    /// Whether the first bottleneck has a `downsample` (stride ≠ 1 or width change).
    pub downsample: bool,
    /// Output stride relative to the input image (4, 8, 16, 32).
    pub out_stride: usize,
}

/// A BEV 2D encoder (DEDBackbone / Lighting_ConvNet / SBDB LiDAR path): one entry per level.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BevEncoder {
    pub in_channels: usize,
    pub channels: usize,
    /// Level 0 begins with a projection BasicBlock (with downsample) when `in_channels ≠ channels`.
    pub projection: bool,
    /// Plain blocks after the level's first block (level 0: after the projection, if any).
    pub blocks: Vec<usize>,
    pub strides: Vec<usize>,
    /// Spatial size `[h, w]` of each level's output.
    pub level_hw: Vec<[usize; 2]>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct DcnSizes {
    pub channels: usize,
    pub groups: usize,
    pub group_channels: usize,
    /// Kernel points (3x3).
    pub points: usize,
    /// `offset` Linear output `groups * 9 * 2`; `mask` Linear output `groups * 9`.
    pub offset_out: usize,
    pub mask_out: usize,
    /// `fusion.0` input `channels + bev_channels`.
    pub fusion_in: usize,
    /// MLP hidden width `mlp_ratio * channels`.
    pub mlp_hidden: usize,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct HeadSizes {
    pub num_classes: usize,
    /// `shared_conv` input (the SBDB output width).
    pub in_channels: usize,
    /// `dense_heatmap_fuse_convs` input `hidden + bev_channels`.
    pub dense_in: usize,
    /// `fuse_convs` input `hidden + fpn_channels + bev_channels`.
    pub fuse_in: usize,
}

impl Config {
    /// Reads, validates and derives a configuration file.
    pub fn load(path: impl AsRef<Path>) -> Result<Config> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::Config(format!("cannot read config `{}`: {e}", path.display())))?;
        Config::from_json(&text).map_err(|e| match e {
            Error::Config(msg) => Error::Config(format!("`{}`: {msg}", path.display())),
            other => other,
        })
    }

    /// Parses, validates and derives a configuration from JSON text.
    pub fn from_json(text: &str) -> Result<Config> {
        let mut cfg: Config = serde_json::from_str(text).map_err(|e| {
            let path = json_path_at(text, e.line(), e.column());
            let at = if path.is_empty() { String::new() } else { format!("{path}: ") };
            Error::Config(format!("{at}{e}"))
        })?;
        cfg.derived = derive(&cfg)?;
        Ok(cfg)
    }

    pub fn num_classes(&self) -> usize {
        self.classes.len()
    }
}

/// Collects every problem, each naming its fields.
#[derive(Default)]
struct Problems(Vec<String>);

impl Problems {
    fn into_error(self) -> Error {
        let n = self.0.len();
        Error::Config(format!("{n} problem{}:\n  {}", if n == 1 { "" } else { "s" }, self.0.join("\n  ")))
    }
    fn add(&mut self, fields: &str, msg: impl AsRef<str>) {
        self.0.push(format!("{fields}: {}", msg.as_ref()));
    }
    fn positive(&mut self, fields: &str, v: usize) {
        if v == 0 {
            self.add(fields, "must be positive, got 0");
        }
    }
    /// Finite as float64 and as float32 (the GPU's type: |v| < 3.4e38).
    fn finite(&mut self, fields: &str, vs: &[f64]) -> bool {
        let ok = vs.iter().all(|v| v.is_finite());
        if !ok {
            self.add(fields, format!("must be finite numbers, got {vs:?}"));
        } else if !vs.iter().all(|&v| (v as f32).is_finite()) {
            self.add(fields, format!("must be finite as float32 (|v| < {:e}, the GPU's type), got {vs:?}", f32::MAX));
            return false;
        }
        ok
    }
    fn at_most(&mut self, field: &str, v: usize, limit: usize) -> bool {
        let ok = v <= limit;
        if !ok {
            self.add(field, format!("{v} exceeds the limit {limit}"));
        }
        ok
    }
    /// Each entry of a list at most `limit`, the list at most [`limits::LEVELS`] long.
    fn list_at_most(&mut self, field: &str, vs: &[usize], limit: usize) {
        self.at_most(&format!("{field} (length)"), vs.len(), limits::LEVELS);
        for (i, &v) in vs.iter().enumerate() {
            self.at_most(&format!("{field}[{i}]"), v, limit);
        }
    }
    /// A count computed in float64 (`value`), checked against `limit` before it becomes an integer.
    fn count(&mut self, field: &str, value: f64, limit: usize) -> Option<usize> {
        if value.is_finite() && value <= limit as f64 {
            Some(value as usize)
        } else {
            self.add(field, format!("gives {value:e} cells or bins, more than the limit {limit}"));
            None
        }
    }
}

/// Every configured size against [`limits`], before anything is derived from them.
fn check_limits(cfg: &Config, p: &mut Problems) {
    use limits::*;
    p.at_most("classes (count)", cfg.classes.len(), CLASSES);
    let l = &cfg.lidar;
    p.at_most("lidar.point_features", l.point_features, POINT_FEATURES);
    p.at_most("lidar.max_points_per_voxel", l.max_points_per_voxel, POINTS_PER_VOXEL);
    p.at_most("lidar.max_voxels", l.max_voxels, VOXELS);
    let e = &l.encoder;
    p.at_most("lidar.encoder.base_channels", e.base_channels, CHANNELS);
    p.at_most("lidar.encoder.output_channels", e.output_channels, CHANNELS);
    p.at_most("lidar.encoder.stages (length)", e.stages.len(), LEVELS);
    for (i, st) in e.stages.iter().enumerate() {
        let f = format!("lidar.encoder.stages[{i}]");
        p.at_most(&format!("{f}.channels"), st.channels, CHANNELS);
        p.at_most(&format!("{f}.basic_blocks"), st.basic_blocks, BLOCKS);
        if let Some(dc) = st.down_channels {
            p.at_most(&format!("{f}.down_channels"), dc, CHANNELS);
        }
        if let Some(pad) = st.down_padding_zyx {
            p.list_at_most(&format!("{f}.down_padding_zyx"), &pad, FACTOR);
        }
    }
    let c = &cfg.camera;
    p.at_most("camera.names (count)", c.names.len(), CAMERAS);
    p.list_at_most("camera.src_size_hw", &c.src_size_hw, IMAGE_SIDE);
    p.list_at_most("camera.input_size_hw", &c.input_size_hw, IMAGE_SIDE);
    p.at_most("camera.fpn_channels", c.fpn_channels, CHANNELS);
    p.at_most("camera.bev_channels", c.bev_channels, CHANNELS);
    p.at_most("camera.feature_downsample", c.feature_downsample, FACTOR);
    let b = &c.backbone;
    p.at_most("camera.backbone.stem_channels", b.stem_channels, CHANNELS);
    p.at_most("camera.backbone.base_width", b.base_width, CHANNELS);
    p.list_at_most("camera.backbone.stage_blocks", &b.stage_blocks, BLOCKS);
    p.list_at_most("camera.backbone.out_stages", &b.out_stages, LEVELS);
    let s = &cfg.svdb;
    p.list_at_most("svdb.img_encoder_blocks", &s.img_encoder_blocks, BLOCKS);
    p.list_at_most("svdb.img_encoder_strides", &s.img_encoder_strides, FACTOR);
    p.at_most("svdb.mamba.d_state", s.mamba.d_state, D_STATE);
    p.at_most("svdb.mamba.d_conv", s.mamba.d_conv, FACTOR);
    p.at_most("svdb.mamba.expand", s.mamba.expand, FACTOR);
    p.at_most("svdb.pos_embed_period", s.pos_embed_period, PERIOD);
    let q = &cfg.sbdb;
    p.at_most("sbdb.num_layers", q.num_layers, BLOCKS);
    p.list_at_most("sbdb.blocks", &q.blocks, BLOCKS);
    p.list_at_most("sbdb.strides", &q.strides, FACTOR);
    p.at_most("sbdb.channels", q.channels, CHANNELS);
    p.at_most("sbdb.dcn_groups", q.dcn_groups, CHANNELS);
    p.at_most("sbdb.mlp_ratio", q.mlp_ratio, FACTOR);
    p.list_at_most("sbdb.img_encoder_blocks", &q.img_encoder_blocks, BLOCKS);
    let h = &cfg.head;
    p.at_most("head.hidden_channels", h.hidden_channels, CHANNELS);
    p.at_most("head.num_proposals", h.num_proposals, PROPOSALS);
    p.at_most("head.nms_kernel", h.nms_kernel, FACTOR);
    p.at_most("head.nms_skip_classes (length)", h.nms_skip_classes.len(), CLASSES);
    p.at_most("head.dense_fuse_layers", h.dense_fuse_layers, BLOCKS);
    p.at_most("head.sparse_fuse_layers", h.sparse_fuse_layers, BLOCKS);
    p.at_most("head.head_conv", h.head_conv, CHANNELS);
    p.at_most("head.out_size_factor", h.out_size_factor, FACTOR);
}

/// Number of cells of an axis `[min, max, step]` that must be (nearly) an integer.
fn grid_cells(p: &mut Problems, field: &str, axis: [f64; 3]) -> usize {
    let [lo, hi, step] = axis;
    if !p.finite(field, &axis) {
        return 0;
    }
    if step <= 0.0 {
        p.add(field, format!("step must be positive, got {step}"));
        return 0;
    }
    if hi <= lo {
        p.add(field, format!("max {hi} must exceed min {lo}"));
        return 0;
    }
    let g = (hi - lo) / step;
    let n = g.round();
    let Some(cells) = p.count(field, n, limits::GRID_AXIS) else { return 0 };
    if (g - n).abs() > 1e-6 * n.max(1.0) {
        p.add(field, format!("(max - min) / step = {g} is not a whole number of cells"));
    }
    cells
}

/// Output size of a convolution along one axis, `None` when the window does not fit.
fn conv_out(n: usize, k: usize, s: usize, pad: usize) -> Option<usize> {
    (n + 2 * pad).checked_sub(k).map(|r| r / s + 1)
}

fn check_levels(
    p: &mut Problems,
    blocks_field: &str,
    blocks: &[usize],
    strides_field: &str,
    strides: &[usize],
) -> bool {
    let mut ok = true;
    if strides.is_empty() {
        p.add(strides_field, "needs at least one level");
        ok = false;
    }
    if blocks.len() != strides.len() {
        p.add(
            &format!("{blocks_field}, {strides_field}"),
            format!("must have the same length (one entry per level), got {} and {}", blocks.len(), strides.len()),
        );
        ok = false;
    }
    for (i, &s) in strides.iter().enumerate() {
        if s == 0 {
            p.add(&format!("{strides_field}[{i}]"), "must be positive, got 0");
            ok = false;
        }
    }
    if strides.first().is_some_and(|&s| s != 1) {
        p.add(&format!("{strides_field}[0]"), format!("level 0 must keep the BEV size (stride 1), got {}", strides[0]));
        ok = false;
    }
    ok
}

/// Level sizes of a BEV encoder whose decoder must restore the input size exactly (ConvTranspose2d
/// with kernel = stride), so every level's size must divide evenly.
fn bev_levels(p: &mut Problems, strides_field: &str, strides: &[usize], y: usize, x: usize) -> Vec<[usize; 2]> {
    let mut hw = [y, x];
    let mut out = Vec::new();
    for (i, &s) in strides.iter().enumerate() {
        if s == 0 {
            return out;
        }
        if !hw[0].is_multiple_of(s) || !hw[1].is_multiple_of(s) {
            p.add(
                &format!("{strides_field}[{i}]"),
                format!(
                    "level {i} input {}x{} (BEV {y}x{x}) is not divisible by its stride {s}: the decoder could not \
                     restore the size",
                    hw[0], hw[1]
                ),
            );
            return out;
        }
        hw = [hw[0] / s, hw[1] / s];
        out.push(hw);
    }
    out
}

fn derive(cfg: &Config) -> Result<Derived> {
    let mut p = Problems::default();
    let mut d = Derived::default();
    // Sizes beyond the limits end the check here: the derivations below multiply them.
    check_limits(cfg, &mut p);
    if !p.0.is_empty() {
        return Err(p.into_error());
    }

    // --- classes, cameras ---
    if cfg.classes.is_empty() {
        p.add("classes", "needs at least one class");
    }
    let ncls = cfg.classes.len();
    if cfg.camera.names.is_empty() {
        p.add("camera.names", "needs at least one camera");
    }

    // --- LiDAR grid and sparse encoder ---
    let l = &cfg.lidar;
    p.positive("lidar.point_features", l.point_features);
    p.positive("lidar.max_points_per_voxel", l.max_points_per_voxel);
    p.positive("lidar.max_voxels", l.max_voxels);
    if let Some(n) = l.max_points {
        p.positive("lidar.max_points", n);
    }
    let pcr = l.point_cloud_range;
    let vs = l.voxel_size;
    let mut grid_ok = p.finite("lidar.point_cloud_range", &pcr) & p.finite("lidar.voxel_size", &vs);
    if grid_ok {
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            if pcr[a + 3] <= pcr[a] {
                p.add(
                    "lidar.point_cloud_range",
                    format!("{name} max {} must exceed {name} min {}", pcr[a + 3], pcr[a]),
                );
                grid_ok = false;
            }
            // Finite here (checked above): a non-positive float32 is the only failure.
            if vs[a] as f32 <= 0.0 {
                p.add("lidar.voxel_size", format!("{name} must be positive (also as float32), got {}", vs[a]));
                grid_ok = false;
            }
        }
    }
    if grid_ok {
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            let field = format!("lidar.point_cloud_range, lidar.voxel_size ({name})");
            match p.count(&field, ((pcr[a + 3] - pcr[a]) / vs[a]).round(), limits::GRID_AXIS) {
                Some(n) => d.lidar_grid_xyz[a] = n,
                None => grid_ok = false,
            }
        }
        if d.lidar_grid_xyz.contains(&0) {
            p.add("lidar.point_cloud_range, lidar.voxel_size", format!("give an empty grid {:?}", d.lidar_grid_xyz));
            grid_ok = false;
        }
    }
    let [gx, gy, gz] = d.lidar_grid_xyz;
    d.sparse_shape = [gz + 1, gy, gx];
    if grid_ok {
        grid_ok = p.at_most(
            "lidar.point_cloud_range, lidar.voxel_size (grid cells (Gz + 1) * Gy * Gx)",
            (gz + 1) * gy * gx,
            limits::GRID_CELLS,
        );
    }

    let e = &l.encoder;
    p.positive("lidar.encoder.base_channels", e.base_channels);
    p.positive("lidar.encoder.output_channels", e.output_channels);
    let nst = e.stages.len();
    if nst == 0 {
        p.add("lidar.encoder.stages", "needs at least one stage");
    }
    let mut enc_ok = nst > 0;
    let mut zyx = d.sparse_shape;
    let mut width = e.base_channels;
    for (i, st) in e.stages.iter().enumerate() {
        let f = format!("lidar.encoder.stages[{i}]");
        p.positive(&format!("{f}.channels"), st.channels);
        if st.channels != width {
            let from = if i == 0 {
                "lidar.encoder.base_channels".to_string()
            } else {
                format!("lidar.encoder.stages[{}].down_channels", i - 1)
            };
            p.add(
                &format!("{f}.channels, {from}"),
                format!("a stage's SparseBasicBlocks keep their width: got {} after {width}", st.channels),
            );
            enc_ok = false;
        }
        let last = i + 1 == nst;
        let mut stage = EncoderStage { channels: st.channels, basic_blocks: st.basic_blocks, zyx, down: None };
        match (last, st.down_channels, st.down_padding_zyx) {
            (true, None, None) => {}
            (true, _, _) => {
                p.add(&format!("{f}.down_channels, {f}.down_padding_zyx"), "the last stage has no downsampling conv");
                enc_ok = false;
            }
            (false, Some(dc), Some(pad)) => {
                p.positive(&format!("{f}.down_channels"), dc);
                let mut out = [0; 3];
                for a in 0..3 {
                    match conv_out(zyx[a], 3, 2, pad[a]) {
                        Some(n) => out[a] = n,
                        None => {
                            p.add(
                                &format!("{f}.down_padding_zyx"),
                                format!(
                                    "the stride-2 conv does not fit a size of {} on axis {}",
                                    zyx[a],
                                    ["z", "y", "x"][a]
                                ),
                            );
                            enc_ok = false;
                        }
                    }
                }
                stage.down = Some(EncoderDown { channels: dc, padding_zyx: pad, out_zyx: out });
                zyx = out;
                width = dc;
            }
            (false, _, _) => {
                p.add(
                    &format!("{f}.down_channels, {f}.down_padding_zyx"),
                    "every stage but the last ends with a stride-2 conv and needs both",
                );
                enc_ok = false;
            }
        }
        d.encoder.push(stage);
    }
    if nst > 0 && width != e.output_channels {
        p.add(
            &format!("lidar.encoder.stages[{}].channels, lidar.encoder.output_channels", nst - 1),
            format!(
                "must be equal (the original builds conv_out_to_bev for the last stage's width {width} but feeds it \
                 conv_out's {})",
                e.output_channels
            ),
        );
    }
    d.lidar_channels = e.output_channels;
    d.bev_downsample = 1 << nst.saturating_sub(1).min(16);
    if grid_ok && enc_ok {
        // conv_out: kernel (3,1,1) stride (2,1,1) pad 0; conv_out_to_bev: kernel (2,1,1).
        let z1 = conv_out(zyx[0], 3, 2, 0);
        let z2 = z1.and_then(|z| conv_out(z, 2, 1, 0));
        d.conv_out_zyx = [z1.unwrap_or(0), zyx[1], zyx[2]];
        d.bev_zyx = [z2.unwrap_or(0), zyx[1], zyx[2]];
        if z2 != Some(1) {
            let chain: Vec<String> = std::iter::once(d.sparse_shape[0])
                .chain(d.encoder.iter().filter_map(|s| s.down.as_ref().map(|d| d.out_zyx[0])))
                .map(|z| z.to_string())
                .collect();
            p.add(
                "lidar.encoder.stages[*].down_padding_zyx, lidar.point_cloud_range, lidar.voxel_size",
                format!(
                    "the sparse z size goes {} then conv_out (kernel 3, stride 2) {} and conv_out_to_bev (kernel 2) {}: \
                     it must reach z = 1",
                    chain.join(" -> "),
                    z1.map_or("does not fit".into(), |z| z.to_string()),
                    z2.map_or("does not fit".into(), |z| z.to_string()),
                ),
            );
        }
        let f = d.bev_downsample;
        if !gx.is_multiple_of(f) || !gy.is_multiple_of(f) {
            p.add(
                "lidar.point_cloud_range, lidar.voxel_size",
                format!("the grid {gx}x{gy} (x, y) must be divisible by the encoder's downsampling {f}"),
            );
        } else if zyx[1] != gy / f || zyx[2] != gx / f {
            p.add(
                "lidar.encoder.stages[*].down_padding_zyx",
                format!("the encoder ends at {}x{} (y, x) instead of {}x{}", zyx[1], zyx[2], gy / f, gx / f),
            );
        }
        d.bev_x = gx / f;
        d.bev_y = gy / f;
    }
    let (bx, by) = (d.bev_x, d.bev_y);
    let bev_ok = bx > 0 && by > 0;

    // --- camera ---
    let c = &cfg.camera;
    let [h_in, w_in] = c.input_size_hw;
    let [h_src, w_src] = c.src_size_hw;
    p.positive("camera.input_size_hw", h_in.min(w_in));
    p.positive("camera.src_size_hw", h_src.min(w_src));
    p.positive("camera.fpn_channels", c.fpn_channels);
    p.positive("camera.bev_channels", c.bev_channels);
    p.positive("camera.feature_downsample", c.feature_downsample);
    p.finite("camera.mean_rgb", &c.mean_rgb);
    if p.finite("camera.std_rgb", &c.std_rgb) {
        // The GPU multiplies by 1 / std in float32.
        if c.std_rgb.iter().any(|&s| !(s > 0.0 && (1.0f32 / s as f32).is_finite())) {
            p.add("camera.std_rgb", format!("must be positive with 1 / std finite in float32, got {:?}", c.std_rgb));
        }
    }
    if p.finite("camera.resize_test", &[c.resize_test]) && h_src > 0 && w_src > 0 && h_in > 0 && w_in > 0 {
        let s = w_in as f64 / w_src as f64 + c.resize_test;
        let (wr, hr) = ((w_src as f64 * s).trunc(), (h_src as f64 * s).trunc());
        d.resize_scale = s;
        if wr > limits::IMAGE_SIDE as f64 || hr > limits::IMAGE_SIDE as f64 {
            p.add(
                "camera.resize_test",
                format!("the test-time resize gives {wr}x{hr} (w x h), a side beyond the limit {}", limits::IMAGE_SIDE),
            );
        } else if s <= 0.0 || wr < w_in as f64 || hr < h_in as f64 {
            p.add(
                "camera.src_size_hw, camera.input_size_hw, camera.resize_test",
                format!("the test-time resize by {s} gives {wr}x{hr} (w x h), smaller than the input {w_in}x{h_in}"),
            );
        } else {
            d.resized_wh = [wr as usize, hr as usize];
            d.crop_xy = [((wr as usize - w_in) as f64 / 2.0) as usize, hr as usize - h_in];
        }
    }

    // ResNet + FPN
    let b = &c.backbone;
    p.positive("camera.backbone.stem_channels", b.stem_channels);
    p.positive("camera.backbone.base_width", b.base_width);
    if b.stage_blocks.is_empty() {
        p.add("camera.backbone.stage_blocks", "needs at least one stage");
    }
    let mut in_ch = b.stem_channels;
    for (i, &blocks) in b.stage_blocks.iter().enumerate() {
        p.positive(&format!("camera.backbone.stage_blocks[{i}]"), blocks);
        let planes = b.base_width << i;
        let stride = if i == 0 { 1 } else { 2 };
        let out = planes * RESNET_EXPANSION;
        p.at_most(
            &format!(
                "camera.backbone.base_width, camera.backbone.stage_blocks (stage {i} width base_width * 2^{i} * 4)"
            ),
            out,
            limits::CHANNELS * 16,
        );
        d.resnet.push(ResNetStage {
            planes,
            in_channels: in_ch,
            out_channels: out,
            blocks,
            stride,
            downsample: stride != 1 || in_ch != out,
            out_stride: 4 << i,
        });
        in_ch = out;
    }
    let mut outs_ok = !b.out_stages.is_empty();
    if b.out_stages.is_empty() {
        p.add("camera.backbone.out_stages", "needs at least one stage");
    }
    for (k, &s) in b.out_stages.iter().enumerate() {
        if s >= b.stage_blocks.len() {
            p.add(
                &format!("camera.backbone.out_stages[{k}]"),
                format!("stage {s} does not exist ({} stages)", b.stage_blocks.len()),
            );
            outs_ok = false;
        } else if k > 0 && s <= b.out_stages[k - 1] {
            p.add("camera.backbone.out_stages", "must be strictly increasing");
            outs_ok = false;
        }
    }
    if outs_ok {
        d.fpn_in = b.out_stages.iter().map(|&s| d.resnet[s].out_channels).collect();
        let first = d.resnet[b.out_stages[0]].out_stride;
        let deepest = d.resnet[*b.out_stages.last().unwrap()].out_stride;
        if c.feature_downsample != first {
            p.add(
                "camera.feature_downsample, camera.backbone.out_stages",
                format!(
                    "the FPN output has the stride of out_stages[0] = {}, which is {first}, not {}",
                    b.out_stages[0], c.feature_downsample
                ),
            );
        }
        if first != 8 {
            p.add(
                "camera.backbone.out_stages",
                format!("the depth branch (lidar_input_net, stride 8) needs features at stride 8, got {first}"),
            );
        }
        for (v, name) in [(h_in, "height"), (w_in, "width")] {
            if v > 0 && !v.is_multiple_of(deepest) {
                p.add(
                    "camera.input_size_hw",
                    format!("{name} {v} must be divisible by {deepest} (the stride of the deepest FPN input)"),
                );
            }
        }
        d.feat_h = h_in.checked_div(c.feature_downsample).unwrap_or(0);
        d.feat_w = w_in.checked_div(c.feature_downsample).unwrap_or(0);
    }

    // depth bins: torch.arange(d0, d1, step) has ceil((d1 - d0) / step) elements, computed in double.
    let [d0, d1, step] = c.depth_bins;
    if p.finite("camera.depth_bins", &c.depth_bins) {
        if step <= 0.0 || d1 <= d0 || d0 < 0.0 {
            p.add("camera.depth_bins", format!("needs 0 <= d0 < d1 and step > 0, got [{d0}, {d1}, {step}]"));
        } else {
            d.depth_bins = p.count("camera.depth_bins", ((d1 - d0) / step).ceil(), limits::DEPTH_BINS).unwrap_or(0);
        }
    }
    d.depth_net_in = c.fpn_channels + LIDAR_INPUT_NET_WIDTHS[2];
    d.depth_net_out = d.depth_bins + c.bev_channels;

    // camera BEV grid vs LiDAR BEV
    let g = &c.bev_grid;
    d.camera_grid_xyz = [
        grid_cells(&mut p, "camera.bev_grid.x", g.x),
        grid_cells(&mut p, "camera.bev_grid.y", g.y),
        grid_cells(&mut p, "camera.bev_grid.z", g.z),
    ];
    if d.camera_grid_xyz[2] > 1 {
        p.add("camera.bev_grid.z", format!("must have exactly one cell, got {}", d.camera_grid_xyz[2]));
    }
    if bev_ok {
        for (a, name) in [(0, "x"), (1, "y")] {
            let cam = d.camera_grid_xyz[a];
            let lid = [bx, by][a];
            if cam > 0 && cam != lid {
                p.add(
                    &format!("camera.bev_grid.{name}, lidar.point_cloud_range, lidar.voxel_size"),
                    format!("the camera BEV grid has {cam} cells along {name}, the LiDAR BEV {lid}"),
                );
            }
            let axis = [g.x, g.y][a];
            let (lo, hi) = (pcr[a], pcr[a + 3]);
            if cam == lid && ((axis[0] - lo).abs() > 1e-6 || (axis[1] - hi).abs() > 1e-6) {
                p.add(
                    &format!("camera.bev_grid.{name}, lidar.point_cloud_range"),
                    format!(
                        "the camera BEV grid spans [{}, {}] along {name}, the LiDAR range [{lo}, {hi}]",
                        axis[0], axis[1]
                    ),
                );
            }
        }
    }

    // --- SVDB ---
    let s = &cfg.svdb;
    if !(s.fg_threshold > 0.0 && s.fg_threshold < 1.0) {
        p.add("svdb.fg_threshold", format!("must lie in (0, 1), got {}", s.fg_threshold));
    }
    p.positive("svdb.pos_embed_period", s.pos_embed_period);
    let m = &s.mamba;
    p.positive("svdb.mamba.d_state", m.d_state);
    p.positive("svdb.mamba.d_conv", m.d_conv);
    p.positive("svdb.mamba.expand", m.expand);
    if !(m.rms_norm_eps > 0.0 && m.rms_norm_eps.is_finite() && m.rms_norm_eps as f32 > 0.0) {
        p.add("svdb.mamba.rms_norm_eps", format!("must be positive, got {}", m.rms_norm_eps));
    }
    let cl = d.lidar_channels;
    let dt_rank = cl.div_ceil(16);
    d.mamba = MambaSizes {
        d_model: cl,
        d_inner: m.expand * cl,
        d_state: m.d_state,
        d_conv: m.d_conv,
        dt_rank,
        x_proj_out: dt_rank + 2 * m.d_state,
    };
    d.fg_in = cl + c.bev_channels;
    d.fg_hidden = d.fg_in / 2;
    if bev_ok {
        let n = bx.max(by);
        d.hilbert_rank = usize::BITS - (n - 1).leading_zeros();
    }
    let (bf, sf) = ("svdb.img_encoder_blocks", "svdb.img_encoder_strides");
    if check_levels(&mut p, bf, &s.img_encoder_blocks, sf, &s.img_encoder_strides) && bev_ok {
        d.svdb_img = BevEncoder {
            in_channels: c.bev_channels,
            channels: c.bev_channels,
            projection: false,
            blocks: s.img_encoder_blocks.clone(),
            strides: s.img_encoder_strides.clone(),
            level_hw: bev_levels(&mut p, sf, &s.img_encoder_strides, by, bx),
        };
    }

    // --- SBDB ---
    let q = &cfg.sbdb;
    p.positive("sbdb.num_layers", q.num_layers);
    p.positive("sbdb.channels", q.channels);
    p.positive("sbdb.dcn_groups", q.dcn_groups);
    p.positive("sbdb.mlp_ratio", q.mlp_ratio);
    if q.dcn_groups > 0 && !q.channels.is_multiple_of(q.dcn_groups) {
        p.add(
            "sbdb.channels, sbdb.dcn_groups",
            format!("{} channels do not split into {} DCN groups", q.channels, q.dcn_groups),
        );
    }
    let levels_ok = check_levels(&mut p, "sbdb.blocks", &q.blocks, "sbdb.strides", &q.strides);
    if q.img_encoder_blocks.len() != q.strides.len() {
        p.add(
            "sbdb.img_encoder_blocks, sbdb.strides",
            format!(
                "the image Lighting_ConvNet has one level per SBDB level: got {} and {}",
                q.img_encoder_blocks.len(),
                q.strides.len()
            ),
        );
    } else if levels_ok && bev_ok {
        let level_hw = bev_levels(&mut p, "sbdb.strides", &q.strides, by, bx);
        d.sbdb_img = BevEncoder {
            in_channels: c.bev_channels,
            channels: c.bev_channels,
            projection: false,
            blocks: q.img_encoder_blocks.clone(),
            strides: q.strides.clone(),
            level_hw: level_hw.clone(),
        };
        for layer in 0..q.num_layers {
            let in_channels = if layer == 0 { cl } else { q.channels };
            d.sbdb_layers.push(BevEncoder {
                in_channels,
                channels: q.channels,
                projection: in_channels != q.channels,
                blocks: q.blocks.clone(),
                strides: q.strides.clone(),
                level_hw: level_hw.clone(),
            });
        }
    }
    d.dcn = DcnSizes {
        channels: q.channels,
        groups: q.dcn_groups,
        group_channels: q.channels.checked_div(q.dcn_groups).unwrap_or(0),
        points: 9,
        offset_out: q.dcn_groups * 9 * 2,
        mask_out: q.dcn_groups * 9,
        fusion_in: q.channels + c.bev_channels,
        mlp_hidden: q.mlp_ratio * q.channels,
    };

    // --- head ---
    let h = &cfg.head;
    p.positive("head.hidden_channels", h.hidden_channels);
    p.positive("head.head_conv", h.head_conv);
    p.positive("head.sparse_fuse_layers", h.sparse_fuse_layers);
    p.positive("head.num_proposals", h.num_proposals);
    if bev_ok && ncls > 0 && h.num_proposals > ncls * bx * by {
        p.add("head.num_proposals", format!("{} exceeds the {} heatmap entries", h.num_proposals, ncls * bx * by));
    }
    if h.nms_kernel == 0 || h.nms_kernel.is_multiple_of(2) {
        p.add("head.nms_kernel", format!("must be an odd positive size, got {}", h.nms_kernel));
    }
    for (i, &k) in h.nms_skip_classes.iter().enumerate() {
        if k >= ncls {
            p.add(
                &format!("head.nms_skip_classes[{i}], classes"),
                format!("class {k} does not exist ({ncls} classes)"),
            );
        }
    }
    if nst > 0 && h.out_size_factor != d.bev_downsample {
        p.add(
            "head.out_size_factor, lidar.encoder.stages",
            format!("must equal the sparse encoder's downsampling {}, got {}", d.bev_downsample, h.out_size_factor),
        );
    }
    let pc = h.post_center_range;
    if p.finite("head.post_center_range", &pc) && (0..3).any(|a| pc[a] > pc[a + 3]) {
        p.add("head.post_center_range", format!("each min must not exceed its max, got {pc:?}"));
    }
    d.head = HeadSizes {
        num_classes: ncls,
        in_channels: q.channels,
        dense_in: h.hidden_channels + c.bev_channels,
        fuse_in: h.hidden_channels + c.fpn_channels + c.bev_channels,
    };

    if p.0.is_empty() {
        Ok(d)
    } else {
        Err(p.into_error())
    }
}

/// The JSON path (`lidar.encoder.stages[1].channels`) of the value at 1-based `line`/`column` of
/// `text`, so that serde's type errors name the field they are about.
fn json_path_at(text: &str, line: usize, column: usize) -> String {
    enum Frame {
        Object { key: Option<String>, in_value: bool },
        Array { index: usize },
    }
    let mut stop = text.len();
    let mut off = 0;
    for (i, l) in text.split_inclusive('\n').enumerate() {
        if i + 1 == line {
            stop = (off + column.saturating_sub(1)).min(text.len());
            break;
        }
        off += l.len();
    }
    let bytes = text.as_bytes();
    let mut stack: Vec<Frame> = Vec::new();
    let mut i = 0;
    while i < stop {
        match bytes[i] {
            b'{' => stack.push(Frame::Object { key: None, in_value: false }),
            b'[' => stack.push(Frame::Array { index: 0 }),
            b'}' | b']' => {
                stack.pop();
            }
            b':' => {
                if let Some(Frame::Object { in_value, .. }) = stack.last_mut() {
                    *in_value = true;
                }
            }
            b',' => match stack.last_mut() {
                Some(Frame::Object { key, in_value }) => {
                    *key = None;
                    *in_value = false;
                }
                Some(Frame::Array { index }) => *index += 1,
                None => {}
            },
            b'"' => {
                let start = i + 1;
                i += 1;
                while i < bytes.len() && bytes[i] != b'"' {
                    i += if bytes[i] == b'\\' { 2 } else { 1 };
                }
                if let Some(Frame::Object { key, in_value: false }) = stack.last_mut() {
                    *key = Some(text[start..i.min(text.len())].to_string());
                }
            }
            _ => {}
        }
        i += 1;
    }
    let mut path = String::new();
    for f in &stack {
        match f {
            Frame::Object { key: Some(k), .. } => {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
            }
            Frame::Object { key: None, .. } => {}
            Frame::Array { index } => path.push_str(&format!("[{index}]")),
        }
    }
    path
}

#[cfg(test)]
mod tests {
    use super::json_path_at;

    #[test]
    fn json_paths() {
        let t = "{\"a\": {\"b\": [1, {\"c\": -2}]}}";
        let at = |needle: &str| {
            let pos = t.find(needle).unwrap() + needle.len();
            json_path_at(t, 1, pos + 1)
        };
        assert_eq!(at("-2"), "a.b[1].c");
        assert_eq!(at("[1"), "a.b[0]");
        assert_eq!(at("\"b\""), "a.b");
    }
}
