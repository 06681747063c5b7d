"""Synthetic frame directories -> the reference model's `inputs` dict and ground-truth tensors, plus a cache.

A frame directory (docs/frame-format.md, src/frame.rs) holds frame.json, points.bin (float32 rows of
`lidar.point_features` values), one PNG per camera and, for synthetic frames, gt.json (src/synth/mod.rs).

- `read_frame(dir, cfg)` builds the model inputs exactly as the engine does (docs/model.md §1): cameras in the
  config's order, the test-time image warp (OpenCV 4.x warpAffine, INTER_LINEAR, constant-0 border, on the
  float32 source; bit-exact with the golden's `inputs/images`), `post_rot = diag(s, s, 1)` with `s` rounded to
  float32 and `post_tran = (-x0, -y0, 0)` (src/calib.rs `test_time_aug`), identity `bda`, per-camera `ego2global`
  (identity where absent).
- `read_gt(dir)` gives the boxes as `(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)` -- the engine's box layout
  (docs/model.md §6.6): the synthetic scene's `center` is the bottom centre, `dx` runs along the heading
  `(cos yaw, sin yaw)` (src/synth/scene.rs), which is what the decode's `dims = exp(dim)`, `z_bottom = height -
  dz/2` and `yaw = atan2(rot0, rot1)` produce.
- `crop_points` drops points that can affect neither the voxelization (strictly inside the range) nor a LiDAR
  depth map (in front of a camera with depth in [d0, d1) and inside its input image), with safety margins, in
  input order; `check_crop` proves it on a frame by comparing the voxels and depth maps computed both ways.
- `write_cache` / `load_cache` store one prepared frame (cropped points, warped images, calibration, boxes) as a
  safetensors file, so training reads ~4 MB instead of decoding PNGs and warping every time.
"""

import json
import math
import os

import cv2
import numpy as np
import torch
from PIL import Image
from safetensors.torch import load_file, save_file


def load_config(path):
    with open(path) as f:
        return json.load(f)


# ----------------------------------------------------------------------------------------------------------
# Calibration and the test-time image warp


def pose_matrix(value):
    """A row-major 4x4 list or nuScenes `{"translation", "rotation": [w, x, y, z]}` -> float64 [4,4] array."""
    if isinstance(value, dict):
        w, x, y, z = np.asarray(value["rotation"], dtype=np.float64) / np.linalg.norm(value["rotation"])
        r = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = value["translation"]
        return m
    return np.asarray(value, dtype=np.float64)


def test_time_aug(cfg):
    """(post_rot [3,3], post_tran [3]) float64 of docs/model.md §1, `s` rounded to float32 as stored."""
    cam = cfg["camera"]
    (h_src, w_src), (h_in, w_in) = cam["src_size_hw"], cam["input_size_hw"]
    s = w_in / w_src + cam["resize_test"]
    w_r, h_r = int(w_src * s), int(h_src * s)
    x0 = int((w_r - w_in) / 2)
    y0 = h_r - h_in
    s = float(np.float32(s))
    return np.diag([s, s, 1.0]), np.array([-x0, -y0, 0.0])


def warp_image(src_hwc, post_rot, post_tran, out_hw):
    """The test-time warp: `pixel_in = post_rot * pixel_src + post_tran` as one OpenCV affine warp of the float32
    source image [H_src, W_src, 3] -> [3, H_in, W_in] float32 (bilinear, 1/32-px positions, zeros outside)."""
    m = np.array([[post_rot[0, 0], post_rot[0, 1], post_tran[0]], [post_rot[1, 0], post_rot[1, 1], post_tran[1]]])
    out = cv2.warpAffine(
        np.ascontiguousarray(src_hwc, dtype=np.float32), m, (out_hw[1], out_hw[0]),
        flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )
    return out.transpose(2, 0, 1)


# ----------------------------------------------------------------------------------------------------------
# Frames and ground truth


