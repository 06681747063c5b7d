"""Independent PyTorch (CPU, float32) reference of the BEVDilation forward pass.

Written from /work/shared/ARCHITECTURE.md (section numbers below refer to it). No spconv, mamba-ssm, mmcv,
DCNv3 extension or CUDA: every operator is plain torch, written for obviousness, not speed:
- sparse 3D convolutions are dense conv3d over the (tiny) grid with the active-site mask applied after every op;
- the Mamba selective scan is a sequential loop; DCNv3 is explicit bilinear sampling;
- BEV pooling is an index_add over the frustum points.

Entry point: `forward(cfg, weights, inputs) -> dict[name, tensor]` returning every named intermediate of
ARCHITECTURE §7 (plus the debugging internals listed in /work/shared/golden/README.md), batch dim dropped,
sparse tensors as `<name>_coords [N,4] int32 (b,z,y,x)` sorted lexicographically with `<name>_features [N,C]`.
"""

import json
import math

import numpy as np
import torch
import torch.nn.functional as F

# ---------------------------------------------------------------------------------------------------------------
# config


def load_config(path):
    with open(path) as f:
        return json.load(f)


def derived(cfg):
    """Sizes of ARCHITECTURE §0."""
    lid = cfg["lidar"]
    pcr, vs = lid["point_cloud_range"], lid["voxel_size"]
    grid_xyz = [int(round((pcr[i + 3] - pcr[i]) / vs[i])) for i in range(3)]
    cam = cfg["camera"]
    d0, d1, ds = cam["depth_bins"]
    depth_bins = len(np.arange(d0, d1, ds))
    h_in, w_in = cam["input_size_hw"]
    fd = cam["feature_downsample"]
    bx, by, bz = cam["bev_grid"]["x"], cam["bev_grid"]["y"], cam["bev_grid"]["z"]
    bev_cam = [int(round((g[1] - g[0]) / g[2])) for g in (bx, by, bz)]
    X, Y = grid_xyz[0] // 8, grid_xyz[1] // 8
    assert bev_cam[0] == X and bev_cam[1] == Y, "camera BEV grid must match the LiDAR BEV size"
    return dict(
        grid_xyz=grid_xyz,
        sparse_shape=[grid_xyz[2] + 1, grid_xyz[1], grid_xyz[0]],
        X=X,
        Y=Y,
        bev_cam_xyz=bev_cam,
        D=depth_bins,
        h=h_in // fd,
        w=w_in // fd,
        rank=int(math.ceil(math.log2(X))),
    )


# ---------------------------------------------------------------------------------------------------------------
# small building blocks (all on explicit weight dicts keyed by the official names)


class Weights:
    def __init__(self, d):
        self.d = d
        self.used = set()

    def __getitem__(self, k):
        self.used.add(k)
        return self.d[k]

    def has(self, k):
        return k in self.d


# Optional hook for the golden generator (make_golden.py): called as BN_HOOK(W, prefix, x, channel_dim, mask)
# before every BatchNorm so that it can set data-calibrated running statistics. None in normal use.
BN_HOOK = None


def bn(x, W, p, eps, channel_dim=0, mask=None):
    """Eval-mode BatchNorm on any layout whose channel axis is `channel_dim` (mask: active sites of a sparse map)."""
    if BN_HOOK is not None:
        BN_HOOK(W, p, x, channel_dim, mask)
    shape = [1] * x.dim()
    shape[channel_dim] = -1
    mean = W[p + ".running_mean"].view(shape)
    var = W[p + ".running_var"].view(shape)
    g = W[p + ".weight"].view(shape)
    b = W[p + ".bias"].view(shape)
    return (x - mean) / torch.sqrt(var + eps) * g + b


def conv2d(x, W, p, stride=1, padding=0, bias=None, groups=1):
    """x [C,H,W] -> [C',H',W']; bias looked up when the key exists (or forced with bias=False)."""
    b = W[p + ".bias"] if (bias is None and W.has(p + ".bias")) or bias else None
    return F.conv2d(x[None], W[p + ".weight"], b, stride=stride, padding=padding, groups=groups)[0]


def linear(x, W, p, bias=True):
    return F.linear(x, W[p + ".weight"], W[p + ".bias"] if bias else None)


def layer_norm(x, W, p, eps):
    return F.layer_norm(x, (x.shape[-1],), W[p + ".weight"], W[p + ".bias"], eps)


def gelu(x):
    return F.gelu(x)  # exact erf form


# ---------------------------------------------------------------------------------------------------------------
# §1 inputs: test-time warp, normalisation, LiDAR depth maps


def test_time_aug(cfg):
    """s, resized size, crop, post_rot [3,3], post_tran [3] of the test-time image preparation."""
    cam = cfg["camera"]
    hs, ws = cam["src_size_hw"]
    h_in, w_in = cam["input_size_hw"]
    s = w_in / ws + cam["resize_test"]
    wr, hr = int(ws * s), int(hs * s)
    x0 = int((wr - w_in) / 2)
    y0 = hr - h_in
    post_rot = torch.tensor([[s, 0, 0], [0, s, 0], [0, 0, 1]], dtype=torch.float32)
    post_tran = torch.tensor([-x0, -y0, 0], dtype=torch.float32)
    return s, x0, y0, post_rot, post_tran


