#!/usr/bin/env python3
"""Reference for citrus' OTA assignment and loss (crates/train/src/loss/ota.rs), numpy only.

Written from YOLOv7's description of ComputeLossOTA (not from its code): candidates by
YOLOv5's rule (anchor ratio below anchor_t; the box's cell and its two nearest neighbour
cells), predictions decoded to input pixels, dynamic k = max(1, floor(sum of the 10 largest
IoUs)), cost = sum over classes of BCE(sqrt(sigmoid(cls) * sigmoid(obj)), one-hot)
+ 3 * -ln(IoU + 1e-8), each box takes its k cheapest candidates, a candidate taken twice goes
to the box of lowest cost; then CIoU box loss, objectness BCE against the IoU and class BCE,
YOLOv7's gain scaling.

Everything in float64. Each hand case is checked for margins (no value near a threshold, a
rounding boundary or a tie) so the float32 Rust side must reach the same matches.

    python3 benches/loss/ota_reference.py [OUT.json]

writes crates/train/tests/fixtures/ota_reference.json by default (read by
crates/train/tests/ota_reference.rs).
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

G = 0.5
MARGIN = 1e-3


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def logit(p):
    p = min(max(p, 1e-6), 1 - 1e-6)
    return math.log(p / (1 - p))


def candidates(targets, strides, anchors, grids, anchor_t):
    """YOLOv5's rule, per level: (batch, anchor, gj, gi, anchor_w, anchor_h, target), in the
    order level, target, anchor, cell (own, +x, +y, -x, -y neighbour)."""
    out = []
    for i, (h, w) in enumerate(grids):
        s = strides[i]
        level = []
        for ti, t in enumerate(targets):
            b, _c, cx, cy, tw, th = t
            gx, gy, gw, gh = cx * w, cy * h, tw * w, th * h
            for a, (aw, ah) in enumerate(anchors[i]):
                aw, ah = aw / s, ah / s
                r = max(gw / aw, aw / gw, gh / ah, ah / gh)
                assert abs(r - anchor_t) > MARGIN, f"ratio {r} at the threshold"
                if r >= anchor_t:
                    continue
                fx, fy = gx % 1.0, gy % 1.0
                gxi, gyi = w - gx, h - gy
                for v in (fx, fy, gxi % 1.0, gyi % 1.0):
                    assert abs(v - G) > MARGIN and v > MARGIN, f"cell fraction {v}"
                offs = [(0.0, 0.0)]
                if fx < G and gx > 1.0:
                    offs.append((G, 0.0))
                if fy < G and gy > 1.0:
                    offs.append((0.0, G))
                if gxi % 1.0 < G and gxi > 1.0:
                    offs.append((-G, 0.0))
                if gyi % 1.0 < G and gyi > 1.0:
                    offs.append((0.0, -G))
                for ox, oy in offs:
                    gi = min(max(int(math.floor(gx - ox)), 0), w - 1)
                    gj = min(max(int(math.floor(gy - oy)), 0), h - 1)
                    level.append((b, a, gj, gi, aw, ah, ti))
        out.append(level)
    return out


def raw(maps, no, i, b, a, gj, gi):
    return maps[i][b, a * no:(a + 1) * no, gj, gi]


def box_iou(a, b):
    iw = max(min(a[2], b[2]) - max(a[0], b[0]), 0.0)
    ih = max(min(a[3], b[3]) - max(a[1], b[1]), 0.0)
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union


def bce_prob(y, t):
    y = min(max(y, 1e-12), 1 - 1e-12)
    return -(t * math.log(y) + (1 - t) * math.log(1 - y))


def ota(case, maps):
    strides, anchors, grids = case["strides"], case["anchors"], case["grids"]
    nc, batch = case["num_classes"], case["batch"]
    no = 5 + nc
    targets = case["targets"]
    cands = candidates(targets, strides, anchors, grids, case["settings"]["anchor_t"])
    img_h, img_w = grids[0][0] * strides[0], grids[0][1] * strides[0]
    matches = [[] for _ in grids]
    stats = {"conflicts": 0, "max_k": 0, "foreign": 0}
    for b in range(batch):
        gts = [ti for ti, t in enumerate(targets) if t[0] == b]
        cols = [(i, c) for i in range(len(grids)) for c in cands[i] if c[0] == b]
        if not gts or not cols:
            continue
        pboxes, scores = [], []
        for i, (_, a, gj, gi, aw, ah, _t) in cols:
            p = raw(maps, no, i, b, a, gj, gi)
            s = strides[i]
            sg = sigmoid(p)
            cx = (sg[0] * 2 - 0.5 + gi) * s
            cy = (sg[1] * 2 - 0.5 + gj) * s
            w = (sg[2] * 2) ** 2 * aw * s
            h = (sg[3] * 2) ** 2 * ah * s
            pboxes.append([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
            scores.append(np.sqrt(sg[5:] * sg[4]))
        ng, n = len(gts), len(cols)
        cost = np.zeros((ng, n))
        ks = []
        for g, ti in enumerate(gts):
            _, cls, cx, cy, tw, th = targets[ti]
            cx, cy, tw, th = cx * img_w, cy * img_h, tw * img_w, th * img_h
            gt = [cx - tw / 2, cy - th / 2, cx + tw / 2, cy + th / 2]
            ious = np.array([box_iou(gt, pb) for pb in pboxes])
            top = np.sort(ious)[::-1][:10].sum()
            assert abs(top - round(top)) > MARGIN, f"IoU sum {top} at an integer"
            ks.append(max(1, int(math.floor(top))))
            for j in range(n):
                c = sum(bce_prob(scores[j][k], 1.0 if k == cls else 0.0) for k in range(nc))
                cost[g, j] = c + 3.0 * -math.log(ious[j] + 1e-8)
        stats["max_k"] = max(stats["max_k"], max(ks))
        taken = [[] for _ in range(n)]
        for g in range(ng):
            order = np.argsort(cost[g], kind="stable")
            k = min(ks[g], n)
            if k < n:
                gap = cost[g, order[k]] - cost[g, order[k - 1]]
                same_slot = cols[order[k]][1][:4] == cols[order[k - 1]][1][:4]
                same_level = cols[order[k]][0] == cols[order[k - 1]][0]
                assert gap > MARGIN or (same_slot and same_level), f"cost tie {gap}"
            for j in order[:k]:
                taken[j].append(g)
        for j, by in enumerate(taken):
            if not by:
                continue
            if len(by) > 1:
                stats["conflicts"] += 1
                col = np.sort(cost[:, j])
                assert col[1] - col[0] > MARGIN, "conflict tie"
                g = int(np.argmin(cost[:, j]))
            else:
                g = by[0]
            i, (bb, a, gj, gi, aw, ah, gen) = cols[j]
            ti = gts[g]
            if ti != gen:
                stats["foreign"] += 1
            _, cls, cx, cy, tw, th = targets[ti]
            h, w = grids[i]
            tbox = [cx * w - gi, cy * h - gj, tw * w, th * h]
            matches[i].append({"image": bb, "anchor": a, "gy": gj, "gx": gi, "target": ti,
                               "tbox": tbox, "anchor_wh": [aw, ah], "class": cls})
    return matches, stats


def ciou(p, t):
    eps = 1e-7
    (px, py, pw, ph), (tx, ty, tw, th) = p, t
    p1, p2 = (px - pw / 2, py - ph / 2), (px + pw / 2, py + ph / 2)
    t1, t2 = (tx - tw / 2, ty - th / 2), (tx + tw / 2, ty + th / 2)
    iw = max(min(p2[0], t2[0]) - max(p1[0], t1[0]), 0.0)
    ih = max(min(p2[1], t2[1]) - max(p1[1], t1[1]), 0.0)
    inter = iw * ih
    iou = inter / (pw * ph + tw * th - inter + eps)
    cw = max(p2[0], t2[0]) - min(p1[0], t1[0])
    ch = max(p2[1], t2[1]) - min(p1[1], t1[1])
    c2 = cw ** 2 + ch ** 2 + eps
    rho2 = (tx - px) ** 2 + (ty - py) ** 2
    v = (math.atan(tw / (th + eps)) - math.atan(pw / (ph + eps))) ** 2 * 4 / math.pi ** 2
    alpha = v / (v - iou + 1 + eps)
    return iou - (rho2 / c2 + v * alpha)


def bce_logits(x, t):
    ls = lambda z: -np.logaddexp(0.0, -z)  # log sigmoid
    return -(t * ls(x) + (1 - t) * ls(-x))


def loss(case, maps, matches):
    s = case["settings"]
    nc, batch = case["num_classes"], case["batch"]
    no, nl = 5 + nc, len(case["grids"])
    cp, cn = 1 - 0.5 * s["label_smoothing"], 0.5 * s["label_smoothing"]
    lbox = lobj = lcls = 0.0
    for i, (h, w) in enumerate(case["grids"]):
        tobj = np.zeros((batch, 3, h, w))
        if matches[i]:
            ious, clss = [], []
            for m in matches[i]:
                p = raw(maps, no, i, m["image"], m["anchor"], m["gy"], m["gx"])
                sg = sigmoid(p)
                pxy = sg[:2] * 2 - 0.5
                pwh = (sg[2:4] * 2) ** 2 * np.array(m["anchor_wh"])
                iou = ciou([*pxy, *pwh], m["tbox"])
                ious.append(iou)
                tobj[m["image"], m["anchor"], m["gy"], m["gx"]] = (
                    (1 - s["iou_ratio"]) + s["iou_ratio"] * max(iou, 0.0))
                if nc > 1:
                    t = np.full(nc, cn)
                    t[m["class"]] = cp
                    clss.append(bce_logits(p[5:], t))
            lbox += np.mean(1 - np.array(ious))
            if nc > 1:
                lcls += np.mean(np.concatenate(clss))
        obj = np.stack([maps[i][:, a * no + 4] for a in range(3)], axis=1)
        lobj += np.mean(bce_logits(obj, tobj)) * s["balance"][i]
    imgsz = case["grids"][0][0] * case["strides"][0]
    gains = [s["box_gain"] * 3 / nl, s["obj_gain"] * (imgsz / 640) ** 2 * 3 / nl,
             s["cls_gain"] * nc / 80 * 3 / nl]
    parts = [lbox * gains[0], lobj * gains[1], lcls * gains[2]]
    return {"box": parts[0], "obj": parts[1], "cls": parts[2], "total": sum(parts) * batch}


def fit_candidates(case, maps, fits, rng):
    """Hand-made predictions: the first `n` candidates of target `t` predict that box
    closely (raw values that decode near it, with noise), and confident objectness."""
    nc = case["num_classes"]
    no = 5 + nc
    cands = candidates(case["targets"], case["strides"], case["anchors"], case["grids"],
                       case["settings"]["anchor_t"])
    for ti, n, noise in fits:
        own = [(i, c) for i in range(len(cands)) for c in cands[i] if c[6] == ti][:n]
        _, cls, cx, cy, tw, th = case["targets"][ti]
        for i, (b, a, gj, gi, aw, ah, _) in own:
            h, w = case["grids"][i]
            vx, vy = cx * w - gi, cy * h - gj
            ch = a * no
            m = maps[i]
            m[b, ch + 0, gj, gi] = logit((vx + 0.5) / 2) + rng.normal(0, noise)
            m[b, ch + 1, gj, gi] = logit((vy + 0.5) / 2) + rng.normal(0, noise)
            m[b, ch + 2, gj, gi] = logit(math.sqrt(tw * w / aw) / 2) + rng.normal(0, noise)
            m[b, ch + 3, gj, gi] = logit(math.sqrt(th * h / ah) / 2) + rng.normal(0, noise)
            m[b, ch + 4, gj, gi] = 1.5
            m[b, ch + 5 + cls, gj, gi] = 2.0


def ota_settings(nl, balance):
    return {"box_gain": 0.05, "obj_gain": 0.7, "cls_gain": 0.3, "anchor_t": 4.0,
            "balance": balance, "iou_ratio": 1.0, "label_smoothing": 0.0}


CASES = [
    {   # One image, two boxes of two classes, two levels at 32 px.
        "name": "two_boxes_two_levels",
        "strides": [8, 16],
        "anchors": [[[6.0, 8.0], [10.0, 14.0], [14.0, 10.0]],
                    [[20.0, 24.0], [30.0, 18.0], [26.0, 30.0]]],
        "grids": [[4, 4], [2, 2]],
        "num_classes": 2,
        "batch": 1,
        "targets": [[0, 0, 0.4, 0.57, 0.3, 0.35], [0, 1, 0.7, 0.3, 0.5, 0.45]],
        "settings": ota_settings(2, [4.0, 1.0]),
        "fits": [[0, 4, 0.15], [1, 2, 0.3]],
        "seed": 1,
    },
    {   # Two overlapping boxes in image 0 (they share candidates), one box in image 1,
        # three levels at 64 px, one class.
        "name": "shared_candidates_two_images",
        "strides": [8, 16, 32],
        "anchors": [[[10.0, 13.0], [16.0, 30.0], [33.0, 23.0]],
                    [[30.0, 61.0], [62.0, 45.0], [59.0, 119.0]],
                    [[116.0, 90.0], [156.0, 198.0], [373.0, 326.0]]],
        "grids": [[8, 8], [4, 4], [2, 2]],
        "num_classes": 1,
        "batch": 2,
        "targets": [[0, 0, 0.41, 0.43, 0.22, 0.27], [0, 0, 0.46, 0.47, 0.24, 0.21],
                    [1, 0, 0.66, 0.28, 0.4, 0.33]],
        "settings": ota_settings(3, [4.0, 1.0, 0.4]),
        "fits": [[0, 5, 0.1], [1, 3, 0.2], [2, 4, 0.1]],
        "seed": 2,
    },
    {   # AC-YOLO's P2-P4 at 32 px, three classes, label smoothing, the stride balance;
        # image 1 has no box, a box near the border and a small one.
        "name": "p2_levels_three_classes",
        "strides": [4, 8, 16],
        "anchors": [[[3.0, 4.0], [5.0, 6.0], [7.0, 9.0]],
                    [[10.0, 9.0], [12.0, 16.0], [18.0, 15.0]],
                    [[19.0, 24.0], [30.0, 29.0], [46.0, 48.0]]],
        "grids": [[8, 8], [4, 4], [2, 2]],
        "num_classes": 3,
        "batch": 2,
        "targets": [[0, 2, 0.08, 0.87, 0.14, 0.2], [0, 0, 0.53, 0.36, 0.11, 0.13],
                    [0, 1, 0.62, 0.58, 0.55, 0.6]],
        "settings": {**ota_settings(3, [16.0, 4.0, 1.0]), "label_smoothing": 0.1},
        "fits": [[1, 6, 0.1], [2, 3, 0.15]],
        "seed": 3,
    },
]


def main():
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else (
        Path(__file__).resolve().parents[2] / "crates/train/tests/fixtures/ota_reference.json")
    cases = []
    for case in CASES:
        rng = np.random.default_rng(case["seed"])
        no = 5 + case["num_classes"]
        maps = [rng.uniform(-1.5, 1.5, (case["batch"], 3 * no, h, w))
                for h, w in case["grids"]]
        fit_candidates(case, maps, case["fits"], rng)
        # The fixture holds the maps to two decimals (short JSON); the Rust side reads them
        # as float32, so the reference computes from exactly those float32 values.
        maps = [np.round(m, 2) for m in maps]
        written = [[float(v) for v in m.ravel()] for m in maps]
        maps = [m.astype(np.float32).astype(np.float64) for m in maps]
        matches, stats = ota(case, maps)
        parts = loss(case, maps, matches)
        n = sum(len(m) for m in matches)
        print(f"{case['name']}: {n} matches, max k {stats['max_k']}, "
              f"{stats['conflicts']} conflicts, {stats['foreign']} matched to another box "
              f"than their own; box {parts['box']:.6f} obj {parts['obj']:.6f} "
              f"cls {parts['cls']:.6f} total {parts['total']:.6f}")
        cases.append({
            "name": case["name"],
            "strides": case["strides"],
            "anchors": case["anchors"],
            "grids": case["grids"],
            "num_classes": case["num_classes"],
            "batch": case["batch"],
            "targets": [{"image": t[0], "class": t[1], "cx": t[2], "cy": t[3], "w": t[4],
                         "h": t[5]} for t in case["targets"]],
            "settings": case["settings"],
            "maps": [{"shape": list(m.shape), "values": v} for m, v in zip(maps, written)],
            "matches": [[{k: m[k] for k in ("image", "anchor", "gy", "gx", "target")}
                         for m in level] for level in matches],
            "stats": stats,
            "loss": parts,
        })
    # Every case exercises something: k above 1 somewhere, a shared candidate somewhere.
    assert any(c["stats"]["max_k"] > 1 for c in cases)
    assert any(c["stats"]["conflicts"] > 0 for c in cases)
    # One line per case: the maps make them long; the numbers stay diffable by case.
    body = ",\n".join(json.dumps(c, separators=(",", ":")) for c in cases)
    out.write_text('{"generator":"benches/loss/ota_reference.py","cases":[\n' + body + "\n]}\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