def read_frame(frame_dir, cfg):
    """A frame directory -> the model's `inputs` dict (torch-common.md interface), float32 tensors."""
    with open(os.path.join(frame_dir, "frame.json")) as f:
        meta = json.load(f)
    nf = cfg["lidar"]["point_features"]
    raw = np.fromfile(os.path.join(frame_dir, meta["points"]), dtype="<f4")
    if raw.size % nf:
        raise ValueError(f"{frame_dir}: points.bin holds {raw.size} floats, not rows of {nf}")
    points = raw.reshape(-1, nf)

    by_name = {c["name"]: c for c in meta["cameras"]}
    names = cfg["camera"]["names"]
    if sorted(by_name) != sorted(names):
        raise ValueError(f"{frame_dir}: cameras {sorted(by_name)} are not the config's {names}")
    post_rot, post_tran = test_time_aug(cfg)
    in_hw = cfg["camera"]["input_size_hw"]
    src_hw = cfg["camera"]["src_size_hw"]
    images, intrinsics, sensor2ego, ego2global = [], [], [], []
    for name in names:
        c = by_name[name]
        img = np.asarray(Image.open(os.path.join(frame_dir, c["image"])).convert("RGB"), dtype=np.float32)
        if list(img.shape[:2]) != list(src_hw):
            raise ValueError(f"{frame_dir}/{c['image']}: size {img.shape[:2]}, config says {src_hw}")
        images.append(warp_image(img, post_rot, post_tran, in_hw))
        intrinsics.append(np.asarray(c["intrinsics"], dtype=np.float64))
        sensor2ego.append(pose_matrix(c["sensor2ego"]))
        ego2global.append(pose_matrix(c["ego2global"]) if "ego2global" in c else np.eye(4))
    ncam = len(names)
    f32 = lambda a: torch.from_numpy(np.ascontiguousarray(np.asarray(a), dtype=np.float32))
    return {
        "points": f32(points),
        "images": f32(np.stack(images)),
        "intrinsics": f32(np.stack(intrinsics)),
        "sensor2ego": f32(np.stack(sensor2ego)),
        "post_rot": f32(np.stack([post_rot] * ncam)),
        "post_tran": f32(np.stack([post_tran] * ncam)),
        "bda": f32(np.eye(4)),
        "ego2global": f32(np.stack(ego2global)),
    }


def read_gt(frame_dir, cfg=None):
    """gt.json -> {"boxes" [M,9] float32 (x, y, z_bottom, dx, dy, dz, yaw, vx, vy), "labels" [M] int64,
    "num_lidar_pts" [M] int64}. With `cfg`, checks the labels against its classes."""
    with open(os.path.join(frame_dir, "gt.json")) as f:
        boxes = json.load(f)["boxes"]
    if cfg is not None:
        for b in boxes:
            if cfg["classes"][b["label_id"]] != b["label"]:
                raise ValueError(f"{frame_dir}/gt.json: label {b['label']} is not class {b['label_id']}")
    rows = [list(b["center"]) + list(b["size"]) + [b["yaw"]] + list(b["velocity"]) for b in boxes]
    return {
        "boxes": torch.tensor(rows, dtype=torch.float32).reshape(-1, 9),
        "labels": torch.tensor([b["label_id"] for b in boxes], dtype=torch.int64),
        "num_lidar_pts": torch.tensor([b["num_lidar_pts"] for b in boxes], dtype=torch.int64),
    }


# ----------------------------------------------------------------------------------------------------------
# Point cropping (cache only)

# Margins that make the crop a superset of what the model reads: 1 mm around the range (its strict inequalities
# and float32 rounding are far inside that), 2 pixels around each image (the model rounds to the nearest pixel)
# and 5 cm of depth around [d0, d1) -- the kept set only needs to contain the used one.
RANGE_MARGIN = 1e-3
PIXEL_MARGIN = 2.0
DEPTH_MARGIN = 0.05


def crop_mask(inputs, cfg):
    """[N] bool: the points the voxelization or a LiDAR depth map may use (a superset, see the margins)."""
    p = inputs["points"][:, :3].double()
    r = torch.tensor(cfg["lidar"]["point_cloud_range"], dtype=torch.float64)
    keep = ((p > r[:3] - RANGE_MARGIN) & (p < r[3:] + RANGE_MARGIN)).all(1)
    d0, d1, _ = cfg["camera"]["depth_bins"]
    h_in, w_in = cfg["camera"]["input_size_hw"]
    for c in range(inputs["intrinsics"].shape[0]):
        ego2cam = torch.linalg.inv(inputs["sensor2ego"][c].double())
        pc = p @ ego2cam[:3, :3].T + ego2cam[:3, 3]
        depth = pc[:, 2]
        front = depth > 1e-6
        u = pc @ inputs["intrinsics"][c].double().T
        z = torch.where(front, u[:, 2], torch.ones_like(u[:, 2]))
        px = torch.stack([u[:, 0] / z, u[:, 1] / z, torch.ones_like(z)], 1) @ inputs["post_rot"][c].double().T
        px = px + inputs["post_tran"][c].double()
        keep |= (
            front
            & (depth >= d0 - DEPTH_MARGIN) & (depth < d1 + DEPTH_MARGIN)
            & (px[:, 0] > -PIXEL_MARGIN) & (px[:, 0] < w_in - 1 + PIXEL_MARGIN)
            & (px[:, 1] > -PIXEL_MARGIN) & (px[:, 1] < h_in - 1 + PIXEL_MARGIN)
        )
    return keep