def warp_image(src, s, x0, y0, out_hw):
    """OpenCV 4.x warpAffine INTER_LINEAR, constant-0 border, of M = [[s,0,-x0],[0,s,-y0]] (§1 recipe).

    src [3,Hs,Ws] float (integer-valued) -> [3,H,W] float32."""
    H, W = out_hw
    Hs, Ws = src.shape[1:]
    # inverse of the affine map, as cv::invertAffineTransform does it (float64)
    D = 1.0 / (s * s)
    A11, A12, A21, A22 = s * D, 0.0 * D, 0.0 * D, s * D
    b1 = -A11 * (-x0) - A12 * (-y0)
    b2 = -A21 * (-x0) - A22 * (-y0)
    xs = np.arange(W, dtype=np.float64)
    ys = np.arange(H, dtype=np.float64)
    ax = np.rint(A11 * xs * 1024).astype(np.int64)  # per column
    ay = np.rint(A21 * xs * 1024).astype(np.int64)
    bx = np.rint((A12 * ys + b1) * 1024).astype(np.int64)  # per row
    by = np.rint((A22 * ys + b2) * 1024).astype(np.int64)
    X = (bx[:, None] + 16 + ax[None, :]) >> 5
    Y = (by[:, None] + 16 + ay[None, :]) >> 5
    ix, fx = X >> 5, (X & 31) / 32.0
    iy, fy = Y >> 5, (Y & 31) / 32.0
    srcn = src.double().numpy()
    out = np.zeros((src.shape[0], H, W), dtype=np.float64)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            cx, cy = ix + dx, iy + dy
            inside = (cx >= 0) & (cx < Ws) & (cy >= 0) & (cy < Hs)
            v = srcn[:, np.clip(cy, 0, Hs - 1), np.clip(cx, 0, Ws - 1)] * inside
            out += v * (wy * wx)
    return torch.from_numpy(out).float()


def normalize_images(cfg, images):
    """images [N,3,H,W] RGB 0..255 -> network input; channel c = (rgb[2-c] - mean[c]) * float32(1/std[c])."""
    mean = torch.tensor(cfg["camera"]["mean_rgb"], dtype=torch.float32).view(1, 3, 1, 1)
    inv_std = (1.0 / torch.tensor(cfg["camera"]["std_rgb"], dtype=torch.float64)).float().view(1, 3, 1, 1)
    return (images.flip(1) - mean) * inv_std


def lidar_depth_maps(cfg, points, intrinsics, sensor2ego, post_rot, post_tran):
    """§1: per camera [H_in,W_in] nearest depth of ALL points (0 where empty)."""
    h_in, w_in = cfg["camera"]["input_size_hw"]
    d0, d1, _ = cfg["camera"]["depth_bins"]
    out = torch.zeros(intrinsics.shape[0], h_in, w_in, dtype=torch.float32)
    p = points[:, :3].double()
    for c in range(intrinsics.shape[0]):
        ego2cam = torch.linalg.inv(sensor2ego[c].double())
        pc = p @ ego2cam[:3, :3].T + ego2cam[:3, 3]
        u = pc @ intrinsics[c].double().T
        uv = torch.stack([u[:, 0] / u[:, 2], u[:, 1] / u[:, 2], u[:, 2]], 1)
        uv = uv @ post_rot[c].double().T + post_tran[c].double()
        col = torch.round(uv[:, 0]).long()  # torch.round is half-to-even
        row = torch.round(uv[:, 1]).long()
        depth = uv[:, 2]
        keep = (depth >= d0) & (depth < d1) & (col >= 0) & (col < w_in) & (row >= 0) & (row < h_in)
        col, row, depth = col[keep], row[keep], depth[keep].float()
        best = torch.full((h_in * w_in,), float("inf"))
        best = best.scatter_reduce(0, row * w_in + col, depth, reduce="amin")
        best[torch.isinf(best)] = 0
        out[c] = best.view(h_in, w_in)
    return out


# ---------------------------------------------------------------------------------------------------------------
# §2 camera branch


def resnet_bottleneck(x, W, p, stride, has_down):
    out = F.relu(bn(conv2d(x, W, p + ".conv1"), W, p + ".bn1", 1e-5))
    out = F.relu(bn(conv2d(out, W, p + ".conv2", stride=stride, padding=1), W, p + ".bn2", 1e-5))
    out = bn(conv2d(out, W, p + ".conv3"), W, p + ".bn3", 1e-5)
    idn = bn(conv2d(x, W, p + ".downsample.0", stride=stride), W, p + ".downsample.1", 1e-5) if has_down else x
    return F.relu(out + idn)


def resnet(cfg, x, W):
    """x [3,H,W] -> list of stage outputs at out_stages."""
    bb = cfg["camera"]["backbone"]
    x = F.relu(bn(conv2d(x, W, "img_backbone.conv1", stride=2, padding=3), W, "img_backbone.bn1", 1e-5))
    x = F.max_pool2d(x[None], 3, 2, 1)[0]
    outs = []
    for i, nb in enumerate(bb["stage_blocks"]):
        for j in range(nb):
            stride = (1 if i == 0 else 2) if j == 0 else 1
            x = resnet_bottleneck(x, W, f"img_backbone.layer{i + 1}.{j}", stride, j == 0)
        if i in bb["out_stages"]:
            outs.append(x)
    return outs


def fpn(feats, W):
    lat = [conv2d(f, W, f"img_neck.lateral_convs.{i}.conv") for i, f in enumerate(feats)]
    for i in range(len(lat) - 1, 0, -1):
        lat[i - 1] = lat[i - 1] + F.interpolate(lat[i][None], size=lat[i - 1].shape[1:], mode="nearest")[0]
    return conv2d(lat[0], W, "img_neck.fpn_convs.0.conv", padding=1)


