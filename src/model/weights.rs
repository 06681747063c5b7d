//! The weights: the table of every tensor the engine reads (derived from a [`Config`], following
//! the original's module tree), and the safetensors loader that checks a file against it.
//!
//! Keys and shapes are the official PyTorch `state_dict` ones (`docs/weights-format.md`). The
//! loader memory-maps the file, accepts f32, f16 and bf16 (converted to f32 on the host) and reports
//! every problem at once: missing, unexpected, misshaped, unsupported dtype, truncated, malformed,
//! non-finite. Training-only entries (`*.num_batches_tracked`, `auxiliary_heads.*`) are ignored
//! and named in the report. BN folding lives in the ops layer; [`Weights::bn`] fetches a BN's
//! four tensors as a group.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

pub use crate::error::{shape_str, Misshaped, WeightsReport};
use crate::error::{Error, Result};
use crate::model::config::{Config, HEAD_BRANCHES, LIDAR_INPUT_NET_WIDTHS, POS_EMBED_INPUTS};

/// How a tensor's elements are laid out (PyTorch conventions, row-major).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layout {
    /// spconv 2.x 3D (sparse or submanifold) convolution weight `[out, kD, kH, kW, in]`.
    SpConv3d,
    /// `nn.Conv2d` weight `[out, in / groups, kh, kw]`.
    Conv2d,
    /// `nn.ConvTranspose2d` weight `[in, out, kh, kw]`.
    ConvTranspose2d,
    /// `nn.Conv1d` weight `[out, in / groups, k]`.
    Conv1d,
    /// `nn.Linear` weight `[out, in]` (y = x Wᵀ + b).
    Linear,
    /// Bias `[out]` of the convolution or Linear with the same prefix.
    Bias,
    /// BatchNorm (1d or 2d) `weight` (γ), `bias` (β), `running_mean`, `running_var`, each `[C]`.
    BnWeight,
    BnBias,
    BnRunningMean,
    BnRunningVar,
    /// BatchNorm `num_batches_tracked`, int64 scalar: training-only, never read.
    BnNumBatchesTracked,
    /// LayerNorm `weight` / `bias` `[C]`.
    LnWeight,
    LnBias,
    /// RMSNorm `weight` `[C]` (no bias).
    RmsNormWeight,
    /// A plain parameter used as is: `A_log [d_inner, d_state]`, `D [d_inner]`, `gamma1/2 [C]`,
    /// `add_features [1, C]`.
    Param,
}

impl Layout {
    /// The name used in the generated tables (`weights-format/*.txt`).
    pub fn name(self) -> &'static str {
        match self {
            Layout::SpConv3d => "spconv3d",
            Layout::Conv2d => "conv2d",
            Layout::ConvTranspose2d => "conv_transpose2d",
            Layout::Conv1d => "conv1d",
            Layout::Linear => "linear",
            Layout::Bias => "bias",
            Layout::BnWeight => "bn.weight",
            Layout::BnBias => "bn.bias",
            Layout::BnRunningMean => "bn.running_mean",
            Layout::BnRunningVar => "bn.running_var",
            Layout::BnNumBatchesTracked => "bn.num_batches_tracked",
            Layout::LnWeight => "ln.weight",
            Layout::LnBias => "ln.bias",
            Layout::RmsNormWeight => "rms_norm.weight",
            Layout::Param => "param",
        }
    }
}

/// Element type of a tensor in the official `state_dict`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SpecDtype {
    F32,
    I64,
}

impl SpecDtype {
    pub fn name(self) -> &'static str {
        match self {
            SpecDtype::F32 => "float32",
            SpecDtype::I64 => "int64",
        }
    }
}

/// One tensor of the table.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct TensorSpec {
    /// The official `state_dict` key.
    pub key: String,
    pub shape: Vec<usize>,
    pub dtype: SpecDtype,
    pub layout: Layout,
}

