"""Writes the image fixtures of tests/it/frame.rs into tests/data/images/ (needs Pillow and numpy).

gradient.jpg is decoded by Pillow (libjpeg) into gradient-jpg-decoded-by-pillow.png, the independent
decode the engine's JPEG reader is compared with; gradient-rgba.png holds the exact gradient with an
alpha channel; gray.jpg is a single-channel JPEG the reader turns into gray RGB.
"""
from pathlib import Path

import numpy as np
from PIL import Image

out = Path(__file__).resolve().parent.parent / "tests" / "data" / "images"
out.mkdir(parents=True, exist_ok=True)
h, w = 12, 20
y, x = np.mgrid[0:h, 0:w]
rgb = np.stack([x * 12, y * 20, (x * 7 + y * 11) % 256], -1).astype(np.uint8)
img = Image.fromarray(rgb, "RGB")
img.save(out / "gradient.jpg", quality=95, subsampling=0)
Image.open(out / "gradient.jpg").convert("RGB").save(out / "gradient-jpg-decoded-by-pillow.png")
img.convert("L").save(out / "gray.jpg", quality=90)
img.convert("RGBA").save(out / "gradient-rgba.png")
