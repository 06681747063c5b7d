"""Tests of the training-side code (data.py, losses.py, predict.py) on hand-made cases and the golden file.

    python -m tools.torch_ref.tests_train [--frame data/heldout/000000]

Exits non-zero on any failure. The optional frame (a synthetic frame directory, e.g. one written by
`bevdilation synth --out data/heldout`; data/ is any scratch folder outside git) adds the crop proof there.
"""

import argparse
import json
import math
import sys

import numpy as np
import torch
from safetensors.torch import load_file

from . import data, losses
from .paths import DATA, REPO
from .predict import detections_json

GOLDEN = str(DATA / "golden" / "tiny-seed100.safetensors")
CONFIG = str(REPO / "configs" / "bevdilation-tiny.json")
FAILURES = []


def check(name, ok, detail=""):
    print(f"{'ok  ' if ok else 'FAIL'} {name} {detail}")
    if not ok:
        FAILURES.append(name)


def test_warp_and_aug(cfg):
    g = load_file(GOLDEN)
    post_rot, post_tran = data.test_time_aug(cfg)
    check("post_rot == golden", torch.equal(torch.tensor(post_rot, dtype=torch.float32), g["inputs/post_rot"][0]))
    check("post_tran == golden", torch.equal(torch.tensor(post_tran, dtype=torch.float32), g["inputs/post_tran"][0]))
    warped = np.stack([data.warp_image(im.permute(1, 2, 0).numpy(), post_rot, post_tran, cfg["camera"]["input_size_hw"])
                       for im in g["inputs/src_images"]])
    diff = np.abs(warped - g["inputs/images"].numpy()).max()
    check("cv2 warp bit-exact on the golden", diff == 0, f"(max abs {diff})")


def decode(enc, cfg):
    """§6.6's decode of an encoded [M,10] row (the engine's formula), to check encode_boxes inverts it."""
    x0, y0, cx, cy, _, _ = data.bev_geometry(cfg)
    dims = enc[:, 3:6].exp()
    return torch.stack([enc[:, 0] * cx + x0, enc[:, 1] * cy + y0, enc[:, 2] - dims[:, 2] / 2, dims[:, 0],
                        dims[:, 1], dims[:, 2], torch.atan2(enc[:, 6], enc[:, 7]), enc[:, 8], enc[:, 9]], 1)


def test_encoding(cfg):
    boxes = torch.tensor([[1.0, -2.0, 0.0, 4.6, 1.9, 1.7, 2.5, 3.0, -1.0],
                          [-11.0, 7.3, 0.2, 0.7, 0.6, 1.8, -3.0, 0.0, 0.5]])
    back = decode(losses.encode_boxes(boxes, cfg), cfg)
    check("encode_boxes inverts the engine decode", torch.allclose(back, boxes, atol=1e-5), f"{(back - boxes).abs().max():.1e}")
    enc = losses.encode_boxes(boxes, cfg)
    check("centre target in cells", abs(float(enc[0, 0]) - (1.0 + 12.8) / 1.6) < 1e-6 and abs(float(enc[0, 2]) - 0.85) < 1e-6)


def test_heatmap(cfg):
    r = losses.gaussian_radius(2.875, 1.21875)
    check("gaussian_radius car < 1 cell", 0.5 < r < 1.0, f"({r:.3f})")
    # A car centred in cell (x=5, y=9): cell centre (5.5, 9.5) -> metres (-12.8 + 5.5*1.6, -12.8 + 9.5*1.6).
    box = torch.tensor([[-12.8 + 5.3 * 1.6, -12.8 + 9.7 * 1.6, 0.0, 4.6, 1.95, 1.7, 0.3, 0.0, 0.0]])
    t = losses.heatmap_target(box, torch.tensor([0]), cfg)
    check("heatmap peak 1 at the centre cell", float(t[0, 9, 5]) == 1.0 and int((t == 1).sum()) == 1)
    check("heatmap radius 1 neighbours", abs(float(t[0, 9, 6]) - math.exp(-2)) < 1e-6
          and abs(float(t[0, 10, 6]) - math.exp(-4)) < 1e-6 and float(t[0, 9, 7]) == 0.0)
    check("heatmap other classes empty", float(t[1:].abs().sum()) == 0.0)
    # Two boxes of one class overlapping: the maximum.
    two = torch.cat([box, box + torch.tensor([1.6, 0, 0, 0, 0, 0, 0, 0, 0])])
    t2 = losses.heatmap_target(two, torch.tensor([0, 0]), cfg)
    check("overlapping gaussians take the max", float(t2[0, 9, 5]) == 1.0 and float(t2[0, 9, 6]) == 1.0)