def camera_features(cfg, W, img, depth_map):
    """img [3,H,W] normalised, depth_map [H,W] -> fpn [C,h,w], depth_prob [D,h,w], context [Cb,h,w]."""
    D = derived(cfg)["D"]
    f = fpn(resnet(cfg, img, W), W)
    p = "img_view_transformer.lidar_input_net"
    d = depth_map[None]
    d = F.relu(bn(conv2d(d, W, p + ".0"), W, p + ".1", 1e-5))
    d = F.relu(bn(conv2d(d, W, p + ".3", stride=4, padding=2), W, p + ".4", 1e-5))
    d = F.relu(bn(conv2d(d, W, p + ".6", stride=2, padding=2), W, p + ".7", 1e-5))
    p = "img_view_transformer.depth_net"
    x = torch.cat([f, d], 0)
    x = F.relu(bn(conv2d(x, W, p + ".0", padding=1), W, p + ".1", 1e-5))
    x = F.relu(bn(conv2d(x, W, p + ".3", padding=1), W, p + ".4", 1e-5))
    x = conv2d(x, W, p + ".6")
    depth_prob = torch.softmax(x[:D], 0)
    context = x[D : D + cfg["camera"]["bev_channels"]]
    return f, depth_prob, context


def sensor2keyego(sensor2ego, ego2global):
    key_inv = torch.linalg.inv(ego2global[0].double())
    return torch.stack([key_inv @ ego2global[i].double() @ sensor2ego[i].double() for i in range(len(sensor2ego))]).float()


def frustum_cells(cfg, intrinsics, s2k, post_rot, post_tran):
    """§2.5: flat BEV cell (or -1) of every frustum point, per camera: [Ncam, D, h, w] long."""
    dv = derived(cfg)
    cam = cfg["camera"]
    h_in, w_in = cam["input_size_hw"]
    D, h, w = dv["D"], dv["h"], dv["w"]
    d0, d1, ds = cam["depth_bins"]
    dd = torch.arange(d0, d1, ds, dtype=torch.float32).view(-1, 1, 1).expand(D, h, w)
    uu = torch.linspace(0, w_in - 1, w, dtype=torch.float32).view(1, 1, w).expand(D, h, w)
    vv = torch.linspace(0, h_in - 1, h, dtype=torch.float32).view(1, h, 1).expand(D, h, w)
    fr = torch.stack([uu, vv, dd], -1)  # [D,h,w,3]
    g = cam["bev_grid"]
    lower = torch.tensor([g["x"][0], g["y"][0], g["z"][0]], dtype=torch.float32)
    interval = torch.tensor([g["x"][2], g["y"][2], g["z"][2]], dtype=torch.float32)
    size = dv["bev_cam_xyz"]
    cells = []
    for c in range(intrinsics.shape[0]):
        q = (fr - post_tran[c]) @ torch.linalg.inv(post_rot[c]).T
        q = torch.cat([q[..., :2] * q[..., 2:3], q[..., 2:3]], -1)
        combine = s2k[c, :3, :3] @ torch.linalg.inv(intrinsics[c])
        e = q @ combine.T + s2k[c, :3, 3]
        idx = ((e - lower) / interval).long()  # truncation toward zero
        ok = (idx[..., 0] >= 0) & (idx[..., 0] < size[0]) & (idx[..., 1] >= 0) & (idx[..., 1] < size[1])
        ok &= (idx[..., 2] >= 0) & (idx[..., 2] < size[2])
        flat = (idx[..., 2] * size[1] + idx[..., 1]) * size[0] + idx[..., 0]
        cells.append(torch.where(ok, flat, torch.full_like(flat, -1)))
    return torch.stack(cells)


def bev_pool(cfg, cells, depth_prob, context):
    """img.bev [Cb, Y, X] = sum over frustum points in a cell of depth_prob * context, over all cameras."""
    dv = derived(cfg)
    X, Y, Z = dv["bev_cam_xyz"]
    Cb = context.shape[1]
    out = torch.zeros(Cb, Z * Y * X, dtype=torch.float64)
    for c in range(cells.shape[0]):
        vals = depth_prob[c][:, None] * context[c][None]  # [D,Cb,h,w]
        vals = vals.permute(1, 0, 2, 3).reshape(Cb, -1).double()
        cl = cells[c].reshape(-1)
        keep = cl >= 0
        out.index_add_(1, cl[keep], vals[:, keep])
    assert Z == 1
    return out.float().view(Cb, Y, X)


# ---------------------------------------------------------------------------------------------------------------
# sparse tensors as (dense [C,D,H,W], active mask [D,H,W])


class Sparse:
    def __init__(self, dense, mask):
        self.dense = dense * mask
        self.mask = mask

    def coords(self):
        nz = torch.nonzero(self.mask)  # lexicographic (z,y,x)
        return torch.cat([torch.zeros(len(nz), 1, dtype=torch.long), nz], 1).int()

    def features(self):
        z, y, x = torch.nonzero(self.mask).unbind(1)
        return self.dense[:, z, y, x].T.contiguous()

    def apply(self, fn):
        return Sparse(fn(self.dense), self.mask)


def spconv_weight(W, p):
    return W[p].permute(0, 4, 1, 2, 3).contiguous()  # [out,kD,kH,kW,in] -> [out,in,kD,kH,kW]


