//! The LiDAR sparse encoder (`pts_middle_encoder`, docs/model.md §3.3) on the GPU: `conv_input`
//! (SubM 3x3x3 + BN + ReLU), per stage `basic_blocks` SparseBasicBlocks and (stages 1..n-1) a stride-2
//! SparseConv3d + BN + ReLU, then `conv_out` (kernel (3,1,1), stride (2,1,1)) and `conv_out_to_bev`
//! (kernel (2,1,1)), each + BN + ReLU. Every BN has eps 1e-3 and is folded into its convolution.
//!
//! One [`NeighbourMap`] per active set and kernel, shared by the layers that read it (spconv's
//! `indice_key`): `conv_input` and stage 1's blocks share the input voxels' map, each stage's blocks the
//! map of the down convolution's output. Everything is prepared once for fixed input tensors and runs
//! without host syncs; the voxel count is read on the GPU. Strided outputs are sorted by `(z, y, x)`.

use super::config::Config;
use super::params::{self, Params};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::ops::elementwise::Act;
use crate::ops::matmul::{Epilogue, ResidualAt};
use crate::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc};
use crate::ops::{Count, Passes};
use crate::types::voxelize::VoxelizeDesc;

const BN_EPS: f32 = 1e-3;

/// A sparse tensor on the GPU: the first `count[0]` rows of `coords [cap, 4]` i32 `(0, z, y, x)` and
/// `features [cap, channels]`, on the grid `shape [D, H, W]`.
#[derive(Clone, Debug)]
pub struct SparseTensor {
    pub coords: Tensor,
    pub count: Tensor,
    pub features: Tensor,
    pub shape: [usize; 3],
}

/// The prepared encoder for one set of input tensors.
#[derive(Debug)]
pub struct SparseEncoder {
    maps: Vec<NeighbourMap>,
    passes: Vec<Passes>,
    /// For each pass, how many maps exist when it is built (the maps it may read).
    maps_before: Vec<usize>,
    _layers: Vec<SparseConv3d>,
    /// `conv_input`, then the output of every stage (after its down convolution), then the BEV output.
    outputs: Vec<(String, SparseTensor)>,
    /// The most output sites of a strided map.
    site_cap: usize,
}

/// The default capacity of every strided map, in output sites per 100 input voxels (`max_voxels`):
/// the nuScenes bench frame (250 000 points, 160 000 voxels) has 2.33 and 2.22 sites per voxel after
/// the first two down convolutions (373 459 and 355 856; the later maps are bounded by their grids),
/// so 3.2 (512 000 sites) leaves 37 % and 44 % room; the config's peak GPU memory then is 1404 MiB
/// (each 0.1 more costs ~19 MiB; at most 1.5e9 bytes up to ~3.3).
pub const DEFAULT_SITES_PER_100_VOXELS: usize = 320;

/// The rows a strided map may keep: every output its inputs can reach (an input site feeds at most
/// `ceil(k / s)` outputs per axis), at most the grid, at most `site_cap`, with its neighbour table in
/// one storage binding and its features (`channels` f32 per row) in two (the convolutions split
/// larger tensors by row, see `ops::sparse_conv`). Sites past it are counted in
/// [`SparseEncoder::dropped`].
fn strided_cap(
    gpu: &Gpu,
    desc: &SparseConvDesc,
    cap_in: usize,
    out_shape: [usize; 3],
    channels: usize,
    site_cap: usize,
) -> usize {
    let reach: usize = (0..3).map(|a| desc.kernel[a].div_ceil(desc.stride[a])).product();
    // The next stage's submanifold map has this capacity too.
    let words = NeighbourMap::row_words(desc).max(NeighbourMap::row_words(&SparseConvDesc::subm(3)));
    let table_limit = gpu.limits().max_storage_buffer_binding_size as usize / (4 * words);
    let feature_limit = 2 * NeighbourMap::chunk_rows_for(gpu, channels);
    (cap_in * reach).min(out_shape.iter().product()).min(table_limit).min(feature_limit).min(site_cap).max(1)
}

