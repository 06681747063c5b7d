"""2-D Hilbert index of BEV cells (docs/model.md §4.5), the order of the voxels before the SVDB Mamba scan.

The official curve (Skilling's transpose with axes (y, x), y more significant, Gray-decoded) equals the classic
`xy2d` recurrence with `y` as its first axis: quadrant by quadrant from the top level down, rotating/flipping
the remaining coordinates into the sub-square's frame. Vectorised over cells (a loop over the `rank` levels
only). Checked against tests/data/hilbert-reference.json in tests_lidar.py.
"""
import math

import torch


def hilbert_rank(size):
    """r = ceil(log2(size)) (at least 1)."""
    return max(1, math.ceil(math.log2(size)))


def hilbert_index(y, x, rank):
    """int64 index of cells (y, x) (int tensors of one shape) along the 2^rank x 2^rank curve."""
    side = 1 << rank
    u, v = y.long().clone(), x.long().clone()
    assert bool(((u >= 0) & (u < side) & (v >= 0) & (v < side)).all()), "cell outside the Hilbert grid"
    d = torch.zeros_like(u)
    s = side // 2
    while s > 0:
        hu = (u & s) != 0
        hv = (v & s) != 0
        # Quadrants in curve order: (u, v) bits 00 -> 0, 01 -> 1, 11 -> 2, 10 -> 3.
        d += s * s * ((3 * hu.long()) ^ hv.long())
        flip = (~hv) & hu
        u = torch.where(flip, side - 1 - u, u)
        v = torch.where(flip, side - 1 - v, v)
        swap = ~hv
        u, v = torch.where(swap, v, u), torch.where(swap, u, v)
        u &= s - 1
        v &= s - 1
        s //= 2
    return d
