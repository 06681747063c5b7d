"""Check the PyTorch reference against a golden case: tests/data/golden/tiny-seed100.safetensors (default; f32 weights,
identity poses) or tests/data/tiny-seed7-ego.safetensors (f16 weights, per-camera ego2global: checks sensor2keyego).

  python -m tools.torch_ref.check_golden [--golden F] [--config C] [--stages] [--grad] [--time]
      [--readings] [--threads N]

1. state_dict keys and shapes equal tests/data/weights/names-{tiny,nuscenes}.txt (both configs built);
2. the golden `weights/*` load with strict=True (f16 weights widen to f32 on the copy, as the engine's loader);
   the full forward in eval mode on `inputs/*`; every `expected/*` tensor the outputs hold is compared: integer
   tensors exactly, floats by max abs and max rel (= max|got - want| / max|want|) against a tolerance (1e-4:
   per-op agreement is ~1e-6, deep stacks ~1e-4);
3. --stages: the same comparisons with each stage fed the golden's own input (SBDB+head from expected/svdb.bev,
   head from expected/sbdb.out), so a failure points at its stage;
4. --grad: one train-mode forward + backward gives finite gradients, non-zero for the parameters a loss reaches;
5. --time: forward and forward+backward wall time in train mode;
6. --readings: the forward under two readings the case should exclude, identity ego2global (an engine ignoring
   the poses) and the head projecting through inverse(sensor2ego) (§6.4's text) with the LSS lift on
   sensor2keyego: lists the expected names each lands outside the tolerance on (none on an identity-pose case);
7. --engine-frame DIR --engine-dump F: the model (golden weights) on a frame directory (read with data.read_frame)
   against the engine's `bevdilation detect --frame DIR --weights GOLDEN --prefix weights/ --dump F`.
Exits non-zero on any failure.
"""
import argparse
import json
import sys
import time

import torch
from safetensors.torch import load_file

import torch.nn.functional as F

from .camera import sensor2keyego
from .head import bilinear_sample, top_k_desc
from .model import BEVDilation
from .paths import CONFIGS, DATA
from .sbdb import dcnv3_sample, dcnv3_sample_loop

REQUIRED = ["img.depth_prob", "img.context", "img.bev", "lidar.voxel_coords", "lidar.voxel_features",
            "lidar.encoder_bev_coords", "lidar.encoder_bev_features", "svdb.fg_logits", "svdb.coords",
            "svdb.features", "svdb.bev", "sbdb.out", "head.dense_heatmap", "head.proposal_class",
            "head.proposal_index", "head.res.center", "head.res.height", "head.res.dim", "head.res.rot",
            "head.res.vel", "head.res.heatmap", "head.query_heatmap_score", "head.boxes", "head.scores",
            "head.labels", "final.boxes", "final.scores", "final.labels"]


def load_cfg(path):
    with open(path) as f:
        return json.load(f)


def check_names(cfg_path, names_path):
    """state_dict keys/shapes of BEVDilation(cfg) vs the official list; returns a list of problems."""
    model = BEVDilation(load_cfg(cfg_path))
    got = {k: list(v.shape) for k, v in model.state_dict().items()}
    want = {}
    with open(names_path) as f:
        for line in f:
            if line.strip():
                k, shape, _ = line.rstrip("\n").split("\t")
                want[k] = json.loads(shape)
    errs = [f"missing {k}" for k in want if k not in got] + [f"unexpected {k}" for k in got if k not in want]
    errs += [f"shape {k}: {got[k]} vs {want[k]}" for k in want if k in got and got[k] != want[k]]
    return errs