def test_fg_mask(cfg):
    # A 4 m x 1 m box centred on the centre of cell (x=5, y=9): along x it holds the centres of cells 4, 5, 6
    # (1.6 m apart, within +-2 m), along y only row 9 (+-0.5 m). Turned by 90 degrees: column 5, rows 8..10.
    cx, cy = -12.8 + 5.5 * 1.6, -12.8 + 9.5 * 1.6
    box = torch.tensor([[cx, cy, 0.0, 4.0, 1.0, 1.5, 0.0, 0.0, 0.0]])
    cells = set(map(tuple, torch.nonzero(losses.fg_mask_target(box, cfg)).tolist()))
    check("fg mask: cell centres inside the footprint", cells == {(9, 4), (9, 5), (9, 6)}, str(sorted(cells)))
    rot = box.clone()
    rot[0, 6] = math.pi / 2
    cells = set(map(tuple, torch.nonzero(losses.fg_mask_target(rot, cfg)).tolist()))
    check("fg mask: rotated footprint", cells == {(8, 5), (9, 5), (10, 5)}, str(sorted(cells)))
    small = torch.tensor([[-12.8 + 3.2 * 1.6, -12.8 + 2.9 * 1.6, 0.0, 0.4, 0.4, 1.0, 0.0, 0.0, 0.0]])
    cells = set(map(tuple, torch.nonzero(losses.fg_mask_target(small, cfg)).tolist()))
    check("fg mask: a box smaller than a cell marks its centre cell", cells == {(2, 3)}, str(cells))


def test_assignment(cfg):
    nx = 16
    # GT: a car at cell (5,9) centre, a pedestrian at cell (12,3).
    gt = torch.tensor([[-12.8 + 5.5 * 1.6, -12.8 + 9.5 * 1.6, 0, 4.6, 1.9, 1.7, 0, 0, 0],
                       [-12.8 + 12.4 * 1.6, -12.8 + 3.6 * 1.6, 0, 0.7, 0.6, 1.8, 0, 0, 0]])
    labels = torch.tensor([0, 8])
    # Proposals: (5,9) car, (6,9) car, (12,3) traffic cone, (13,3) pedestrian, (0,0) car (far from all).
    cells = [(5, 9), (6, 9), (12, 3), (13, 3), (0, 0)]
    idx = torch.tensor([y * nx + x for x, y in cells])
    cls = torch.tensor([0, 0, 9, 8, 0])
    a = losses.assign_proposals(idx, cls, gt, labels, cfg)
    check("assignment: nearest same-class proposal wins", a.tolist() == [0, -1, -1, 1, -1], str(a.tolist()))
    # Without the same-class neighbour, the wrong-class proposal at the centre is matched (and trained to 0).
    a = losses.assign_proposals(idx[[0, 2, 4]], cls[[0, 2, 4]], gt, labels, cfg)
    check("assignment: wrong class still matched when it is the only one near", a.tolist() == [0, 1, -1], str(a.tolist()))
    far = torch.tensor([y * nx + x for x, y in [(9, 9), (12, 7)]])
    a = losses.assign_proposals(far, torch.tensor([0, 8]), gt, labels, cfg)
    check("assignment: beyond MATCH_RADIUS no match", a.tolist() == [-1, -1], str(a.tolist()))
    a = losses.assign_proposals(idx, cls, gt[:0], labels[:0], cfg)
    check("assignment: no ground truth", a.tolist() == [-1] * 5)


def test_focal_losses():
    logits = torch.tensor([0.0, 2.0, -1.0, 0.5])
    target = torch.tensor([1.0, 0.5, 0.0, 1.0])
    p = torch.sigmoid(logits)
    want = (-(1 - p[0]) ** 2 * torch.log(p[0]) - (1 - p[3]) ** 2 * torch.log(p[3])
            - (1 - 0.5) ** 4 * p[1] ** 2 * torch.log(1 - p[1]) - p[2] ** 2 * torch.log(1 - p[2])) / 2
    got = losses.penalty_reduced_focal_loss(logits, target)
    check("penalty-reduced focal loss by hand", abs(float(got - want)) < 1e-6, f"{float(got):.6f} vs {float(want):.6f}")
    t = torch.tensor([1.0, 0.0, 0.0, 1.0])
    want = sum((0.25 if ti else 0.75) * (1 - (pi if ti else 1 - pi)) ** 2 * -math.log(pi if ti else 1 - pi)
               for pi, ti in zip(p.tolist(), t.tolist()))
    got = losses.sigmoid_focal_loss(logits, t)
    check("sigmoid focal loss by hand", abs(float(got) - want) < 1e-6, f"{float(got):.6f} vs {want:.6f}")


