"""Several training runs of one recipe as one detector: a weight soup, or pooled boxes.

`soup OUT IN...`: the mean of every float tensor of the IN checkpoints (same network, BatchNorm
statistics included; a uniform "model soup"), written as OUT with the first file's metadata.
Evaluate OUT with `eval` like any checkpoint.

`score DIR...`: each DIR holds `predict` JSON per photo in `f<k>/` as `misses.py` reads them
(one run's boxes at conf 0.001); the boxes of all DIRs are pooled photo by photo, merged by
greedy NMS at `--iou`, and scored with misses.py's AP50 (101-point, greedy matching; within
~0.01 of `eval`). One DIR scores that run alone, on the same footing.

    python3 benches/citrus/ensemble.py soup /tmp/soup.safetensors runs/A/weights/last.safetensors ...
    python3 benches/citrus/ensemble.py score /tmp/ens/a /tmp/ens/b /tmp/ens/c

numpy only; not part of CI.
"""

import argparse
import json
import os
import struct

import numpy as np

from misses import ap101, greedy_tp, iou, labels_xyxy

DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16, "I64": np.int64, "I32": np.int32}


def read_safetensors(path):
    b = open(path, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    return json.loads(b[8 : 8 + n]), b[8 + n :]


def soup(out, inputs):
    files = [read_safetensors(p) for p in inputs]
    head, _ = files[0]
    names = [k for k in head if k != "__metadata__"]
    header, blobs, off = {}, [], 0
    for k in names:
        info = head[k]
        arrays = []
        for (h, data), path in zip(files, inputs):
            if k not in h or h[k]["shape"] != info["shape"] or h[k]["dtype"] != info["dtype"]:
                raise SystemExit(f"{path}: tensor {k} missing or of another shape/dtype")
            s, e = h[k]["data_offsets"]
            arrays.append(np.frombuffer(data[s:e], dtype=DTYPES[info["dtype"]]))
        a = arrays[0]
        if np.issubdtype(a.dtype, np.floating):
            a = np.mean([x.astype(np.float64) for x in arrays], 0).astype(a.dtype)
        raw = a.tobytes()
        header[k] = {"dtype": info["dtype"], "shape": info["shape"], "data_offsets": [off, off + len(raw)]}
        blobs.append(raw)
        off += len(raw)
    if "__metadata__" in head:
        header["__metadata__"] = head["__metadata__"]
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    with open(out, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + b"".join(blobs))
    print(f"{out}: mean of {len(inputs)} files, {len(names)} tensors")


def nms(b, s, thr):
    order, keep = np.argsort(-s, kind="stable"), []
    while len(order):
        i = order[0]
        keep.append(i)
        rest = order[1:]
        order = rest[iou(b[i : i + 1], b[rest])[0] < thr] if len(rest) else rest
    return np.array(keep, dtype=int)


def score(dirs, data, listing, thr, cap):
    names = [l.strip() for l in open(os.path.join(data, listing)) if l.strip()]
    all_tp, all_s, total, per = [], [], 0, []
    for k, name in enumerate(names):
        stem = os.path.splitext(os.path.basename(name))[0]
        boxes, scores = [], []
        for d in dirs:
            j = json.load(open(os.path.join(d, f"f{k}", stem + ".json")))
            w, h = j["width"], j["height"]
            boxes += [x["bbox"] for x in j["detections"]]
            scores += [x["score"] for x in j["detections"]]
        b, s = np.array(boxes).reshape(-1, 4), np.array(scores)
        # Both orders are best first: NMS keeps in score order.
        keep = nms(b, s, thr) if len(dirs) > 1 else np.argsort(-s, kind="stable")
        b, s = b[keep[:cap]], s[keep[:cap]]
        gt = labels_xyxy(data, stem, w, h)
        tp = greedy_tp(iou(gt, b))
        per.append(ap101(tp, s, len(gt)))
        all_tp += list(tp)
        all_s += list(s)
        total += len(gt)
    pooled = ap101(np.array(all_tp), np.array(all_s), total)
    print(f"pooled AP50 {pooled:.3f}; per photo " + " ".join(f"{a:.3f}" for a in per))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("soup", help="mean of the weights")
    p.add_argument("out")
    p.add_argument("inputs", nargs="+")
    p = sub.add_parser("score", help="pooled boxes, merged by NMS, scored")
    p.add_argument("dirs", nargs="+")
    p.add_argument("--data", default="runs/orangefruitnet")
    p.add_argument("--list", default="all.txt")
    p.add_argument("--iou", type=float, default=0.6)
    p.add_argument("--cap", type=int, default=300, help="boxes per photo kept, best first")
    a = ap.parse_args()
    if a.cmd == "soup":
        soup(a.out, a.inputs)
    else:
        score(a.dirs, a.data, a.list, a.iou, a.cap)


if __name__ == "__main__":
    main()