def compare(outputs, expected, tol, title):
    """Print one row per expected name the outputs hold; returns the number of failures."""
    print(f"\n== {title}")
    print(f"{'name':34s} {'shape':>16s} {'max abs':>10s} {'max rel':>10s}  result")
    fails = 0
    for name in sorted(expected):
        if name not in outputs:
            continue
        got, want = outputs[name].detach().cpu(), expected[name]
        if tuple(got.shape) != tuple(want.shape):
            print(f"{name:34s} {str(tuple(want.shape)):>16s} shape mismatch {tuple(got.shape)}  FAIL")
            fails += 1
            continue
        if not want.is_floating_point():
            bad = int((got.to(want.dtype) != want).sum())
            ok = bad == 0
            print(f"{name:34s} {str(tuple(want.shape)):>16s} {'exact' if ok else f'{bad} differ':>21s}  "
                  f"{'ok' if ok else 'FAIL'}")
        else:
            d = (got.float() - want).abs().max().item() if want.numel() else 0.0
            scale = want.abs().max().item() if want.numel() else 0.0
            rel = d / scale if scale > 0 else d
            ok = rel <= tol
            print(f"{name:34s} {str(tuple(want.shape)):>16s} {d:10.3e} {rel:10.3e}  {'ok' if ok else 'FAIL'}")
        fails += not ok
    return fails


def split_golden(path):
    g = load_file(path)
    pick = lambda p: {k[len(p):]: v for k, v in g.items() if k.startswith(p)}
    return pick("weights/"), pick("inputs/"), pick("expected/")


def identity_poses(inputs):
    ncam = inputs["sensor2ego"].shape[0]
    return dict(inputs, ego2global=torch.eye(4).expand(ncam, 4, 4).clone())


def forward_head_through_sensor2ego(model, inputs):
    """The model with the head's image sampling through inverse(sensor2ego) instead of sensor2keyego (a plain
    reading of the model description; the original code uses sensor2keyego, see REFERENCE.md "Evidence")."""
    head = model.pts_bbox_head
    s2e = inputs["sensor2ego"].float()
    head.forward = lambda x, img_bev, fpn, K, s2k, rot, tran: type(head).forward(head, x, img_bev, fpn, K, s2e, rot,
                                                                                 tran)
    try:
        return model(inputs)
    finally:
        del head.forward


READINGS = {
    "identity_ego2global": lambda model, inputs: model(identity_poses(inputs)),
    "head_through_sensor2ego": forward_head_through_sensor2ego,
}


@torch.no_grad()
def reading_differences(model, inputs, expected, tol=1e-4):
    """For each alternative reading: {name: max rel error (float), mismatching integer entries (int) or "shape"}
    over the expected names where its result differs from `expected` (floats: above tol). Eval mode."""
    res = {}
    for label, run in READINGS.items():
        got = run(model, inputs)
        diff = {}
        for name in sorted(expected):
            if name not in got:
                continue
            g, w = got[name].detach().cpu(), expected[name]
            if tuple(g.shape) != tuple(w.shape):
                diff[name] = "shape"
            elif not w.is_floating_point():
                bad = int((g.to(w.dtype) != w).sum())
                if bad:
                    diff[name] = bad
            elif w.numel():
                rel = float((g.double() - w.double()).abs().max() / w.double().abs().max().clamp(min=1e-30))
                if rel > tol:
                    diff[name] = float(f"{rel:.3g}")
        res[label] = diff
    return res