impl TensorSpec {
    /// Training-only entries are listed (they are in the official `state_dict`) but never read.
    pub fn training_only(&self) -> bool {
        self.layout == Layout::BnNumBatchesTracked
    }
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Whether a key in a weights file is a training-only entry the engine ignores.
pub fn is_training_only_key(key: &str) -> bool {
    key.ends_with(".num_batches_tracked") || key.starts_with("auxiliary_heads.") || key.contains(".auxiliary_heads.")
}

/// The table in the format of `weights/names-*.txt`: `key<TAB>[shape]<TAB>dtype` per line.
pub fn format_names(table: &[TensorSpec]) -> String {
    table.iter().map(|t| format!("{}\t{}\t{}\n", t.key, shape_str(&t.shape), t.dtype.name())).collect()
}

/// The table as `bevdilation weights` prints it (and `weights-format/*.txt` holds it): the names
/// format plus the layout kind as a fourth column.
pub fn format_table(table: &[TensorSpec]) -> String {
    table
        .iter()
        .map(|t| format!("{}\t{}\t{}\t{}\n", t.key, shape_str(&t.shape), t.dtype.name(), t.layout.name()))
        .collect()
}

/// Builds the table in `state_dict` order (a module's own parameters, then its children in
/// registration order).
#[derive(Default)]
struct Table(Vec<TensorSpec>);

impl Table {
    fn push(&mut self, key: String, shape: Vec<usize>, layout: Layout) {
        let dtype = if layout == Layout::BnNumBatchesTracked { SpecDtype::I64 } else { SpecDtype::F32 };
        self.0.push(TensorSpec { key, shape, dtype, layout });
    }
    fn bias(&mut self, p: &str, out: usize) {
        self.push(format!("{p}.bias"), vec![out], Layout::Bias);
    }
    /// spconv weight `[out, kD, kH, kW, in]`, no bias.
    fn spconv(&mut self, p: &str, out: usize, k: [usize; 3], cin: usize) {
        self.push(format!("{p}.weight"), vec![out, k[0], k[1], k[2], cin], Layout::SpConv3d);
    }
    /// Conv2d `[out, in/groups, k, k]`.
    fn conv2d(&mut self, p: &str, out: usize, cin: usize, k: usize, groups: usize, bias: bool) {
        self.push(format!("{p}.weight"), vec![out, cin / groups, k, k], Layout::Conv2d);
        if bias {
            self.bias(p, out);
        }
    }
    /// ConvTranspose2d `[in, out, k, k]`, no bias.
    fn conv_t2d(&mut self, p: &str, cin: usize, out: usize, k: usize) {
        self.push(format!("{p}.weight"), vec![cin, out, k, k], Layout::ConvTranspose2d);
    }
    /// Conv1d `[out, in/groups, k]`.
    fn conv1d(&mut self, p: &str, out: usize, cin: usize, k: usize, groups: usize, bias: bool) {
        self.push(format!("{p}.weight"), vec![out, cin / groups, k], Layout::Conv1d);
        if bias {
            self.bias(p, out);
        }
    }
    fn linear(&mut self, p: &str, out: usize, cin: usize, bias: bool) {
        self.push(format!("{p}.weight"), vec![out, cin], Layout::Linear);
        if bias {
            self.bias(p, out);
        }
    }
    fn bn(&mut self, p: &str, c: usize) {
        self.push(format!("{p}.weight"), vec![c], Layout::BnWeight);
        self.push(format!("{p}.bias"), vec![c], Layout::BnBias);
        self.push(format!("{p}.running_mean"), vec![c], Layout::BnRunningMean);
        self.push(format!("{p}.running_var"), vec![c], Layout::BnRunningVar);
        self.push(format!("{p}.num_batches_tracked"), vec![], Layout::BnNumBatchesTracked);
    }
    fn ln(&mut self, p: &str, c: usize) {
        self.push(format!("{p}.weight"), vec![c], Layout::LnWeight);
        self.push(format!("{p}.bias"), vec![c], Layout::LnBias);
    }
    fn param(&mut self, key: String, shape: Vec<usize>) {
        self.push(key, shape, Layout::Param);
    }