def subm_conv(x, W, p, bias=False):
    """SubMConv3d: out[p] = sum_k W_k in[p + k - 1] at the input's active sites only."""
    w = spconv_weight(W, p + ".weight")
    k = w.shape[2:]
    pad = tuple(kk // 2 for kk in k)
    out = F.conv3d(x.dense[None], w, W[p + ".bias"] if bias else None, padding=pad)[0]
    return Sparse(out, x.mask)


def sparse_conv(x, W, p, stride, padding):
    """SparseConv3d: output site active iff its window holds an active input."""
    w = spconv_weight(W, p + ".weight")
    k = tuple(w.shape[2:])
    out = F.conv3d(x.dense[None], w, None, stride=stride, padding=padding)[0]
    occ = F.max_pool3d(x.mask[None, None].float(), k, stride, padding)[0, 0] > 0
    return Sparse(out, occ)


def bn_sp(x, W, p, eps, relu):
    y = x.apply(lambda d: bn(d, W, p, eps, mask=x.mask))
    return y.apply(F.relu) if relu else y


def voxelize(cfg, points):
    """§3.1-3.2 hard voxelisation + mean VFE. Returns (Sparse [5,Dz,Gy,Gx], num_points_per_voxel dense, n_in_range)."""
    lid = cfg["lidar"]
    dv = derived(cfg)
    pcr = torch.tensor(lid["point_cloud_range"], dtype=torch.float32)
    vs = torch.tensor(lid["voxel_size"], dtype=torch.float32)
    Dz, Gy, Gx = dv["sparse_shape"]
    xyz = points[:, :3]
    inside = ((xyz > pcr[:3]) & (xyz < pcr[3:])).all(1)
    pts = points[inside]
    v = torch.floor((pts[:, :3] - pcr[:3]) / vs).long()  # (x,y,z)
    v = torch.minimum(torch.maximum(v, torch.zeros(3, dtype=torch.long)), torch.tensor(dv["grid_xyz"]) - 1)
    flat = (v[:, 2] * Gy + v[:, 1]) * Gx + v[:, 0]
    maxp = lid["max_points_per_voxel"]
    # keep the first max_points of each voxel in input order
    order = torch.argsort(flat, stable=True)
    sf = flat[order]
    first = torch.ones_like(sf, dtype=torch.bool)
    first[1:] = sf[1:] != sf[:-1]
    start = torch.cummax(torch.where(first, torch.arange(len(sf)), torch.zeros_like(sf)), 0).values
    rank_in_voxel = torch.arange(len(sf)) - start
    kept = order[rank_in_voxel < maxp]
    n_voxels = int(first.sum())
    if n_voxels > lid["max_voxels"]:
        raise ValueError(f"{n_voxels} voxels exceed max_voxels {lid['max_voxels']}")
    sums = torch.zeros(5, Dz * Gy * Gx, dtype=torch.float32)
    sums.index_add_(1, flat[kept], pts[kept].T.contiguous())
    counts = torch.zeros(Dz * Gy * Gx, dtype=torch.float32)
    counts.index_add_(0, flat[kept], torch.ones(len(kept)))
    mask = counts > 0
    feats = torch.where(mask, sums / counts.clamp(min=1), torch.zeros_like(sums))
    overflow = int((torch.bincount(flat) > maxp).sum()) if len(flat) else 0
    return (
        Sparse(feats.view(5, Dz, Gy, Gx), mask.view(Dz, Gy, Gx)),
        counts.view(Dz, Gy, Gx),
        int(inside.sum()),
        overflow,
    )


def sparse_encoder(cfg, W, vox, out):
    enc = cfg["lidar"]["encoder"]
    p = "pts_middle_encoder"
    x = bn_sp(subm_conv(vox, W, p + ".conv_input.0"), W, p + ".conv_input.1", 1e-3, True)
    out["lidar.conv_input"] = x
    for i, st in enumerate(enc["stages"]):
        q = f"{p}.encoder_layers.encoder_layer{i + 1}"
        for b in range(st["basic_blocks"]):
            bq = f"{q}.{b}"
            y = bn_sp(subm_conv(x, W, bq + ".conv1"), W, bq + ".bn1", 1e-3, True)
            y = bn_sp(subm_conv(y, W, bq + ".conv2"), W, bq + ".bn2", 1e-3, False)
            x = Sparse(F.relu(y.dense + x.dense), x.mask)
        if "down_channels" in st:
            dq = f"{q}.{st['basic_blocks']}"
            x = sparse_conv(x, W, dq + ".0", 2, tuple(st["down_padding_zyx"]))
            x = bn_sp(x, W, dq + ".1", 1e-3, True)
        out[f"lidar.encoder_layer{i + 1}"] = x
    x = sparse_conv(x, W, p + ".conv_out.0", (2, 1, 1), 0)
    x = bn_sp(x, W, p + ".conv_out.1", 1e-3, True)
    x = sparse_conv(x, W, p + ".conv_out_to_bev.0", (1, 1, 1), 0)
    x = bn_sp(x, W, p + ".conv_out_to_bev.1", 1e-3, True)
    assert x.dense.shape[1] == 1
    return x


# ---------------------------------------------------------------------------------------------------------------
# BEV 2D blocks


def basic_block(x, W, p, stride=1, eps=1e-3):
    out = F.relu(bn(conv2d(x, W, p + ".conv1", stride=stride, padding=1), W, p + ".bn1", eps))
    out = bn(conv2d(out, W, p + ".conv2", padding=1), W, p + ".bn2", eps)
    if W.has(p + ".downsample_layer.0.weight"):
        idn = bn(conv2d(x, W, p + ".downsample_layer.0", stride=stride), W, p + ".downsample_layer.1", eps)
    else:
        idn = x
    return F.relu(out + idn)


def level_encoder(x, W, p, blocks, strides):
    """DEDBackbone / Lighting_ConvNet encoder: list of per-level outputs. Level 0: optional projection + blocks."""
    feats = []
    for lvl in range(len(blocks)):
        j = 0
        while W.has(f"{p}.{lvl}.{j}.conv1.weight"):
            stride = strides[lvl] if (j == 0 and W.has(f"{p}.{lvl}.{j}.downsample_layer.0.weight")) else 1
            x = basic_block(x, W, f"{p}.{lvl}.{j}", stride)
            j += 1
        feats.append(x)
    return feats


def level_decoder(feats, W, dec, norm, strides):
    x = feats[-1]
    for i, skip in enumerate(feats[:-1][::-1]):
        s = strides[len(feats) - 1 - i]
        y = F.conv_transpose2d(x[None], W[f"{dec}.{i}.0.weight"], None, stride=s)[0]
        y = F.relu(bn(y, W, f"{dec}.{i}.1", 1e-3))
        x = bn(y + skip, W, f"{norm}.{i}", 1e-3)
    return x


# ---------------------------------------------------------------------------------------------------------------
# §4 SVDB


def hilbert_index_2d(y, x, bits):
    """2D Hilbert index of (y, x): Skilling's transpose algorithm, axes (y, x), bits interleaved y first."""
    X = [int(y), int(x)]
    M = 1 << (bits - 1)
    Q = M
    while Q > 1:
        P = Q - 1
        for i in range(2):
            if X[i] & Q:
                X[0] ^= P
            else:
                t = (X[0] ^ X[i]) & P
                X[0] ^= t
                X[i] ^= t
        Q >>= 1
    X[1] ^= X[0]
    t = 0
    Q = M
    while Q > 1:
        if X[1] & Q:
            t ^= Q - 1
        Q >>= 1
    X[0] ^= t
    X[1] ^= t
    idx = 0
    for b in range(bits - 1, -1, -1):
        for i in range(2):
            idx = (idx << 1) | ((X[i] >> b) & 1)
    return idx


def rms_norm(x, w, eps):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps) * w