def op_checks():
    """Small random checks of the hand-written operators against independent formulations."""
    g = torch.Generator().manual_seed(0)
    fails = []
    v = torch.randn(1, 5, 6, 8, generator=g)
    off = torch.randn(1, 5, 6, 2 * 9 * 2, generator=g) * 2
    msk = torch.softmax(torch.randn(1, 5, 6, 2, 9, generator=g), -1).reshape(1, 5, 6, 18)
    d = (dcnv3_sample(v, off, msk, 2) - dcnv3_sample_loop(v, off, msk, 2)).abs().max().item()
    fails += [] if d < 1e-5 else [f"dcnv3_sample vs loop: {d:.3e}"]
    d = (dcnv3_sample(v, off, msk, 2) - dcnv3_grid_sample(v, off, msk, 2)).abs().max().item()
    fails += [] if d < 1e-5 else [f"dcnv3_sample vs grid_sample on the padded input: {d:.3e}"]
    f = torch.randn(4, 6, 9, generator=g)
    px, py = torch.rand(50, generator=g) * 11 - 1, torch.rand(50, generator=g) * 8 - 1
    grid = torch.stack([px / 8 * 2 - 1, py / 5 * 2 - 1], -1).view(1, 1, 50, 2)  # align_corners=True mapping
    ref = F.grid_sample(f[None], grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0, :, 0]
    d = (bilinear_sample(f, px, py) - ref).abs().max().item()
    fails += [] if d < 1e-5 else [f"bilinear_sample vs grid_sample: {d:.3e}"]
    top = top_k_desc(torch.tensor([0.5, 0.9, 0.5, 0.0, 0.9, 0.5]), 5).tolist()
    fails += [] if top == [1, 4, 0, 2, 5] else [f"top-k ties: {top}"]
    print(f"\n== operator checks (DCNv3 vs loop and vs grid_sample, bilinear vs grid_sample, top-k ties): "
          f"{'ok' if not fails else fails}")
    return len(fails)


def dcnv3_grid_sample(v, offset, mask, groups):
    """DCNv3 sampling written as InternImage's PyTorch core does it: the input padded by 1, the sampling points as
    normalised grid coordinates (reference point + 0.5, align_corners=False), one grid_sample per group and kernel
    point (kernel point p = 3*(kx+1) + (ky+1)). Same arguments and result as sbdb.dcnv3_sample."""
    N, H, W, C = v.shape
    gc = C // groups
    vp = F.pad(v, (0, 0, 1, 1, 1, 1)).double()  # [N,H+2,W+2,C]
    hh, ww = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    out = torch.zeros(N, H, W, C, dtype=torch.float64)
    for g in range(groups):
        img = vp[..., g * gc:(g + 1) * gc].permute(0, 3, 1, 2)
        for p in range(9):
            kx, ky = p // 3 - 1, p % 3 - 1
            px = ww + 1 + kx + offset[..., 2 * (g * 9 + p)].double()  # padded pixel coordinates
            py = hh + 1 + ky + offset[..., 2 * (g * 9 + p) + 1].double()
            grid = torch.stack([(px + 0.5) / (W + 2) * 2 - 1, (py + 0.5) / (H + 2) * 2 - 1], -1)
            s = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            out[..., g * gc:(g + 1) * gc] += s.permute(0, 2, 3, 1) * mask[..., g * 9 + p, None].double()
    return out.float()


def grad_check(model, inputs):
    """Train mode forward + backward of a loss on the dense heatmap, the fg logits and every prediction head
    (the camera branch is reached through img.bev); returns (problems, parameters without gradient)."""
    model.train()
    model.zero_grad()
    out = model(inputs)
    loss = (out["head.dense_heatmap"].sigmoid().mean() + out["svdb.fg_logits"].sigmoid().mean()
            + sum(out[f"head.res.{t}"].square().mean() for t in ("center", "height", "dim", "rot", "vel", "heatmap")))
    loss.backward()
    errs, zero = [], []
    for k, p in model.named_parameters():
        if p.grad is None:
            zero.append(k)
        elif not torch.isfinite(p.grad).all():
            errs.append(f"non-finite grad {k}")
        elif p.grad.abs().max() == 0:
            zero.append(k)
    n = sum(1 for _ in model.parameters())
    print(f"\n== gradients: {n - len(zero)} of {n} parameters get a non-zero finite gradient")
    for k in zero:
        print(f"   no gradient: {k}")
    return errs, zero


