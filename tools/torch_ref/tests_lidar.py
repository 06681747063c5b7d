"""Tests of the LiDAR branch and the SVDB (run: `python -m tools.torch_ref.tests_lidar` from the repository root).

1. The golden case (tests/data/golden/tiny-seed100.safetensors, eval mode, `expected/img.bev` as the camera
   BEV so this part is checked on its own): every `lidar.*` and `svdb.*` tensor the golden holds. Integer
   tensors (sites, counts, masks, Hilbert keys) must be equal; float tensors within `max|a-b| <= tol * max|b|`
   (tol 1e-6 for the voxel means, 1e-4 through the deep stacks, per the golden's README). Also the
   state_dict keys and shapes against names-tiny.txt / names-nuscenes.txt.
2. Small random cases: sparse convs against dense conv3d (values, active sets, order, weight/feature grads),
   the chunked scan against the sequential loop (values and grads), the Mamba mixer against its closed form
   in float64, Hilbert against the reference JSON,
   voxelization against a per-point loop, the dilation's logit bound.
3. Gradients: a train-mode backward through the whole middle encoder gives every parameter a finite, non-zero
   gradient. Also prints forward and forward+backward times (train mode) on the golden input.
Exits non-zero on any failure.
"""
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file

from .hilbert import hilbert_index
from .lidar import voxelize
from .mamba import Mamba, selective_scan, selective_scan_loop
from .middle_encoder import SparseMiddleEncoder
from .paths import CONFIGS, DATA
from .sparse import SparseConv3d, SparseTensor, SubMConv3d, linear_keys
from .svdb import logit_bound

GOLDEN = os.path.join(DATA, "golden/tiny-seed100.safetensors")
CONFIG = os.path.join(CONFIGS, "bevdilation-tiny.json")
HILBERT = os.path.join(DATA, "hilbert-reference.json")
PREFIX = "pts_middle_encoder."

FAILURES = []


def check(name, ok, detail=""):
    print(f"  {'ok  ' if ok else 'FAIL'} {name} {detail}")
    if not ok:
        FAILURES.append(name)


def compare(name, got, want, tol):
    """Prints max abs / rel (rel = max abs over max |want|); exact for non-float tensors."""
    if tuple(got.shape) != tuple(want.shape):
        return check(name, False, f"shape {tuple(got.shape)} vs {tuple(want.shape)}")
    if not want.is_floating_point():
        diff = int((got.long() != want.long()).sum())
        return check(name, diff == 0, f"exact ({diff} differ)")
    got = got.detach().float()
    err = (got - want).abs().max().item() if want.numel() else 0.0
    scale = want.abs().max().item() if want.numel() else 1.0
    rel = err / max(scale, 1e-30)
    check(name, bool(torch.isfinite(got).all()) and rel <= tol, f"max abs {err:.2e} rel {rel:.2e} (tol {tol:g})")


def load_model(golden):
    cfg = json.load(open(CONFIG))
    model = SparseMiddleEncoder(cfg)
    sd = {k[len("weights/" + PREFIX):]: v for k, v in golden.items() if k.startswith("weights/" + PREFIX)}
    model.load_state_dict(sd, strict=True)
    return model


def test_state_dict_names():
    print("state_dict keys and shapes vs names-*.txt (pts_middle_encoder.*)")
    for name in ["tiny", "nuscenes"]:
        want = {}
        for line in open(os.path.join(DATA, f"weights/names-{name}.txt")):
            key, shape = line.split("\t")[:2]
            if key.startswith(PREFIX):
                want[key[len(PREFIX):]] = json.loads(shape)
        cfg = json.load(open(os.path.join(CONFIGS, f"bevdilation-{name}.json")))
        got = {k: list(v.shape) for k, v in SparseMiddleEncoder(cfg).state_dict().items()}
        diff = [k for k in set(got) | set(want) if got.get(k) != want.get(k)]
        check(f"{name}: {len(want)} keys", not diff, f"differ: {sorted(diff)[:8]}")


def test_golden(golden):
    print("golden case (eval mode)")
    model = load_model(golden).eval()
    with torch.no_grad():
        out = model(golden["inputs/points"], golden["expected/img.bev"])
    expected = {k[len("expected/"):]: v for k, v in golden.items()
                if k.startswith("expected/lidar.") or k.startswith("expected/svdb.")}
    for name in sorted(expected):
        if name not in out:
            check(name, False, "not computed")
            continue
        compare(name, out[name], expected[name], 1e-6 if name == "lidar.voxel_features" else 1e-4)
    check("no autograd graph under no_grad", all(not v.requires_grad for v in out.values()))


