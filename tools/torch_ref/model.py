"""The whole BEVDilation model (docs/model.md): `BEVDilation(cfg)`, an nn.Module whose state_dict keys and
shapes are exactly the official ones (tests/data/weights/names-*.txt), and whose forward(inputs) returns the golden's
named intermediates (`img.*`, `lidar.*`, `svdb.*`, `sbdb.*`, `head.*`, `final.*`, batch dimension dropped).

inputs (the golden's `inputs/*` names, batch-free): points [N,5], images [Ncam,3,H,W] RGB 0..255 after the
test-time warp, intrinsics [Ncam,3,3], sensor2ego [Ncam,4,4], post_rot [Ncam,3,3], post_tran [Ncam,3],
bda [4,4] (must be identity: augment by transforming the inputs), ego2global [Ncam,4,4] (optional, identity).
Optional: `inputs["lidar_depth"] [Ncam,H,W]`, the §1 LiDAR depth maps precomputed (they depend only on the points
and the calibration, need no gradient, and cost ~0.1 s on a 280k-point frame: a training cache may hold them).
Optional override: `inputs["svdb.bev"] [C,Y,X]` replaces the LiDAR branch's output (the middle encoder is then
not run), to test the camera/SBDB/head stages on their own.
"""
import torch
import torch.nn as nn

from .camera import (CustomFPN, ResNet, ViewTransformer, lidar_depth_maps, normalize_images, sensor2keyego)
from .head import DALHead
from .middle_encoder import SparseMiddleEncoder
from .sbdb import CascadeSBDB


class BEVDilation(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        cam = cfg["camera"]
        bb = cam["backbone"]
        self.img_backbone = ResNet(bb["stem_channels"], bb["base_width"], bb["stage_blocks"], bb["out_stages"])
        neck_in = [self.img_backbone.out_channels[i] for i in bb["out_stages"]]
        self.img_neck = CustomFPN(neck_in, cam["fpn_channels"])
        self.img_view_transformer = ViewTransformer(cfg)
        self.pts_middle_encoder = SparseMiddleEncoder(cfg)
        self.pts_backbone = CascadeSBDB(cfg, cfg["lidar"]["encoder"]["output_channels"])
        self.pts_bbox_head = DALHead(cfg, cfg["sbdb"]["channels"])

    def camera_branch(self, inputs, out):
        """§1-§2: image features, depth map, depth/context, lift-splat. Fills out[img.*]; returns (fpn, s2k)."""
        cam = self.cfg["camera"]
        images = normalize_images(inputs["images"], cam["mean_rgb"], cam["std_rgb"])
        out["img.normalized"] = images
        fpn = self.img_neck(self.img_backbone(images))
        out["img.fpn"] = fpn
        depth = inputs.get("lidar_depth")
        if depth is None:
            depth = lidar_depth_maps(inputs["points"], inputs["intrinsics"], inputs["sensor2ego"], inputs["post_rot"],
                                     inputs["post_tran"], cam["input_size_hw"], cam["depth_bins"][:2])
        out["img.lidar_depth"] = depth
        ncam = images.shape[0]
        ego2global = inputs.get("ego2global")
        if ego2global is None:
            ego2global = torch.eye(4, device=images.device).expand(ncam, 4, 4)
        s2k = sensor2keyego(inputs["sensor2ego"], ego2global)
        cells = self.img_view_transformer.cells(inputs["intrinsics"], s2k, inputs["post_rot"], inputs["post_tran"])
        depth_prob, context, bev = self.img_view_transformer(fpn, depth, cells)
        out["img.depth_prob"], out["img.context"], out["img.bev"] = depth_prob, context, bev
        return fpn, s2k

    def forward(self, inputs):
        bda = inputs.get("bda")
        if bda is not None and not torch.equal(bda.float().cpu(), torch.eye(4)):
            raise NotImplementedError("bda must be identity: apply BEV augmentation to the inputs instead")
        out = {}
        fpn, s2k = self.camera_branch(inputs, out)
        if "svdb.bev" in inputs:
            lidar_bev = inputs["svdb.bev"]
        else:
            out.update(self.pts_middle_encoder(inputs["points"], out["img.bev"]))
            lidar_bev = out["svdb.bev"]
        x = self.pts_backbone(lidar_bev[None], out["img.bev"][None], out)
        out["sbdb.out"] = x[0]
        out.update(self.pts_bbox_head(x, out["img.bev"][None], fpn, inputs["intrinsics"].float(), s2k,
                                      inputs["post_rot"].float(), inputs["post_tran"].float()))
        return out
