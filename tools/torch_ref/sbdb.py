"""SBDB cascade (`pts_backbone`, Cascade_SBDB; docs/model.md §5): the camera-BEV level encoder
(`img_layers.0`, Lighting_ConvNet), then `num_layers` SBDB layers, each a DEDBackbone-style encoder/decoder on the
running LiDAR BEV map whose coarser levels end in BasicBlockDCN blocks: a post-norm, layer-scaled block around an
MM-DCN (DCNv3 whose offsets and masks come from a LiDAR+camera guide, sampling LiDAR features only).

`dcnv3_sample` is the DCNv3 core with explicit bilinear gathers (zero outside), differentiable in the values,
the offsets and the masks; `dcnv3_sample_loop` is a direct per-point loop kept as its test oracle.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from .blocks import BasicBlock, LightingConvNet, level_blocks, make_decoder, decode

LN_EPS = 1e-6


def kernel_offsets():
    """(kx, ky) of the 9 kernel points, point p = 3*(kx+1) + (ky+1) (x-major)."""
    kx = torch.tensor([p // 3 - 1 for p in range(9)], dtype=torch.float32)
    ky = torch.tensor([p % 3 - 1 for p in range(9)], dtype=torch.float32)
    return kx, ky


def dcnv3_sample(v, offset, mask, groups):
    """DCNv3 sampling. v [N,H,W,C], offset [N,H,W,G*9*2] ((x,y) interleaved at 2*(g*9+p)), mask [N,H,W,G*9]
    (already softmaxed) -> [N,H,W,C]:
    out[h,w,g*gc+c] = sum_p mask[h,w,g,p] * bilinear(v[..., g*gc+c], x = w + kx_p + off_x, y = h + ky_p + off_y),
    corners outside the map count 0."""
    N, H, W, C = v.shape
    gc = C // groups
    off = offset.view(N, H, W, groups, 9, 2)
    msk = mask.view(N, H, W, groups, 9)
    kx, ky = (k.to(v.device) for k in kernel_offsets())
    ww = torch.arange(W, dtype=v.dtype, device=v.device).view(1, 1, W, 1, 1)
    hh = torch.arange(H, dtype=v.dtype, device=v.device).view(1, H, 1, 1, 1)
    sx = ww + kx + off[..., 0]  # [N,H,W,G,9]
    sy = hh + ky + off[..., 1]
    x0 = torch.floor(sx.detach())
    y0 = torch.floor(sy.detach())
    fx, fy = sx - x0, sy - y0
    x0, y0 = x0.long(), y0.long()
    vg = v.view(N, H * W, groups, gc)
    n_idx = torch.arange(N, device=v.device).view(N, 1, 1, 1, 1)
    g_idx = torch.arange(groups, device=v.device).view(1, 1, 1, groups, 1)
    acc = 0
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            cx, cy = x0 + dx, y0 + dy
            inside = (cx >= 0) & (cx < W) & (cy >= 0) & (cy < H)
            flat = cy.clamp(0, H - 1) * W + cx.clamp(0, W - 1)
            val = vg[n_idx, flat, g_idx]  # [N,H,W,G,9,gc]
            acc = acc + val * (wy * wx * inside)[..., None]
    out = (acc * msk[..., None]).sum(4)  # [N,H,W,G,gc]
    return out.reshape(N, H, W, C)


def dcnv3_sample_loop(v, offset, mask, groups):
    """Direct per-position, per-point loop of the same sum (a slow oracle for the tests)."""
    N, H, W, C = v.shape
    gc = C // groups
    out = torch.zeros_like(v)
    for n in range(N):
        for h in range(H):
            for w in range(W):
                for g in range(groups):
                    for p in range(9):
                        kx, ky = p // 3 - 1, p % 3 - 1
                        x = w + kx + float(offset[n, h, w, 2 * (g * 9 + p)])
                        y = h + ky + float(offset[n, h, w, 2 * (g * 9 + p) + 1])
                        x0, y0 = int(torch.floor(torch.tensor(x))), int(torch.floor(torch.tensor(y)))
                        for cy in (y0, y0 + 1):
                            for cx in (x0, x0 + 1):
                                if 0 <= cx < W and 0 <= cy < H:
                                    wgt = (1 - abs(x - cx)) * (1 - abs(y - cy))
                                    out[n, h, w, g * gc:(g + 1) * gc] += (
                                        float(mask[n, h, w, g * 9 + p]) * wgt * v[n, cy, cx, g * gc:(g + 1) * gc])
    return out


class ToChannelsLast(nn.Module):
    def forward(self, x):
        return x.permute(0, 2, 3, 1)


class MMDCN(nn.Module):
    """DCNv3 with use_img (§5.4): `input_proj`, `fusion` guide, `dw_conv`, `offset`, `mask`, `output_proj`."""

    def __init__(self, channels, img_channels, groups):
        super().__init__()
        self.groups = groups
        C = channels
        self.input_proj = nn.Linear(C, C)
        self.output_proj = nn.Linear(C, C)
        self.fusion = nn.Sequential(
            nn.Conv2d(C + img_channels, C, 3, padding=1), nn.BatchNorm2d(C), nn.ReLU(),
            nn.Conv2d(C, C, 3, padding=1, bias=False))
        self.dw_conv = nn.Sequential(
            nn.Conv2d(C, C, 3, padding=1, groups=C),
            nn.Sequential(ToChannelsLast(), nn.LayerNorm(C, eps=LN_EPS)),
            nn.GELU())
        self.offset = nn.Linear(C, groups * 9 * 2)
        self.mask = nn.Linear(C, groups * 9)

    def forward(self, x, img, debug=None):
        """x [N,H,W,C] channels-last LiDAR features, img [N,Cb,H,W] -> [N,H,W,C]."""
        N, H, W, _ = x.shape
        v = self.input_proj(x)
        guide = self.fusion(torch.cat([x.permute(0, 3, 1, 2), img], 1))
        guide = self.dw_conv(guide)  # [N,H,W,C]
        offset = self.offset(guide)
        mask = torch.softmax(self.mask(guide).view(N, H, W, self.groups, 9), -1).reshape(N, H, W, -1)
        if debug is not None:
            debug["offset"], debug["mask"] = offset, mask
        return self.output_proj(dcnv3_sample(v, offset, mask, self.groups))


class Mlp(nn.Module):
    def __init__(self, channels, hidden):
        super().__init__()
        self.fc1 = nn.Linear(channels, hidden)
        self.fc2 = nn.Linear(hidden, channels)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))  # exact erf GELU


class BasicBlockDCN(nn.Module):
    """Post-norm, layer-scaled block on [N,C,H,W]: x += gamma1*LN(MMDCN(x, img)); x += gamma2*LN(MLP(x))."""

    def __init__(self, channels, img_channels, groups, mlp_ratio):
        super().__init__()
        C = channels
        self.dcn = MMDCN(C, img_channels, groups)
        self.norm1 = nn.Sequential(nn.LayerNorm(C, eps=LN_EPS))
        self.mlp = Mlp(C, int(C * mlp_ratio))
        self.norm2 = nn.Sequential(nn.LayerNorm(C, eps=LN_EPS))
        self.gamma1 = nn.Parameter(torch.ones(C))
        self.gamma2 = nn.Parameter(torch.ones(C))

    def forward(self, x, img, debug=None):
        x = x.permute(0, 2, 3, 1)
        x = x + self.gamma1 * self.norm1(self.dcn(x, img, debug))
        x = x + self.gamma2 * self.norm2(self.mlp(x))
        return x.permute(0, 3, 1, 2).contiguous()


class SBDB(nn.Module):
    """One SBDB layer: `lidar_first_encoder` (level 0), `lidar_second_encoder.{l-1}` (levels l >= 1: a stride-2
    BasicBlock with downsample, then `blocks[l]` BasicBlockDCN guided by img_feats[l]), DED decoder."""

    def __init__(self, cin, channels, img_channels, blocks, strides, groups, mlp_ratio):
        super().__init__()
        C = channels
        self.lidar_first_encoder = level_blocks(cin, C, blocks[0], strides[0], first_level=True)
        self.lidar_second_encoder = nn.ModuleList([
            nn.ModuleList([BasicBlock(C, C, strides[l], downsample="bn")] +
                          [BasicBlockDCN(C, img_channels, groups, mlp_ratio) for _ in range(blocks[l])])
            for l in range(1, len(strides))])
        self.lidar_decoder, self.lidar_decoder_norm = make_decoder(C, strides)

    def forward(self, x, img_feats, debug=None, tag=""):
        x = self.lidar_first_encoder(x)
        feats = [x]
        for j, level in enumerate(self.lidar_second_encoder):
            x = level[0](x)
            for b, block in enumerate(level[1:], start=1):
                d = {} if debug is not None else None
                x = block(x, img_feats[j + 1], d)
                if debug is not None:
                    for k, t in d.items():
                        debug[f"{tag}second{j}.{b}.{k}"] = t[0]
            feats.append(x)
        return decode(feats, self.lidar_decoder, self.lidar_decoder_norm)


class CascadeSBDB(nn.Module):
    """`pts_backbone`: img_layers.0 on img.bev, then the SBDB layers on the LiDAR BEV map."""

    def __init__(self, cfg, cin):
        super().__init__()
        sb = cfg["sbdb"]
        Cb = cfg["camera"]["bev_channels"]
        self.img_layers = nn.ModuleList([LightingConvNet(Cb, Cb, sb["img_encoder_blocks"], sb["strides"])])
        self.layers = nn.ModuleList([
            SBDB(cin if i == 0 else sb["channels"], sb["channels"], Cb, sb["blocks"], sb["strides"],
                 sb["dcn_groups"], sb["mlp_ratio"])
            for i in range(sb["num_layers"])])

    def forward(self, x, img_bev, debug=None):
        """x [N,Cl,Y,X], img_bev [N,Cb,Y,X] -> [N,C,Y,X]; `debug` (a dict) receives the golden's internals."""
        img_feats = self.img_layers[0](img_bev)
        if debug is not None:
            for i, f in enumerate(img_feats):
                debug[f"sbdb.img_feats.{i}"] = f[0]
        for i, layer in enumerate(self.layers):
            x = layer(x, img_feats, debug, f"sbdb.layer{i}.")
            if debug is not None:
                debug[f"sbdb.layer{i}.out"] = x[0]
        return x