def random_sparse(shape, n, c, seed):
    g = torch.Generator().manual_seed(seed)
    d, h, w = shape
    cells = torch.randperm(d * h * w, generator=g)[:n]
    coords = torch.stack([torch.zeros_like(cells), cells // (h * w), (cells // w) % h, cells % w], 1)
    return coords, torch.randn(n, c, generator=g, dtype=torch.float32)


def dense_of(coords, feats, shape):
    x = torch.zeros(feats.shape[1], *shape, dtype=feats.dtype)
    x[:, coords[:, 1], coords[:, 2], coords[:, 3]] = feats.t()
    return x


def test_sparse_conv():
    print("sparse convs vs dense conv3d")
    shape = (7, 9, 8)
    coords, feats = random_sparse(shape, 70, 3, 1)
    torch.manual_seed(2)
    # SubM: the dense conv masked to the active sites, same order.
    conv = SubMConv3d(3, 4, 3)
    f = feats.clone().requires_grad_()
    out = conv(SparseTensor(coords, f, shape)).features
    fd = feats.clone().requires_grad_()
    wd = conv.weight.detach().clone().requires_grad_()
    ref = F.conv3d(dense_of(coords, fd, shape)[None], wd.permute(0, 4, 1, 2, 3), padding=1)[0]
    ref = ref[:, coords[:, 1], coords[:, 2], coords[:, 3]].t()
    compare("subm3 values", out, ref.detach(), 1e-6)
    r = torch.randn_like(ref)
    (out * r).sum().backward()
    (ref * r).sum().backward()
    compare("subm3 grad features", f.grad, fd.grad, 1e-6)
    compare("subm3 grad weight", conv.weight.grad, wd.grad, 1e-6)
    # Strided: dense strided conv; active where the window holds an input; ascending key order.
    for kernel, stride, pad in [((3, 3, 3), (2, 2, 2), (1, 1, 1)), ((3, 3, 3), (2, 2, 2), (0, 1, 1)),
                                ((3, 1, 1), (2, 1, 1), (0, 0, 0)), ((2, 1, 1), (1, 1, 1), (0, 0, 0))]:
        tag = f"conv k{kernel} s{stride} p{pad}"
        conv = SparseConv3d(3, 4, kernel, stride, pad)
        f = feats.clone().requires_grad_()
        st = conv(SparseTensor(coords, f, shape))
        fd = feats.clone().requires_grad_()
        wd = conv.weight.detach().clone().requires_grad_()
        dense = F.conv3d(dense_of(coords, fd, shape)[None], wd.permute(0, 4, 1, 2, 3), stride=stride, padding=pad)[0]
        occ = F.conv3d(dense_of(coords, torch.ones(len(coords), 1), shape)[None],
                       torch.ones(1, 1, *kernel), stride=stride, padding=pad)[0, 0] > 0
        want = torch.nonzero(occ)  # row-major = ascending key
        check(f"{tag} shape", st.spatial_shape == tuple(occ.shape), f"{st.spatial_shape} vs {tuple(occ.shape)}")
        compare(f"{tag} sites+order", st.coords[:, 1:], want, 0)
        ref = dense[:, want[:, 0], want[:, 1], want[:, 2]].t()
        compare(f"{tag} values", st.features, ref.detach(), 1e-6)
        r = torch.randn_like(ref)
        (st.features * r).sum().backward()
        (ref * r).sum().backward()
        compare(f"{tag} grad features", f.grad, fd.grad, 1e-6)
        compare(f"{tag} grad weight", conv.weight.grad, wd.grad, 1e-6)
    # Rulebook reuse: two SubM layers on one active set build it once.
    x = SparseTensor(coords, feats, shape)
    y = SubMConv3d(3, 3, 3)(x)
    SubMConv3d(3, 3, 3)(y)
    check("subm rulebook shared", len(x.cache) == 1 and y.cache is x.cache)


def test_scan():
    print("selective scan: chunked vs sequential loop")
    g = torch.Generator().manual_seed(3)
    L, d, n = 150, 6, 4
    args = [torch.randn(L, d, generator=g), torch.rand(L, d, generator=g) * 2,
            -torch.rand(d, n, generator=g) * 3 - 0.1, torch.randn(L, n, generator=g),
            torch.randn(L, n, generator=g), torch.randn(d, generator=g)]
    a = [t.clone().requires_grad_() for t in args]
    b = [t.clone().requires_grad_() for t in args]
    ya, yb = selective_scan(*a, chunk=32), selective_scan_loop(*b)
    compare("scan values", ya, yb.detach(), 1e-5)
    r = torch.randn_like(yb)
    (ya * r).sum().backward()
    (yb * r).sum().backward()
    for name, ga, gb in zip(["x", "delta", "A", "B", "C", "D"], a, b):
        compare(f"scan grad {name}", ga.grad, gb.grad, 1e-5)
    # Large |delta*A| sums: the chunked form must stay finite (no exp overflow).
    big = [t.clone() for t in args]
    big[1] = big[1] * 50
    compare("scan values, strong decay", selective_scan(*big), selective_scan_loop(*big), 1e-5)
    m = Mamba(8, 4, 4, 2)
    seq = torch.randn(40, 8, generator=g)
    compare("Mamba mixer, chunked vs loop", m(seq), m(seq, scan=selective_scan_loop).detach(), 1e-5)


def mamba_closed_form(m, seq):
    """The Mamba mixer written out in float64 from its equations (module docstring of mamba.py): the causal
    depthwise conv as a sum over the last d_conv steps, the scan as h_t = sum_s exp(A (delta_{s+1} + ... +
    delta_t)) delta_s B_s x_s — no recursion, no chunks, no conv1d."""
    p = {k: v.detach().double() for k, v in m.named_parameters()}
    L, di, n, r = seq.shape[0], m.d_inner, m.d_state, m.dt_rank
    xz = seq.double() @ p["in_proj.weight"].T
    xs, z = xz[:, :di], xz[:, di:]
    k = p["conv1d.weight"].shape[-1]
    xc = torch.stack([p["conv1d.bias"] + sum(p["conv1d.weight"][:, 0, j] * xs[t - k + 1 + j]
                                             for j in range(k) if t - k + 1 + j >= 0) for t in range(L)])
    xc = xc * torch.sigmoid(xc)
    dbc = xc @ p["x_proj.weight"].T
    delta = F.softplus(dbc[:, :r] @ p["dt_proj.weight"].T + p["dt_proj.bias"])
    Bm, Cm = dbc[:, r:r + n], dbc[:, r + n:]
    A = -torch.exp(p["A_log"])
    y = torch.zeros(L, di, dtype=torch.float64)
    for t in range(L):
        h = sum(torch.exp(A * delta[s + 1:t + 1].sum(0)[:, None]) * (delta[s] * xc[s])[:, None] * Bm[s][None]
                for s in range(t + 1))
        y[t] = h @ Cm[t] + p["D"] * xc[t]
    return (y * z * torch.sigmoid(z)) @ p["out_proj.weight"].T


def test_mamba_closed_form():
    print("Mamba mixer vs its closed form in float64")
    torch.manual_seed(6)
    m = Mamba(5, 3, 4, 2)
    with torch.no_grad():  # away from the init, so every term matters
        m.conv1d.weight.normal_(0, 0.5)
        m.conv1d.bias.normal_(0, 0.25)
        m.dt_proj.bias.normal_(1.0, 0.5)
        m.A_log.copy_(torch.log(torch.rand(m.A_log.shape) + 0.5))
        m.D.normal_()
    seq = torch.randn(40, 5)
    compare("mixer (40 steps, chunk 32) vs closed form", m(seq).double(), mamba_closed_form(m, seq), 2e-6)


def test_hilbert():
    print("Hilbert index vs hilbert-reference.json")
    ref = json.load(open(HILBERT))
    table = torch.tensor(ref["rank4_table"])
    yy, xx = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    compare("rank 4 table", hilbert_index(yy, xx, 4), table, 0)
    s = torch.tensor(ref["rank8_samples"])
    compare(f"rank 8 samples ({len(s)})", hilbert_index(s[:, 0], s[:, 1], 8), s[:, 2], 0)


def voxelize_loop(points, cfg):
    """Per-point oracle of mmcv's CPU hard voxelization (f32 arithmetic as voxelize)."""
    rmin = np.array(cfg["point_cloud_range"][:3], np.float32)
    rmax = np.array(cfg["point_cloud_range"][3:], np.float32)
    size = np.array(cfg["voxel_size"], np.float32)
    grid = [int(round((cfg["point_cloud_range"][a + 3] - cfg["point_cloud_range"][a]) / cfg["voxel_size"][a]))
            for a in range(3)]
    index, coords, sums, counts = {}, [], [], []
    for p in points.numpy():
        q = p[:3]
        if not ((q > rmin) & (q < rmax)).all():
            continue
        v = np.floor((q - rmin) / size)
        if not ((v >= 0) & (v < grid)).all():
            continue
        key = tuple(int(t) for t in v)
        if key not in index:
            if len(coords) >= cfg["max_voxels"]:
                index[key] = None
                continue
            index[key] = len(coords)
            coords.append([0, key[2], key[1], key[0]])
            sums.append(np.zeros(len(p)))
            counts.append(0)
        i = index[key]
        if i is not None and counts[i] < cfg["max_points_per_voxel"]:
            counts[i] += 1
            sums[i] += p.astype(np.float64)
    feats = [s / c for s, c in zip(sums, counts)]
    return torch.tensor(coords), torch.tensor(np.array(feats), dtype=torch.float32), torch.tensor(counts)


def test_voxelize():
    print("voxelization vs a per-point loop")
    cfg = {"point_cloud_range": [-1.6, -1.6, -0.4, 1.6, 1.6, 0.4], "voxel_size": [0.2, 0.2, 0.2],
           "max_points_per_voxel": 3, "max_voxels": 60}
    g = torch.Generator().manual_seed(4)
    pts = torch.rand(600, 5, generator=g) * torch.tensor([4.0, 4.0, 1.0, 1, 1]) - torch.tensor([2.0, 2.0, 0.5, 0, 0])
    pts[:200, :3] = pts[:200, :3] * 0.3  # crowd the centre: voxels over max_points
    # Edges: exactly on the range bounds (dropped), and just below the max where the f32 floor reaches G.
    pts[200] = torch.tensor([1.6, 0.0, 0.0, 0, 0])
    pts[201] = torch.tensor([-1.6, 0.0, 0.0, 0, 0])
    pts[202] = torch.tensor([float(np.nextafter(np.float32(1.6), np.float32(0))), 0.0, 0.0, 0, 0])
    c, f, n, _ = voxelize(pts, cfg)
    rc, rf, rn = voxelize_loop(pts, cfg)
    compare("coords (first-appearance order)", c, rc, 0)
    compare("num_points", n, rn, 0)
    compare("features", f, rf, 1e-6)
    check("max_voxels reached", len(c) == cfg["max_voxels"])


def test_logit_bound():
    print("dilation threshold as a logit compare")
    for t in [0.4, 0.5, 0.25, 0.9]:
        b = logit_bound(t)
        below = float(np.nextafter(np.float32(b), np.float32(-np.inf)))
        sig = lambda x: np.float32(1) / (np.float32(1) + np.float32(math.exp(-x)))
        check(f"bound for {t}", sig(b) > np.float32(t) and not sig(below) > np.float32(t), f"{b!r}")


def test_gradients_and_timing(golden):
    print("train mode: gradients through the whole middle encoder, and timings")
    torch.manual_seed(5)
    model = load_model(golden).train()
    pts, img = golden["inputs/points"], golden["expected/img.bev"].clone().requires_grad_()
    out = model(pts, img)
    r = {k: torch.randn_like(out[k]) for k in ["svdb.bev", "svdb.fg_logits", "lidar.encoder_bev_features"]}
    loss = sum((out[k] * w).sum() for k, w in r.items())
    loss.backward()
    bad = [n for n, p in model.named_parameters()
           if p.grad is None or not bool(torch.isfinite(p.grad).all()) or not bool((p.grad != 0).any())]
    nparams = len(list(model.parameters()))
    check(f"finite non-zero grads on all {nparams} parameters", not bad, f"missing/zero: {bad}")
    check("grad reaches img_bev", img.grad is not None and bool((img.grad != 0).any()))
    # The foreground logits see a detached LiDAR BEV (as the original): their loss trains fg_pred and the
    # image encoder, not the sparse encoder.
    model.zero_grad()
    out = model(pts, img)
    (out["svdb.fg_logits"] * torch.randn_like(out["svdb.fg_logits"])).sum().backward()
    enc_grad = model.conv_input[0].weight.grad
    check("fg loss does not reach the sparse encoder", enc_grad is None or not bool((enc_grad != 0).any()))
    check("fg loss reaches img_layer", bool((model.SVDB.img_layer.encoder[0][0].conv1.weight.grad != 0).any()))
    fw, fb = [], []
    for _ in range(3):
        model.zero_grad()
        t0 = time.perf_counter()
        out = model(pts, img)
        t1 = time.perf_counter()
        sum((out[k] * w).sum() for k, w in r.items()).backward()
        t2 = time.perf_counter()
        fw.append(t1 - t0)
        fb.append(t2 - t0)
    nvox = len(out["lidar.voxel_coords"])
    print(f"  time (train mode, {nvox} voxels, {torch.get_num_threads()} threads, best of 3): "
          f"forward {min(fw) * 1e3:.0f} ms, forward+backward {min(fb) * 1e3:.0f} ms")


def main():
    torch.set_num_threads(int(os.environ.get("TORCH_THREADS", "1")))  # 2 ran ~10x slower on the shared machine
    golden = load_file(GOLDEN)
    test_state_dict_names()
    test_golden(golden)
    test_sparse_conv()
    test_scan()
    test_mamba_closed_form()
    test_hilbert()
    test_voxelize()
    test_logit_bound()
    test_gradients_and_timing(golden)
    if FAILURES:
        print(f"FAILED: {len(FAILURES)}: {FAILURES}")
        sys.exit(1)
    print("all LiDAR/SVDB tests passed")


if __name__ == "__main__":
    main()