    /// spconv SparseBasicBlock: SubM conv–BN–ReLU–SubM conv–BN, identity.
    fn sparse_basic_block(&mut self, p: &str, c: usize) {
        self.spconv(&format!("{p}.conv1"), c, [3, 3, 3], c);
        self.bn(&format!("{p}.bn1"), c);
        self.spconv(&format!("{p}.conv2"), c, [3, 3, 3], c);
        self.bn(&format!("{p}.bn2"), c);
    }
    /// BEV BasicBlock (base_bev_backbone): conv3x3–BN–ReLU–conv3x3–BN, downsample conv1x1 + BN.
    fn basic_block(&mut self, p: &str, cin: usize, out: usize, downsample: bool) {
        self.conv2d(&format!("{p}.conv1"), out, cin, 3, 1, false);
        self.bn(&format!("{p}.bn1"), out);
        self.conv2d(&format!("{p}.conv2"), out, out, 3, 1, false);
        self.bn(&format!("{p}.bn2"), out);
        if downsample {
            self.conv2d(&format!("{p}.downsample_layer.0"), out, cin, 1, 1, false);
            self.bn(&format!("{p}.downsample_layer.1"), out);
        }
    }
    /// DEDBackbone / Lighting_ConvNet encoder: `{p}.{level}.{block}`. Level 0: a projection
    /// block when `cin != dim`, then `blocks[0]` blocks; level i ≥ 1: a stride block with
    /// downsample, then `blocks[i]` blocks.
    fn bev_encoder(&mut self, p: &str, cin: usize, dim: usize, blocks: &[usize]) {
        for (level, &n) in blocks.iter().enumerate() {
            let first = if level == 0 { cin != dim } else { true };
            if first {
                self.basic_block(&format!("{p}.{level}.0"), if level == 0 { cin } else { dim }, dim, true);
            }
            for j in 0..n {
                self.basic_block(&format!("{p}.{level}.{}", j + first as usize), dim, dim, false);
            }
        }
    }
    /// DED decoder: `decoder.{j}` undoes level `levels-1-j` (ConvTranspose2d k = s = its stride,
    /// BN, ReLU), then `decoder_norm.{j}` after the skip add.
    fn bev_decoder(&mut self, dec: &str, norm: &str, dim: usize, strides: &[usize]) {
        for (j, &s) in strides.iter().skip(1).rev().enumerate() {
            self.conv_t2d(&format!("{dec}.{j}.0"), dim, dim, s);
            self.bn(&format!("{dec}.{j}.1"), dim);
        }
        for j in 0..strides.len().saturating_sub(1) {
            self.bn(&format!("{norm}.{j}"), dim);
        }
    }
    /// BasicBlockDCN (InternImage, post-norm, layer scale) with the MM-DCN guided by image BEV.
    fn dcn_block(&mut self, p: &str, cfg: &Config) {
        let d = &cfg.derived.dcn;
        let c = d.channels;
        self.param(format!("{p}.gamma1"), vec![c]);
        self.param(format!("{p}.gamma2"), vec![c]);
        self.ln(&format!("{p}.norm1.0"), c);
        let q = format!("{p}.dcn");
        self.conv2d(&format!("{q}.dw_conv.0"), c, c, 3, c, true);
        self.ln(&format!("{q}.dw_conv.1.1"), c);
        self.linear(&format!("{q}.offset"), d.offset_out, c, true);
        self.linear(&format!("{q}.mask"), d.mask_out, c, true);
        self.linear(&format!("{q}.input_proj"), c, c, true);
        self.linear(&format!("{q}.output_proj"), c, c, true);
        self.conv2d(&format!("{q}.fusion.0"), c, d.fusion_in, 3, 1, true);
        self.bn(&format!("{q}.fusion.1"), c);
        self.conv2d(&format!("{q}.fusion.3"), c, c, 3, 1, false);
        self.ln(&format!("{p}.norm2.0"), c);
        self.linear(&format!("{p}.mlp.fc1"), d.mlp_hidden, c, true);
        self.linear(&format!("{p}.mlp.fc2"), c, d.mlp_hidden, true);
    }
    /// mmcv ConvModule with Conv1d (no bias) + BN1d: `{p}.conv`, `{p}.bn`.
    fn conv1d_module(&mut self, p: &str, out: usize, cin: usize) {
        self.conv1d(&format!("{p}.conv"), out, cin, 1, 1, false);
        self.bn(&format!("{p}.bn"), out);
    }
    /// CustomResNet BasicBlock (mmdet style), downsample a plain conv3x3 with bias when given.
    fn head_basic_block(&mut self, p: &str, cin: usize, out: usize, downsample: bool) {
        self.conv2d(&format!("{p}.conv1"), out, cin, 3, 1, false);
        self.bn(&format!("{p}.bn1"), out);
        self.conv2d(&format!("{p}.conv2"), out, out, 3, 1, false);
        self.bn(&format!("{p}.bn2"), out);
        if downsample {
            self.conv2d(&format!("{p}.downsample"), out, cin, 3, 1, true);
        }
    }
}

/// Every tensor of the model for `cfg`, in `state_dict` order: the official keys with the shapes
/// computed from the config (`docs/weights-format.md` explains each block).
pub fn table(cfg: &Config) -> Vec<TensorSpec> {
    let d = &cfg.derived;
    let mut t = Table::default();

    // --- pts_middle_encoder: sparse encoder ---
    let p = "pts_middle_encoder";
    let e = &cfg.lidar.encoder;
    t.spconv(&format!("{p}.conv_input.0"), e.base_channels, [3, 3, 3], cfg.lidar.point_features);
    t.bn(&format!("{p}.conv_input.1"), e.base_channels);
    for (i, st) in d.encoder.iter().enumerate() {
        let sp = format!("{p}.encoder_layers.encoder_layer{}", i + 1);
        for j in 0..st.basic_blocks {
            t.sparse_basic_block(&format!("{sp}.{j}"), st.channels);
        }
        if let Some(down) = &st.down {
            t.spconv(&format!("{sp}.{}.0", st.basic_blocks), down.channels, [3, 3, 3], st.channels);
            t.bn(&format!("{sp}.{}.1", st.basic_blocks), down.channels);
        }
    }
    let last = d.encoder.last().map_or(e.base_channels, |s| s.channels);
    let c = e.output_channels;
    t.spconv(&format!("{p}.conv_out.0"), c, [3, 1, 1], last);
    t.bn(&format!("{p}.conv_out.1"), c);
    t.spconv(&format!("{p}.conv_out_to_bev.0"), c, [2, 1, 1], c);
    t.bn(&format!("{p}.conv_out_to_bev.1"), c);

    // --- SVDB ---
    let s = format!("{p}.SVDB");
    t.param(format!("{s}.add_features"), vec![1, c]);
    let m = format!("{s}.mamba_autoRegression");
    let ms = &d.mamba;
    for dir in 0..2 {
        let x = format!("{m}.mamba_encoder_list.{dir}");
        t.param(format!("{x}.mixer.A_log"), vec![ms.d_inner, ms.d_state]);
        t.param(format!("{x}.mixer.D"), vec![ms.d_inner]);
        t.linear(&format!("{x}.mixer.in_proj"), 2 * ms.d_inner, c, false);
        t.conv1d(&format!("{x}.mixer.conv1d"), ms.d_inner, ms.d_inner, ms.d_conv, ms.d_inner, true);
        t.linear(&format!("{x}.mixer.x_proj"), ms.x_proj_out, ms.d_inner, false);
        t.linear(&format!("{x}.mixer.dt_proj"), ms.d_inner, ms.dt_rank, true);
        t.linear(&format!("{x}.mixer.out_proj"), c, ms.d_inner, false);
        t.push(format!("{x}.norm.weight"), vec![c], Layout::RmsNormWeight);
    }
    t.ln(&format!("{m}.norm"), c);
    t.ln(&format!("{m}.norm_back"), c);
    t.bn(&format!("{m}.norm_output"), c);
    t.linear(&format!("{m}.pos_embed.0"), c, POS_EMBED_INPUTS, true);
    t.bn(&format!("{m}.pos_embed.1"), c);
    t.linear(&format!("{m}.pos_embed.3"), c, c, true);
    t.spconv(&format!("{m}.conv_encoder.blocks.1.conv1"), c, [3, 3, 3], c);
    t.bias(&format!("{m}.conv_encoder.blocks.1.conv1"), c);
    t.bn(&format!("{m}.conv_encoder.blocks.1.bn1"), c);
    t.spconv(&format!("{m}.conv_decoder.0.0"), c, [3, 3, 3], c);
    t.bn(&format!("{m}.conv_decoder.0.1"), c);
    t.bn(&format!("{m}.conv_decoder.1"), c);
    let img = &d.svdb_img;
    t.bev_encoder(&format!("{s}.img_layer.encoder"), img.in_channels, img.channels, &img.blocks);
    t.bev_decoder(
        &format!("{s}.img_layer.decoder"),
        &format!("{s}.img_layer.decoder_norm"),
        img.channels,
        &img.strides,
    );
    t.conv2d(&format!("{s}.fg_pred.0"), d.fg_hidden, d.fg_in, 3, 1, false);
    t.bn(&format!("{s}.fg_pred.1"), d.fg_hidden);
    t.conv2d(&format!("{s}.fg_pred.3"), 1, d.fg_hidden, 1, 1, true);

    // --- pts_backbone: SBDB cascade ---
    for (l, enc) in d.sbdb_layers.iter().enumerate() {
        let lp = format!("pts_backbone.layers.{l}");
        let ch = enc.channels;
        for (level, &n) in enc.blocks.iter().enumerate() {
            if level == 0 {
                if enc.projection {
                    t.basic_block(&format!("{lp}.lidar_first_encoder.0"), enc.in_channels, ch, true);
                }
                for j in 0..n {
                    t.basic_block(&format!("{lp}.lidar_first_encoder.{}", j + enc.projection as usize), ch, ch, false);
                }
            } else {
                let q = format!("{lp}.lidar_second_encoder.{}", level - 1);
                t.basic_block(&format!("{q}.0"), ch, ch, true);
                for j in 0..n {
                    t.dcn_block(&format!("{q}.{}", j + 1), cfg);
                }
            }
        }
        t.bev_decoder(&format!("{lp}.lidar_decoder"), &format!("{lp}.lidar_decoder_norm"), ch, &enc.strides);
    }
    let li = &d.sbdb_img;
    t.bev_encoder("pts_backbone.img_layers.0.encoder", li.in_channels, li.channels, &li.blocks);

    // --- pts_bbox_head: DAL head ---
    let h = &cfg.head;
    let hs = &d.head;
    let hid = h.hidden_channels;
    let hp = "pts_bbox_head";
    t.conv2d(&format!("{hp}.shared_conv"), hid, hs.in_channels, 3, 1, true);
    t.conv2d(&format!("{hp}.heatmap_head.0.conv"), hid, hid, 3, 1, false);
    t.bn(&format!("{hp}.heatmap_head.0.bn"), hid);
    t.conv2d(&format!("{hp}.heatmap_head.1"), hs.num_classes, hid, 3, 1, true);
    t.conv1d(&format!("{hp}.class_encoding"), hid, hs.num_classes, 1, 1, true);
    let branches = HEAD_BRANCHES.iter().copied().chain(std::iter::once(("heatmap", hs.num_classes)));
    for (name, k) in branches {
        let q = format!("{hp}.prediction_heads.0.{name}");
        t.conv1d_module(&format!("{q}.0"), h.head_conv, hid);
        t.conv1d(&format!("{q}.1"), k, h.head_conv, 1, 1, true);
    }
    let dq = format!("{hp}.dense_heatmap_fuse_convs.layers.0");
    t.head_basic_block(&format!("{dq}.0"), hs.dense_in, hid, true);
    for j in 0..h.dense_fuse_layers {
        t.head_basic_block(&format!("{dq}.{}", j + 1), hid, hid, false);
    }
    for i in 0..h.sparse_fuse_layers {
        let out = if i + 1 == h.sparse_fuse_layers { hid } else { hs.fuse_in };
        t.conv1d_module(&format!("{hp}.fuse_convs.{i}"), out, hs.fuse_in);
    }

    // --- img_backbone: ResNet (torchvision layout) ---
    let bb = &cfg.camera.backbone;
    t.conv2d("img_backbone.conv1", bb.stem_channels, 3, 7, 1, false);
    t.bn("img_backbone.bn1", bb.stem_channels);
    for (i, st) in d.resnet.iter().enumerate() {
        for j in 0..st.blocks {
            let q = format!("img_backbone.layer{}.{j}", i + 1);
            let cin = if j == 0 { st.in_channels } else { st.out_channels };
            t.conv2d(&format!("{q}.conv1"), st.planes, cin, 1, 1, false);
            t.bn(&format!("{q}.bn1"), st.planes);
            t.conv2d(&format!("{q}.conv2"), st.planes, st.planes, 3, 1, false);
            t.bn(&format!("{q}.bn2"), st.planes);
            t.conv2d(&format!("{q}.conv3"), st.out_channels, st.planes, 1, 1, false);
            t.bn(&format!("{q}.bn3"), st.out_channels);
            if j == 0 && st.downsample {
                t.conv2d(&format!("{q}.downsample.0"), st.out_channels, cin, 1, 1, false);
                t.bn(&format!("{q}.downsample.1"), st.out_channels);
            }
        }
    }

    // --- img_neck: CustomFPN ---
    let fpn = cfg.camera.fpn_channels;
    for (k, &cin) in d.fpn_in.iter().enumerate() {
        t.conv2d(&format!("img_neck.lateral_convs.{k}.conv"), fpn, cin, 1, 1, true);
    }
    t.conv2d("img_neck.fpn_convs.0.conv", fpn, fpn, 3, 1, true);

    // --- img_view_transformer: depth net and LiDAR-depth input net ---
    let v = "img_view_transformer";
    t.conv2d(&format!("{v}.depth_net.0"), fpn, d.depth_net_in, 3, 1, true);
    t.bn(&format!("{v}.depth_net.1"), fpn);
    t.conv2d(&format!("{v}.depth_net.3"), fpn, fpn, 3, 1, true);
    t.bn(&format!("{v}.depth_net.4"), fpn);
    t.conv2d(&format!("{v}.depth_net.6"), d.depth_net_out, fpn, 1, 1, true);
    let [w0, w1, w2] = LIDAR_INPUT_NET_WIDTHS;
    t.conv2d(&format!("{v}.lidar_input_net.0"), w0, 1, 1, 1, true);
    t.bn(&format!("{v}.lidar_input_net.1"), w0);
    t.conv2d(&format!("{v}.lidar_input_net.3"), w1, w0, 5, 1, true);
    t.bn(&format!("{v}.lidar_input_net.4"), w1);
    t.conv2d(&format!("{v}.lidar_input_net.6"), w2, w1, 5, 1, true);
    t.bn(&format!("{v}.lidar_input_net.7"), w2);

    t.0
}

// ---------------------------------------------------------------------------------------------
// Loading

/// A tensor as found in a source, before checking.
struct Found {
    key: String,
    dtype: String,
    shape: Vec<usize>,
    data: FoundData,
}

enum FoundData {
    /// Byte range inside the file's data section.
    Bytes(std::ops::Range<usize>),
    /// Already f32 (in-memory construction).
    F32(Vec<f32>),
    /// Unusable (reported as truncated or malformed already).
    Bad,
}

fn dtype_size(dtype: &str) -> Option<usize> {
    Some(match dtype {
        "BOOL" | "U8" | "I8" | "F8_E5M2" | "F8_E4M3" | "F8_E8M0" => 1,
        "I16" | "U16" | "F16" | "BF16" => 2,
        "I32" | "U32" | "F32" => 4,
        "I64" | "U64" | "F64" => 8,
        _ => return None,
    })
}

enum Data {
    /// f32 little-endian, 4-byte aligned: read straight from the mapping (byte range of the file).
    Mapped(std::ops::Range<usize>),
    Owned(Vec<f32>),
}

struct Stored {
    spec: TensorSpec,
    data: Data,
}

/// A tensor's data and shape.
#[derive(Clone, Copy, Debug)]
pub struct WeightRef<'a> {
    pub key: &'a str,
    pub shape: &'a [usize],
    pub layout: Layout,
    pub data: &'a [f32],
}