/// Row chunks for a map whose layers write `channels` features: `None` (one chunk) when its rows
/// fit one storage binding.
fn chunk_rows(gpu: &Gpu, cap: usize, channels: usize) -> Option<usize> {
    let rows = NeighbourMap::chunk_rows_for(gpu, channels);
    (cap > rows).then_some(rows)
}

/// The residual blocks' feature buffers. Without an activation pool: three buffers every stage
/// shares (each as large as the largest stage needs): `conv1` writes the first, `conv2` (+ the block
/// input) alternates between the other two, so a stage of any depth holds three buffers instead of
/// two per block. With a pool open: a new pooled tensor per layer, which the pool packs by liveness
/// (a stage then holds three of its own size at once, the stage input included, and none outside it).
struct BlockScratch {
    buffers: Option<[Tensor; 3]>,
}

impl BlockScratch {
    fn new(gpu: &Gpu, elems: usize) -> Result<BlockScratch> {
        if gpu.pool_is_open() {
            return Ok(BlockScratch { buffers: None });
        }
        let t = || gpu.zeros_large(&[elems.max(1)], DType::F32);
        Ok(BlockScratch { buffers: Some([t()?, t()?, t()?]) })
    }
    /// Buffer `i` as `[rows, channels]`.
    fn view(&self, gpu: &Gpu, i: usize, rows: usize, channels: usize) -> Result<Tensor> {
        match &self.buffers {
            Some(b) => b[i].view(0, &[rows, channels]),
            None => gpu.zeros_large(&[rows, channels], DType::F32),
        }
    }
}

impl SparseEncoder {
    /// Prepares the encoder of `cfg` with `weights` (official keys under `pts_middle_encoder`) on the
    /// voxels `coords [cap, 4]` i32 `(0, z, y, x)` and `features [cap, point_features]`, the first `count`.
    pub fn new(
        gpu: &Gpu,
        cfg: &Config,
        weights: &dyn Params,
        coords: &Tensor,
        features: &Tensor,
        count: Count,
    ) -> Result<SparseEncoder> {
        SparseEncoder::with_site_capacity(gpu, cfg, weights, coords, features, count, DEFAULT_SITES_PER_100_VOXELS)
    }