def mamba_mixer(x, W, p, cfg):
    """mamba-ssm 1.1.2 Mamba forward on one sequence x [L, C] (reference semantics, sequential scan)."""
    m = cfg["svdb"]["mamba"]
    L, C = x.shape
    d_inner = m["expand"] * C
    d_state = m["d_state"]
    dt_rank = int(math.ceil(C / 16))
    xz = x @ W[p + ".in_proj.weight"].T
    xs, z = xz[:, :d_inner], xz[:, d_inner:]
    cw = W[p + ".conv1d.weight"]  # [d_inner,1,k]
    k = cw.shape[-1]
    xc = F.conv1d(xs.T[None], cw, W[p + ".conv1d.bias"], padding=k - 1, groups=d_inner)[0, :, :L].T
    xc = F.silu(xc)
    dbc = xc @ W[p + ".x_proj.weight"].T
    dt, Bm, Cm = dbc[:, :dt_rank], dbc[:, dt_rank : dt_rank + d_state], dbc[:, dt_rank + d_state :]
    delta = F.softplus(dt @ W[p + ".dt_proj.weight"].T + W[p + ".dt_proj.bias"])  # [L,d_inner]
    A = -torch.exp(W[p + ".A_log"])  # [d_inner,d_state]
    Dp = W[p + ".D"]
    h = torch.zeros(d_inner, d_state)
    ys = []
    for t in range(L):
        h = torch.exp(delta[t][:, None] * A) * h + (delta[t] * xc[t])[:, None] * Bm[t][None, :]
        ys.append(h @ Cm[t] + Dp * xc[t])
    y = torch.stack(ys) if L else torch.zeros(0, d_inner)
    y = y * F.silu(z)
    return y @ W[p + ".out_proj.weight"].T