/// A BatchNorm's four eval-mode tensors (`prefix.weight`, `.bias`, `.running_mean`, `.running_var`).
#[derive(Clone, Copy, Debug)]
pub struct BnParams<'a> {
    pub weight: &'a [f32],
    pub bias: &'a [f32],
    pub running_mean: &'a [f32],
    pub running_var: &'a [f32],
}

/// A LayerNorm's `weight` and `bias`.
#[derive(Clone, Copy, Debug)]
pub struct LnParams<'a> {
    pub weight: &'a [f32],
    pub bias: &'a [f32],
}

/// Where a safetensors file's bytes live.
enum Source {
    /// In-memory tensors only ([`Weights::from_tensors`]).
    None,
    File(memmap2::Mmap),
    /// Built into the binary ([`Weights::from_static`]).
    Static(&'static [u8]),
}

impl Source {
    fn bytes(&self) -> Option<&[u8]> {
        match self {
            Source::None => None,
            Source::File(m) => Some(m),
            Source::Static(b) => Some(b),
        }
    }
}

/// Every tensor of the table (training-only ones excepted), checked and in f32.
pub struct Weights {
    source: Source,
    tensors: HashMap<String, Stored>,
    report: WeightsReport,
}

impl fmt::Debug for Weights {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Weights").field("source", &self.report.source).field("tensors", &self.tensors.len()).finish()
    }
}