    /// [`SparseEncoder::new`] with every strided map holding at most `sites_per_100_voxels * cap / 100`
    /// output sites (`cap` the input voxels' capacity; also at most what its inputs can reach and its
    /// grid): more room for dense frames costs memory (every stage's features and tables scale with it).
    pub fn with_site_capacity(
        gpu: &Gpu,
        cfg: &Config,
        weights: &dyn Params,
        coords: &Tensor,
        features: &Tensor,
        count: Count,
        sites_per_100_voxels: usize,
    ) -> Result<SparseEncoder> {
        const OP: &str = "sparse_encoder";
        let d = &cfg.derived;
        let cap = coords.shape().first().copied().unwrap_or(0);
        if features.shape() != [cap, cfg.lidar.point_features] {
            return shape_err(
                OP,
                format!("features {:?} for {cap} voxels of {} features", features.shape(), cfg.lidar.point_features),
            );
        }
        let p = "pts_middle_encoder";
        let site_cap = (cap * sites_per_100_voxels).div_ceil(100);
        let mut enc = SparseEncoder {
            maps: vec![],
            passes: vec![],
            maps_before: vec![],
            _layers: vec![],
            outputs: vec![],
            site_cap,
        };
        let subm = SparseConvDesc::subm(3);

        // The input voxels' map, shared by conv_input and stage 1's blocks.
        let count_t = match count {
            Count::Device(t) => t.clone(),
            Count::Host(n) => gpu.upload(&[n as u32], &[1])?,
        };
        let map = NeighbourMap::new(gpu, subm, coords, Count::Device(&count_t), d.sparse_shape, None)?;
        let mut x = SparseTensor {
            coords: coords.clone(),
            count: map.out_count(),
            features: features.clone(),
            shape: d.sparse_shape,
        };
        enc.maps.push(map);
        x.features = enc.conv(gpu, weights, &format!("{p}.conv_input"), subm, &x, None)?;
        enc.outputs.push(("conv_input".into(), x.clone()));

        // The largest rows x channels of a stage with blocks (the capacities `strided` will give).
        let scratch_elems = {
            let mut shape = d.sparse_shape;
            let mut rows = cap;
            let mut most = 0usize;
            for st in &d.encoder {
                if st.basic_blocks > 0 {
                    most = most.max(rows * st.channels);
                }
                if let Some(down) = &st.down {
                    let desc = SparseConvDesc::strided([3; 3], [2; 3], down.padding_zyx);
                    let out_shape = desc.out_shape(shape)?;
                    rows = strided_cap(gpu, &desc, rows, out_shape, down.channels, site_cap);
                    shape = out_shape;
                }
            }
            most
        };
        let scratch = BlockScratch::new(gpu, scratch_elems)?;

        for (i, st) in d.encoder.iter().enumerate() {
            let sp = format!("{p}.encoder_layers.encoder_layer{}", i + 1);
            if i > 0 {
                let rows = chunk_rows(gpu, x.coords.shape()[0], st.channels);
                let map =
                    NeighbourMap::new_chunked(gpu, subm, &x.coords, Count::Device(&x.count), x.shape, None, rows)?;
                enc.maps.push(map);
            }
            let rows = x.coords.shape()[0];
            for j in 0..st.basic_blocks {
                let b = format!("{sp}.{j}");
                let y = scratch.view(gpu, 0, rows, st.channels)?;
                enc.conv_bn_into(gpu, weights, &format!("{b}.conv1"), &format!("{b}.bn1"), subm, &x, None, &y)?;
                let mid = SparseTensor { features: y, ..x.clone() };
                let z = scratch.view(gpu, 1 + j % 2, rows, st.channels)?;
                enc.conv_bn_into(gpu, weights, &format!("{b}.conv2"), &format!("{b}.bn2"), subm, &mid, Some(&x), &z)?;
                x.features = z;
            }
            if let Some(down) = &st.down {
                let desc = SparseConvDesc::strided([3; 3], [2; 3], down.padding_zyx);
                x = enc.strided(gpu, weights, &format!("{sp}.{}", st.basic_blocks), desc, &x, down.channels)?;
            }
            enc.outputs.push((format!("encoder_layer{}", i + 1), x.clone()));
        }
        let c = cfg.lidar.encoder.output_channels;
        let conv_out = SparseConvDesc::strided([3, 1, 1], [2, 1, 1], [0; 3]);
        x = enc.strided(gpu, weights, &format!("{p}.conv_out"), conv_out, &x, c)?;
        let to_bev = SparseConvDesc::strided([2, 1, 1], [1; 3], [0; 3]);
        x = enc.strided(gpu, weights, &format!("{p}.conv_out_to_bev"), to_bev, &x, c)?;
        enc.outputs.push(("encoder_bev".into(), x));
        Ok(enc)
    }

    /// A strided convolution + BN + ReLU (`prefix.0` weight, `prefix.1` BN) to `cout` channels on a new map.
    fn strided(
        &mut self,
        gpu: &Gpu,
        weights: &dyn Params,
        prefix: &str,
        desc: SparseConvDesc,
        x: &SparseTensor,
        cout: usize,
    ) -> Result<SparseTensor> {
        let out_shape = desc.out_shape(x.shape)?;
        let cap_in = x.coords.shape()[0];
        let cap_out = strided_cap(gpu, &desc, cap_in, out_shape, cout, self.site_cap);
        let rows = chunk_rows(gpu, cap_out, cout);
        let map =
            NeighbourMap::new_chunked(gpu, desc, &x.coords, Count::Device(&x.count), x.shape, Some(cap_out), rows)?;
        let (coords, count) = (map.out_coords().clone(), map.out_count());
        self.maps.push(map);
        let features = self.conv(gpu, weights, prefix, desc, x, None)?;
        Ok(SparseTensor { coords, count, features, shape: out_shape })
    }

    /// `prefix.0` (conv weight) + `prefix.1` (BN) + ReLU on the last map.
    fn conv(
        &mut self,
        gpu: &Gpu,
        weights: &dyn Params,
        prefix: &str,
        desc: SparseConvDesc,
        x: &SparseTensor,
        residual: Option<&SparseTensor>,
    ) -> Result<Tensor> {
        self.conv_bn(gpu, weights, &format!("{prefix}.0"), &format!("{prefix}.1"), desc, x, residual)
    }

