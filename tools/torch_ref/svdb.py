"""SVDB, the Sparse Voxel Dilation Block `pts_middle_encoder.SVDB.*` (docs/model.md §4).

1. dense LiDAR BEV of the encoder's BEV voxels; 2. `img_layer` (DEDBackbone, from blocks.py) on the camera BEV;
3. `fg_pred` on concat(lidar BEV, image BEV) -> foreground logits [Y,X];
4. dilation: foreground cells without a voxel become voxels (0,0,y,x) with the learned `add_features`,
   appended in raster order after the existing voxels (no gradient through the discrete mask);
5. `mamba_autoRegression`: conv_encoder (SubM + BN, + input, ReLU), position embedding, Hilbert order, the
   forward / reversed Mamba branches, LayerNorms, conv_decoder, norm_output(input + decoded);
6. dense BEV of the result.
"""
import math

import numpy as np
import torch
import torch.nn as nn

from .blocks import DEDBackbone
from .hilbert import hilbert_index, hilbert_rank
from .lidar import sparse_bn
from .mamba import MambaBlock
from .sparse import SparseModule, SparseSequential, SparseTensor, SubMConv3d, linear_keys


def logit_bound(threshold):
    """The least float32 logit x with float32 `1 / (1 + exp(-x)) > float32(threshold)` (exp correctly
    rounded): comparing logits with it is the sigmoid's exact decision (as src/ops/svdb_dilate.rs)."""
    t = np.float32(threshold)

    def passes(x):
        e = np.float32(math.exp(-float(x)))
        return np.float32(1) / (np.float32(1) + e) > t

    # Bisection over the float32 values in order (their ordered integer keys); the sigmoid is monotone.
    def key(x):
        b = int(np.float32(x).view(np.int32))
        return b if b >= 0 else -(b & 0x7FFFFFFF)

    def value(k):
        return np.uint32(k if k >= 0 else (-k) | 0x80000000).view(np.float32)

    x0 = math.log(float(t) / (1 - float(t)))
    lo, hi = key(x0 - 1), key(x0 + 1)
    assert not passes(value(lo)) and passes(value(hi)), "threshold outside the bisection bracket"
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if passes(value(mid)) else (mid, hi)
    return float(value(hi))


def to_dense(coords, features, hw):
    """[C, Y, X] with the features of sites (b=0, z=0, y, x) (distinct cells), zeros elsewhere; differentiable."""
    ny, nx = hw
    cell = coords[:, 2].long() * nx + coords[:, 3].long()
    flat = features.new_zeros(ny * nx, features.shape[1]).index_add(0, cell, features)
    return flat.t().reshape(features.shape[1], ny, nx)