impl Weights {
    /// Memory-maps the safetensors file at `path` and checks it against `cfg`'s table. Any problem
    /// gives one [`Error::Weights`] listing them all.
    pub fn load(path: impl AsRef<Path>, cfg: &Config) -> Result<Weights> {
        Weights::load_prefixed(path, cfg, "")
    }

    /// Like [`Weights::load`] for a file whose weight keys all start with `prefix` (e.g. the golden
    /// files' `weights/`): the prefix is stripped and entries without it are skipped (counted in
    /// [`WeightsReport::outside_prefix`]).
    pub fn load_prefixed(path: impl AsRef<Path>, cfg: &Config, prefix: &str) -> Result<Weights> {
        let (w, report) = Weights::inspect(path, cfg, prefix);
        w.ok_or_else(|| Error::Weights(Box::new(report)))
    }

    /// Checks the file and always returns the report (`bevdilation weights --check`), with the
    /// weights when there was no problem.
    pub fn inspect(path: impl AsRef<Path>, cfg: &Config, prefix: &str) -> (Option<Weights>, WeightsReport) {
        let path: PathBuf = path.as_ref().to_path_buf();
        let mut report = WeightsReport { source: path.display().to_string(), ..Default::default() };
        let file = match std::fs::File::open(&path) {
            Ok(f) => f,
            Err(e) => {
                report.fatal = Some(format!("cannot open: {e}"));
                return (None, report);
            }
        };
        // SAFETY: the mapping is read-only and private to this struct; as with every memory-mapped
        // file, it must not be truncated or rewritten by another process while the weights live.
        let mmap = match unsafe { memmap2::Mmap::map(&file) } {
            Ok(m) => m,
            Err(e) => {
                report.fatal = Some(format!("cannot memory-map: {e}"));
                return (None, report);
            }
        };
        Weights::inspect_source(Source::File(mmap), cfg, prefix, report)
    }

