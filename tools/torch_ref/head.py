"""DAL head (`pts_bbox_head`, docs/model.md §6): dense heatmap from the fused LiDAR+camera BEV, 3x3 local-max
proposal selection, per-proposal queries (LiDAR BEV feature + class encoding, image feature sampled from the best
camera's FPN map, camera-BEV feature), the prediction heads, scores and the box decode.

The heads, convolutions and the bilinear image sampling (in the FPN features) are differentiable; as in the
original, the proposal selection (local max, top-k), the query heatmap scores, the camera choice and the sampling
positions are computed from detached tensors. All outputs are batch-free (batch size 1).
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from .blocks import BasicBlock, ConvModule

HEAD_BN_EPS = 1e-5
TASKS = {"center": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2}


def bev_size(cfg):
    """(X, Y) of the LiDAR BEV map: the voxel grid divided by out_size_factor (§0)."""
    lid = cfg["lidar"]
    r, v = lid["point_cloud_range"], lid["voxel_size"]
    f = cfg["head"]["out_size_factor"]
    return int(round((r[3] - r[0]) / v[0])) // f, int(round((r[4] - r[1]) / v[1])) // f


def local_max_suppress(heat, kernel, skip_classes):
    """M = H * (H == localmax(H)) on heat [ncls,Y,X]. The k x k max (stride 1, no padding) fills interior cells
    only; border cells compare against 0, so (H being a sigmoid, > 0) they are suppressed. Skip classes keep H."""
    pad = kernel // 2
    lm = torch.zeros_like(heat)
    lm[:, pad:heat.shape[1] - pad, pad:heat.shape[2] - pad] = F.max_pool2d(heat[None], kernel, 1, 0)[0]
    for c in skip_classes:
        lm[c] = heat[c]
    return heat * (heat == lm)


def top_k_desc(flat, k):
    """Indices of the k largest entries, descending, ties to the lower index (an explicit stable sort)."""
    return torch.sort(flat, descending=True, stable=True).indices[:k]


def bilinear_sample(feat, px, py):
    """feat [C,h,w] at pixel positions px, py [P] (feature column j at px = j), zero outside -> [C,P].
    Differentiable in feat and in the positions."""
    C, h, w = feat.shape
    x0, y0 = torch.floor(px.detach()), torch.floor(py.detach())
    fx, fy = px - x0, py - y0
    x0, y0 = x0.long(), y0.long()
    flat = feat.reshape(C, h * w)
    out = 0
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            cx, cy = x0 + dx, y0 + dy
            inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
            idx = cy.clamp(0, h - 1) * w + cx.clamp(0, w - 1)
            out = out + flat[:, idx] * (wy * wx * inside)
    return out


class CustomResNet(nn.Module):
    """`dense_heatmap_fuse_convs`: one level, a BasicBlock (cin -> C, downsample = conv3x3 with bias), then
    `n` BasicBlocks; BN eps 1e-5."""

    def __init__(self, cin, channels, n):
        super().__init__()
        blocks = [BasicBlock(cin, channels, downsample="conv3x3", eps=HEAD_BN_EPS)]
        blocks += [BasicBlock(channels, channels, eps=HEAD_BN_EPS) for _ in range(n)]
        self.layers = nn.ModuleList([nn.Sequential(*blocks)])

    def forward(self, x):
        return self.layers[0](x)


def task_head(cin, head_conv, cout):
    return nn.Sequential(ConvModule(cin, head_conv, 1, dim=1), nn.Conv1d(head_conv, cout, 1))


class DALHead(nn.Module):
    def __init__(self, cfg, in_channels):
        super().__init__()
        hc = cfg["head"]
        cam = cfg["camera"]
        C = hc["hidden_channels"]
        Cb, Cf = cam["bev_channels"], cam["fpn_channels"]
        self.cfg = cfg
        self.ncls = len(cfg["classes"])
        self.X, self.Y = bev_size(cfg)
        self.shared_conv = nn.Conv2d(in_channels, C, 3, padding=1)
        self.dense_heatmap_fuse_convs = CustomResNet(C + Cb, C, hc["dense_fuse_layers"])
        self.heatmap_head = nn.Sequential(ConvModule(C, C, 3, padding=1), nn.Conv2d(C, self.ncls, 3, padding=1))
        self.class_encoding = nn.Conv1d(self.ncls, C, 1)
        cq = C + Cf + Cb
        n = hc["sparse_fuse_layers"]
        self.fuse_convs = nn.ModuleList([ConvModule(cq, C if j == n - 1 else cq, 1, dim=1) for j in range(n)])
        heads = {t: task_head(C, hc["head_conv"], k) for t, k in TASKS.items()}
        heads["heatmap"] = task_head(C, hc["head_conv"], self.ncls)
        self.prediction_heads = nn.ModuleList([nn.ModuleDict(heads)])

    @torch.no_grad()
    def choose_camera(self, pts, intrinsics, s2k, post_rot, post_tran):
        """§6.4: per proposal, the camera minimising |u_x*valid - K[0,2]| (first on ties) and the feature-map
        pixel there. pts [P,3] ego -> (cam [P], px [P], py [P]) (positions without gradient)."""
        cost, pix = [], []
        for c in range(intrinsics.shape[0]):
            e2c = torch.linalg.inv(s2k[c])
            pc = pts @ e2c[:3, :3].T + e2c[:3, 3]
            valid = pc[:, 2] > 0.5
            u = (pc / pc[:, 2:3]) @ intrinsics[c].T
            cost.append(torch.abs(u[:, 0] * valid - intrinsics[c, 0, 2]))
            ua = u @ post_rot[c].T + post_tran[c]
            pix.append(ua[:, :2] / self.cfg["camera"]["feature_downsample"])
        cam = torch.argmin(torch.stack(cost), 0)
        pix = torch.stack(pix)[cam, torch.arange(pts.shape[0], device=pts.device)]
        return cam, pix[:, 0], pix[:, 1]

    def forward(self, x, img_bev, fpn, intrinsics, s2k, post_rot, post_tran):
        """x [1,Cin,Y,X] (sbdb.out), img_bev [1,Cb,Y,X], fpn [Ncam,Cf,h,w], calibration per camera
        (s2k = sensor2keyego) -> dict of the head.* / final.* outputs."""
        hc, lid = self.cfg["head"], self.cfg["lidar"]
        X, Y, ncls, P = self.X, self.Y, self.ncls, hc["num_proposals"]
        out = {}
        bev = self.shared_conv(x)
        out["head.shared_feat"] = bev[0]
        fused = self.dense_heatmap_fuse_convs(torch.cat([bev, img_bev], 1))
        out["head.dense_fuse_feat"] = fused[0]
        logits = self.heatmap_head(fused)[0]
        out["head.dense_heatmap"] = logits
        heat = torch.sigmoid(logits.detach())  # proposals and query scores use the detached heatmap (original)

        with torch.no_grad():
            nms = local_max_suppress(heat, hc["nms_kernel"], hc["nms_skip_classes"]).reshape(-1)
            top = top_k_desc(nms, P)
            pcls, pidx = top // (Y * X), top % (Y * X)
        out["head.heatmap_nms_flat"] = nms
        out["head.proposal_class"], out["head.proposal_index"] = pcls.int(), pidx.int()

        onehot = F.one_hot(pcls, ncls).T.float()  # [ncls,P]
        query = bev[0].reshape(bev.shape[1], -1)[:, pidx] + self.class_encoding(onehot[None])[0]
        out["head.query_feat_lidar"] = query
        heads = self.prediction_heads[0]
        res = {t: heads[t](query[None])[0] for t in TASKS}
        cell = torch.stack([(pidx % X).float() + 0.5, (pidx // X).float() + 0.5])  # cell centre, in cells
        res["center"] = res["center"] + cell

        osf, vs, pcr = hc["out_size_factor"], lid["voxel_size"], lid["point_cloud_range"]
        cx = res["center"][0] * osf * vs[0] + pcr[0]
        cy = res["center"][1] * osf * vs[1] + pcr[1]
        pts = torch.stack([cx, cy, res["height"][0]], 1).detach()
        cam, px, py = self.choose_camera(pts, intrinsics, s2k, post_rot, post_tran)
        out["head.query_cam"] = cam.int()
        # each proposal samples its own camera's map: gather per camera, then pick
        q_img = torch.stack([bilinear_sample(fpn[c], px, py) for c in range(fpn.shape[0])])  # [Ncam,Cf,P]
        q_img = q_img[cam, :, torch.arange(P, device=cam.device)].T
        out["head.query_feat_img"] = q_img
        q_ib = img_bev[0].reshape(img_bev.shape[1], -1)[:, pidx]
        out["head.query_feat_img_bev"] = q_ib
        f = torch.cat([query, q_img, q_ib], 0)[None]
        for conv in self.fuse_convs:
            f = conv(f)
        out["head.query_fuse_feat"] = f[0]
        res["heatmap"] = heads["heatmap"](f)[0]
        for t, v in res.items():
            out[f"head.res.{t}"] = v

        qhs_all = heat.reshape(ncls, -1)[:, pidx]
        out["head.query_heatmap_score_all"] = qhs_all
        out["head.query_heatmap_score"] = qhs_all[pcls, torch.arange(P, device=pcls.device)]
        scores, labels = (torch.sigmoid(res["heatmap"]) * qhs_all * onehot).max(0)
        dims = torch.exp(res["dim"])
        z_bottom = res["height"][0] - dims[2] * 0.5
        yaw = torch.atan2(res["rot"][0], res["rot"][1])
        boxes = torch.stack([cx, cy, z_bottom, dims[0], dims[1], dims[2], yaw, res["vel"][0], res["vel"][1]], 1)
        out["head.boxes"], out["head.scores"], out["head.labels"] = boxes, scores, labels.int()
        r = torch.tensor(hc["post_center_range"], dtype=boxes.dtype, device=boxes.device)
        keep = ((boxes[:, :3] >= r[:3]) & (boxes[:, :3] <= r[3:])).all(1)
        out["head.keep"] = keep.to(torch.uint8)
        out["final.boxes"], out["final.scores"], out["final.labels"] = boxes[keep], scores[keep], labels[keep].int()
        return out
