"""Generate a golden case for the engine's parity tests: a synthetic frame, random weights under the official
names, and every named intermediate of `BEVDilation` (eval mode), in the layout of tests/data/golden
(weights/…, inputs/…, expected/…), plus a sidecar JSON describing the case and its safety margins.

  python -m tools.torch_ref.make_golden --seed 7 --out tests/data/tiny-seed7-ego.safetensors \\
      [--config configs/bevdilation-tiny.json] [--no-src-images] [--ego-motion 0.5] [--density 0.5] \\
      [--fg-fraction 0.3] [--weight-dtype f16]

The weights are scaled so that every branch matters: BN running statistics are calibrated on the frame's own
activations (then perturbed), the foreground-logit bias is placed in a gap of the logits so that a real fraction
of cells passes the threshold, layer-scale gammas are O(1), the Mamba step sizes are in the range where the scan
carries state across many voxels, the DCN offsets are O(1 px). Inputs are cleaned of ties (see REFERENCE.md,
"Generating a case"). With --weight-dtype f16 the weights are rounded to float16 as soon as they are drawn or
calibrated, so the expected tensors are exactly f32 inference with the widened f16 weights; BN running
statistics stay f32.
"""

import argparse
import json
import math
import os
import re
import time

import numpy as np
import torch
import torch.nn as nn
from safetensors.torch import save_file

from .camera import camera_sizes, sensor2keyego
from .check_golden import reading_differences
from .data import load_config, test_time_aug, warp_image
from .model import BEVDilation
from .paths import DATA, REPO

NAMES = {"bevdilation-tiny": str(DATA / "weights" / "names-tiny.txt"),
         "bevdilation-nuscenes": str(DATA / "weights" / "names-nuscenes.txt")}
CLASS_SIZES = {  # (l, w, h) means of a few nuScenes classes
    "car": (4.6, 1.9, 1.7),
    "pedestrian": (0.7, 0.7, 1.75),
    "bicycle": (1.7, 0.6, 1.3),
    "motorcycle": (2.1, 0.8, 1.5),
    "barrier": (0.5, 2.5, 1.0),
    "traffic_cone": (0.4, 0.4, 1.0),
}


# ---------------------------------------------------------------------------------------------------------------
# scene


GROUND_Z = -1.8
EDGE_TOL = 1e-3  # voxel units
PIX_TOL = 1e-3  # px, distance of a projected point from a rounding boundary
DEPTH_TIE = 1e-3  # m, nearest-depth uniqueness per pixel
FRUSTUM_TOL = 1e-5  # BEV cell units


# ---------------------------------------------------------------------------------------------------------------
# scene


def make_rig(cfg, rng):
    """Intrinsics at source size, camera-to-ego poses; post_rot/post_tran of the test-time crop."""
    hs, ws = cfg["camera"]["src_size_hw"]
    n = len(cfg["camera"]["names"])
    K, S2E = [], []
    for c in range(n):
        f = ws * 0.45 * (1 + 0.05 * rng.standard_normal())
        K.append([[f, 0, ws / 2 + rng.uniform(-3, 3)], [0, f, hs / 2 + rng.uniform(-3, 3)], [0, 0, 1]])
        yaw = 2 * math.pi * c / n + rng.uniform(-0.05, 0.05)  # front, back, ...
        pitch = rng.uniform(-0.03, 0.03)
        # camera axes in the ego frame: z forward, x right, y down
        fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
        right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        down = np.cross(fwd, right)
        T = np.eye(4)
        T[:3, :3] = np.stack([right, down, fwd], 1)
        T[:3, 3] = [1.0 * math.cos(yaw) + rng.uniform(-0.1, 0.1), 0.5 * math.sin(yaw), 1.6 + rng.uniform(-0.05, 0.05)]
        S2E.append(T)
    K = torch.tensor(K, dtype=torch.float32)
    S2E = torch.tensor(np.array(S2E), dtype=torch.float32)
    prot, ptran = (torch.tensor(a, dtype=torch.float32) for a in test_time_aug(cfg))
    return K, S2E, prot.expand(n, 3, 3).clone(), ptran.expand(n, 3).clone()