    /// Weights from a safetensors file built into the binary (`include_bytes!`), named `source` in
    /// errors; the same checks as [`Weights::load`].
    pub fn from_static(bytes: &'static [u8], source: &str, cfg: &Config) -> Result<Weights> {
        let report = WeightsReport { source: source.to_string(), ..Default::default() };
        let (w, report) = Weights::inspect_source(Source::Static(bytes), cfg, "", report);
        w.ok_or_else(|| Error::Weights(Box::new(report)))
    }

    fn inspect_source(
        source: Source,
        cfg: &Config,
        prefix: &str,
        mut report: WeightsReport,
    ) -> (Option<Weights>, WeightsReport) {
        let bytes = source.bytes().unwrap_or_default();
        let Some(found) = parse_header(bytes, prefix, &mut report) else {
            return (None, report);
        };
        let tensors = check(cfg, found, &mut report, Some(bytes));
        if report.is_ok() {
            let w = Weights { source, tensors, report: report.clone() };
            (Some(w), report)
        } else {
            (None, report)
        }
    }

    /// Builds weights from in-memory f32 tensors `(key, shape, data)` with the same checks as a
    /// file (for tests and synthetic models).
    pub fn from_tensors(
        cfg: &Config,
        tensors: impl IntoIterator<Item = (String, Vec<usize>, Vec<f32>)>,
    ) -> Result<Weights> {
        let mut report = WeightsReport { source: "in-memory tensors".into(), ..Default::default() };
        let mut found = Vec::new();
        for (key, shape, data) in tensors {
            let numel: usize = shape.iter().product();
            if numel != data.len() {
                report.malformed.push((key, format!("shape {} but {} values", shape_str(&shape), data.len())));
                continue;
            }
            found.push(Found { key, dtype: "F32".into(), shape, data: FoundData::F32(data) });
        }
        let tensors = check(cfg, found, &mut report, None);
        if report.is_ok() {
            Ok(Weights { source: Source::None, tensors, report })
        } else {
            Err(Error::Weights(Box::new(report)))
        }
    }

    /// Deterministic random weights for `cfg` (every tensor of [`table`], training-only ones left
    /// out), scaled so activations stay O(1) through the network and every branch matters:
    /// - convolutions (2-D, 1-D, sparse) uniform with He's fan-in variance `2 / fan_in` (ReLU
    ///   follows most), Linear layers `1 / fan_in`, ConvTranspose2d (kernel = stride: one tap per
    ///   input channel) fan-in `in`; biases ±0.1;
    /// - BatchNorm γ in [0.8, 1.2), β ±0.1, running mean ±0.1, running variance in [0.8, 1.25); the
    ///   last BN of each residual branch (`bn2` of basic blocks, `bn3` of bottlenecks) γ in [0.2, 0.4),
    ///   so deep residual stacks do not double their variance per block;
    /// - LayerNorm/RMSNorm weight in [0.8, 1.2), bias ±0.1; layer-scale `gamma1/2` in [0.2, 0.4);
    /// - Mamba as mamba-ssm's `Mamba.__init__`: `A_log = ln(1..=d_state)` per row, `D = 1`,
    ///   `dt_proj.bias` the inverse softplus of a log-uniform step in [0.001, 0.1], `dt_proj.weight`
    ///   uniform ±dt_rank^-0.5;
    /// - the heatmap classifiers' bias -2.19 (TransFusion's prior: sigmoid ≈ 0.1).
    pub fn random(cfg: &Config, seed: u64) -> Weights {
        let mut rng = crate::types::Rng::new(seed);
        let tensors: Vec<_> = table(cfg)
            .into_iter()
            .filter(|s| !s.training_only())
            .map(|s| {
                let data = random_tensor(&mut rng, &s);
                (s.key, s.shape, data)
            })
            .collect();
        Weights::from_tensors(cfg, tensors).expect("random weights follow the table")
    }

    /// What was checked and ignored while loading (no problems, by construction).
    pub fn report(&self) -> &WeightsReport {
        &self.report
    }

    pub fn len(&self) -> usize {
        self.tensors.len()
    }
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }
    pub fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// A tensor's data, shape and layout.
    pub fn tensor(&self, key: &str) -> Result<WeightRef<'_>> {
        let (k, s) = self
            .tensors
            .get_key_value(key)
            .ok_or_else(|| Error::Invalid(format!("weights: no tensor `{key}` (not in the table for this config)")))?;
        let data: &[f32] = match &s.data {
            Data::Owned(v) => v,
            Data::Mapped(r) => {
                let bytes = &self.source.bytes().expect("mapped data without a mapping")[r.clone()];
                bytemuck::try_cast_slice(bytes).map_err(|e| Error::Invalid(format!("weights: `{key}`: {e:?}")))?
            }
        };
        Ok(WeightRef { key: k, shape: &s.spec.shape, layout: s.spec.layout, data })
    }

    /// A tensor's f32 data.
    pub fn get(&self, key: &str) -> Result<&[f32]> {
        Ok(self.tensor(key)?.data)
    }

    /// A tensor's shape.
    pub fn shape(&self, key: &str) -> Result<&[usize]> {
        Ok(self.tensor(key)?.shape)
    }

    /// The BatchNorm at `prefix` (e.g. `pts_middle_encoder.conv_input.1`).
    pub fn bn(&self, prefix: &str) -> Result<BnParams<'_>> {
        Ok(BnParams {
            weight: self.get(&format!("{prefix}.weight"))?,
            bias: self.get(&format!("{prefix}.bias"))?,
            running_mean: self.get(&format!("{prefix}.running_mean"))?,
            running_var: self.get(&format!("{prefix}.running_var"))?,
        })
    }

    /// The LayerNorm at `prefix`.
    pub fn ln(&self, prefix: &str) -> Result<LnParams<'_>> {
        Ok(LnParams { weight: self.get(&format!("{prefix}.weight"))?, bias: self.get(&format!("{prefix}.bias"))? })
    }

    /// A convolution's or Linear's weight and, when it has one, bias (`prefix.weight`, `prefix.bias`).
    pub fn weight_bias(&self, prefix: &str) -> Result<(WeightRef<'_>, Option<&[f32]>)> {
        let w = self.tensor(&format!("{prefix}.weight"))?;
        let b = self.tensors.contains_key(&format!("{prefix}.bias")).then(|| self.get(&format!("{prefix}.bias")));
        Ok((w, b.transpose()?))
    }
}

