"""LiDAR branch up to the BEV sparse tensor (docs/model.md §3).

- `voxelize`: hard voxelization + mean VFE as mmcv's CPU `hard_voxelize` + HardSimpleVFE (§3.1-3.2): points
  strictly inside the range, voxel `floor((p - min) / size)` in float32 (a floor that lands on the grid size is
  dropped, as mmcv and the engine's src/reference/voxelize.rs), voxels by first appearance, the first
  `max_points_per_voxel` points of each in input order, at most `max_voxels` voxels; feature = mean of its points.
- `SparseEncoder`: `conv_input`, `encoder_layers.encoder_layer{1..4}` (SparseBasicBlocks + a strided
  SparseConv3d), `conv_out`, `conv_out_to_bev` (§3.3), BN1d eps 1e-3 everywhere -> `lidar.encoder_bev`.
"""
import torch
import torch.nn as nn

from .sparse import SparseConv3d, SparseModule, SparseSequential, SparseTensor, SubMConv3d

SPARSE_BN_EPS = 1e-3
SPARSE_BN_MOMENTUM = 0.01  # mmdet3d's sparse-encoder norm_cfg (training only)


def grid_size(lidar_cfg):
    """(Gx, Gy, Gz) = rounded (max - min) / voxel_size."""
    r, v = lidar_cfg["point_cloud_range"], lidar_cfg["voxel_size"]
    return tuple(int(round((r[a + 3] - r[a]) / v[a])) for a in range(3))


def sparse_shape(lidar_cfg):
    """spconv's sparse shape (Gz + 1, Gy, Gx)."""
    gx, gy, gz = grid_size(lidar_cfg)
    return (gz + 1, gy, gx)


@torch.no_grad()
def voxelize(points, lidar_cfg):
    """points [N,F] f32 -> (coords [V,4] int64 (0,z,y,x) in first-appearance order, features [V,F] f32,
    num_points [V] int64, points_in_range int)."""
    r = torch.tensor(lidar_cfg["point_cloud_range"], dtype=torch.float32)
    size = torch.tensor(lidar_cfg["voxel_size"], dtype=torch.float32)
    g = torch.tensor(grid_size(lidar_cfg))
    maxp, maxv = lidar_cfg["max_points_per_voxel"], lidar_cfg["max_voxels"]
    xyz = points[:, :3]
    inside = ((xyz > r[:3]) & (xyz < r[3:])).all(1)
    v = torch.floor((xyz - r[:3]) / size)  # float32, as mmcv
    inside &= ((v >= 0) & (v < g.float())).all(1)
    idx = torch.nonzero(inside).squeeze(1)  # kept points, input order
    vi = v[idx].long()
    keys = (vi[:, 2] * g[1] + vi[:, 1]) * g[0] + vi[:, 0]
    uniq, inv = torch.unique(keys, return_inverse=True)
    # First appearance of each voxel, then voxels renumbered in that order.
    pos = torch.arange(len(idx))
    first = torch.full((len(uniq),), len(idx), dtype=torch.long).scatter_reduce(0, inv, pos, "amin")
    order = torch.argsort(first)
    rank_of = torch.empty_like(order)
    rank_of[order] = torch.arange(len(order))
    vox = rank_of[inv]  # voxel id per kept point, ids in first-appearance order
    # Rank of each point within its voxel (input order) via a stable sort by voxel id.
    by_vox = torch.argsort(vox, stable=True)
    counts = torch.bincount(vox, minlength=len(uniq))
    starts = torch.cumsum(counts, 0) - counts
    within = torch.empty_like(vox)
    within[by_vox] = torch.arange(len(vox)) - starts[vox[by_vox]]
    keep = (within < maxp) & (vox < maxv)
    nvox = min(len(uniq), maxv)
    vox_k = vox[keep]
    num = torch.bincount(vox_k, minlength=nvox)
    sums = torch.zeros(nvox, points.shape[1], dtype=torch.float64).index_add_(0, vox_k, points[idx[keep]].double())
    feats = (sums / num[:, None]).float()
    kz = uniq[order[:nvox]]
    x = kz % g[0]
    y = (kz // g[0]) % g[1]
    z = kz // (g[0] * g[1])
    coords = torch.stack([torch.zeros_like(x), z, y, x], 1)
    return coords, feats, num, int(len(idx))


def sparse_bn(c):
    return nn.BatchNorm1d(c, eps=SPARSE_BN_EPS, momentum=SPARSE_BN_MOMENTUM)


def subm_bn_relu(cin, cout):
    return SparseSequential(SubMConv3d(cin, cout, 3), sparse_bn(cout), nn.ReLU())


def conv_bn_relu(cin, cout, kernel, stride, padding):
    return SparseSequential(SparseConv3d(cin, cout, kernel, stride, padding), sparse_bn(cout), nn.ReLU())


class SparseBasicBlock(SparseModule):
    """SubM conv-BN-ReLU-SubM conv-BN + identity, ReLU (keys conv1, bn1, conv2, bn2)."""

    def __init__(self, c):
        super().__init__()
        self.conv1, self.bn1 = SubMConv3d(c, c, 3), sparse_bn(c)
        self.conv2, self.bn2 = SubMConv3d(c, c, 3), sparse_bn(c)

    def forward(self, x):
        out = torch.relu(self.bn1(self.conv1(x).features))
        out = self.bn2(self.conv2(x.replace_feature(out)).features)
        return x.replace_feature(torch.relu(out + x.features))


class EncoderLayers(nn.Module):
    """`encoder_layer{i}` = SparseSequential(basic blocks..., [strided conv-BN-ReLU])."""

    def __init__(self, base, stages):
        super().__init__()
        cin = base
        self.names = []
        for i, st in enumerate(stages, 1):
            assert st["channels"] == cin, "stage width must equal the previous stage's output"
            mods = [SparseBasicBlock(cin) for _ in range(st["basic_blocks"])]
            if "down_channels" in st:
                mods.append(conv_bn_relu(cin, st["down_channels"], 3, 2, st["down_padding_zyx"]))
                cin = st["down_channels"]
            setattr(self, f"encoder_layer{i}", SparseSequential(*mods))
            self.names.append(f"encoder_layer{i}")
        self.out_channels = cin


class SparseEncoder(nn.Module):
    """Voxel features -> BEV sparse tensor at (0,0,y,x); forward returns (bev SparseTensor, dict of stage outputs)."""

    def __init__(self, lidar_cfg):
        super().__init__()
        enc = lidar_cfg["encoder"]
        base, cout = enc["base_channels"], enc["output_channels"]
        self.shape = sparse_shape(lidar_cfg)
        self.conv_input = subm_bn_relu(lidar_cfg["point_features"], base)
        self.encoder_layers = EncoderLayers(base, enc["stages"])
        self.conv_out = conv_bn_relu(self.encoder_layers.out_channels, cout, (3, 1, 1), (2, 1, 1), 0)
        self.conv_out_to_bev = conv_bn_relu(cout, cout, (2, 1, 1), (1, 1, 1), 0)

    def forward(self, coords, features):
        x = self.conv_input(SparseTensor(coords, features, self.shape))
        stages = {"conv_input": x}
        for name in self.encoder_layers.names:
            x = getattr(self.encoder_layers, name)(x)
            stages[name] = x
        x = self.conv_out_to_bev(self.conv_out(x))
        assert x.spatial_shape[0] == 1, f"BEV z extent {x.spatial_shape[0]}, expected 1"
        return x, stages
