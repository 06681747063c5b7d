"""Training targets and losses for BEVDilation on synthetic scenes (our own design, TransFusion/CenterPoint-style).

The model's outputs this reads (torch-common.md interface, docs/model.md §4.3, §6):
- `head.dense_heatmap [K,Y,X]` class logits per BEV cell,
- `head.proposal_index [P]` (cell `y*X + x`), `head.proposal_class [P]`,
- `head.res.{center [2,P], height [1,P], dim [3,P], rot [2,P], vel [2,P], heatmap [K,P]}`,
- `svdb.fg_logits [Y,X]`.

Box encoding (the inverse of the §6.6 decode, so the engine's decode of a perfect prediction is the ground truth):
`center = ((x - x_min) / cell_x, (y - y_min) / cell_y)` in BEV cells (the head adds the cell's `(x + 0.5, y + 0.5)`
itself, so the target is the absolute cell coordinate), `height = z_bottom + dz / 2` (the gravity centre),
`dim = log(dx, dy, dz)`, `rot = (sin yaw, cos yaw)` (decoded `atan2(rot0, rot1)`), `vel = (vx, vy)`.

Ground truth used: boxes with at least one key-sweep LiDAR point (`num_lidar_pts > 0`); the nuScenes metric
drops the others, so a detection on one counts as a false positive there and we train it as background.

Terms (weights in `LOSS_WEIGHTS`):
1. `heatmap`: Gaussian focal loss (CornerNet's penalty-reduced focal loss, alpha 2, beta 4) of
   `sigmoid(dense_heatmap)` against per-class Gaussians at the cells holding the box centres (radius from the box
   footprint in cells at overlap 0.1, at least `MIN_RADIUS`), normalised by the number of peaks.
2. `cls`: sigmoid focal loss (alpha 0.25, gamma 2) on the proposal logits `res.heatmap`: a proposal matched to a
   ground truth has that box's class as its one-hot target, an unmatched one all zeros; normalised by the number
   of matched proposals (at least 1). Only the logit of the proposal's own class reaches the score, so a matched
   proposal of the wrong class is pushed down there, as it should be (it would be a false positive).
3. `bbox`: L1 between the matched proposals' regression outputs and the encoded boxes, per code weights
   (`CODE_WEIGHTS`: 1 for centre, height, dims, rot; 0.2 for velocity), averaged over matched proposals.
4. `fg`: the SVDB foreground mask. As the original (`obtain_bev_mask_gt`), a BEV cell is foreground when its
   centre lies inside a box's footprint; we also mark the cell holding each box centre, so boxes smaller than a
   1.6 m cell (pedestrians, cones) are not missing from the mask. Loss: the same penalty-reduced focal loss with a
   0/1 target (the original's GaussianFocalLoss on the clipped sigmoid), normalised by the foreground count.

Matching (`assign_proposals`): Hungarian assignment (scipy) between proposals and ground truths on the distance
from the proposal's cell centre to the box centre (in cells) plus `CLASS_MISMATCH_COST` when the classes differ;
a pair further apart than `MATCH_RADIUS` cells is not a match. The cost uses the proposal's cell, not its
regressed centre, so the assignment does not wander while the regression is still untrained, and at most one
proposal learns each box (the others learn "background", which removes duplicates as no NMS runs at test time).
"""

import math

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from .data import bev_geometry

MIN_RADIUS = 1
GAUSSIAN_OVERLAP = 0.1
MATCH_RADIUS = 2.0
CLASS_MISMATCH_COST = 1.0
CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
LOSS_WEIGHTS = {"heatmap": 1.0, "cls": 1.0, "bbox": 0.25, "fg": 1.0}
CLAMP = 1e-4  # sigmoid outputs are clamped to [CLAMP, 1 - CLAMP] in the penalty-reduced focal loss


def valid_gt(gt):
    """The ground truth the losses train on: boxes with LiDAR points (see the module docstring)."""
    keep = gt["num_lidar_pts"] > 0 if "num_lidar_pts" in gt else torch.ones(len(gt["labels"]), dtype=torch.bool)
    return gt["boxes"][keep], gt["labels"][keep]