def timing(model, inputs, reps=3, label="full model"):
    model.train()
    fw, fb = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = model(inputs)
        t1 = time.perf_counter()
        loss = out["head.dense_heatmap"].sum() + sum(out[f"head.res.{t}"].sum() for t in ("center", "heatmap"))
        if "svdb.fg_logits" in out:
            loss = loss + out["svdb.fg_logits"].sum()
        loss.backward()
        t2 = time.perf_counter()
        fw.append(t1 - t0)
        fb.append(t2 - t0)
    model.zero_grad()
    print(f"== timing, {label} (train mode, {torch.get_num_threads()} threads, best of {reps}): "
          f"forward {min(fw) * 1e3:.0f} ms, forward+backward {min(fb) * 1e3:.0f} ms")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--golden", default=f"{DATA}/golden/tiny-seed100.safetensors")
    ap.add_argument("--config", default=f"{CONFIGS}/bevdilation-tiny.json")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--threads", type=int, default=1)  # 1: on the shared 2-core machine 2 threads ran ~10x slower
    ap.add_argument("--stages", action="store_true")
    ap.add_argument("--grad", action="store_true")
    ap.add_argument("--time", action="store_true")
    ap.add_argument("--readings", action="store_true")
    ap.add_argument("--engine-frame")
    ap.add_argument("--engine-dump")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    failures = 0

    for name in ("tiny", "nuscenes"):
        errs = check_names(f"{CONFIGS}/bevdilation-{name}.json", f"{DATA}/weights/names-{name}.txt")
        print(f"state_dict vs names-{name}.txt: {'ok' if not errs else f'{len(errs)} problems'}")
        for e in errs[:20]:
            print("  ", e)
        failures += bool(errs)

    failures += op_checks()
    cfg = load_cfg(args.config)
    weights, inputs, expected = split_golden(args.golden)
    inputs.pop("src_images", None)
    model = BEVDilation(cfg)
    model.load_state_dict(weights, strict=True)
    model.eval()
    with torch.no_grad():
        out = model(inputs)
    missing = [n for n in REQUIRED if n not in out]
    if missing:
        print("outputs missing required names:", missing)
        failures += 1
    failures += compare(out, expected, args.tol, "full model (eval) on inputs/*")
    unchecked = sorted(set(expected) - set(out))
    if unchecked:
        print("expected names not produced (not compared):", ", ".join(unchecked))

    if args.readings:
        print("\n== alternative readings (expected names outside the tolerance; none: the case cannot tell it apart)")
        for label, diff in reading_differences(model, inputs, expected, args.tol).items():
            print(f"{label}: {len(diff)} of {len(expected)} names differ" + (f": {diff}" if diff else ""))

    if args.stages:
        with torch.no_grad():
            staged = model({**inputs, "svdb.bev": expected["svdb.bev"]})
        staged = {k: v for k, v in staged.items() if k.startswith(("sbdb.", "head.", "final."))}
        failures += compare(staged, expected, args.tol, "SBDB + head from expected/svdb.bev")
        with torch.no_grad():
            s2k = sensor2keyego(inputs["sensor2ego"], inputs["ego2global"])
            head = model.pts_bbox_head(expected["sbdb.out"][None], expected["img.bev"][None], expected["img.fpn"],
                                       inputs["intrinsics"], s2k, inputs["post_rot"], inputs["post_tran"])
        failures += compare(head, expected, args.tol, "head from expected/sbdb.out, img.bev, img.fpn")

    if args.grad:
        errs, _ = grad_check(model, inputs)
        for e in errs:
            print("  ", e)
        failures += len(errs)
    if args.time:
        print()
        timing(model, inputs)
        bev = expected["svdb.bev"].clone().requires_grad_(True)
        timing(model, {**inputs, "svdb.bev": bev}, label="camera + SBDB + head (svdb.bev given)")

    if args.engine_frame:
        from .data import read_frame
        model.eval()
        with torch.no_grad():
            out = model(read_frame(args.engine_frame, cfg))
        dump = load_file(args.engine_dump)
        # the engine dumps svdb.fg_logits as [1,Y,X]
        dump = {k: (v[0] if k == "svdb.fg_logits" and v.dim() == 3 else v) for k, v in dump.items()}
        failures += compare(out, dump, args.tol, f"model vs the engine's dump on {args.engine_frame}")

    print(f"\n{'PASS' if failures == 0 else f'FAIL ({failures})'}")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