    /// Convolution `conv` (weight `[cout, kd, kh, kw, cin]`) + BN `bn` (+ residual) + ReLU on the last map.
    #[allow(clippy::too_many_arguments)]
    fn conv_bn(
        &mut self,
        gpu: &Gpu,
        weights: &dyn Params,
        conv: &str,
        bn: &str,
        desc: SparseConvDesc,
        x: &SparseTensor,
        residual: Option<&SparseTensor>,
    ) -> Result<Tensor> {
        let cout = weights.tensor(&format!("{conv}.weight"))?.0[0];
        let map = self.maps.last().expect("a map precedes every layer");
        let out = gpu.zeros_large(&[map.cap_out(), cout], DType::F32)?;
        self.conv_bn_into(gpu, weights, conv, bn, desc, x, residual, &out)?;
        Ok(out)
    }

    /// [`SparseEncoder::conv_bn`] writing into `out` (`[cap_out, cout]`).
    #[allow(clippy::too_many_arguments)]
    fn conv_bn_into(
        &mut self,
        gpu: &Gpu,
        weights: &dyn Params,
        conv: &str,
        bn: &str,
        desc: SparseConvDesc,
        x: &SparseTensor,
        residual: Option<&SparseTensor>,
        out: &Tensor,
    ) -> Result<()> {
        let key = format!("{conv}.weight");
        let (shape, w) = weights.tensor(&key)?;
        let (cout, cin) = (shape[0], shape[shape.len() - 1]);
        let bn = params::batch_norm(weights, bn, cout, BN_EPS)?;
        let layer = SparseConv3d::new_stored(gpu, desc, cin, cout, w, None, Some(&bn), weights.weight_storage())?;
        let map = self.maps.last().expect("a map precedes every layer");
        let mut epi = Epilogue::act(Act::Relu);
        if let Some(r) = residual {
            epi = epi.with_residual(&r.features, ResidualAt::BeforeAct);
        }
        self.passes.push(layer.kernels(gpu, map, &x.features, out, &epi)?);
        self.maps_before.push(self.maps.len());
        self._layers.push(layer);
        Ok(())
    }

    /// Every kernel in order: maps and layers interleaved (one submission). Each map is built right
    /// before the first layer that reads it (a map depends only on the coordinates and counts of
    /// earlier maps), so a map's tables need not exist during the stages before it (shared
    /// activations, `gpu::ActivationPool`).
    pub fn kernels(&self) -> Vec<&Kernel> {
        let mut ks: Vec<&Kernel> = Vec::new();
        let mut built = 0;
        for (pass, &maps) in self.passes.iter().zip(&self.maps_before) {
            ks.extend(self.maps[built..maps].iter().flat_map(|m| m.kernels()));
            built = built.max(maps);
            ks.extend(pass.kernels());
        }
        ks.extend(self.maps[built..].iter().flat_map(|m| m.kernels()));
        ks
    }

    /// The named outputs: `conv_input`, `encoder_layer1..n`, `encoder_bev`.
    pub fn outputs(&self) -> &[(String, SparseTensor)] {
        &self.outputs
    }

    /// One u32 per strided map: output sites dropped past its capacity (all 0 in a sound frame).
    pub fn dropped(&self) -> Vec<Tensor> {
        self.maps.iter().filter(|m| !m.desc().subm).map(|m| m.dropped()).collect()
    }
}

// The voxelizer's descriptor is plain data (below the model); reading it from a config is the model's.
impl VoxelizeDesc {
    /// The LiDAR voxelizer of a model config.
    pub fn from_config(config: &Config) -> VoxelizeDesc {
        let l = &config.lidar;
        let r = l.point_cloud_range;
        VoxelizeDesc {
            range_min: [r[0] as f32, r[1] as f32, r[2] as f32],
            range_max: [r[3] as f32, r[4] as f32, r[5] as f32],
            voxel_size: [l.voxel_size[0] as f32, l.voxel_size[1] as f32, l.voxel_size[2] as f32],
            grid_xyz: config.derived.lidar_grid_xyz,
            features: l.point_features,
            max_points_per_voxel: l.max_points_per_voxel,
            max_voxels: l.max_voxels,
        }
    }
}