def make_ego_poses(rng, n, motion):
    """ego2global per camera: a random global pose for the key (first) camera, then small ego motion (up to
    `motion` m and motion/10 rad of yaw) for the others, as between the camera timestamps of one frame."""
    def pose(yaw, t):
        T = np.eye(4)
        T[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
        T[:3, 3] = t
        return T

    if motion <= 0:
        return torch.eye(4).expand(n, 4, 4).clone()
    yaw0, t0 = rng.uniform(-math.pi, math.pi), np.array([rng.uniform(-500, 500), rng.uniform(-500, 500), 0.0])
    key = pose(yaw0, t0)
    out = [key]
    for _ in range(1, n):
        d = pose(rng.uniform(-motion / 10, motion / 10), [rng.uniform(-motion, motion), rng.uniform(-motion, motion), 0.0])
        out.append(key @ d)
    return torch.tensor(np.array(out), dtype=torch.float32)


def frustum_edge_count(cfg, K, S2E, prot, ptran):
    """Frustum points within FRUSTUM_TOL cell of a BEV cell edge (float64 geometry; S2E = sensor2keyego)."""
    dv = camera_sizes(cfg)
    cam = cfg["camera"]
    h_in, w_in = cam["input_size_hw"]
    D, h, w = dv["D"], dv["h"], dv["w"]
    d0, d1, ds = cam["depth_bins"]
    g = cam["bev_grid"]
    lower = np.array([g["x"][0], g["y"][0], g["z"][0]])
    interval = np.array([g["x"][2], g["y"][2], g["z"][2]])
    dd, vv, uu = np.meshgrid(np.arange(d0, d1, ds), np.linspace(0, h_in - 1, h), np.linspace(0, w_in - 1, w), indexing="ij")
    fr = np.stack([uu, vv, dd], -1).reshape(-1, 3)
    bad = 0
    for c in range(K.shape[0]):
        q = (fr - ptran[c].double().numpy()) @ np.linalg.inv(prot[c].double().numpy()).T
        q = np.concatenate([q[:, :2] * q[:, 2:3], q[:, 2:3]], 1)
        T = S2E[c].double().numpy()
        e = q @ (T[:3, :3] @ np.linalg.inv(K[c].double().numpy())).T + T[:3, 3]
        t = (e - lower) / interval
        dist = np.abs(t - np.round(t))
        bad += int((dist < FRUSTUM_TOL).any(1).sum())
    return bad


def box_surface_points(rng, cx, cy, l, w, h, yaw, n):
    """n points on the 4 vertical faces and the top of a box standing on the ground."""
    pts = []
    areas = np.array([l * h, w * h, l * h, w * h, l * w])
    face = rng.choice(5, size=n, p=areas / areas.sum())
    a, b = rng.uniform(-0.5, 0.5, n), rng.uniform(0, 1, n)
    lx = np.where(face == 0, a * l, np.where(face == 1, l / 2, np.where(face == 2, a * l, np.where(face == 3, -l / 2, a * l))))
    ly = np.where(face == 0, w / 2, np.where(face == 1, a * w, np.where(face == 2, -w / 2, np.where(face == 3, a * w, (b - 0.5) * w))))
    lz = np.where(face == 4, h, b * h)
    cs, sn = math.cos(yaw), math.sin(yaw)
    x = cx + cs * lx - sn * ly
    y = cy + sn * lx + cs * ly
    z = GROUND_Z + lz
    pts = np.stack([x, y, z], 1)
    return pts


def make_points(cfg, rng, density=1.0):
    pcr = cfg["lidar"]["point_cloud_range"]
    half = pcr[3]
    objects = []
    classes = list(CLASS_SIZES)
    n_obj = int(rng.integers(4, 7))
    while len(objects) < n_obj:
        cls = classes[int(rng.integers(len(classes)))]
        l, w, h = (s * rng.uniform(0.9, 1.1) for s in CLASS_SIZES[cls])
        cx, cy = rng.uniform(-0.8 * half, 0.8 * half, 2)
        if math.hypot(cx, cy) < 2.5 or any(math.hypot(cx - o["x"], cy - o["y"]) < 3.5 for o in objects):
            continue
        objects.append(dict(cls=cls, x=float(cx), y=float(cy), z=GROUND_Z, l=float(l), w=float(w), h=float(h), yaw=float(rng.uniform(-math.pi, math.pi))))
    parts = []
    # ground as LiDAR rings (some beyond the range), with a few occluded azimuth sectors so that part of the BEV
    # stays empty (room for the SVDB dilation)
    radii = [2.2, 3.4, 5.2, 7.8, 11.5, 16.0]
    gaps = rng.uniform(-math.pi, math.pi, 3)
    for r0 in radii:
        n = int(90 * r0 * density)
        th = rng.uniform(-math.pi, math.pi, n)
        ang = np.abs((th[:, None] - gaps[None, :] + math.pi) % (2 * math.pi) - math.pi)
        th = th[(ang > 0.45).all(1)]
        r = r0 + 0.05 * rng.standard_normal(len(th))
        parts.append(np.stack([r * np.cos(th), r * np.sin(th), GROUND_Z + 0.03 * rng.standard_normal(len(th))], 1))
    for o in objects:
        n = int((120 * o["l"] * o["h"] + 60) * density)
        parts.append(box_surface_points(rng, o["x"], o["y"], o["l"], o["w"], o["h"], o["yaw"], n))
    # a few far and high points (out of range in x/y and in z)
    parts.append(np.stack([rng.uniform(-2 * half, 2 * half, 60), rng.uniform(-2 * half, 2 * half, 60), rng.uniform(-4, 7, 60)], 1))
    xyz = np.concatenate(parts)
    n = len(xyz)
    intensity = rng.uniform(0, 255, n).round()
    lag = rng.choice(np.arange(10) * 0.05, n)
    pts = np.concatenate([xyz, intensity[:, None], lag[:, None]], 1).astype(np.float32)
    pts = pts[rng.permutation(n)]
    return torch.from_numpy(pts), objects


def clean_points(cfg, pts, K, S2E, prot, ptran):
    """Drop points that would make a result depend on a tie (see module docstring); returns (points, report)."""
    lid = cfg["lidar"]
    pcr = torch.tensor(lid["point_cloud_range"], dtype=torch.float64)
    vs = torch.tensor(lid["voxel_size"], dtype=torch.float64)
    rep = {}
    t = (pts[:, :3].double() - pcr[:3]) / vs
    near_edge = ((t - torch.round(t)).abs() < EDGE_TOL).any(1)
    pts = pts[~near_edge]
    rep["dropped_voxel_edge"] = int(near_edge.sum())
    # voxel overflow: keep the first max_points of each in-range voxel
    inside = ((pts[:, :3] > pcr[:3].float()) & (pts[:, :3] < pcr[3:].float())).all(1)
    v = torch.floor((pts[:, :3].double() - pcr[:3]) / vs).long()
    key = (v[:, 2] * 100000 + v[:, 1]) * 100000 + v[:, 0]
    seen, keep = {}, torch.ones(len(pts), dtype=torch.bool)
    for i in range(len(pts)):
        if not inside[i]:
            continue
        k = int(key[i])
        seen[k] = seen.get(k, 0) + 1
        if seen[k] > lid["max_points_per_voxel"]:
            keep[i] = False
    rep["dropped_voxel_overflow"] = int((~keep).sum())
    pts = pts[keep]
    # depth maps: unique nearest point per pixel, no point on a rounding boundary or a depth-range bound
    h_in, w_in = cfg["camera"]["input_size_hw"]
    d0, d1, _ = cfg["camera"]["depth_bins"]
    dropped_depth = 0
    while True:
        drop = torch.zeros(len(pts), dtype=torch.bool)
        for c in range(K.shape[0]):
            e2c = torch.linalg.inv(S2E[c].double())
            pc = pts[:, :3].double() @ e2c[:3, :3].T + e2c[:3, 3]
            u = pc @ K[c].double().T
            uv = torch.stack([u[:, 0] / u[:, 2], u[:, 1] / u[:, 2], u[:, 2]], 1) @ prot[c].double().T + ptran[c].double()
            frac = uv[:, :2] - torch.floor(uv[:, :2])
            onhalf = ((frac - 0.5).abs() < PIX_TOL).any(1)
            dep = uv[:, 2]
            onbound = ((dep - d0).abs() < 1e-4) | ((dep - d1).abs() < 1e-4)
            col, row = torch.round(uv[:, 0]).long(), torch.round(uv[:, 1]).long()
            vis = (dep >= d0 - 1e-3) & (dep < d1 + 1e-3) & (col >= -1) & (col <= w_in) & (row >= -1) & (row <= h_in)
            drop |= vis & (onhalf | onbound)
            ok = (dep >= d0) & (dep < d1) & (col >= 0) & (col < w_in) & (row >= 0) & (row < h_in)
            pix = torch.where(ok, row * w_in + col, torch.full_like(row, -1))
            order = torch.argsort(dep)
            best = {}
            for i in order.tolist():
                if pix[i] < 0:
                    continue
                pk = int(pix[i])
                if pk in best:
                    if dep[i] - best[pk] < DEPTH_TIE:
                        drop[i] = True
                else:
                    best[pk] = float(dep[i])
        if not drop.any():
            break
        dropped_depth += int(drop.sum())
        pts = pts[~drop]
    rep["dropped_depth_ambiguity"] = dropped_depth
    return pts, rep


def make_src_images(cfg, rng, n):
    hs, ws = cfg["camera"]["src_size_hw"]
    yy, xx = np.meshgrid(np.arange(hs), np.arange(ws), indexing="ij")
    ims = []
    for c in range(n):
        ch = []
        for k in range(3):
            px, py, ph = rng.uniform(15, 60), rng.uniform(10, 40), rng.uniform(0, 2 * math.pi)
            v = 127 + 55 * np.sin(2 * math.pi * xx / px + ph) + 45 * np.cos(2 * math.pi * yy / py - ph)
            v += 25 * (((xx // 16) + (yy // 16)) % 2) * (1 if k == c % 3 else -1)
            v = np.where(yy > hs * 0.55, v * 0.6 + 30, v)  # "ground"
            ch.append(v)
        im = np.stack(ch)
        for _ in range(4):  # a few flat rectangles
            x0, y0 = int(rng.integers(0, ws - 40)), int(rng.integers(0, hs - 30))
            im[:, y0 : y0 + int(rng.integers(10, 30)), x0 : x0 + int(rng.integers(15, 40))] = rng.integers(0, 256, 3)[:, None, None]
        ims.append(np.clip(np.round(im), 0, 255))
    return torch.tensor(np.array(ims), dtype=torch.float32)


# ---------------------------------------------------------------------------------------------------------------
# weights


def read_names(path):
    out = []
    for line in open(path):
        k, shape, dtype = line.rstrip("\n").split("\t")
        out.append((k, json.loads(shape), dtype))
    return out


def init_weights(cfg, names, rng):
    keys = {k for k, _, _ in names}
    W = {}
    g = torch.Generator().manual_seed(int(rng.integers(2**31)))

    def randn(*shape):
        return torch.randn(*shape, generator=g)

    def unif(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand(*shape, generator=g)

    m = cfg["svdb"]["mamba"]
    for k, shape, dtype in names:
        pre, leaf = k.rsplit(".", 1)
        is_bn = pre + ".running_mean" in keys
        if dtype == "int64":
            W[k] = torch.tensor(0, dtype=torch.int64)
        elif leaf == "running_mean":
            W[k] = torch.zeros(shape)
        elif leaf == "running_var":
            W[k] = torch.ones(shape)
        elif is_bn and leaf == "weight":
            W[k] = unif(0.6, 1.4, *shape)
        elif is_bn and leaf == "bias":
            W[k] = 0.3 * randn(*shape)
        elif leaf in ("gamma1", "gamma2"):
            W[k] = unif(0.3, 1.0, *shape)
        elif leaf == "A_log":
            W[k] = torch.log(torch.arange(1, shape[1] + 1, dtype=torch.float32)).repeat(shape[0], 1) + 0.1 * randn(*shape)
        elif leaf == "D":
            W[k] = 1 + 0.2 * randn(*shape)
        elif k.endswith("dt_proj.bias"):
            dt = torch.exp(unif(math.log(0.02), math.log(0.5), *shape))
            W[k] = dt + torch.log(-torch.expm1(-dt))  # inverse softplus
        elif k.endswith("add_features"):
            W[k] = randn(*shape)
        elif len(shape) == 1 and leaf == "weight":  # LayerNorm / RMSNorm
            W[k] = unif(0.7, 1.3, *shape)
        elif len(shape) == 1 and leaf == "bias":
            W[k] = 0.1 * randn(*shape)
        else:
            if len(shape) == 4 and re.search(r"(img_layer\.decoder|lidar_decoder)\.\d+\.0\.weight$", k):
                fan_in = shape[0]  # ConvTranspose2d [in,out,k,k] with kernel = stride: one tap per input channel
            else:
                fan_in = int(np.prod(shape[1:]))
            gain = math.sqrt(2.0) if len(shape) > 2 else 1.0
            W[k] = gain / math.sqrt(fan_in) * randn(*shape)
            if k.endswith("dcn.offset.weight"):
                W[k] *= 0.7
    # bias of the heads' last layers: plausible boxes
    hp = "pts_bbox_head.prediction_heads.0"
    W[hp + ".center.1.weight"] *= 0.3
    W[hp + ".center.1.bias"] = torch.zeros(2)
    W[hp + ".height.1.bias"] = torch.tensor([-1.0])
    W[hp + ".dim.1.weight"] *= 0.3
    W[hp + ".dim.1.bias"] = torch.tensor([math.log(2.0), math.log(1.2), math.log(1.5)])
    W[hp + ".vel.1.weight"] *= 0.3
    for k in list(W):
        if W[k].dtype == torch.float32:
            W[k] = W[k].contiguous()
    return W


class Calibrator:
    """While attached, every BatchNorm's running mean/var are set, just before it runs, from the statistics of its
    own input (the active sites of a sparse map: its feature rows), perturbed by a fixed per-module draw
    (mean + 0.2 std N(0,1), var x U(0.7,1.4)), so activations stay O(1) while the BN still shifts and scales."""

    def __init__(self, model, rng):
        self.noise, self.rng = {}, rng
        self.handles = [m.register_forward_pre_hook(self.hook(name)) for name, m in model.named_modules()
                        if isinstance(m, nn.modules.batchnorm._BatchNorm)]

    def hook(self, name):
        def run(module, args):
            x = args[0]
            xc = x.movedim(1, 0).reshape(x.shape[1], -1)  # torch BN: channels on dim 1
            if xc.shape[1] < 2:
                return
            mean, var = xc.double().mean(1), xc.double().var(1, unbiased=False)
            if name not in self.noise:
                self.noise[name] = (self.rng.standard_normal(xc.shape[0]), self.rng.uniform(0.7, 1.4, xc.shape[0]))
            nm, nv = self.noise[name]
            module.running_mean.copy_(mean + 0.2 * var.sqrt() * torch.from_numpy(nm))
            module.running_var.copy_(var * torch.from_numpy(nv) + 1e-4)
        return run

    def detach(self):
        for h in self.handles:
            h.remove()


# BN running statistics stay f32 in an f16 case: they are data-calibrated (the first LiDAR BN sees raw intensities,
# variances ~1e3, where f16 keeps 3 significant digits), they are 1 % of the bytes, and checkpoints
# trained in mixed precision keep them in f32 too (the file then also exercises a loader that mixes dtypes).
F32_LEAVES = ("running_mean", "running_var")


def keeps_f32(key):
    return key.rsplit(".", 1)[1] in F32_LEAVES


def round_weights(d, dtype, keys=None):
    """Round the float weights (all, or `keys`) of a state_dict to the storage dtype's grid, in place (so also in
    the model the state_dict came from; values stay f32 tensors)."""
    if dtype == torch.float32:
        return
    for k in keys if keys is not None else list(d):
        v = d[k]
        if v.is_floating_point() and not keeps_f32(k):
            r = v.to(dtype).float()
            if not torch.isfinite(r).all():
                raise ValueError(f"{k}: out of {dtype} range (max |w| {float(v.abs().max()):.3g})")
            v.copy_(r)


def logit(p):
    return math.log(p / (1 - p))


# ---------------------------------------------------------------------------------------------------------------
# margins


def margins(cfg, out, cam_costs=None):
    hc = cfg["head"]
    P = hc["num_proposals"]
    thr = logit(float(np.float32(cfg["svdb"]["fg_threshold"])))
    lg = out["svdb.fg_logits"].double()
    d = {}
    d["fg_fraction"] = float(out["svdb.fg_mask"].float().mean())
    d["fg_min_logit_margin"] = float((lg - thr).abs().min())
    d["svdb_num_added"] = int(out["svdb.num_added"])
    d["num_voxels"] = int(out["lidar.voxel_coords"].shape[0])
    d["num_bev_sites_lidar"] = int(out["lidar.encoder_bev_coords"].shape[0])
    d["num_bev_sites_svdb"] = int(out["svdb.coords"].shape[0])
    flat = out["head.heatmap_nms_flat"].double()
    s = torch.sort(flat, descending=True).values[: P + 1]
    gaps = s[:-1] - s[1:]
    d["proposal_score_min"] = float(s[P - 1])
    d["proposal_min_gap_topP+1"] = float(gaps.min())
    d["proposal_min_rel_gap"] = float((gaps / s[1:].clamp(min=1e-30)).min())
    # local-max margin of every suppressible candidate that could enter the top P
    H = torch.sigmoid(out["head.dense_heatmap"].double())
    k = hc["nms_kernel"]
    pad = k // 2
    nb = torch.full_like(H, -1.0)
    Hp = torch.nn.functional.pad(H[None], (pad, pad, pad, pad), value=-1.0)[0]
    for dy in range(k):
        for dx in range(k):
            if dy == pad and dx == pad:
                continue
            nb = torch.maximum(nb, Hp[:, dy : dy + H.shape[1], dx : dx + H.shape[2]])
    cand = H >= s[P - 1]
    cand[hc["nms_skip_classes"]] = False
    cand[:, :pad] = cand[:, -pad:] = False
    cand[:, :, :pad] = cand[:, :, -pad:] = False
    rel = ((H - nb).abs() / H)[cand]
    d["nms_min_rel_margin_candidates"] = float(rel.min()) if rel.numel() else None
    if cam_costs is not None:
        srt = torch.sort(cam_costs, 0).values
        d["head_camera_select_min_gap_px"] = float((srt[1] - srt[0]).min()) if cam_costs.shape[0] > 1 else None
    b = out["head.boxes"].double()
    r = torch.tensor(hc["post_center_range"], dtype=torch.float64)
    m = torch.minimum(b[:, :3] - r[:3], r[3:] - b[:, :3])
    d["post_center_range_min_margin"] = float(m.abs().min())
    d["num_final_boxes"] = int(out["final.boxes"].shape[0])
    return d


def camera_costs(cfg, out, inputs):
    """|u_x*valid - K[0,2]| per camera and proposal (as in §6.4), for the camera-selection margin."""
    lid, hc = cfg["lidar"], cfg["head"]
    c = out["head.res.center"]
    cx = c[0] * hc["out_size_factor"] * lid["voxel_size"][0] + lid["point_cloud_range"][0]
    cy = c[1] * hc["out_size_factor"] * lid["voxel_size"][1] + lid["point_cloud_range"][1]
    pts = torch.stack([cx, cy, out["head.res.height"][0]], 1)
    res = []
    s2k = sensor2keyego(inputs["sensor2ego"], inputs["ego2global"])
    for k in range(inputs["intrinsics"].shape[0]):
        e2c = torch.linalg.inv(s2k[k])
        pc = pts @ e2c[:3, :3].T + e2c[:3, 3]
        u = (pc / pc[:, 2:3]) @ inputs["intrinsics"][k].T
        res.append(torch.abs(u[:, 0] * (pc[:, 2] > 0.5) - inputs["intrinsics"][k, 0, 2]))
    return torch.stack(res)


# ---------------------------------------------------------------------------------------------------------------


def make_inputs(cfg, rng, a):
    """The synthetic frame: rig (re-drawn until no LSS frustum point lies near a BEV cell edge), points cleaned of
    ties, source images and their test-time warp. Returns (inputs, objects, cleanup report, rig draws)."""
    ncam = len(cfg["camera"]["names"])
    for rig_draw in range(1, 50):
        K, S2E, prot, ptran = make_rig(cfg, rng)
        E2G = make_ego_poses(rng, ncam, a.ego_motion)
        if frustum_edge_count(cfg, K, sensor2keyego(S2E, E2G), prot, ptran) == 0:
            break
    pts, objects = make_points(cfg, rng, a.density)
    n_raw = len(pts)
    pts, cleanup = clean_points(cfg, pts, K, S2E, prot, ptran)
    cleanup.update(points_raw=n_raw, points_final=len(pts))
    src = make_src_images(cfg, rng, ncam)
    post_rot, post_tran = test_time_aug(cfg)
    # contiguous: a channels-last view gives the convolutions another summation order (~1e-6 against a file reload)
    hw = cfg["camera"]["input_size_hw"]
    images = np.ascontiguousarray([warp_image(im.permute(1, 2, 0).numpy(), post_rot, post_tran, hw) for im in src])
    inputs = dict(points=pts, src_images=src, images=torch.from_numpy(images), intrinsics=K, sensor2ego=S2E,
                  post_rot=prot, post_tran=ptran, bda=torch.eye(4), ego2global=E2G)
    return inputs, objects, cleanup, rig_draw


def model_inputs(inputs):
    return {k: v for k, v in inputs.items() if k != "src_images"}


@torch.no_grad()
def calibrate(model, cfg, inputs, rng, fg_fraction, wdt):
    """Draw weights, calibrate them on the frame (module docstring), re-draw until every margin is safe.
    Returns (outputs of the final eval forward, margins, calibration numbers, draws)."""
    names = read_names(NAMES[cfg["name"]])
    x = model_inputs(inputs)
    sd = model.state_dict()  # shares storage with the model: in-place edits change it
    thr = logit(float(np.float32(cfg["svdb"]["fg_threshold"])))
    calib = {}
    for wdraw in range(1, 20):
        model.load_state_dict(init_weights(cfg, names, rng), strict=True)
        round_weights(sd, wdt)
        hook = Calibrator(model, rng)
        out = model(x)
        # foreground bias: threshold in the widest logit gap near the wanted fraction
        lg = torch.sort(out["svdb.fg_logits"].reshape(-1).double(), descending=True).values
        n = len(lg)
        lo, hi = max(1, int(n * fg_fraction * 0.6)), min(n - 1, int(n * fg_fraction * 1.4))
        gaps = lg[lo - 1:hi - 1] - lg[lo:hi]
        j = int(torch.argmax(gaps)) + lo  # cells [0, j) pass
        mid = float((lg[j - 1] + lg[j]) / 2)
        fgb = "pts_middle_encoder.SVDB.fg_pred.3.bias"
        sd[fgb] += thr - mid
        round_weights(sd, wdt, [fgb])
        calib["fg_gap_logit"] = float(gaps.max())
        # recalibrate downstream with the final mask, then scale the dense heatmap logits
        out = model(x)
        hm = out["head.dense_heatmap"]
        scale = 1.5 / float(hm.std())
        hp = "pts_bbox_head.heatmap_head.1"
        sd[hp + ".weight"] *= scale
        sd[hp + ".bias"].copy_(sd[hp + ".bias"] * scale - float(hm.mean()) * scale - 4.5)
        round_weights(sd, wdt, [hp + ".weight", hp + ".bias"])
        calib["heatmap_logit_scale"] = scale
        model(x)  # calibrates the query heads on the final proposals
        hook.detach()
        out = model(x)
        diag = margins(cfg, out, camera_costs(cfg, out, inputs))
        ok = (diag["fg_min_logit_margin"] > 1e-3 and diag["proposal_min_rel_gap"] > 1e-4
              and (diag["nms_min_rel_margin_candidates"] or 1) > 1e-4
              and (diag.get("head_camera_select_min_gap_px") or 1) > 1e-2)
        if ok:
            return out, diag, calib, wdraw
        print(f"weight draw {wdraw}: margins too small, re-drawing: {diag}")
    raise RuntimeError("no weight draw with safe margins in 19 tries")


def weight_tensors(model, wdt):
    """weights/* of the file: the storage dtype, each value checked to widen back to the one the forward used."""
    tensors = {}
    for k, v in model.state_dict().items():
        if v.is_floating_point() and not keeps_f32(k) and wdt != torch.float32:
            stored = v.to(wdt)
            assert torch.equal(stored.float(), v), f"{k} was not rounded before the forward pass"
            v = stored
        tensors["weights/" + k] = v.clone().contiguous()
    return tensors


def weight_stats(tensors, a, wdt):
    fw = [v for k, v in tensors.items() if k.startswith("weights/") and v.is_floating_point() and not keeps_f32(k)]
    return dict(
        dtype=a.weight_dtype, f32_kept=list(F32_LEAVES), num_batches_tracked="int64 0-dim (0)",
        max_abs=float(max(float(v.float().abs().max()) for v in fw)),
        zeros=int(sum(int((v == 0).sum()) for v in fw)),
        f16_subnormal=int(sum(int(((v != 0) & (v.float().abs() < 2.0 ** -14)).sum()) for v in fw))
        if wdt == torch.float16 else 0)


def ego_motion_stats(E2G):
    E = E2G.double()
    rel = [torch.linalg.inv(E[0]) @ E[i] for i in range(1, len(E))]
    return dict(
        max_translation_m=float(max((r[:3, 3].norm() for r in rel), default=0.0)),
        max_yaw_rad=float(max((abs(math.atan2(float(r[1, 0]), float(r[0, 0]))) for r in rel), default=0.0)),
        key_pose_translation_m=[float(x) for x in E[0, :3, 3]])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(REPO / "configs" / "bevdilation-tiny.json"))
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", required=True)
    ap.add_argument("--no-src-images", action="store_true", help="omit inputs/src_images (0.9 MB at the tiny size)")
    ap.add_argument("--ego-motion", type=float, default=0.0,
                    help="non-identity per-camera ego2global: up to this many metres of motion between the key camera "
                    "and the others (0: identity poses, as the shared golden)")
    ap.add_argument("--fg-fraction", type=float, default=0.3, help="wanted fraction of BEV cells over the threshold")
    ap.add_argument("--density", type=float, default=1.0,
                    help="scale of the LiDAR point counts (ground rings, objects)")
    ap.add_argument("--weight-dtype", choices=["f16", "f32"], default="f16",
                    help="storage dtype of the weights (BN running statistics always f32)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    t0 = time.time()
    cfg = load_config(a.config)
    rng = np.random.default_rng(a.seed)
    inputs, objects, cleanup, rig_draw = make_inputs(cfg, rng, a)
    t_scene = time.time() - t0

    wdt = {"f16": torch.float16, "f32": torch.float32}[a.weight_dtype]
    model = BEVDilation(cfg).eval()
    out, diag, calib, wdraw = calibrate(model, cfg, inputs, rng, a.fg_fraction, wdt)
    t_total = time.time() - t0

    tensors = weight_tensors(model, wdt)
    for k, v in inputs.items():
        if not (k == "src_images" and a.no_src_images):
            tensors["inputs/" + k] = v.clone().contiguous()
    for k, v in out.items():
        tensors["expected/" + k] = v.detach().clone().contiguous()
    # the readings this case must tell apart from the code's (README: head image sampling through sensor2keyego)
    readings = reading_differences(model, model_inputs(inputs), out)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    save_file(tensors, a.out)

    S2K = sensor2keyego(inputs["sensor2ego"], inputs["ego2global"])
    diag.update(
        calibration=calib, cleanup=cleanup, rig_draws=rig_draw, weight_draws=wdraw,
        voxel_overflow_points=int(out["lidar.points_in_range"]) - int(out["lidar.voxel_num_points"].sum()),
        **{"lss_frustum_points_within_1e-5_of_cell_edge": frustum_edge_count(
            cfg, inputs["intrinsics"], S2K, inputs["post_rot"], inputs["post_tran"])},
        ego_motion_m=a.ego_motion, density=a.density, weights=weight_stats(tensors, a, wdt),
        ego_motion=ego_motion_stats(inputs["ego2global"]),
        alternative_readings=dict(
            note="expected names where the alternative reading's result differs from this case's (floats: max rel "
            "error to the tensor's max magnitude, above 1e-4; integers: mismatching entries; 'shape': different "
            "size); identity_ego2global: ego2global replaced by identity; head_through_sensor2ego: the head "
            "projects the proposals with inverse(sensor2ego) (a documented reading of the original) instead of sensor2keyego "
            "(the code)", **readings),
        points_in_range=int(out["lidar.points_in_range"]))
    ncam = inputs["images"].shape[0]
    side = dict(
        config=cfg["name"], config_file=os.path.basename(a.config), seed=a.seed,
        generator="tools/torch_ref/make_golden.py",
        description=f"synthetic frame: {len(objects)} box objects on a ground plane, {cleanup['points_final']} LiDAR "
        f"points after ambiguity cleanup, {ncam} synthetic pattern images (src {tuple(cfg['camera']['src_size_hw'])} "
        f"-> test-time resize/crop {tuple(cfg['camera']['input_size_hw'])}); random seeded weights with "
        f"data-calibrated BN statistics, stored as {a.weight_dtype} (BN running statistics f32); "
        + (f"per-camera ego2global up to {a.ego_motion} m / {a.ego_motion / 10} rad from the key camera's"
           if a.ego_motion > 0 else "identity ego2global"),
        objects=objects,
        tensor_counts={p: sum(k.startswith(p + "/") for k in tensors) for p in ("weights", "inputs", "expected")},
        file_bytes=os.path.getsize(a.out),
        timing_s=dict(scene=round(t_scene, 2), total=round(t_total, 2)),
        torch=torch.__version__, diagnostics=diag,
        expected_keys=sorted(k[len("expected/"):] for k in tensors if k.startswith("expected/")))
    with open(os.path.splitext(a.out)[0] + ".json", "w") as f:
        json.dump(side, f, indent=1)
    print(json.dumps(diag, indent=1))
    print(f"wrote {a.out} ({os.path.getsize(a.out)} bytes) in {t_total:.1f} s")


if __name__ == "__main__":
    main()
