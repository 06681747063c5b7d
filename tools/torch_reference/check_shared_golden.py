"""Run the reference on a golden case (the shared one by default, or one from make_golden.py) and compare at every
expected/* name.

usage: python tools/torch_reference/check_shared_golden.py [--golden PATH] [--config PATH] [--tol-rel 1e-4]
           [--readings]
Prints one row per name: shape, max abs error, max rel error (|a-b| / max(|b|_inf, tiny)), and for integer
tensors the number of mismatching entries. Exits non-zero when a name is missing or out of tolerance.
Weights stored as f16/bf16 are widened to f32 (as the engine's loader does). --readings also runs the two readings
the case should tell apart from the code's (identity ego2global; the head projecting through sensor2ego, §6.4's
literal text) and prints how far each lands from the expected tensors.
"""

import argparse
import os
import sys
import time

import torch
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bevdilation as bd  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def split(d):
    """(weights, inputs, expected) of a golden file; f16/bf16 weights widened to f32."""
    w = {k[len("weights/"):]: (v.float() if v.is_floating_point() else v) for k, v in d.items() if k.startswith("weights/")}
    i = {k[len("inputs/"):]: v for k, v in d.items() if k.startswith("inputs/")}
    e = {k[len("expected/"):]: v for k, v in d.items() if k.startswith("expected/")}
    return w, i, e


def compare(got, want):
    """(max_abs, max_rel_to_scale, n_mismatch or None). rel = max|a-b| / max|want| (per-tensor scale)."""
    if got.shape != want.shape:
        return None
    if not want.is_floating_point():
        return 0.0, 0.0, int((got.long() != want.long()).sum())
    if want.numel() == 0:
        return 0.0, 0.0, None
    diff = (got.double() - want.double()).abs()
    scale = want.double().abs().max().clamp(min=1e-30)
    return float(diff.max()), float(diff.max() / scale), None


def identity_poses(inputs):
    ncam = inputs["sensor2ego"].shape[0]
    return dict(inputs, ego2global=torch.eye(4).expand(ncam, 4, 4).clone())


READINGS = {
    "identity_ego2global": lambda cfg, W, inp: bd.forward(cfg, W, identity_poses(inp)),
    "head_through_sensor2ego": lambda cfg, W, inp: bd.forward(cfg, W, inp, head_pose="sensor2ego"),
}


def reading_differences(cfg, W, inputs, expected, tol_rel=1e-4):
    """For each alternative reading: {name: max rel error (float), integer mismatch count (int) or "shape"} over the
    expected names where the alternative's result differs from `expected` (floats: above tol_rel)."""
    res = {}
    for label, run in READINGS.items():
        got = run(cfg, W, inputs)
        diff = {}
        for name in sorted(expected):
            r = compare(got[name], expected[name])
            if r is None:
                diff[name] = "shape"
            elif r[2] is not None:
                if r[2]:
                    diff[name] = r[2]
            elif r[1] > tol_rel:
                diff[name] = float(f"{r[1]:.3g}")
        res[label] = diff
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--golden", default="/work/shared/golden/tiny-seed100.safetensors")
    ap.add_argument("--config", default=os.path.join(ROOT, "configs", "bevdilation-tiny.json"))
    ap.add_argument("--tol-rel", type=float, default=1e-4)
    ap.add_argument("--readings", action="store_true", help="also show how far the alternative pose readings land")
    a = ap.parse_args()
    torch.set_num_threads(2)
    cfg = bd.load_config(a.config)
    w, inp, exp = split(load_file(a.golden))
    t0 = time.time()
    W = bd.Weights(w)
    got = bd.forward(cfg, W, inp)
    dt = time.time() - t0
    bad = 0
    print(f"forward: {dt:.2f} s")
    print(f"{'name':44s} {'shape':>16s} {'max_abs':>10s} {'max_rel':>10s}  note")
    # the test-time warp, checked separately from the model (the model takes the warped images)
    if "src_images" in inp:
        s, x0, y0, _, _ = bd.test_time_aug(cfg)
        warped = torch.stack([bd.warp_image(im, s, x0, y0, cfg["camera"]["input_size_hw"]) for im in inp["src_images"]])
        r = compare(warped, inp["images"])
        print(f"{'(warp) inputs/images':44s} {str(tuple(warped.shape)):>16s} {r[0]:10.3g} {r[1]:10.3g}")
        bad += r[0] > 0
    for name in sorted(exp):
        want = exp[name]
        if name not in got:
            print(f"{name:44s} MISSING")
            bad += 1
            continue
        r = compare(got[name], want)
        if r is None:
            print(f"{name:44s} shape {tuple(got[name].shape)} != {tuple(want.shape)}")
            bad += 1
            continue
        mabs, mrel, nm = r
        note = ""
        if nm is not None:
            note = f"{nm} mismatching" if nm else "exact"
            bad += nm > 0
        elif mrel > a.tol_rel:
            note = "OUT OF TOLERANCE"
            bad += 1
        print(f"{name:44s} {str(tuple(want.shape)):>16s} {mabs:10.3g} {mrel:10.3g}  {note}")
    unused = sorted(k for k in set(w) - W.used if not k.endswith("num_batches_tracked"))
    if unused:
        print(f"{len(unused)} weights never read: {unused[:5]}...")
        bad += 1
    extra = sorted(set(got) - set(exp))
    print(f"{len(exp)} names compared ({len(extra)} produced but not in the golden: {extra}), {bad} problems")
    if a.readings:
        for label, diff in reading_differences(cfg, W, inp, exp, a.tol_rel).items():
            if not diff:
                print(f"reading {label}: indistinguishable from the expected tensors (all within {a.tol_rel:g})")
            else:
                print(f"reading {label}: {len(diff)} names differ: {diff}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
