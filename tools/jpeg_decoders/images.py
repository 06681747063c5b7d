"""Test images for the decoder comparison of docs/image-decoding.md (needs Pillow only).

Every NAME.jpg written gets its Pillow decode beside it as NAME.png, which the comparison
(`cargo run ... -- DIR/*.jpg`) checks the decoders against.

    images.py photo SRC.jpg DIR    1600x900 crops of a photo: q95 4:2:0 baseline and progressive, q90 4:4:4
    images.py random DIR [COUNT]   COUNT (400) random small JPEGs: sizes, qualities, chroma, progressive,
                                   optimised Huffman tables, restart markers, gray
    images.py wild DIR FILE...     copies of JPEGs from elsewhere (other encoders), with Pillow twins
    images.py pillow-time FILE...  Pillow's own decode time (median of 31, wall and process CPU ms)
"""
import random
import shutil
import statistics
import sys
import time
from pathlib import Path

from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from make_jpeg_fixtures import pattern  # noqa: E402


def save_with_twin(img, path, **options):
    img.save(path, **options)
    write_twin(path)


def write_twin(path):
    with Image.open(path) as decoded:
        decoded.convert("RGB").save(Path(path).with_suffix(".png"), compress_level=1)


def photo(src, out):
    im = Image.open(src).convert("RGB")
    w, h = im.size
    crop_h = w * 9 // 16
    top = (h - crop_h) // 2
    im = im.crop((0, top, w, top + crop_h)).resize((1600, 900), Image.LANCZOS)
    save_with_twin(im, out / "photo-1600x900-q95-420.jpg", quality=95, subsampling=2)
    save_with_twin(im, out / "photo-1600x900-q95-420-progressive.jpg", quality=95, subsampling=2, progressive=True)
    save_with_twin(im, out / "photo-1600x900-q90-444.jpg", quality=90, subsampling=0)


def random_set(out, count):
    rng = random.Random(1234)
    for i in range(count):
        w = rng.choice([rng.randint(1, 40), rng.randint(1, 120), rng.randint(100, 320)])
        h = rng.choice([rng.randint(1, 40), rng.randint(1, 120), rng.randint(100, 240)])
        options = dict(
            quality=rng.randint(20, 100),
            subsampling=rng.choice([0, 1, 2]),
            progressive=rng.random() < 0.4,
            optimize=rng.random() < 0.3,
        )
        if rng.random() < 0.3:
            options["restart_marker_blocks"] = rng.randint(1, 5)
        img = pattern(w, h, i)
        if rng.random() < 0.1:
            img = img.convert("L")
            options.pop("subsampling")
        save_with_twin(img, out / f"random-{i:03d}.jpg", **options)


def wild(out, files):
    for i, f in enumerate(files):
        with Image.open(f) as im:
            if im.mode not in ("RGB", "L"):
                print(f"{f}: {im.mode}, skipped")
                continue
        dst = out / f"wild-{i:02d}-{Path(f).stem}.jpg"
        shutil.copyfile(f, dst)
        write_twin(dst)


def pillow_time(files, runs=31):
    for f in files:
        wall, cpu = [], []
        for _ in range(runs):
            t, c = time.perf_counter(), time.process_time()
            with Image.open(f) as im:
                im.convert("RGB")
            wall.append((time.perf_counter() - t) * 1e3)
            cpu.append((time.process_time() - c) * 1e3)
        print(f"| {Path(f).name} | Pillow | reference | {statistics.median(wall):.2f} | {statistics.median(cpu):.2f} |")


def main(args):
    if len(args) >= 3 and args[0] == "photo":
        out = Path(args[2])
        out.mkdir(parents=True, exist_ok=True)
        photo(args[1], out)
    elif len(args) in (2, 3) and args[0] == "random":
        out = Path(args[1])
        out.mkdir(parents=True, exist_ok=True)
        random_set(out, int(args[2]) if len(args) == 3 else 400)
    elif len(args) >= 3 and args[0] == "wild":
        out = Path(args[1])
        out.mkdir(parents=True, exist_ok=True)
        wild(out, args[2:])
    elif len(args) >= 2 and args[0] == "pillow-time":
        pillow_time(args[1:])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