def svdb(cfg, W, enc_bev, img_bev, out):
    p = "pts_middle_encoder.SVDB"
    sv = cfg["svdb"]
    lidar_bev = enc_bev.dense[:, 0]  # [C,Y,X]
    C = lidar_bev.shape[0]
    feats = level_encoder(img_bev, W, p + ".img_layer.encoder", sv["img_encoder_blocks"], sv["img_encoder_strides"])
    img_enc = level_decoder(feats, W, p + ".img_layer.decoder", p + ".img_layer.decoder_norm", sv["img_encoder_strides"])
    out["svdb.img_bev_enc"] = img_enc
    x = torch.cat([lidar_bev, img_enc], 0)
    x = F.relu(bn(conv2d(x, W, p + ".fg_pred.0", padding=1), W, p + ".fg_pred.1", 1e-5))
    logits = conv2d(x, W, p + ".fg_pred.3")[0]
    out["svdb.fg_logits"] = logits
    fg = torch.sigmoid(logits) > torch.tensor(sv["fg_threshold"], dtype=torch.float32)
    out["svdb.fg_mask"] = fg.to(torch.uint8)
    old = enc_bev.mask[0]
    added = fg & ~old
    out["svdb.num_added"] = torch.tensor(int(added.sum()), dtype=torch.int32)
    mask = (old | added)[None]
    dense_in = torch.where(added[None], W[p + ".add_features"][0].view(C, 1, 1), lidar_bev)[:, None]
    f_in = Sparse(dense_in, mask)
    out["svdb.input"] = f_in

    q = p + ".mamba_autoRegression"
    y = subm_conv(f_in, W, q + ".conv_encoder.blocks.1.conv1", bias=True)
    y = bn_sp(y, W, q + ".conv_encoder.blocks.1.bn1", 1e-3, False)
    Fm = Sparse(F.relu(y.dense + f_in.dense), mask)
    out["svdb.conv_encoder"] = Fm

    coords = Fm.coords().long()
    yy, xx = coords[:, 2], coords[:, 3]
    per = sv["pos_embed_period"]
    half = per // 2
    pe_in = torch.stack(
        [yy // per, xx // per, yy % per, xx % per, (yy + half) // per, (xx + half) // per, (yy + half) % per, (xx + half) % per],
        1,
    ).float()
    pe = linear(pe_in, W, q + ".pos_embed.0")
    pe = F.relu(bn(pe, W, q + ".pos_embed.1", 1e-5, channel_dim=-1))
    pe = linear(pe, W, q + ".pos_embed.3")
    out["svdb.pos_embed_f"] = pe
    feats_seq = Fm.features() + pe  # in sorted (z,y,x) order

    rank = derived(cfg)["rank"]
    hil = torch.tensor([hilbert_index_2d(a, b, rank) for a, b in zip(yy.tolist(), xx.tolist())], dtype=torch.long)
    out["svdb.hilbert_index_f"] = hil.int()
    order = torch.argsort(hil)
    inv = torch.argsort(order)
    eps_rms = sv["mamba"]["rms_norm_eps"]
    mixers = []
    for branch in range(2):
        bp = f"{q}.mamba_encoder_list.{branch}"
        seq = feats_seq[order]
        if branch == 1:
            seq = seq.flip(0)
        o = mamba_mixer(rms_norm(seq, W[bp + ".norm.weight"], eps_rms), W, bp + ".mixer", cfg)
        if branch == 1:
            o = o.flip(0)
        mixers.append(o[inv])
    out["svdb.mamba_fwd_f"], out["svdb.mamba_bwd_f"] = mixers
    g = layer_norm(mixers[0], W, q + ".norm", 1e-5) + layer_norm(mixers[1], W, q + ".norm_back", 1e-5)
    z, yv, xv = torch.nonzero(mask).unbind(1)
    gd = torch.zeros_like(dense_in)
    gd[:, z, yv, xv] = g.T
    G = Sparse(gd, mask)
    d = bn_sp(subm_conv(G, W, q + ".conv_decoder.0.0"), W, q + ".conv_decoder.0.1", 1e-3, True)
    d = bn_sp(d, W, q + ".conv_decoder.1", 1e-3, False)
    res = Sparse(bn(f_in.dense + d.dense, W, q + ".norm_output", 1e-3, mask=mask), mask)
    return res


# ---------------------------------------------------------------------------------------------------------------
# §5 SBDB


def dcnv3_sample(v, offset, mask, groups):
    """v [H,W,C], offset [H,W,G*9*2] (x,y) interleaved, mask [H,W,G*9] -> [H,W,C]; zero outside."""
    H, Wd, C = v.shape
    gc = C // groups
    out = torch.zeros(H, Wd, C, dtype=torch.float32)
    off = offset.view(H, Wd, groups, 9, 2)
    msk = mask.view(H, Wd, groups, 9)
    hh = torch.arange(H, dtype=torch.float32).view(H, 1)
    ww = torch.arange(Wd, dtype=torch.float32).view(1, Wd)
    vg = v.view(H, Wd, groups, gc)
    for g in range(groups):
        for pt in range(9):
            kx, ky = pt // 3 - 1, pt % 3 - 1
            sx = ww + kx + off[:, :, g, pt, 0]
            sy = hh + ky + off[:, :, g, pt, 1]
            x0, y0 = torch.floor(sx), torch.floor(sy)
            fx, fy = sx - x0, sy - y0
            acc = torch.zeros(H, Wd, gc)
            for dy, wy in ((0, 1 - fy), (1, fy)):
                for dx, wx in ((0, 1 - fx), (1, fx)):
                    cx, cy = (x0 + dx).long(), (y0 + dy).long()
                    inside = (cx >= 0) & (cx < Wd) & (cy >= 0) & (cy < H)
                    val = vg[cy.clamp(0, H - 1), cx.clamp(0, Wd - 1), g]  # [H,W,gc]
                    acc = acc + val * (wy * wx * inside)[..., None]
            out[:, :, g * gc : (g + 1) * gc] += acc * msk[:, :, g, pt][..., None]
    return out


def dcn_block(x, img, W, p, groups, out, tag):
    """BasicBlockDCN with MM-DCN (§5.3-5.4). x [C,H,W], img [Cb,H,W] -> [C,H,W]."""
    xl = x.permute(1, 2, 0)  # [H,W,C]
    d = p + ".dcn"
    v = linear(xl, W, d + ".input_proj")
    gd = torch.cat([x, img], 0)
    gd = F.relu(bn(conv2d(gd, W, d + ".fusion.0", padding=1), W, d + ".fusion.1", 1e-5))
    gd = conv2d(gd, W, d + ".fusion.3", padding=1)
    gd = conv2d(gd, W, d + ".dw_conv.0", padding=1, groups=gd.shape[0])
    gl = gelu(layer_norm(gd.permute(1, 2, 0), W, d + ".dw_conv.1.1", 1e-6))
    offset = linear(gl, W, d + ".offset")
    H, Wd, _ = gl.shape
    m = linear(gl, W, d + ".mask").view(H, Wd, groups, 9)
    m = torch.softmax(m, -1).reshape(H, Wd, groups * 9)
    out[tag + ".offset"] = offset
    out[tag + ".mask"] = m
    s = dcnv3_sample(v, offset, m, groups)
    s = linear(s, W, d + ".output_proj")
    xl = xl + W[p + ".gamma1"] * layer_norm(s, W, p + ".norm1.0", 1e-6)
    h = linear(gelu(linear(xl, W, p + ".mlp.fc1")), W, p + ".mlp.fc2")
    xl = xl + W[p + ".gamma2"] * layer_norm(h, W, p + ".norm2.0", 1e-6)
    return xl.permute(2, 0, 1).contiguous()


def sbdb_cascade(cfg, W, bev, img_bev, out):
    sb = cfg["sbdb"]
    strides = sb["strides"]
    img_feats = level_encoder(img_bev, W, "pts_backbone.img_layers.0.encoder", sb["img_encoder_blocks"], strides)
    for i, f in enumerate(img_feats):
        out[f"sbdb.img_feats.{i}"] = f
    x = bev
    for li in range(sb["num_layers"]):
        p = f"pts_backbone.layers.{li}"
        j = 0
        while W.has(f"{p}.lidar_first_encoder.{j}.conv1.weight"):
            x = basic_block(x, W, f"{p}.lidar_first_encoder.{j}", strides[0])
            j += 1
        feats = [x]
        for lvl in range(1, len(strides)):
            q = f"{p}.lidar_second_encoder.{lvl - 1}"
            x = basic_block(x, W, q + ".0", strides[lvl])
            for b in range(1, 1 + sb["blocks"][lvl]):
                x = dcn_block(x, img_feats[lvl], W, f"{q}.{b}", sb["dcn_groups"], out, f"sbdb.layer{li}.second{lvl - 1}.{b}")
            feats.append(x)
        x = level_decoder(feats, W, p + ".lidar_decoder", p + ".lidar_decoder_norm", strides)
        out[f"sbdb.layer{li}.out"] = x
    return x


# ---------------------------------------------------------------------------------------------------------------
# §6 DAL head


def conv1d_module(x, W, p, eps=1e-5):
    """ConvModule(Conv1d k=1, no bias, BN1d, ReLU) on x [C,P]."""
    y = W[p + ".conv.weight"][:, :, 0] @ x
    return F.relu(bn(y, W, p + ".bn", eps, channel_dim=0))


def conv1d(x, W, p):
    return W[p + ".weight"][:, :, 0] @ x + W[p + ".bias"][:, None]


def head(cfg, W, sbdb_out, img_bev, fpn_feats, intrinsics, sensor2keyego, post_rot, post_tran, out):
    hc = cfg["head"]
    dv = derived(cfg)
    X, Y = dv["X"], dv["Y"]
    ncls = len(cfg["classes"])
    P = hc["num_proposals"]
    p = "pts_bbox_head"
    bev = conv2d(sbdb_out, W, p + ".shared_conv", padding=1)
    out["head.shared_feat"] = bev
    x = torch.cat([bev, img_bev], 0)
    q = p + ".dense_heatmap_fuse_convs.layers.0"
    b0 = F.relu(bn(conv2d(x, W, q + ".0.conv1", padding=1), W, q + ".0.bn1", 1e-5))
    b0 = bn(conv2d(b0, W, q + ".0.conv2", padding=1), W, q + ".0.bn2", 1e-5)
    x = F.relu(b0 + conv2d(x, W, q + ".0.downsample", padding=1))
    for j in range(1, 1 + hc["dense_fuse_layers"]):
        b = F.relu(bn(conv2d(x, W, f"{q}.{j}.conv1", padding=1), W, f"{q}.{j}.bn1", 1e-5))
        b = bn(conv2d(b, W, f"{q}.{j}.conv2", padding=1), W, f"{q}.{j}.bn2", 1e-5)
        x = F.relu(b + x)
    out["head.dense_fuse_feat"] = x
    hm = F.relu(bn(conv2d(x, W, p + ".heatmap_head.0.conv", padding=1), W, p + ".heatmap_head.0.bn", 1e-5))
    hm = conv2d(hm, W, p + ".heatmap_head.1", padding=1)
    out["head.dense_heatmap"] = hm
    H = torch.sigmoid(hm)
    k = hc["nms_kernel"]
    pad = k // 2
    lm = torch.zeros_like(H)
    lm[:, pad:-pad, pad:-pad] = F.max_pool2d(H[None], k, 1, 0)[0]
    for c in hc["nms_skip_classes"]:
        lm[c] = H[c]
    M = H * (H == lm)
    flat = M.reshape(-1)
    out["head.heatmap_nms_flat"] = flat
    top = torch.sort(flat, descending=True, stable=True).indices[:P]
    pcls = top // (Y * X)
    pidx = top % (Y * X)
    out["head.proposal_class"] = pcls.int()
    out["head.proposal_index"] = pidx.int()

    bev_flat = bev.reshape(bev.shape[0], -1)
    onehot = F.one_hot(pcls, ncls).T.float()  # [ncls,P]
    qf = bev_flat[:, pidx] + conv1d(onehot, W, p + ".class_encoding")
    out["head.query_feat_lidar"] = qf
    res = {}
    for task in ["center", "height", "dim", "rot", "vel"]:
        t = f"{p}.prediction_heads.0.{task}"
        res[task] = conv1d(conv1d_module(qf, W, t + ".0"), W, t + ".1")
    pos = torch.stack([(pidx % X).float() + 0.5, (pidx // X).float() + 0.5])
    res["center"] = res["center"] + pos

    # image feature per proposal (§6.4)
    lid = cfg["lidar"]
    vs, pcr = lid["voxel_size"], lid["point_cloud_range"]
    osf = hc["out_size_factor"]
    cx = res["center"][0] * osf * vs[0] + pcr[0]
    cy = res["center"][1] * osf * vs[1] + pcr[1]
    pts = torch.stack([cx, cy, res["height"][0]], 1)  # [P,3]
    ncam = intrinsics.shape[0]
    cost, pix = [], []
    for c in range(ncam):
        e2c = torch.linalg.inv(sensor2keyego[c])
        pc = pts @ e2c[:3, :3].T + e2c[:3, 3]
        valid = pc[:, 2] > 0.5
        u = (pc / pc[:, 2:3]) @ intrinsics[c].T
        cost.append(torch.abs(u[:, 0] * valid - intrinsics[c, 0, 2]))
        ua = u @ post_rot[c].T + post_tran[c]
        pix.append(ua[:, :2] / cfg["camera"]["feature_downsample"])
    cost = torch.stack(cost)  # [ncam,P]
    sel = torch.argmin(cost, 0)  # first minimum on ties
    out["head.query_cam"] = sel.int()
    C_img, h, w = fpn_feats.shape[1:]
    qimg = torch.zeros(C_img, P)
    for i in range(P):
        c = int(sel[i])
        px, py = pix[c][i]
        qimg[:, i] = bilinear_zero(fpn_feats[c], float(px), float(py))
    out["head.query_feat_img"] = qimg
    qib = img_bev.reshape(img_bev.shape[0], -1)[:, pidx]
    out["head.query_feat_img_bev"] = qib
    fz = torch.cat([qf, qimg, qib], 0)
    for j in range(hc["sparse_fuse_layers"]):
        fz = conv1d_module(fz, W, f"{p}.fuse_convs.{j}")
    out["head.query_fuse_feat"] = fz
    t = f"{p}.prediction_heads.0.heatmap"
    res["heatmap"] = conv1d(conv1d_module(fz, W, t + ".0"), W, t + ".1")
    for k2, v in res.items():
        out[f"head.res.{k2}"] = v
    qhs_all = H.reshape(ncls, -1)[:, pidx]
    out["head.query_heatmap_score_all"] = qhs_all
    out["head.query_heatmap_score"] = qhs_all[pcls, torch.arange(P)]
    score_all = torch.sigmoid(res["heatmap"]) * qhs_all * onehot
    scores, labels = score_all.max(0)
    dims = torch.exp(res["dim"])
    z_bottom = res["height"][0] - dims[2] * 0.5
    yaw = torch.atan2(res["rot"][0], res["rot"][1])
    boxes = torch.stack([cx, cy, z_bottom, dims[0], dims[1], dims[2], yaw, res["vel"][0], res["vel"][1]], 1)
    out["head.boxes"], out["head.scores"], out["head.labels"] = boxes, scores, labels.int()
    r = torch.tensor(hc["post_center_range"], dtype=torch.float32)
    keep = ((boxes[:, :3] >= r[:3]) & (boxes[:, :3] <= r[3:])).all(1)
    out["head.keep"] = keep.to(torch.uint8)
    out["final.boxes"], out["final.scores"], out["final.labels"] = boxes[keep], scores[keep], labels[keep].int()


def bilinear_zero(f, px, py):
    """f [C,h,w] sampled at pixel (px, py) (align_corners=True convention), zero outside."""
    C, h, w = f.shape
    x0, y0 = math.floor(px), math.floor(py)
    fx, fy = px - x0, py - y0
    acc = torch.zeros(C)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            cx, cy = x0 + dx, y0 + dy
            if 0 <= cx < w and 0 <= cy < h:
                acc = acc + f[:, cy, cx] * (wy * wx)
    return acc


# ---------------------------------------------------------------------------------------------------------------
# the whole forward pass


def forward(cfg, weights, inputs, head_pose="sensor2keyego"):
    """weights: {official key: tensor}; inputs: points, images (warped RGB 0..255), intrinsics, sensor2ego,
    post_rot, post_tran, ego2global (optional). Returns {name: tensor} as described in the module docstring.
    head_pose: the camera pose the head projects its proposals with: "sensor2keyego" (the original code, §1) or
    "sensor2ego" (ARCHITECTURE §6.4's literal reading; only for showing that a case tells the two apart)."""
    if head_pose not in ("sensor2keyego", "sensor2ego"):
        raise ValueError(f"head_pose {head_pose!r}")
    W = weights if isinstance(weights, Weights) else Weights(weights)
    out = {}
    points = inputs["points"].float()
    K = inputs["intrinsics"].float()
    s2e = inputs["sensor2ego"].float()
    prot = inputs["post_rot"].float()
    ptran = inputs["post_tran"].float()
    ncam = K.shape[0]
    e2g = inputs.get("ego2global", torch.eye(4).expand(ncam, 4, 4)).float()

    # camera branch
    imgs = normalize_images(cfg, inputs["images"].float())
    out["img.normalized"] = imgs
    depth = lidar_depth_maps(cfg, points, K, s2e, prot, ptran)
    out["img.lidar_depth"] = depth
    fpns, dps, ctxs = [], [], []
    for c in range(ncam):
        f, dp, cx = camera_features(cfg, W, imgs[c], depth[c])
        fpns.append(f)
        dps.append(dp)
        ctxs.append(cx)
    fpns, dps, ctxs = torch.stack(fpns), torch.stack(dps), torch.stack(ctxs)
    out["img.fpn"], out["img.depth_prob"], out["img.context"] = fpns, dps, ctxs
    s2k = sensor2keyego(s2e, e2g)
    cells = frustum_cells(cfg, K, s2k, prot, ptran)
    img_bev = bev_pool(cfg, cells, dps, ctxs)
    out["img.bev"] = img_bev

    # LiDAR branch
    vox, counts, n_in, overflow = voxelize(cfg, points)
    out["lidar.points_in_range"] = torch.tensor(n_in, dtype=torch.int32)
    out["lidar.voxel_overflow"] = torch.tensor(overflow, dtype=torch.int32)
    out["lidar.voxel"] = vox
    z, y, x = torch.nonzero(vox.mask).unbind(1)
    out["lidar.voxel_num_points"] = counts[z, y, x].int()
    sp = {}
    enc_bev = sparse_encoder(cfg, W, vox, sp)
    out.update(sp)
    out["lidar.encoder_bev"] = enc_bev

    sv = svdb(cfg, W, enc_bev, img_bev, out)
    out["svdb"] = sv
    svdb_bev = sv.dense[:, 0]
    out["svdb.bev"] = svdb_bev

    sb = sbdb_cascade(cfg, W, svdb_bev, img_bev, out)
    out["sbdb.out"] = sb
    # the head samples the images through sensor2keyego (§1; §6.4's 'inverse(sensor2ego)' is that at identity poses)
    head(cfg, W, sb, img_bev, fpns, K, s2k if head_pose == "sensor2keyego" else s2e, prot, ptran, out)
    return flatten_outputs(out)


def flatten_outputs(out):
    """Sparse values -> *_coords/*_features; renames the internal per-voxel vectors to the dump names."""
    res = {}
    for k, v in out.items():
        if isinstance(v, Sparse):
            name = {"svdb": "svdb"}.get(k, k)
            res[name + "_coords" if name != "svdb" else "svdb.coords"] = v.coords()
            res[name + "_features" if name != "svdb" else "svdb.features"] = v.features()
        elif k.endswith("_f"):
            res[k[:-2]] = v
        else:
            res[k] = v
    # names of the golden layout
    ren = {
        "svdb.input_coords": "svdb.input_coords",
        "svdb.conv_encoder_features": "svdb.conv_encoder_features",
    }
    for a, b in ren.items():
        if a in res:
            res[b] = res.pop(a)
    res.pop("svdb.conv_encoder_coords", None)
    return res
