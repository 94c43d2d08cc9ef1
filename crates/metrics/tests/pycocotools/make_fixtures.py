#!/usr/bin/env python3
"""Generate COCO GT/DT fixture pairs and pycocotools' summarize() values for
crates/metrics/tests/coco_fixtures.rs.

Not part of CI (the Rust test only reads the JSON files written here). To
regenerate:

    python3 -m venv /tmp/cocovenv
    /tmp/cocovenv/bin/pip install pycocotools numpy
    /tmp/cocovenv/bin/python crates/metrics/tests/pycocotools/make_fixtures.py

Each case is random but seeded, and mixes what COCOeval treats specially
(each of these changes the numbers if handled differently; checked by
mutating the Rust implementation):
several images (listed unsorted, ids not contiguous), 1-3 categories with
unsorted non-contiguous ids (sometimes one without any gt), small/medium/large
boxes including areas exactly 32^2 and 96^2 (range bounds are inclusive),
`area` fields that differ from bbox w*h (COCOeval uses the field for gt and
w*h for detections), crowd annotations, images without gt, images without
detections, images with more than 100 detections, duplicate detections,
tied scores, and ignored (crowd or other-area) gt overlapping regular gt.
"""

import contextlib
import io
import json
import os
import random
import sys

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

KEYS = ["AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl"]
OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures", "coco")
NUM_CASES = 20


def r2(v):
    # Two decimals keep the files small; the same text is read by both sides.
    return round(float(v), 2)


def random_box(rng, size_class, img_w, img_h):
    if size_class == "small":
        w, h = rng.uniform(4, 31), rng.uniform(4, 31)
    elif size_class == "medium":
        w, h = rng.uniform(33, 95), rng.uniform(33, 95)
    elif size_class == "large":
        w, h = rng.uniform(97, 300), rng.uniform(97, 300)
    elif size_class == "edge_small":  # area exactly 32^2: small AND medium
        w, h = 32, 32
    else:  # "edge_large": area exactly 96^2: medium AND large
        w, h = 96, 96
    x = rng.uniform(0, max(1, img_w - w))
    y = rng.uniform(0, max(1, img_h - h))
    return [r2(x), r2(y), r2(w), r2(h)]


def jitter(rng, box, strength):
    x, y, w, h = box
    dx = rng.gauss(0, strength) * w
    dy = rng.gauss(0, strength) * h
    sw = max(0.3, 1 + rng.gauss(0, strength))
    sh = max(0.3, 1 + rng.gauss(0, strength))
    return [r2(x + dx), r2(y + dy), r2(w * sw), r2(h * sh)]