def encode_boxes(boxes, cfg):
    """[M,9] (x, y, z_bottom, dx, dy, dz, yaw, vx, vy) -> [M,10] regression targets
    (center x, y in cells, height, log dx, dy, dz, sin yaw, cos yaw, vx, vy)."""
    x0, y0, cx, cy, _, _ = bev_geometry(cfg)
    b = boxes.float()
    return torch.stack([
        (b[:, 0] - x0) / cx, (b[:, 1] - y0) / cy, b[:, 2] + b[:, 5] * 0.5,
        b[:, 3].log(), b[:, 4].log(), b[:, 5].log(),
        b[:, 6].sin(), b[:, 6].cos(), b[:, 7], b[:, 8],
    ], 1)


def predictions(out):
    """The head's regression outputs as [P,10] in `encode_boxes` order."""
    r = [out[f"head.res.{k}"] for k in ("center", "height", "dim", "rot", "vel")]
    return torch.cat(r, 0).T


# ----------------------------------------------------------------------------------------------------------
# Dense targets


def gaussian_radius(length, width, overlap=GAUSSIAN_OVERLAP):
    """The CornerNet/CenterPoint heatmap radius (cells) of a `length x width`-cell box at IoU `overlap`: the
    smallest of the three corner-shift cases' quadratic roots, in the form those detectors use (each root of
    `a r^2 - b r + c = 0` taken as `(b + sqrt(b^2 - 4ac)) / 2`, which is what their radii were tuned with)."""
    s, p, o = length + width, length * width, overlap
    cases = [  # (a, b, c)
        (1.0, s, p * (1 - o) / (1 + o)),
        (4.0, 2 * s, (1 - o) * p),
        (4 * o, -2 * o * s, (o - 1) * p),
    ]
    return min((b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / 2 for a, b, c in cases)


def center_cells(boxes, cfg):
    """Box centres in BEV cell coordinates [M,2] (float) and the integer cells holding them [M,2] (x, y)."""
    x0, y0, cx, cy, _, _ = bev_geometry(cfg)
    c = torch.stack([(boxes[:, 0] - x0) / cx, (boxes[:, 1] - y0) / cy], 1)
    return c, torch.floor(c).long()


def heatmap_target(boxes, labels, cfg):
    """[K,Y,X] float32: per box a Gaussian (sigma = diameter / 6, as CenterPoint) on its class channel, peak 1 at
    the cell holding its centre, radius from its footprint in cells; overlapping Gaussians take the maximum."""
    _, _, cx, cy, nx, ny = bev_geometry(cfg)
    target = torch.zeros(len(cfg["classes"]), ny, nx)
    _, cells = center_cells(boxes, cfg)
    for b, cell, k in zip(boxes.tolist(), cells.tolist(), labels.tolist()):
        ix, iy = cell
        if not (0 <= ix < nx and 0 <= iy < ny):
            continue
        r = max(MIN_RADIUS, int(gaussian_radius(b[3] / cx, b[4] / cy)))
        sigma = (2 * r + 1) / 6
        ys, xs = torch.meshgrid(torch.arange(ny), torch.arange(nx), indexing="ij")
        d2 = ((xs - ix) ** 2 + (ys - iy) ** 2).float()
        g = torch.exp(-d2 / (2 * sigma * sigma))
        g[(xs - ix).abs() > r] = 0
        g[(ys - iy).abs() > r] = 0
        target[k] = torch.maximum(target[k], g)
    return target


def fg_mask_target(boxes, cfg):
    """[Y,X] float32 0/1: cells whose centre lies inside a box footprint, plus each box's centre cell."""
    x0, y0, cx, cy, nx, ny = bev_geometry(cfg)
    ys, xs = torch.meshgrid(torch.arange(ny), torch.arange(nx), indexing="ij")
    px = x0 + (xs.double() + 0.5) * cx
    py = y0 + (ys.double() + 0.5) * cy
    mask = torch.zeros(ny, nx, dtype=torch.bool)
    for b in boxes.double():
        c, s = torch.cos(b[6]), torch.sin(b[6])
        dx, dy = px - b[0], py - b[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy  # into the box frame
        mask |= (lx.abs() <= b[3] / 2) & (ly.abs() <= b[4] / 2)
    _, cells = center_cells(boxes, cfg)
    for ix, iy in cells.tolist():
        if 0 <= ix < nx and 0 <= iy < ny:
            mask[iy, ix] = True
    return mask.float()


# ----------------------------------------------------------------------------------------------------------
# Loss functions


def penalty_reduced_focal_loss(logits, target, alpha=2.0, beta=4.0):
    """CornerNet's focal loss on `sigmoid(logits)` against a [0,1] target whose positives are exactly 1:
    positives `-(1-p)^alpha log p`, others `-(1-t)^beta p^alpha log(1-p)`; summed and divided by max(1, #positives).
    The log terms come from logsigmoid (stable); p is clamped as the original's clip_sigmoid for the weights."""
    p = torch.sigmoid(logits).clamp(CLAMP, 1 - CLAMP)
    log_p = F.logsigmoid(logits).clamp(min=math.log(CLAMP), max=math.log(1 - CLAMP))
    log_1mp = F.logsigmoid(-logits).clamp(min=math.log(CLAMP), max=math.log(1 - CLAMP))
    pos = target.eq(1).float()
    pos_loss = -(1 - p) ** alpha * log_p * pos
    neg_loss = -((1 - target) ** beta) * p ** alpha * log_1mp * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1)


def sigmoid_focal_loss(logits, target, alpha=0.25, gamma=2.0):
    """RetinaNet's focal loss summed over elements (normalise outside)."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    a_t = alpha * target + (1 - alpha) * (1 - target)
    return (a_t * (1 - p_t) ** gamma * ce).sum()


# ----------------------------------------------------------------------------------------------------------
# Assignment


def assign_proposals(proposal_index, proposal_class, boxes, labels, cfg):
    """[P] int64: the ground-truth index matched to each proposal, -1 for none (see the module docstring)."""
    p = proposal_index.shape[0]
    assigned = torch.full((p,), -1, dtype=torch.long)
    if len(boxes) == 0 or p == 0:
        return assigned
    _, _, _, _, nx, _ = bev_geometry(cfg)
    idx = proposal_index.long()
    cell_centre = torch.stack([(idx % nx).double() + 0.5, (idx // nx).double() + 0.5], 1)
    centres, _ = center_cells(boxes.double(), cfg)
    dist = torch.cdist(cell_centre, centres)  # [P, M] in cells
    cost = dist + CLASS_MISMATCH_COST * (proposal_class.long()[:, None] != labels.long()[None, :]).double()
    # Pairs beyond the radius must never be chosen over a valid pair: make them prohibitively expensive.
    big = 1e6
    cost = torch.where(dist <= MATCH_RADIUS, cost, torch.full_like(cost, big))
    rows, cols = linear_sum_assignment(cost.numpy())
    for r, c in zip(rows, cols):
        if dist[r, c] <= MATCH_RADIUS:
            assigned[r] = int(c)
    return assigned


# ----------------------------------------------------------------------------------------------------------
# All terms


def detection_losses(out, gt, cfg, weights=None):
    """The loss terms (dict of scalar tensors, unweighted) and `total` (weighted sum) for one frame.
    Also returns diagnostics as floats under `stats` (matched proposals, ground truths, fg cells)."""
    weights = weights or LOSS_WEIGHTS
    boxes, labels = valid_gt(gt)
    num_classes = len(cfg["classes"])

    heat_t = heatmap_target(boxes, labels, cfg)
    l_heat = penalty_reduced_focal_loss(out["head.dense_heatmap"], heat_t)

    fg_t = fg_mask_target(boxes, cfg)
    l_fg = penalty_reduced_focal_loss(out["svdb.fg_logits"], fg_t)

    assigned = assign_proposals(out["head.proposal_index"], out["head.proposal_class"], boxes, labels, cfg)
    matched = assigned >= 0
    n_pos = int(matched.sum())
    cls_logits = out["head.res.heatmap"].T  # [P, K]
    cls_t = torch.zeros_like(cls_logits)
    if n_pos:
        cls_t[matched, labels[assigned[matched]]] = 1.0
    l_cls = sigmoid_focal_loss(cls_logits, cls_t) / max(n_pos, 1)

    if n_pos:
        pred = predictions(out)[matched]
        target = encode_boxes(boxes[assigned[matched]], cfg)
        w = torch.tensor(CODE_WEIGHTS)
        l_bbox = ((pred - target).abs() * w).sum() / n_pos
    else:
        l_bbox = cls_logits.sum() * 0.0

    terms = {"heatmap": l_heat, "cls": l_cls, "bbox": l_bbox, "fg": l_fg}
    total = sum(weights[k] * v for k, v in terms.items())
    stats = {"matched": float(n_pos), "gt": float(len(boxes)), "fg_cells": float(fg_t.sum())}
    return {**terms, "total": total, "stats": stats}
