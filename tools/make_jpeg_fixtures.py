"""Writes the JPEG decoding fixtures of tests/it/jpeg.rs into tests/data/images/jpeg/ (needs Pillow only).

Each `NAME.jpg` is encoded by Pillow from a photo-like test pattern (smooth gradients, per-pixel noise,
sharp-edged shapes: what makes IDCT, upsampling and colour-conversion rounding visible) and
`NAME.png` is `Image.open("NAME.jpg").convert("RGB")`, the decode of libjpeg-turbo's defaults
(ISLOW IDCT, fancy upsampling) the engine's reader must reproduce bit for bit. `VERSIONS.txt` records
the Pillow and libjpeg-turbo that wrote them. `../cmyk.jpg` is a CMYK JPEG the reader refuses.

    python3 -m venv .venv && .venv/bin/pip install Pillow
    .venv/bin/python tools/make_jpeg_fixtures.py
"""
import math
import random
from pathlib import Path

import PIL
from PIL import Image, features

OUT = Path(__file__).resolve().parent.parent / "tests" / "data" / "images" / "jpeg"

# name: (width, height, Pillow save options). Pillow's subsampling 0/1/2 is 4:4:4/4:2:2/4:2:0.
FIXTURES = {
    "baseline-420-33x31": (33, 31, dict(quality=90, subsampling=2)),
    "baseline-420-48x32-q75": (48, 32, dict(quality=75, subsampling=2)),
    "baseline-420-1x1": (1, 1, dict(quality=90, subsampling=2)),
    "baseline-422-35x17": (35, 17, dict(quality=92, subsampling=1)),
    "baseline-444-17x9": (17, 9, dict(quality=95, subsampling=0)),
    "baseline-444-1x1": (1, 1, dict(quality=95, subsampling=0)),
    "baseline-420-40x24-q100": (40, 24, dict(quality=100, subsampling=2)),
    "optimized-420-31x33": (31, 33, dict(quality=85, subsampling=2, optimize=True)),
    "progressive-420-41x27": (41, 27, dict(quality=90, subsampling=2, progressive=True)),
    "progressive-422-26x19": (26, 19, dict(quality=88, subsampling=1, progressive=True)),
    "progressive-444-19x23": (19, 23, dict(quality=95, subsampling=0, progressive=True)),
    "restart-blocks-420-50x34": (50, 34, dict(quality=90, subsampling=2, restart_marker_blocks=2)),
    "restart-rows-444-37x21": (37, 21, dict(quality=90, subsampling=0, restart_marker_rows=1)),
    "progressive-restart-420-45x29": (
        45,
        29,
        dict(quality=90, subsampling=2, progressive=True, restart_marker_blocks=3),
    ),
    # RGB colour space (Adobe marker, transform 0): no YCbCr conversion.
    "rgb-444-21x15": (21, 15, dict(quality=90, subsampling=0, keep_rgb=True)),
    "gray-23x19": (23, 19, dict(quality=90)),
    "gray-progressive-18x13": (18, 13, dict(quality=85, progressive=True)),
}


def pattern(width, height, seed):
    """A photo-like RGB image: gradients, noise, a saturated disc, a dark bar and a one-pixel line."""
    rng = random.Random(seed)
    img = Image.new("RGB", (width, height))
    px = img.load()
    cx, cy, r = width * 0.6, height * 0.4, max(width, height) * 0.3
    for y in range(height):
        for x in range(width):
            u, v = x / max(width - 1, 1), y / max(height - 1, 1)
            c = [
                40 + 170 * u + 20 * math.sin(7 * v),
                30 + 190 * v,
                200 - 120 * u * v + 25 * math.cos(5 * u + 3 * v),
            ]
            if (x - cx) ** 2 + (y - cy) ** 2 < r * r:
                c = [235, 40, 25]
            if width // 5 <= x < width // 5 + 3:
                c = [10, 12, 8]
            if x == y:
                c = [255, 255, 255]
            px[x, y] = tuple(min(255, max(0, round(ch + rng.gauss(0, 12)))) for ch in c)
    return img


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    for seed, (name, (width, height, options)) in enumerate(sorted(FIXTURES.items())):
        img = pattern(width, height, seed)
        if name.startswith("gray"):
            img = img.convert("L")
        jpg = OUT / f"{name}.jpg"
        img.save(jpg, **options)
        with Image.open(jpg) as decoded:
            decoded.convert("RGB").save(OUT / f"{name}.png", optimize=True)
    # A CMYK JPEG (Adobe marker, four components), which the reader must refuse.
    pattern(9, 7, 99).convert("CMYK").save(OUT.parent / "cmyk.jpg", quality=90)
    turbo = features.version_feature("libjpeg_turbo")
    (OUT / "VERSIONS.txt").write_text(f"Pillow {PIL.__version__}\nlibjpeg-turbo {turbo}\n")
    total = sum(p.stat().st_size for p in OUT.iterdir())
    print(f"{len(FIXTURES)} fixtures, {total} bytes, Pillow {PIL.__version__}, libjpeg-turbo {turbo}")


if __name__ == "__main__":
    main()