def make_case(idx):
    rng = random.Random(1000 + idx)
    n_cats = 1 + idx % 3
    cat_ids = rng.sample([1, 2, 3, 5, 7, 11, 42], n_cats)
    # Sometimes a category without any gt (its AP must be left out, not 0).
    empty_cat = cat_ids[-1] if (n_cats > 1 and idx % 4 == 1) else None
    categories = [{"id": c, "name": f"cat{c}"} for c in cat_ids]  # unsorted on purpose

    n_images = rng.randint(3, 8)
    image_ids = rng.sample(range(1, 60), n_images)
    images = [{"id": i, "width": 640, "height": 480, "file_name": f"{i}.jpg"} for i in image_ids]
    many_dets_image = image_ids[0] if idx % 3 == 0 else None
    no_gt_image = image_ids[1]
    no_dt_image = image_ids[2] if n_images > 3 else None
    score_decimals = 1 if idx % 2 == 0 else 3  # 1 decimal: many ties

    size_weights = {
        "small": 3, "medium": 3, "large": 2, "edge_small": 0.4, "edge_large": 0.4,
    }
    if idx % 7 == 3:  # only small boxes: medium/large values are -1
        size_weights = {"small": 1}
    sizes, weights = zip(*size_weights.items())

    annotations, results = [], []
    ann_id = 1
    for img in image_ids:
        gts = []
        if img != no_gt_image:
            n_gt = rng.randint(0, 8)
            if img == many_dets_image:
                n_gt = rng.randint(40, 70)
            for _ in range(n_gt):
                cat = rng.choice([c for c in cat_ids if c != empty_cat])
                size = rng.choices(sizes, weights)[0]
                box = random_box(rng, size, 640, 480)
                crowd = 1 if rng.random() < 0.1 else 0
                area = box[2] * box[3]
                if rng.random() < 0.3:
                    # Segmentation-like area smaller than the box: moves some
                    # boxes across range bounds, so the field must be used.
                    area *= rng.uniform(0.5, 1.0)
                annotations.append({
                    "id": ann_id, "image_id": img, "category_id": cat, "bbox": box,
                    "area": r2(area), "iscrowd": crowd,
                })
                ann_id += 1
                gts.append((cat, box, crowd))
                if not crowd and rng.random() < 0.12:
                    # An ignored twin (crowd, or an area in another range) overlapping
                    # a regular gt: a detection matched to the regular one must stop
                    # there (COCOeval's break), not move to the better-overlapping twin.
                    twin = jitter(rng, box, 0.02)
                    twin_crowd = 1 if rng.random() < 0.5 else 0
                    twin_area = twin[2] * twin[3] * (1 if twin_crowd else rng.choice([0.2, 5.0]))
                    annotations.append({
                        "id": ann_id, "image_id": img, "category_id": cat, "bbox": twin,
                        "area": r2(twin_area), "iscrowd": twin_crowd,
                    })
                    ann_id += 1
        if img == no_dt_image:
            continue
        dets = []
        for cat, box, crowd in gts:
            if rng.random() < 0.85:
                # Jitter from tight to loose, so AP depends on the IoU threshold.
                strengths = [0.005, 0.02, 0.05] if idx % 5 == 4 else [0.01, 0.05, 0.1, 0.2, 0.4]
                strength = rng.choice(strengths)
                dcat = cat if rng.random() < 0.9 else rng.choice(cat_ids)
                dets.append((dcat, jitter(rng, box, strength), True))
                if rng.random() < 0.15:  # duplicate: a false positive after the match
                    dets.append((dcat, jitter(rng, box, 0.05), False))
                if crowd and rng.random() < 0.7:  # several dets inside a crowd region
                    for _ in range(rng.randint(1, 3)):
                        x, y, w, h = box
                        dets.append((cat, [r2(x + rng.uniform(0, w / 2)), r2(y + rng.uniform(0, h / 2)),
                                           r2(w / 3), r2(h / 3)], False))
        n_fp = rng.randint(0, 5)
        if img == many_dets_image:
            n_fp = 130 - len(dets) if len(dets) < 130 else 10
        for _ in range(n_fp):
            cat = rng.choice(cat_ids)
            dets.append((cat, random_box(rng, rng.choices(sizes, weights)[0], 640, 480), False))
        rng.shuffle(dets)
        for cat, box, on_gt in dets:
            # Detections made from a gt tend to score higher, like a real model.
            u = rng.random()
            score = round(u ** 0.4 if on_gt else u ** 2, score_decimals)
            results.append({"image_id": img, "category_id": cat, "bbox": box, "score": score})

    if not results:  # loadRes cannot take an empty list
        results.append({"image_id": image_ids[0], "category_id": cat_ids[0],
                        "bbox": [1.0, 1.0, 10.0, 10.0], "score": 0.5})

    rng.shuffle(images)
    gt = {"images": images, "annotations": annotations, "categories": categories}
    return gt, results


def evaluate(gt_path, dt_path):
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO(gt_path)
        coco_dt = coco_gt.loadRes(dt_path)
        ev = COCOeval(coco_gt, coco_dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return [float(v) for v in ev.stats]


def main():
    os.makedirs(OUT, exist_ok=True)
    for idx in range(NUM_CASES):
        gt, dt = make_case(idx)
        name = f"case{idx:02d}"
        gt_path = os.path.join(OUT, f"{name}_gt.json")
        dt_path = os.path.join(OUT, f"{name}_dt.json")
        with open(gt_path, "w") as f:
            json.dump(gt, f, separators=(",", ":"))
        with open(dt_path, "w") as f:
            json.dump(dt, f, separators=(",", ":"))
        stats = evaluate(gt_path, dt_path)
        expected = dict(zip(KEYS, stats))
        with open(os.path.join(OUT, f"{name}_expected.json"), "w") as f:
            json.dump(expected, f, indent=1)
        n_dets = len(dt)
        print(f"{name}: {len(gt['images'])} images, {len(gt['categories'])} cats, "
              f"{len(gt['annotations'])} gt, {n_dets} dets, AP={stats[0]:.4f} APs={stats[3]:.4f}")
    import numpy
    import pycocotools
    print(f"numpy {numpy.__version__}, pycocotools {getattr(pycocotools, '__version__', '?')}",
          file=sys.stderr)


if __name__ == "__main__":
    main()