def crop_points(inputs, cfg):
    """A copy of `inputs` whose points are only those `crop_mask` keeps, in their input order."""
    out = dict(inputs)
    out["points"] = inputs["points"][crop_mask(inputs, cfg)].contiguous()
    return out


def check_crop(inputs, cfg):
    """Raises unless the cropped points give the same voxels (coords, features, point counts) and the same
    LiDAR depth maps as all points (the model's own voxelizer and depth-map functions)."""
    from .camera import lidar_depth_maps
    from .lidar import voxelize

    cropped = crop_points(inputs, cfg)
    cam = cfg["camera"]
    d = cam["depth_bins"][:2]
    maps = [
        lidar_depth_maps(x["points"], x["intrinsics"], x["sensor2ego"], x["post_rot"], x["post_tran"],
                         cam["input_size_hw"], d)
        for x in (inputs, cropped)
    ]
    if not torch.equal(maps[0], maps[1]):
        raise AssertionError("crop changes a LiDAR depth map")
    vox = [voxelize(x["points"], cfg["lidar"]) for x in (inputs, cropped)]
    for a, b in zip(vox[0], vox[1]):
        same = torch.equal(a, b) if torch.is_tensor(a) else a == b
        if not same:
            raise AssertionError("crop changes the voxelization")
    return inputs["points"].shape[0], cropped["points"].shape[0]


# ----------------------------------------------------------------------------------------------------------
# Cache

INPUT_KEYS = ("points", "images", "intrinsics", "sensor2ego", "post_rot", "post_tran", "bda", "ego2global")


def write_cache(frame_dir, path, cfg):
    """One prepared training frame (cropped inputs and ground truth) -> a safetensors file."""
    inputs = crop_points(read_frame(frame_dir, cfg), cfg)
    gt = read_gt(frame_dir, cfg)
    tensors = {f"inputs/{k}": inputs[k].contiguous() for k in INPUT_KEYS}
    tensors.update({f"gt/{k}": v.contiguous() for k, v in gt.items()})
    tmp = path + ".partial"
    save_file(tensors, tmp, metadata={"frame_dir": os.path.abspath(frame_dir)})
    os.replace(tmp, path)


def load_cache(path):
    """(inputs, gt) from a `write_cache` file."""
    t = load_file(path)
    inputs = {k[len("inputs/"):]: v for k, v in t.items() if k.startswith("inputs/")}
    gt = {k[len("gt/"):]: v for k, v in t.items() if k.startswith("gt/")}
    return inputs, gt


def frame_dirs(root):
    """The frame directories under `root` (those holding a frame.json), sorted by name."""
    return sorted(
        os.path.join(root, d) for d in os.listdir(root) if os.path.isfile(os.path.join(root, d, "frame.json"))
    )


def bev_geometry(cfg):
    """(x_min, y_min, cell size x, cell size y, X, Y) of the head's BEV grid (docs/model.md §0, §6.6)."""
    r = cfg["lidar"]["point_cloud_range"]
    v = cfg["lidar"]["voxel_size"]
    f = cfg["head"]["out_size_factor"]
    nx = int(round((r[3] - r[0]) / v[0])) // f
    ny = int(round((r[4] - r[1]) / v[1])) // f
    return r[0], r[1], v[0] * f, v[1] * f, nx, ny


if __name__ == "__main__":
    # Build the training cache: python -m tools.torch_ref.data FRAMES_DIR CACHE_DIR [--config C] [--check N]
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("frames")
    ap.add_argument("cache")
    ap.add_argument("--config", default="configs/bevdilation-tiny.json")
    ap.add_argument("--check", type=int, default=0, help="prove the crop on the first N frames")
    ap.add_argument("--delete-frames", action="store_true", help="remove each frame dir once cached")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(args.config)
    os.makedirs(args.cache, exist_ok=True)
    for i, d in enumerate(frame_dirs(args.frames)):
        if i < args.check:
            n, m = check_crop(read_frame(d, cfg), cfg)
            print(f"{d}: crop keeps {m} of {n} points, voxels and depth maps unchanged")
        out = os.path.join(args.cache, os.path.basename(d) + ".safetensors")
        if not os.path.exists(out):
            write_cache(d, out, cfg)
        if args.delete_frames:
            import shutil

            shutil.rmtree(d)