def position_input(coords, period):
    """The 8 position numbers of §4.5 from (y, x), as float32 [N, 8]."""
    y, x = coords[:, 2].long(), coords[:, 3].long()
    h = period // 2
    cols = [y // period, x // period, y % period, x % period,
            (y + h) // period, (x + h) // period, (y + h) % period, (x + h) % period]
    return torch.stack(cols, 1).float()


class SubMResidual(SparseModule):
    """conv_encoder block: relu(bn1(conv1(x)) + x), conv1 a SubM 3x3x3 with bias."""

    def __init__(self, c):
        super().__init__()
        self.conv1 = SubMConv3d(c, c, 3, bias=True)
        self.bn1 = sparse_bn(c)

    def forward(self, x):
        return x.replace_feature(torch.relu(self.bn1(self.conv1(x).features) + x.features))


class ConvEncoder(nn.Module):
    """`conv_encoder.blocks.1` (index 0 of the official list holds no parameters)."""

    def __init__(self, c):
        super().__init__()
        self.blocks = nn.ModuleList([nn.Identity(), SubMResidual(c)])

    def forward(self, x):
        return self.blocks[1](x)


class MambaAutoRegression(nn.Module):
    """Mamba refinement of the (dilated) BEV voxels; forward(SparseTensor) -> (features [N,C], internals)."""

    def __init__(self, c, mamba_cfg, period, bev_hw):
        super().__init__()
        self.period = period
        self.rank = hilbert_rank(max(bev_hw))
        self.conv_encoder = ConvEncoder(c)
        self.pos_embed = nn.Sequential(
            nn.Linear(8, c), nn.BatchNorm1d(c, eps=1e-5), nn.ReLU(), nn.Linear(c, c))
        args = (c, mamba_cfg["d_state"], mamba_cfg["d_conv"], mamba_cfg["expand"], mamba_cfg["rms_norm_eps"])
        self.mamba_encoder_list = nn.ModuleList([MambaBlock(*args), MambaBlock(*args)])
        self.norm = nn.LayerNorm(c, eps=1e-5)
        self.norm_back = nn.LayerNorm(c, eps=1e-5)
        self.conv_decoder = SparseSequential(
            SparseSequential(SubMConv3d(c, c, 3), sparse_bn(c), nn.ReLU()), sparse_bn(c))
        self.norm_output = sparse_bn(c)

    def forward(self, x):
        f_in = x.features
        enc = self.conv_encoder(x).features
        pos = self.pos_embed(position_input(x.coords, self.period))
        f = enc + pos
        hil = hilbert_index(x.coords[:, 2], x.coords[:, 3], self.rank)
        order = torch.argsort(hil)
        back = order.flip(0)
        fwd = torch.zeros_like(f).index_copy(0, order, self.mamba_encoder_list[0](f[order]))
        bwd = torch.zeros_like(f).index_copy(0, back, self.mamba_encoder_list[1](f[back]))
        g = self.norm(fwd) + self.norm_back(bwd)
        dec = self.conv_decoder(x.replace_feature(g)).features
        out = self.norm_output(f_in + dec)
        internals = {"conv_encoder_features": enc, "pos_embed": pos, "hilbert_index": hil,
                     "mamba_fwd": fwd, "mamba_bwd": bwd}
        return out, internals


class SVDB(nn.Module):
    """forward(encoder_bev SparseTensor at (0,0,y,x), img_bev [Cb,Y,X]) -> dict of svdb.* outputs."""

    def __init__(self, c, cb, svdb_cfg, bev_hw):
        super().__init__()
        self.hw = tuple(bev_hw)
        self.bound = logit_bound(svdb_cfg["fg_threshold"])
        self.add_features = nn.Parameter(torch.randn(1, c))
        self.img_layer = DEDBackbone(cb, cb, svdb_cfg["img_encoder_blocks"], svdb_cfg["img_encoder_strides"])
        hidden = (c + cb) // 2
        self.fg_pred = nn.Sequential(
            nn.Conv2d(c + cb, hidden, 3, padding=1, bias=False), nn.BatchNorm2d(hidden, eps=1e-5), nn.ReLU(),
            nn.Conv2d(hidden, 1, 1, bias=True))
        self.mamba_autoRegression = MambaAutoRegression(c, svdb_cfg["mamba"], svdb_cfg["pos_embed_period"], bev_hw)
        self.reset_like_original()

    def reset_like_original(self):
        """The original's initialisation of the whole block (Voxel_Generation.__init__, in this order):
        kaiming_normal (fan_out, relu) for 2-D and SubM conv weights, zero conv biases, BN weight 1 / bias 0;
        then xavier_uniform for EVERY parameter of dim > 1 (this overrides the above and also hits the Mamba
        in_proj/x_proj/dt_proj/out_proj, conv1d, A_log and add_features); then zero Linear biases except
        dt_proj's, and out_proj.weight re-drawn kaiming_uniform(a=sqrt 5) (mamba-ssm's _init_weights, 1 layer)."""
        with torch.no_grad():
            for m in self.modules():
                if isinstance(m, (nn.Conv2d, SubMConv3d)):
                    w = m.weight if isinstance(m, nn.Conv2d) else m.weight.view(m.weight.shape[0], -1)
                    nn.init.kaiming_normal_(w, a=0, mode="fan_out", nonlinearity="relu")
                    if m.bias is not None:
                        nn.init.zeros_(m.bias)
                elif isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
                    nn.init.ones_(m.weight)
                    nn.init.zeros_(m.bias)
            for p in self.parameters():
                if p.dim() > 1:
                    nn.init.xavier_uniform_(p)
            for name, m in self.named_modules():
                if isinstance(m, nn.Linear) and m.bias is not None and not name.endswith("dt_proj"):
                    nn.init.zeros_(m.bias)
                if name.endswith("mixer"):
                    nn.init.kaiming_uniform_(m.out_proj.weight, a=math.sqrt(5))

    def dilate(self, coords, features, logits):
        """Append a voxel with `add_features` at every foreground cell that holds none (raster order)."""
        ny, nx = self.hw
        with torch.no_grad():
            fg = logits > self.bound
            occupied = torch.zeros(ny * nx, dtype=torch.bool)
            occupied[coords[:, 2] * nx + coords[:, 3]] = True
            new_cells = torch.nonzero(fg.reshape(-1) & ~occupied).squeeze(1)
        z = torch.zeros_like(new_cells)
        new = torch.stack([z, z, new_cells // nx, new_cells % nx], 1)
        coords = torch.cat([coords, new], 0)
        features = torch.cat([features, self.add_features.expand(len(new_cells), -1)], 0)
        return coords, features, fg, len(new_cells)

    def forward(self, bev, img_bev):
        assert bev.spatial_shape == (1,) + self.hw, f"BEV sparse shape {bev.spatial_shape}"
        # The original detaches the LiDAR BEV here: the foreground loss does not train the sparse encoder.
        lidar_bev = to_dense(bev.coords, bev.features.detach(), self.hw)
        img_enc = self.img_layer(img_bev[None])[0]
        logits = self.fg_pred(torch.cat([lidar_bev, img_enc], 0)[None])[0, 0]
        coords, f_in, fg, num_added = self.dilate(bev.coords, bev.features, logits)
        x = SparseTensor(coords, f_in, bev.spatial_shape)
        out, internals = self.mamba_autoRegression(x)
        res = {"svdb.img_bev_enc": img_enc, "svdb.fg_logits": logits, "svdb.fg_mask": fg.to(torch.uint8),
               "svdb.num_added": torch.tensor(num_added, dtype=torch.int32),
               "svdb.bev": to_dense(coords, out, self.hw)}
        # Sparse outputs sorted by (b, z, y, x), as the golden stores them.
        order = torch.argsort(linear_keys(coords, bev.spatial_shape))
        res["svdb.coords"] = coords[order].int()
        res["svdb.input_coords"] = res["svdb.coords"]
        res["svdb.features"] = out[order]
        res["svdb.input_features"] = f_in[order]
        for k, v in internals.items():
            res[f"svdb.{k}"] = v[order]
        res["svdb.hilbert_index"] = res["svdb.hilbert_index"].int()
        return res
