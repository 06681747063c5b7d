"""Operator checks of bevdilation.py against deliberately different formulations (naive loops, closed forms,
torch's own grid_sample). Plain script: `python tools/torch_reference/test_ops.py` prints 'N passed, M failed'.
"""

import json
import math
import os
import sys

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bevdilation as bd  # noqa: E402

HILBERT = "/work/shared/hilbert-reference.json"
torch.manual_seed(0)


def random_sparse(C, shape, density):
    mask = torch.rand(shape) < density
    return bd.Sparse(torch.randn(C, *shape), mask)


def test_subm_conv_matches_gather_loop():
    x = random_sparse(3, (5, 6, 7), 0.3)
    w = torch.randn(4, 3, 3, 3, 3)  # spconv layout [out,kD,kH,kW,in]
    b = torch.randn(4)
    got = bd.subm_conv(x, bd.Weights({"c.weight": w, "c.bias": b}), "c", bias=True)
    for z, y, xx in torch.nonzero(x.mask).tolist():
        acc = b.clone().double()
        for kz in range(3):
            for ky in range(3):
                for kx in range(3):
                    p = (z + kz - 1, y + ky - 1, xx + kx - 1)
                    if all(0 <= p[i] < x.mask.shape[i] for i in range(3)) and x.mask[p]:
                        acc += w[:, kz, ky, kx, :].double() @ x.dense[:, p[0], p[1], p[2]].double()
        assert torch.allclose(got.dense[:, z, y, xx].double(), acc, atol=1e-5), (z, y, xx)
    assert torch.equal(got.mask, x.mask)
    assert float(got.dense[:, ~x.mask].abs().max()) == 0.0