def test_detection_losses(cfg):
    """A fake head output with the GT car's proposal predicting it exactly: zero box loss, finite grads."""
    gt = {"boxes": torch.tensor([[-12.8 + 5.5 * 1.6, -12.8 + 9.5 * 1.6, 0, 4.6, 1.9, 1.7, 0.4, 2.0, 1.0],
                                 [3.0, 3.0, 0, 0.7, 0.6, 1.8, 0, 0, 0]]),
          "labels": torch.tensor([0, 8]), "num_lidar_pts": torch.tensor([50, 0])}
    enc = losses.encode_boxes(gt["boxes"][:1], cfg)[0]
    p = 3
    res = {"center": torch.zeros(2, p), "height": torch.zeros(1, p), "dim": torch.zeros(3, p),
           "rot": torch.zeros(2, p), "vel": torch.zeros(2, p)}
    res["center"][:, 0], res["height"][:, 0], res["dim"][:, 0] = enc[0:2], enc[2], enc[3:6]
    res["rot"][:, 0], res["vel"][:, 0] = enc[6:8], enc[8:10]
    out = {f"head.res.{k}": v.requires_grad_() for k, v in res.items()}
    out["head.res.heatmap"] = torch.zeros(10, p, requires_grad=True)
    out["head.dense_heatmap"] = torch.zeros(10, 16, 16, requires_grad=True)
    out["svdb.fg_logits"] = torch.zeros(16, 16, requires_grad=True)
    out["head.proposal_index"] = torch.tensor([9 * 16 + 5, 0, 255])
    out["head.proposal_class"] = torch.tensor([0, 0, 8])
    L = losses.detection_losses(out, gt, cfg)
    check("exact prediction: zero box loss", float(L["bbox"]) < 1e-5, f"{float(L['bbox']):.2e}")
    check("box without LiDAR points is not a target", L["stats"]["gt"] == 1.0 and L["stats"]["matched"] == 1.0)
    L["total"].backward()
    ok = all(torch.isfinite(t.grad).all() for t in out.values() if torch.is_tensor(t) and t.requires_grad)
    check("loss gradients finite", ok)
    g = out["head.res.heatmap"].grad
    check("cls gradient: matched proposal's class pushed up, others down", float(g[0, 0]) < 0 and float(g[1, 0]) > 0
          and float(g[0, 1]) > 0)


def test_detections_json():
    boxes = torch.tensor([[1.5, -2.25, 0.1, 4.0, 2.0, 1.5, 0.3, 1e-7, -3.0], [0.0, 0.0, 0.0, 1, 1, 1, 0, 0, 0]])
    scores = torch.tensor([0.2, 0.9])
    text = detections_json(boxes, scores, torch.tensor([0, 8]), ["car"] + ["x"] * 7 + ["pedestrian", "y"], {"f": 1.0})
    d = json.loads(text)
    check("detections sorted by score", [b["score"] for b in d["boxes"]] == [np.float32(0.9), np.float32(0.2)])
    b = d["boxes"][1]
    exact = all(np.float32(v) == np.float32(w) for v, w in zip(b["center"] + b["size"] + [b["yaw"]] + b["velocity"],
                                                               boxes[0].tolist()))
    check("detections values round-trip float32 exactly", exact and b["label"] == "car" and b["label_id"] == 0)
    check("detections layout: one box per line", text.count("\n    {") == 2 and text.startswith('{\n  "boxes": ['))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frame", help="a synthetic frame directory for the crop proof")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = data.load_config(CONFIG)
    test_warp_and_aug(cfg)
    test_encoding(cfg)
    test_heatmap(cfg)
    test_fg_mask(cfg)
    test_assignment(cfg)
    test_focal_losses()
    test_detection_losses(cfg)
    test_detections_json()
    if args.frame:
        n, m = data.check_crop(data.read_frame(args.frame, cfg), cfg)
        check("crop keeps voxels and depth maps", True, f"({m} of {n} points kept)")
    print("PASS" if not FAILURES else f"FAILED: {FAILURES}")
    sys.exit(1 if FAILURES else 0)


if __name__ == "__main__":
    main()
