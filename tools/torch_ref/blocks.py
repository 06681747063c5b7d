"""Dense 2-D building blocks shared by the camera BEV encoders, the SBDB cascade and the head.

- `ConvModule`: mmcv-style conv + norm (+ ReLU) with sub-modules named `conv` / `bn` (head, FPN).
- `BasicBlock`: conv3x3-BN-ReLU-conv3x3-BN + identity (or a downsample branch), ReLU. The BEV variant
  (DEDBackbone / Lighting_ConvNet / SBDB, BN eps 1e-3) names its branch `downsample_layer` = conv1x1/stride + BN;
  the head's CustomResNet variant (eps 1e-5) names it `downsample` = a plain conv3x3 with bias.
- `LevelEncoder` / `LevelDecoder`: the multi-level encoder and the ConvTranspose2d decoder of DEDBackbone
  (docs/model.md §4.2, §5.1-5.2), `x = decoder_norm(ReLU(BN(ConvT(x))) + skip)` from the coarsest level.
- `DEDBackbone`: encoder + decoder in one module (the SVDB `img_layer`); `Lighting_ConvNet` is the encoder alone.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

BEV_BN_EPS = 1e-3


class ConvModule(nn.Module):
    """mmcv-style ConvModule (keys `conv.*`, `bn.*`): conv (no bias) + BN + optional ReLU, or with norm=False a
    conv with bias alone (the FPN's lateral / output convs)."""

    def __init__(self, cin, cout, kernel, stride=1, padding=0, dim=2, eps=1e-5, relu=True, norm=True):
        super().__init__()
        conv = nn.Conv2d if dim == 2 else nn.Conv1d
        self.conv = conv(cin, cout, kernel, stride=stride, padding=padding, bias=not norm)
        self.bn = (nn.BatchNorm2d if dim == 2 else nn.BatchNorm1d)(cout, eps=eps) if norm else None
        self.relu = relu and norm

    def forward(self, x):
        x = self.conv(x)
        if self.bn is not None:
            x = self.bn(x)
        return F.relu(x) if self.relu else x


class BasicBlock(nn.Module):
    """ResNet BasicBlock on [N,C,H,W].

    downsample: None (identity; needs cin == cout and stride 1), "bn" (attribute `downsample_layer` =
    Sequential(conv1x1/stride, BN): the BEV blocks) or "conv3x3" (attribute `downsample` = conv3x3 with bias:
    the head's CustomResNet first block)."""

    def __init__(self, cin, cout, stride=1, downsample=None, eps=BEV_BN_EPS):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout, eps=eps)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout, eps=eps)
        self.down_name = None
        if downsample == "bn":
            self.downsample_layer = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout, eps=eps))
            self.down_name = "downsample_layer"
        elif downsample == "conv3x3":
            self.downsample = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=True)
            self.down_name = "downsample"
        else:
            assert downsample is None and cin == cout and stride == 1, "identity shortcut needs equal shapes"

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        identity = x if self.down_name is None else getattr(self, self.down_name)(x)
        return F.relu(out + identity)


def level_blocks(cin, width, nblocks, stride, first_level):
    """One encoder level as a Sequential of BasicBlocks.

    Level 0: a projection block (with downsample) only when cin != width, then `nblocks` plain blocks.
    Levels >= 1: a stride-`stride` block with downsample, then `nblocks` plain blocks."""
    mods = []
    if first_level:
        if cin != width or stride != 1:
            mods.append(BasicBlock(cin, width, stride, downsample="bn"))
    else:
        mods.append(BasicBlock(cin, width, stride, downsample="bn"))
    mods += [BasicBlock(width, width) for _ in range(nblocks)]
    return nn.Sequential(*mods)


class LevelEncoder(nn.Module):
    """`encoder.{level}.{block}`: returns the list of per-level outputs (level 0 at full size)."""

    def __init__(self, cin, width, blocks, strides):
        super().__init__()
        self.encoder = nn.ModuleList(
            [level_blocks(cin if i == 0 else width, width, b, s, i == 0) for i, (b, s) in enumerate(zip(blocks, strides))])

    def forward(self, x):
        feats = []
        for level in self.encoder:
            x = level(x)
            feats.append(x)
        return feats


def make_decoder(width, strides):
    """(`decoder`, `decoder_norm`) ModuleLists; decoder.i upsamples level L-1-i to level L-2-i."""
    ups = [s for s in strides[1:]][::-1]
    decoder = nn.ModuleList([
        nn.Sequential(nn.ConvTranspose2d(width, width, s, stride=s, bias=False),
                      nn.BatchNorm2d(width, eps=BEV_BN_EPS), nn.ReLU())
        for s in ups])
    decoder_norm = nn.ModuleList([nn.BatchNorm2d(width, eps=BEV_BN_EPS) for _ in ups])
    return decoder, decoder_norm


def decode(feats, decoder, decoder_norm):
    """x = norm(deconv(x) + skip) from the coarsest level back to level 0."""
    x = feats[-1]
    for deconv, norm, skip in zip(decoder, decoder_norm, feats[:-1][::-1]):
        x = norm(deconv(x) + skip)
    return x


class DEDBackbone(LevelEncoder):
    """Encoder-decoder over a BEV map [N,cin,H,W] -> [N,width,H,W] (keys encoder.*, decoder.*, decoder_norm.*)."""

    def __init__(self, cin, width, blocks, strides):
        super().__init__(cin, width, blocks, strides)
        self.decoder, self.decoder_norm = make_decoder(width, strides)

    def forward(self, x):
        return decode(super().forward(x), self.decoder, self.decoder_norm)


class LightingConvNet(LevelEncoder):
    """Lighting_ConvNet: the level encoder alone; forward returns the list of level outputs."""