def test_strided_sparse_conv_matches_window_rule():
    x = random_sparse(2, (7, 8, 9), 0.1)
    w = torch.randn(3, 3, 3, 3, 2)
    pad = (0, 1, 1)
    got = bd.sparse_conv(x, bd.Weights({"c.weight": w}), "c", 2, pad)
    D, H, Wd = [(x.mask.shape[i] + 2 * pad[i] - 3) // 2 + 1 for i in range(3)]
    assert got.mask.shape == (D, H, Wd)
    for o in [(a, b, c) for a in range(D) for b in range(H) for c in range(Wd)]:
        acc, active = torch.zeros(3, dtype=torch.float64), False
        for kz in range(3):
            for ky in range(3):
                for kx in range(3):
                    p = (o[0] * 2 - pad[0] + kz, o[1] * 2 - pad[1] + ky, o[2] * 2 - pad[2] + kx)
                    if all(0 <= p[i] < x.mask.shape[i] for i in range(3)) and x.mask[p]:
                        active = True
                        acc += w[:, kz, ky, kx, :].double() @ x.dense[:, p[0], p[1], p[2]].double()
        assert bool(got.mask[o]) == active, o
        if active:
            assert torch.allclose(got.dense[(slice(None),) + o].double(), acc, atol=1e-5), o


def test_dcnv3_sample_matches_grid_sample_on_padded_input():
    H, W, G, gc = 5, 6, 2, 3
    v = torch.randn(H, W, G * gc)
    off = 1.5 * torch.randn(H, W, G * 9 * 2)
    m = torch.softmax(torch.randn(H, W, G, 9), -1).reshape(H, W, G * 9)
    got = bd.dcnv3_sample(v, off, m, G)
    # InternImage-style: pad by 1, normalised sampling grid, align_corners=False
    vp = F.pad(v, (0, 0, 1, 1, 1, 1))  # [H+2,W+2,C]
    Hp, Wp = H + 2, W + 2
    want = torch.zeros(H, W, G * gc, dtype=torch.float64)
    for g in range(G):
        img = vp[..., g * gc : (g + 1) * gc].permute(2, 0, 1)[None].double()
        for p in range(9):
            kx, ky = p // 3 - 1, p % 3 - 1
            hh, ww = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
            px = ww + 1 + kx + off[:, :, 2 * (g * 9 + p)]  # padded pixel coordinates
            py = hh + 1 + ky + off[:, :, 2 * (g * 9 + p) + 1]
            grid = torch.stack([(px + 0.5) / Wp * 2 - 1, (py + 0.5) / Hp * 2 - 1], -1)[None].double()
            s = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[0]
            want[..., g * gc : (g + 1) * gc] += s.permute(1, 2, 0) * m[:, :, g * 9 + p, None].double()
    assert torch.allclose(got.double(), want, atol=1e-5), float((got.double() - want).abs().max())


def test_selective_scan_matches_closed_form():
    cfg = {"svdb": {"mamba": {"d_state": 3, "expand": 2}}}
    C, L = 5, 12
    d_inner, dt_rank = 10, 1
    W = bd.Weights(
        {
            "m.in_proj.weight": torch.randn(2 * d_inner, C) / math.sqrt(C),
            "m.conv1d.weight": torch.randn(d_inner, 1, 4) / 2,
            "m.conv1d.bias": torch.randn(d_inner) / 4,
            "m.x_proj.weight": torch.randn(dt_rank + 6, d_inner) / math.sqrt(d_inner),
            "m.dt_proj.weight": torch.randn(d_inner, dt_rank),
            "m.dt_proj.bias": torch.randn(d_inner) / 2 + 1.0,
            "m.A_log": torch.log(torch.rand(d_inner, 3) + 0.5),
            "m.D": torch.randn(d_inner),
            "m.out_proj.weight": torch.randn(C, d_inner) / math.sqrt(d_inner),
        }
    )
    x = torch.randn(L, C)
    got = bd.mamba_mixer(x, W, "m", cfg).double()
    d = {k: v.double() for k, v in W.d.items()}
    xz = x.double() @ d["m.in_proj.weight"].T
    xs, z = xz[:, :d_inner], xz[:, d_inner:]
    xc = torch.zeros(L, d_inner, dtype=torch.float64)
    for t in range(L):  # causal depthwise conv written as a sum over the last 4 steps
        acc = d["m.conv1d.bias"].clone()
        for k in range(4):
            s = t - 3 + k
            if s >= 0:
                acc += d["m.conv1d.weight"][:, 0, k] * xs[s]
        xc[t] = acc
    xc = xc * torch.sigmoid(xc)
    dbc = xc @ d["m.x_proj.weight"].T
    delta = F.softplus(dbc[:, :1] @ d["m.dt_proj.weight"].T + d["m.dt_proj.bias"])
    Bm, Cm = dbc[:, 1:4], dbc[:, 4:7]
    A = -torch.exp(d["m.A_log"])
    y = torch.zeros(L, d_inner, dtype=torch.float64)
    for t in range(L):  # h_t = sum_s (prod_{r=s+1..t} exp(delta_r A)) delta_s B_s x_s
        h = torch.zeros(d_inner, 3, dtype=torch.float64)
        for s in range(t + 1):
            decay = torch.exp(A * delta[s + 1 : t + 1].sum(0)[:, None])
            h += decay * (delta[s] * xc[s])[:, None] * Bm[s][None]
        y[t] = h @ Cm[t] + d["m.D"] * xc[t]
    want = (y * z * torch.sigmoid(z)) @ d["m.out_proj.weight"].T
    err = float((got - want).abs().max() / want.abs().max())
    assert err < 2e-6, err  # float32 vs float64: ~1e-7


def test_hilbert_matches_reference_table():
    ref = json.load(open(HILBERT))
    for y, row in enumerate(ref["rank4_table"]):
        for x, v in enumerate(row):
            assert bd.hilbert_index_2d(y, x, 4) == v, (y, x)
    for y, x, v in ref["rank8_samples"]:
        assert bd.hilbert_index_2d(y, x, 8) == v, (y, x)


def test_voxelize_keeps_first_points_in_input_order():
    cfg = {"lidar": {"point_cloud_range": [0, 0, 0, 3.2, 3.2, 0.8], "voxel_size": [0.2, 0.2, 0.2], "max_points_per_voxel": 2,
                     "max_voxels": 100, "encoder": {}},
           "camera": {"depth_bins": [1, 2, 1], "input_size_hw": [8, 8], "feature_downsample": 8,
                      "bev_grid": {"x": [0, 3.2, 1.6], "y": [0, 3.2, 1.6], "z": [0, 0.8, 0.8]}}}
    # two points out of range: x beyond the max, x exactly on the min (the range is open)
    pts = torch.tensor([[0.05, 0.05, 0.05, 1, 0], [0.06, 0.05, 0.05, 3, 0], [0.07, 0.05, 0.05, 100, 0],
                        [0.5, 0.5, 0.5, 7, 1], [3.3, 0.1, 0.1, 9, 9], [0.0, 0.1, 0.1, 9, 9]])
    vox, counts, n_in, overflow = bd.voxelize(cfg, pts)
    assert n_in == 4 and overflow == 1
    f = vox.features()
    c = vox.coords()
    assert c.tolist() == [[0, 0, 0, 0], [0, 2, 2, 2]]
    assert torch.allclose(f[0], torch.tensor([0.055, 0.05, 0.05, 2.0, 0.0]))  # third point dropped
    assert torch.allclose(f[1], pts[3])


def main():
    tests = [(k, v) for k, v in globals().items() if k.startswith("test_") and callable(v)]
    passed = failed = 0
    for name, fn in tests:
        try:
            fn()
            passed += 1
            print(f"ok   {name}")
        except Exception as e:  # report every failure, then exit non-zero
            failed += 1
            print(f"FAIL {name}: {type(e).__name__}: {e}")
    print(f"{passed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
