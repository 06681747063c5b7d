"""`pts_middle_encoder`: the LiDAR branch (voxelization, sparse encoder) and the SVDB (docs/model.md §3-4).

`SparseMiddleEncoder(cfg).forward(points [N,5], img_bev [Cb,Y,X]) -> dict` of the golden's `lidar.*` and `svdb.*`
names. Sparse outputs are sorted by (b, z, y, x) as the golden stores them; inside, every tensor keeps the order
its computation needs (voxels by first appearance, strided-conv outputs by key, dilated voxels appended).
"""
import torch

from .lidar import SparseEncoder, grid_size, voxelize
from .sparse import SparseTensor, linear_keys
from .svdb import SVDB


class SparseMiddleEncoder(SparseEncoder):
    """conv_input, encoder_layers, conv_out, conv_out_to_bev (from SparseEncoder) + SVDB."""

    def __init__(self, cfg):
        super().__init__(cfg["lidar"])
        self.lidar_cfg = cfg["lidar"]
        gx, gy, _ = grid_size(cfg["lidar"])
        c = cfg["lidar"]["encoder"]["output_channels"]
        self.SVDB = SVDB(c, cfg["camera"]["bev_channels"], cfg["svdb"], (gy // 8, gx // 8))

    def forward(self, points, img_bev):
        coords, feats, num_points, in_range = voxelize(points, self.lidar_cfg)
        bev, stages = super().forward(coords, feats)
        order = torch.argsort(linear_keys(coords, self.shape))
        out = {"lidar.points_in_range": torch.tensor(in_range, dtype=torch.int32),
               "lidar.voxel_num_points": num_points[order].int()}
        sparse = {"voxel": SparseTensor(coords, feats, self.shape), **stages, "encoder_bev": bev}
        for name, x in sparse.items():
            c, f = x.sorted()
            out[f"lidar.{name}_coords"], out[f"lidar.{name}_features"] = c.int(), f
        out.update(self.SVDB(bev, img_bev))
        return out
