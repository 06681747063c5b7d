"""Camera branch (docs/model.md §1-§2): image normalisation, the LiDAR depth map per camera, ResNet
(`img_backbone`), CustomFPN (`img_neck`), the depth/context net (`img_view_transformer`) and the LSS lift-splat
into the camera BEV map `img.bev [Cb, Y, X]`.

Differentiable in every weight; the discrete parts (depth map, frustum -> BEV cell map) carry no gradient.
The frustum -> cell map depends only on the calibration and is cached per calibration.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from .blocks import ConvModule


def camera_sizes(cfg):
    """Derived sizes of §0: depth bins D, feature map (h, w), camera BEV grid (X, Y, Z)."""
    cam = cfg["camera"]
    d0, d1, ds = cam["depth_bins"]
    D = len(torch.arange(d0, d1, ds, dtype=torch.float32))
    h_in, w_in = cam["input_size_hw"]
    f = cam["feature_downsample"]
    g = cam["bev_grid"]
    grid = [int(round((g[a][1] - g[a][0]) / g[a][2])) for a in ("x", "y", "z")]
    return {"D": D, "h": h_in // f, "w": w_in // f, "X": grid[0], "Y": grid[1], "Z": grid[2]}


def normalize_images(images, mean_rgb, std_rgb):
    """images [N,3,H,W] RGB 0..255 -> network input: channel c = (rgb[2-c] - mean[c]) * float32(1/std[c]).

    (The channel reversal with mean/std in the listed order is the original pipeline's quirk, kept.)"""
    mean = torch.tensor(mean_rgb, dtype=torch.float32).view(1, 3, 1, 1)
    inv_std = (1.0 / torch.tensor(std_rgb, dtype=torch.float64)).float().view(1, 3, 1, 1)
    return (images.flip(1) - mean) * inv_std


@torch.no_grad()
def lidar_depth_maps(points, intrinsics, sensor2ego, post_rot, post_tran, hw, d_range):
    """§1: per camera [H_in, W_in] map of the nearest point depth (0 where none), from ALL points.

    Projection in float32 (as the original; the golden agrees bit for bit) through each camera's own
    sensor2ego; pixel = round half to even; kept when d0 <= depth < d1 and inside the image."""
    h_in, w_in = hw
    d0, d1 = d_range
    ncam = intrinsics.shape[0]
    p = points[:, :3].float()
    out = torch.zeros(ncam, h_in * w_in, dtype=torch.float32, device=points.device)
    for c in range(ncam):
        ego2cam = torch.linalg.inv(sensor2ego[c].float())
        pc = p @ ego2cam[:3, :3].T + ego2cam[:3, 3]
        u = pc @ intrinsics[c].float().T
        img = torch.stack([u[:, 0] / u[:, 2], u[:, 1] / u[:, 2], u[:, 2]], 1)
        img = img @ post_rot[c].float().T + post_tran[c].float()
        col = torch.round(img[:, 0])  # half to even
        row = torch.round(img[:, 1])
        depth = img[:, 2]
        keep = (depth >= d0) & (depth < d1) & (col >= 0) & (col < w_in) & (row >= 0) & (row < h_in)
        flat = (row[keep] * w_in + col[keep]).long()
        best = torch.full((h_in * w_in,), float("inf"), device=points.device)
        best = best.scatter_reduce(0, flat, depth[keep], reduce="amin")
        out[c] = torch.where(torch.isinf(best), torch.zeros_like(best), best)
    return out.view(ncam, h_in, w_in)


def sensor2keyego(sensor2ego, ego2global):
    """inverse(ego2global_0) * ego2global_i * sensor2ego_i per camera, products in float64, result float32."""
    key_inv = torch.linalg.inv(ego2global[0].double())
    return torch.stack([key_inv @ e.double() @ s.double() for e, s in zip(ego2global, sensor2ego)]).float()


# ----------------------------------------------------------------------------------------------------------
# ResNet (torchvision layout, style pytorch) and CustomFPN


class Bottleneck(nn.Module):
    """1x1 - 3x3(stride) - 1x1 bottleneck, expansion 4, BN eps 1e-5, optional downsample conv1x1/stride + BN."""

    def __init__(self, cin, planes, stride, downsample):
        super().__init__()
        cout = planes * 4
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False),
                                        nn.BatchNorm2d(cout)) if downsample else None

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity)


