"""Where a leave-one-out run's held-out detections go wrong, photo by photo.

Reads `predict` JSON (one folder per fold, `DIR/f<k>/<stem>.json`, each made by the fold's own
weights on its held-out photo at conf 0.001) and the photos' YOLO labels, and prints per photo:
the largest recall reachable at IoU 0.5 / 0.3 / 0.1 among the top `--cap` boxes (is the fruit
found at all, or found with a box too small or too large?), an AP50 (101-point, greedy
matching; within ~0.01 of `eval`, which is the figure to quote), how the false positives
ranked above 80 % recall split: duplicates of a matched fruit (IoU >= 0.5), loose boxes on a
fruit (0.1-0.5), background (< 0.1), and the side of each fruit's best box (IoU >= 0.3) over
the fruit's, median (below 1: fruit boxed smaller than labelled, e.g. an occluded fruit found
as its visible pieces). numpy only; not part of CI.

    for k in 0 1 2 3 4; do img=runs/orangefruitnet/$(sed -n "$((k+1))p" runs/orangefruitnet/all.txt)
      cargo run --release --bin predict -- --weights runs/fewshot/RUN/fold-$k/run/weights/last.safetensors \
        --source $img --conf 0.001 --iou 0.6 --tile 2016 --tile-scales 2 --full-pass --overlap 0.2 \
        --save-dir /tmp/misses/f$k
    done
    python3 benches/citrus/misses.py /tmp/misses

A model evaluated zero-shot (no photo trained on) is the same command with one `--weights` for
all five folds.
"""

import argparse
import json
import os

import numpy as np


def iou(a, b):
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    bb = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (aa[:, None] + bb[None, :] - inter)


def labels_xyxy(data, stem, w, h):
    """The photo's YOLO labels (`DATA/labels/STEM.txt`) as pixel boxes x1, y1, x2, y2."""
    g = np.loadtxt(os.path.join(data, "labels", stem + ".txt"), ndmin=2)
    return np.stack(
        [(g[:, 1] - g[:, 3] / 2) * w, (g[:, 2] - g[:, 4] / 2) * h,
         (g[:, 1] + g[:, 3] / 2) * w, (g[:, 2] + g[:, 4] / 2) * h], 1)


def greedy_tp(m):
    """True positives at IoU 0.5 of detections in score order, `m` = IoU [fruit, detection]:
    each detection takes the best-overlapping fruit not yet taken (COCO's greedy matching)."""
    tp, used = np.zeros(m.shape[1]), set()
    for j in range(m.shape[1]):
        cand = [(m[i, j], i) for i in range(m.shape[0]) if i not in used and m[i, j] >= 0.5]
        if cand:
            used.add(max(cand)[1])
            tp[j] = 1
    return tp


def ap101(tp, scores, n):
    """COCO's 101-point AP: the precision envelope read at recall 0, 0.01, .., 1."""
    order = np.argsort(-scores, kind="stable")
    tp = tp[order]
    c, fp = np.cumsum(tp), np.cumsum(1 - tp)
    rec = c / n
    pre = np.flip(np.maximum.accumulate(np.flip(c / np.maximum(c + fp, 1e-9))))
    idx = np.searchsorted(rec, np.linspace(0, 1, 101), side="left")
    return float(np.mean([pre[i] if i < len(pre) else 0.0 for i in idx]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", help="folder with f0/ .. f4/ of predict JSON")
    ap.add_argument("--data", default="runs/orangefruitnet", help="folder of the photos' data.yaml")
    ap.add_argument("--list", default="all.txt", help="image list, photo k = fold k")
    ap.add_argument("--cap", type=int, default=300, help="boxes per photo kept, best first")
    a = ap.parse_args()
    names = [l.strip() for l in open(os.path.join(a.data, a.list)) if l.strip()]
    all_tp, all_s, total = [], [], 0
    for k, name in enumerate(names):
        stem = os.path.splitext(os.path.basename(name))[0]
        d = json.load(open(os.path.join(a.dir, f"f{k}", stem + ".json")))
        w, h = d["width"], d["height"]
        gt = labels_xyxy(a.data, stem, w, h)
        dets = sorted(d["detections"], key=lambda x: -x["score"])[: a.cap]
        db = np.array([x["bbox"] for x in dets]).reshape(-1, 4)
        ds = np.array([x["score"] for x in dets])
        m = iou(gt, db)
        best = m.max(1) if len(db) else np.zeros(len(gt))
        tp = greedy_tp(m)
        kinds = []
        for j in range(len(db)):
            v = m[:, j].max()
            kinds.append("T" if tp[j] else "dup" if v >= 0.5 else "loose" if v >= 0.1 else "bg")
        n_t, fps = 0, {"dup": 0, "loose": 0, "bg": 0}
        for kind in kinds:
            if kind == "T":
                n_t += 1
                if n_t >= 0.8 * len(gt):
                    break
            else:
                fps[kind] += 1
        reach = " ".join(f"{(best >= t).mean():.2f}" for t in (0.5, 0.3, 0.1))
        side = float("nan")
        if len(db):
            j = m.argmax(1)
            found = best >= 0.3
            area = lambda b: (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
            if found.any():
                side = float(np.median(np.sqrt(area(db[j[found]]) / area(gt[found]))))
        print(f"{stem[:24]:24} fruit {len(gt):3} recall@.5/.3/.1 {reach}  AP50 {ap101(tp, ds, len(gt)):.3f}"
              f"  FP before 80% recall: {fps}  box side / fruit side {side:.2f}")
        all_tp += list(tp)
        all_s += list(ds)
        total += len(gt)
    print(f"pooled AP50 {ap101(np.array(all_tp), np.array(all_s), total):.3f} over {total} fruit")


if __name__ == "__main__":
    main()
