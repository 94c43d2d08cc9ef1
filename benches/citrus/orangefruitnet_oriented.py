#!/usr/bin/env python3
"""Writes OrangeFruitNet's five sample photos with their labels' orientation.

The labels of the two `IMG_*` photos (stored 4032x2268, no EXIF orientation tag) were drawn on
the photo turned 90 degrees clockwise (portrait, 2268x4032): on the stored pixels they miss
every orange; on the turned photo each box sits on one (checked by eye). This writes a copy of
the dataset where those two photos are turned (pixels only; the labels are the upstream
files), the other three linked, under OUT (not in the repository: `runs/` is ignored).

    python3 benches/citrus/orangefruitnet_oriented.py ../shared/datasets/orangefruitnet-samples runs/orangefruitnet
"""
import os
import shutil
import sys

from PIL import Image

# Photos whose labels fit the stored pixels turned 90 degrees clockwise.
TURNED = ("IMG_20230123_112244", "IMG_20230123_113132")


def main(src, out):
    for sub in ("images", "labels"):
        os.makedirs(os.path.join(out, sub), exist_ok=True)
    for name in sorted(os.listdir(os.path.join(src, "images"))):
        stem = os.path.splitext(name)[0]
        s_img = os.path.abspath(os.path.join(src, "images", name))
        d_img = os.path.join(out, "images", name)
        if os.path.lexists(d_img):
            os.remove(d_img)
        if name.startswith(TURNED):
            Image.open(s_img).transpose(Image.ROTATE_270).save(d_img, quality=95)
        else:
            os.symlink(s_img, d_img)
        shutil.copyfile(os.path.join(src, "labels", stem + ".txt"),
                        os.path.join(out, "labels", stem + ".txt"))
    with open(os.path.join(out, "data.yaml"), "w") as f:
        f.write("# OrangeFruitNet samples, the IMG_* photos turned to their labels "
                "(benches/citrus/orangefruitnet_oriented.py).\n"
                "path: .\ntest: images\nnames:\n  0: orange\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