class ResNet(nn.Module):
    """Stem conv7x7/2 + BN + ReLU + maxpool 3x3/2, then `layer1..4`; returns the outputs of `out_stages`."""

    def __init__(self, stem_channels, base_width, stage_blocks, out_stages):
        super().__init__()
        self.out_stages = list(out_stages)
        self.conv1 = nn.Conv2d(3, stem_channels, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem_channels)
        cin = stem_channels
        self.out_channels = []
        for i, n in enumerate(stage_blocks):
            planes = base_width * 2 ** i
            blocks = []
            for j in range(n):
                stride = 2 if (j == 0 and i > 0) else 1
                blocks.append(Bottleneck(cin, planes, stride, downsample=(j == 0)))
                cin = planes * 4
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            self.out_channels.append(cin)
        self.num_stages = len(stage_blocks)

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        outs = []
        for i in range(self.num_stages):
            x = getattr(self, f"layer{i + 1}")(x)
            if i in self.out_stages:
                outs.append(x)
        return outs


class CustomFPN(nn.Module):
    """Lateral conv1x1 per input, top-down nearest-upsample adds, one conv3x3 on the finest level."""

    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.lateral_convs = nn.ModuleList([ConvModule(c, out_channels, 1, norm=False) for c in in_channels])
        self.fpn_convs = nn.ModuleList([ConvModule(out_channels, out_channels, 3, padding=1, norm=False)])

    def forward(self, feats):
        lat = [conv(f) for conv, f in zip(self.lateral_convs, feats)]
        for i in range(len(lat) - 1, 0, -1):
            lat[i - 1] = lat[i - 1] + F.interpolate(lat[i], size=lat[i - 1].shape[2:], mode="nearest")
        return self.fpn_convs[0](lat[0])


# ----------------------------------------------------------------------------------------------------------
# view transformer


def frustum_cells(cfg, intrinsics, s2k, post_rot, post_tran):
    """§2.5: flat camera-BEV cell `(z*Y + y)*X + x` of every frustum point, -1 where dropped: [Ncam, D, h, w].

    Float32 throughout (as the original): u, v from torch.linspace, d from arange; undo the image aug; camera
    point (q_x*q_z, q_y*q_z, q_z); ego point = (R inv(K)) q + t; cell by truncation toward zero."""
    sz = camera_sizes(cfg)
    cam = cfg["camera"]
    h_in, w_in = cam["input_size_hw"]
    D, h, w = sz["D"], sz["h"], sz["w"]
    d0, d1, ds = cam["depth_bins"]
    dd = torch.arange(d0, d1, ds, dtype=torch.float32).view(D, 1, 1).expand(D, h, w)
    uu = torch.linspace(0, w_in - 1, w, dtype=torch.float32).view(1, 1, w).expand(D, h, w)
    vv = torch.linspace(0, h_in - 1, h, dtype=torch.float32).view(1, h, 1).expand(D, h, w)
    frustum = torch.stack([uu, vv, dd], -1)  # [D,h,w,3]
    g = cam["bev_grid"]
    lower = torch.tensor([g["x"][0], g["y"][0], g["z"][0]], dtype=torch.float32)
    step = torch.tensor([g["x"][2], g["y"][2], g["z"][2]], dtype=torch.float32)
    size = torch.tensor([sz["X"], sz["Y"], sz["Z"]])
    cells = []
    for c in range(intrinsics.shape[0]):
        q = (frustum - post_tran[c].float()) @ torch.linalg.inv(post_rot[c].float()).T
        q = torch.cat([q[..., :2] * q[..., 2:3], q[..., 2:3]], -1)
        rot_k = s2k[c, :3, :3] @ torch.linalg.inv(intrinsics[c].float())  # the 3x3 product first
        ego = q @ rot_k.T + s2k[c, :3, 3]
        idx = ((ego - lower) / step).long()  # .long() truncates toward zero: cell 0 reaches one cell below
        ok = ((idx >= 0) & (idx < size)).all(-1)
        flat = (idx[..., 2] * sz["Y"] + idx[..., 1]) * sz["X"] + idx[..., 0]
        cells.append(torch.where(ok, flat, torch.full_like(flat, -1)))
    return torch.stack(cells)


