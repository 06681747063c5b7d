#!/usr/bin/env python3
"""Regenerates tests/data/opencv_warp.json: one random 8-bit RGB source image and OpenCV's own
cv2.warpAffine output (INTER_LINEAR, BORDER_CONSTANT 0, float32 source as docs/model.md §1) for a few
forward maps; tests/it/image_warp.rs checks the GPU warp and its CPU twin against it bit for bit.

Needs numpy and opencv-python-headless 4.x (4.10.0.84 made the committed file):
    python3 -m venv /tmp/venv-cv && /tmp/venv-cv/bin/pip install 'opencv-python-headless==4.10.0.84' 'numpy<2'
    /tmp/venv-cv/bin/python tools/make_warp_fixture.py
Outputs are stored as integers value*1024 (exact: every warped value is a multiple of 1/1024)."""
import json
import pathlib

import cv2
import numpy as np

rng = np.random.default_rng(2026)
h, w = 23, 31
src = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
src1 = rng.integers(0, 256, size=(1, 1, 3), dtype=np.uint8)
cases = [
    # (name, source, forward map, (out_h, out_w))
    ("tiny_config_like", src, [[0.54, 0.0, -1.0], [0.0, 0.54, -2.0]], (11, 16)),
    ("scale_float32_s", src, [[float(np.float32(0.54)), 0.0, -3.0], [0.0, float(np.float32(0.54)), -1.0]], (12, 15)),
    ("upscale_past_border", src, [[1.7, 0.0, 2.5], [0.0, 1.3, -4.25]], (37, 59)),
    ("rotation_scale", src, [[0.8, 0.35, -3.0], [-0.3, 0.9, 6.0]], (27, 33)),
    ("one_pixel_source", src1, [[3.0, 0.0, 0.5], [0.0, 2.0, -0.25]], (5, 7)),
    ("one_pixel_output", src, [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]], (1, 1)),
]
out = {"opencv": cv2.__version__, "cases": []}
for name, s, m, (oh, ow) in cases:
    y = cv2.warpAffine(s.astype(np.float32), np.array(m, dtype=np.float64), (ow, oh),
                       flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    y = y.reshape(oh, ow, 3).transpose(2, 0, 1)  # CHW
    q = y * 1024.0
    assert np.array_equal(q, np.round(q)), name
    out["cases"].append({
        "name": name, "src_hw": list(s.shape[:2]), "src_hwc": s.reshape(-1).tolist(), "m": m,
        "out_hw": [oh, ow], "out_chw_x1024": q.astype(np.int64).reshape(-1).tolist(),
    })
path = pathlib.Path(__file__).resolve().parent.parent / "tests/data/opencv_warp.json"
path.write_text(json.dumps(out, separators=(",", ":")) + "\n")
print(f"wrote {path} ({path.stat().st_size} bytes) with OpenCV {cv2.__version__}")