/// One tensor of [`Weights::random`].
fn random_tensor(rng: &mut crate::types::Rng, s: &TensorSpec) -> Vec<f32> {
    let n = s.numel();
    let leaf = s.key.rsplit('.').next().unwrap_or("");
    let prefix = s.key.rsplit_once('.').map_or("", |(p, _)| p);
    let uniform_std = |rng: &mut crate::types::Rng, std: f32| {
        let b = std * 3f32.sqrt();
        rng.vec(n, -b, b)
    };
    let fan_in = |from: usize| s.shape[from..].iter().product::<usize>().max(1) as f32;
    match s.layout {
        Layout::SpConv3d | Layout::Conv2d | Layout::Conv1d => uniform_std(rng, (2.0 / fan_in(1)).sqrt()),
        Layout::ConvTranspose2d => uniform_std(rng, (2.0 / s.shape[0].max(1) as f32).sqrt()),
        Layout::Linear if prefix.ends_with("mixer.dt_proj") => {
            let b = 1.0 / (s.shape[1].max(1) as f32).sqrt();
            rng.vec(n, -b, b)
        }
        Layout::Linear => uniform_std(rng, (1.0 / fan_in(1)).sqrt()),
        Layout::Bias if prefix.ends_with("mixer.dt_proj") => (0..n)
            .map(|_| {
                let dt = rng.uniform(0.001f32.ln(), 0.1f32.ln()).exp();
                dt + (-(-dt).exp_m1()).ln()
            })
            .collect(),
        Layout::Bias if prefix.ends_with("heatmap_head.1") || prefix.ends_with("prediction_heads.0.heatmap.1") => {
            vec![-2.19; n]
        }
        Layout::Bias | Layout::BnBias | Layout::LnBias | Layout::BnRunningMean => rng.vec(n, -0.1, 0.1),
        Layout::BnRunningVar => rng.vec(n, 0.8, 1.25),
        Layout::BnWeight => {
            let residual_end =
                prefix.ends_with(".bn3") || (prefix.ends_with(".bn2") && !prefix.starts_with("img_backbone"));
            if residual_end {
                rng.vec(n, 0.2, 0.4)
            } else {
                rng.vec(n, 0.8, 1.2)
            }
        }
        Layout::LnWeight | Layout::RmsNormWeight => rng.vec(n, 0.8, 1.2),
        Layout::BnNumBatchesTracked => vec![0.0; n],
        Layout::Param => match leaf {
            "A_log" => {
                let d_state = s.shape.get(1).copied().unwrap_or(1).max(1);
                (0..n).map(|i| ((i % d_state + 1) as f32).ln()).collect()
            }
            "D" => vec![1.0; n],
            "gamma1" | "gamma2" => rng.vec(n, 0.2, 0.4),
            _ => rng.vec(n, -1.0, 1.0),
        },
    }
}