def bev_pool(cells, depth_prob, context, n_cells):
    """Lift-splat sum: out[c, cell] = sum over frustum points in the cell of depth_prob * context.

    cells [Ncam,D,h,w], depth_prob [Ncam,D,h,w], context [Ncam,Cb,h,w] -> [Cb, n_cells]. Accumulated in float64
    (the order of a float32 sum would differ from any other implementation's); differentiable."""
    ncam, D, h, w = depth_prob.shape
    Cb = context.shape[1]
    vals = depth_prob[:, :, None] * context[:, None]  # [Ncam,D,Cb,h,w]
    vals = vals.permute(2, 0, 1, 3, 4).reshape(Cb, -1)
    flat = cells.reshape(-1)
    keep = torch.nonzero(flat >= 0).squeeze(1)
    out = torch.zeros(Cb, n_cells, dtype=torch.float64, device=vals.device)
    out = out.index_add(1, flat[keep], vals[:, keep].double())
    return out.float()


class ViewTransformer(nn.Module):
    """`img_view_transformer`: lidar_input_net on the depth map, depth_net on concat(fpn, that), softmax depth,
    context, and the lift-splat onto the camera BEV grid."""

    def __init__(self, cfg):
        super().__init__()
        cam = cfg["camera"]
        C = cam["fpn_channels"]
        self.sizes = camera_sizes(cfg)
        self.cfg = cfg
        self.bev_channels = cam["bev_channels"]
        # widths 8/32/64 are fixed in the original
        self.lidar_input_net = nn.Sequential(
            nn.Conv2d(1, 8, 1), nn.BatchNorm2d(8), nn.ReLU(),
            nn.Conv2d(8, 32, 5, stride=4, padding=2), nn.BatchNorm2d(32), nn.ReLU(),
            nn.Conv2d(32, 64, 5, stride=2, padding=2), nn.BatchNorm2d(64), nn.ReLU())
        self.depth_net = nn.Sequential(
            nn.Conv2d(C + 64, C, 3, padding=1), nn.BatchNorm2d(C), nn.ReLU(),
            nn.Conv2d(C, C, 3, padding=1), nn.BatchNorm2d(C), nn.ReLU(),
            nn.Conv2d(C, self.sizes["D"] + self.bev_channels, 1))
        self._cells_key = None
        self._cells = None

    def cells(self, intrinsics, s2k, post_rot, post_tran):
        """The frustum -> cell map, recomputed only when the calibration changes."""
        key = tuple(t.detach().cpu().numpy().tobytes() for t in (intrinsics, s2k, post_rot, post_tran))
        if key != self._cells_key:
            self._cells = frustum_cells(self.cfg, intrinsics.cpu(), s2k.cpu(), post_rot.cpu(), post_tran.cpu())
            self._cells_key = key
        return self._cells.to(intrinsics.device)

    def forward(self, fpn, depth_map, cells):
        """fpn [Ncam,C,h,w], depth_map [Ncam,H,W] -> (depth_prob [Ncam,D,h,w], context [Ncam,Cb,h,w], bev [Cb,Y,X])."""
        D = self.sizes["D"]
        d = self.lidar_input_net(depth_map[:, None])
        x = self.depth_net(torch.cat([fpn, d], 1))
        depth_prob = torch.softmax(x[:, :D], 1)
        context = x[:, D:D + self.bev_channels]
        X, Y, Z = self.sizes["X"], self.sizes["Y"], self.sizes["Z"]
        assert Z == 1, "the camera BEV grid has one z cell"
        bev = bev_pool(cells, depth_prob, context, X * Y * Z).view(self.bev_channels, Y, X)
        return depth_prob, context, bev
