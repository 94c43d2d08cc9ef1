#!/usr/bin/env python3
"""A labelled set "as another grower would label it", for choosing the K-shot recipe.

The held-back drone grove taught that a grower's labels have their own convention: boxes
drawn looser than the fruit (median side of a label over its matched prediction: 1.32) and
some fruit not labelled at all. A recipe that learns such a convention from K photos is what
a grower needs, and it can be measured on any set whose convention we shift on purpose:

    python3 benches/citrus/grower_convention.py --data ../shared/datasets/applebbch81 \
        --split test --scale 1.32 --drop 0.1 --seed 0 --out runs/apple-loose

writes OUT/data.yaml (split `test`), OUT/images/ (symbolic links to the source images: nothing
is copied) and OUT/labels/ with every box's width and height times `--scale` about its centre
(clipped to the image) and a seeded `--drop` fraction of the boxes removed. The images are
the source's, so the start (trained on applebbch81's train split, other photos) knows the
fruit but not the convention: what a K-shot run gains is what it learnt of the convention.

Python 3 standard library only; the source is read, never written.
"""

import argparse
import os
import random
import sys


def convert(line, scale, where):
    """One YOLO label line with its box scaled about its centre, clipped to [0, 1]."""
    f = line.split()
    if len(f) != 5:
        sys.exit(f"{where}: expected `class cx cy w h`, got {line!r}")
    c, cx, cy, w, h = f[0], *map(float, f[1:])
    x0, x1 = max(0.0, cx - w * scale / 2), min(1.0, cx + w * scale / 2)
    y0, y1 = max(0.0, cy - h * scale / 2), min(1.0, cy + h * scale / 2)
    return f"{c} {(x0 + x1) / 2:.6f} {(y0 + y1) / 2:.6f} {x1 - x0:.6f} {y1 - y0:.6f}\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a YOLO dataset folder with data.yaml")
    ap.add_argument("--split", default="test")
    ap.add_argument("--scale", type=float, default=1.32, help="box side factor")
    ap.add_argument("--drop", type=float, default=0.1, help="fraction of boxes removed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if not (a.scale > 0 and 0 <= a.drop < 1):
        sys.exit("--scale must be > 0 and --drop in [0, 1)")
    src = os.path.abspath(a.data)
    listing = os.path.join(src, f"{a.split}.txt")
    with open(listing) as fh:
        images = [l.strip() for l in fh if l.strip()]
    rng = random.Random(a.seed)
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(a.out, "labels"), exist_ok=True)
    kept = dropped = 0
    names = []
    for rel in images:
        img = os.path.join(src, rel)
        name = os.path.basename(rel)
        link = os.path.join(a.out, "images", name)
        if os.path.lexists(link):
            os.remove(link)
        os.symlink(img, link)
        names.append(f"images/{name}")
        label = os.path.join(src, "labels", os.path.splitext(name)[0] + ".txt")
        lines = []
        if os.path.exists(label):
            with open(label) as fh:
                for n, line in enumerate(fh, 1):
                    if not line.strip():
                        continue
                    if rng.random() < a.drop:
                        dropped += 1
                        continue
                    lines.append(convert(line, a.scale, f"{label}:{n}"))
                    kept += 1
        out = os.path.join(a.out, "labels", os.path.splitext(name)[0] + ".txt")
        with open(out, "w") as fh:
            fh.writelines(lines)
    with open(os.path.join(a.out, f"{a.split}.txt"), "w") as fh:
        fh.writelines(n + "\n" for n in names)
    with open(os.path.join(src, "data.yaml")) as fh:
        names_block = fh.read().split("names:", 1)[1]
    with open(os.path.join(a.out, "data.yaml"), "w") as fh:
        fh.write(
            f"# {a.split} of {src} as another grower labels it: boxes x{a.scale} about their "
            f"centre, {a.drop:.0%} dropped (seed {a.seed}); images are links.\n"
            f"path: .\n{a.split}: {a.split}.txt\nnames:{names_block}"
        )
    print(f"{len(images)} images, {kept} boxes kept, {dropped} dropped -> {a.out}")


if __name__ == "__main__":
    main()