/// Parses the safetensors header (`u64` LE length, JSON) of `bytes`: every entry whose key starts
/// with `prefix` (stripped), with its byte range in `bytes`; `None` after setting `report.fatal`.
fn parse_header(bytes: &[u8], prefix: &str, report: &mut WeightsReport) -> Option<Vec<Found>> {
    let total = bytes.len();
    if total < 8 {
        report.fatal = Some(format!("{total} bytes: too short for a safetensors header (truncated file?)"));
        return None;
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap());
    if n > (total - 8) as u64 {
        report.fatal = Some(format!(
            "the header claims {n} bytes but the file has only {} after the length (truncated file?)",
            total - 8
        ));
        return None;
    }
    let n = n as usize;
    let header: serde_json::Map<String, serde_json::Value> = match serde_json::from_slice(&bytes[8..8 + n]) {
        Ok(h) => h,
        Err(e) => {
            report.fatal = Some(format!("the header is not a JSON object: {e}"));
            return None;
        }
    };
    let data_start = 8 + n;
    let data_len = total - data_start;
    let mut found = Vec::new();
    for (key, v) in header {
        if key == "__metadata__" {
            continue;
        }
        let Some(key) = key.strip_prefix(prefix).map(str::to_string) else {
            report.outside_prefix += 1;
            continue;
        };
        let entry = || -> std::result::Result<(String, Vec<usize>, [usize; 2]), String> {
            let o = v.as_object().ok_or("not an object")?;
            let dtype = o.get("dtype").and_then(|d| d.as_str()).ok_or("no string `dtype`")?.to_string();
            let shape = o
                .get("shape")
                .and_then(|s| s.as_array())
                .ok_or("no array `shape`")?
                .iter()
                .map(|x| x.as_u64().map(|x| x as usize))
                .collect::<Option<Vec<_>>>()
                .ok_or("`shape` is not a list of non-negative integers")?;
            let offs = o
                .get("data_offsets")
                .and_then(|s| s.as_array())
                .filter(|a| a.len() == 2)
                .and_then(|a| Some([a[0].as_u64()? as usize, a[1].as_u64()? as usize]))
                .ok_or("`data_offsets` is not [begin, end]")?;
            Ok((dtype, shape, offs))
        };
        let (dtype, shape, [b, e]) = match entry() {
            Ok(x) => x,
            Err(why) => {
                report.malformed.push((key, why.to_string()));
                continue;
            }
        };
        // The byte range is formed only once the offsets lie inside the data (no overflow past it).
        let mut data = FoundData::Bad;
        if b > e {
            report.malformed.push((key.clone(), format!("data_offsets [{b}, {e}) run backwards")));
        } else if e > data_len {
            report.truncated.push((key.clone(), b, e, data_len));
        } else {
            let want = dtype_size(&dtype).map(|size| shape.iter().try_fold(size, |a, &d| a.checked_mul(d)));
            match want {
                Some(want) if want != Some(e - b) => report.malformed.push((
                    key.clone(),
                    format!("{dtype} {} needs {want:?} bytes but data_offsets give {}", shape_str(&shape), e - b),
                )),
                _ => data = FoundData::Bytes(data_start + b..data_start + e),
            }
        }
        found.push(Found { key, dtype, shape, data });
    }
    Some(found)
}

/// Checks `found` against the table, fills `report` and converts the expected tensors to f32.
fn check(cfg: &Config, found: Vec<Found>, report: &mut WeightsReport, file: Option<&[u8]>) -> HashMap<String, Stored> {
    let table = table(cfg);
    let mut by_key: BTreeMap<String, Found> = found.into_iter().map(|f| (f.key.clone(), f)).collect();
    let mut tensors = HashMap::new();
    for spec in table {
        let Some(f) = by_key.remove(&spec.key) else {
            if !spec.training_only() {
                report.missing.push((spec.key.clone(), spec.shape.clone()));
            }
            continue;
        };
        if spec.training_only() {
            report.ignored.push(spec.key.clone());
            continue;
        }
        let mut ok = true;
        if f.shape != spec.shape {
            report.misshaped.push(Misshaped { key: spec.key.clone(), expected: spec.shape.clone(), found: f.shape });
            ok = false;
        }
        if !matches!(f.dtype.as_str(), "F32" | "F16" | "BF16") {
            report.unsupported_dtype.push((spec.key.clone(), f.dtype.clone()));
            ok = false;
        }
        let data = match f.data {
            FoundData::Bad => None,
            _ if !ok => None,
            FoundData::F32(v) => Some(Data::Owned(v)),
            FoundData::Bytes(r) => {
                let mmap = file.expect("byte ranges come from a file");
                Some(to_f32(mmap, r, &f.dtype))
            }
        };
        let Some(data) = data else { continue };
        let non_finite = match &data {
            Data::Owned(v) => v.iter().filter(|x| !x.is_finite()).count(),
            Data::Mapped(r) => {
                let mmap = file.expect("byte ranges come from a file");
                bytemuck::cast_slice::<u8, f32>(&mmap[r.clone()]).iter().filter(|x| !x.is_finite()).count()
            }
        };
        if non_finite > 0 {
            report.non_finite.push((spec.key.clone(), non_finite));
        }
        tensors.insert(spec.key.clone(), Stored { spec, data });
    }
    for (key, f) in by_key {
        if is_training_only_key(&key) {
            report.ignored.push(key);
        } else {
            report.unexpected.push((key, f.shape, f.dtype));
        }
    }
    report.ignored.sort();
    report.prefix_hint = prefix_hint(report);
    tensors
}

/// The prefix under which most missing keys appear among the unexpected ones, if any.
fn prefix_hint(report: &WeightsReport) -> Option<String> {
    if report.missing.is_empty() || report.unexpected.is_empty() {
        return None;
    }
    let missing: std::collections::HashSet<&str> = report.missing.iter().map(|(k, _)| k.as_str()).collect();
    let mut counts: HashMap<&str, usize> = HashMap::new();
    for (k, _, _) in &report.unexpected {
        let cut = k
            .char_indices()
            .filter(|&(_, c)| c == '/' || c == '.')
            .map(|(i, _)| i + 1)
            .find(|&i| missing.contains(&k[i..]));
        if let Some(i) = cut {
            *counts.entry(&k[..i]).or_default() += 1;
        }
    }
    let (p, n) = counts.into_iter().max_by_key(|&(p, n)| (n, std::cmp::Reverse(p)))?;
    (2 * n >= report.missing.len()).then(|| p.to_string())
}

/// f32 straight from the mapping when possible, else converted (f16/bf16, unaligned, big-endian).
fn to_f32(bytes: &[u8], r: std::ops::Range<usize>, dtype: &str) -> Data {
    let src = &bytes[r.clone()];
    match dtype {
        "F32" if cfg!(target_endian = "little") && bytemuck::try_cast_slice::<u8, f32>(src).is_ok() => Data::Mapped(r),
        "F32" => Data::Owned(src.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
        "F16" => Data::Owned(src.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect()),
        "BF16" => Data::Owned(src.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect()),
        _ => unreachable!("dtype checked before conversion"),
    }
}
