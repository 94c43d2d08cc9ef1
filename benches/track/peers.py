#!/usr/bin/env python3
"""The peer trackers on our detections: Roboflow's `trackers` (ByteTrack, OC-SORT, BoT-SORT
with camera-motion compensation, SORT) fed exactly the boxes `predict --track` gave our
tracker (its `detections.txt`, MOT detections `frame,-1,x,y,w,h,score,...`), each writing
MOT tracks to score with `eval --mot-gt GT --mot-dt OUT/<tracker>.txt`.

Outside CI (a PyPI package); install once:  pip install trackers==2.6.1
(`trackers` brings `supervision`; BoT-SORT's camera-motion compensation needs opencv-python,
without it BoT-SORT runs with `enable_cmc=False`, said in its file name).

    python3 benches/track/peers.py --det D/detections.txt --frames SEQ/images --fps 15 --out P

Each tracker runs at its defaults and, as `<name>-bytetrack-yaml`, at ultralytics'
bytetrack.yaml thresholds (activation 0.25, high 0.25, match IoU 0.2 = cost gate 0.8,
buffer 30), the settings our tracker's defaults copy, so the comparison is tracker against
tracker.
"""

import argparse
import os
import sys
from collections import defaultdict

import numpy as np


def read_det(path):
    by_frame = defaultdict(list)
    with open(path) as f:
        for line in f:
            v = line.strip().split(",")
            if len(v) < 7:
                continue
            frame = int(float(v[0]))
            x, y, w, h, s = map(float, v[2:7])
            by_frame[frame].append((x, y, x + w, y + h, s))
    return by_frame


def run(tracker, by_frame, frames, images):
    import supervision as sv

    rows = []
    for k in range(1, frames + 1):
        d = by_frame.get(k, [])
        arr = np.array(d, dtype=float).reshape(-1, 5)
        det = sv.Detections(
            xyxy=arr[:, :4],
            confidence=arr[:, 4],
            class_id=np.zeros(len(arr), dtype=int),
        )
        frame = None
        if images is not None:
            from PIL import Image

            frame = np.asarray(Image.open(images[k - 1]).convert("RGB"))[:, :, ::-1].copy()
        out = tracker.update(det, frame) if frame is not None else tracker.update(det)
        if out.tracker_id is None:
            continue
        for (x1, y1, x2, y2), tid, s in zip(out.xyxy, out.tracker_id, out.confidence):
            if tid is None or tid < 0:
                continue
            rows.append(f"{k},{int(tid)},{x1},{y1},{x2 - x1},{y2 - y1},{s},-1,-1,-1")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--det", required=True)
    ap.add_argument("--frames", help="the sequence's images folder (BoT-SORT's CMC)")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    from trackers import BoTSORTTracker, ByteTrackTracker, OCSORTTracker, SORTTracker

    by_frame = read_det(a.det)
    images = None
    if a.frames:
        images = sorted(
            os.path.join(a.frames, n)
            for n in os.listdir(a.frames)
            if n.lower().endswith((".jpg", ".png", ".jpeg"))
        )
    frames = len(images) if images else max(by_frame)
    try:
        import cv2  # noqa: F401

        cmc = images is not None
    except ImportError:
        cmc = False
    yaml = dict(lost_track_buffer=30, frame_rate=a.fps)
    peers = {
        "bytetrack": lambda: ByteTrackTracker(frame_rate=a.fps),
        "bytetrack-bytetrack-yaml": lambda: ByteTrackTracker(
            track_activation_threshold=0.25,
            high_conf_det_threshold=0.25,
            minimum_iou_threshold=0.2,
            minimum_consecutive_frames=1,
            **yaml,
        ),
        "ocsort": lambda: OCSORTTracker(frame_rate=a.fps),
        "sort": lambda: SORTTracker(frame_rate=a.fps),
        ("botsort" if cmc else "botsort-nocmc"): lambda: BoTSORTTracker(
            frame_rate=a.fps, enable_cmc=cmc
        ),
    }
    os.makedirs(a.out, exist_ok=True)
    for name, make in peers.items():
        rows = run(make(), by_frame, frames, images if name.startswith("botsort") and cmc else None)
        path = os.path.join(a.out, f"{name}.txt")
        with open(path, "w") as f:
            f.write("\n".join(rows) + ("\n" if rows else ""))
        print(f"{name}: {len(rows)} rows, {len({r.split(',')[1] for r in rows})} ids -> {path}")


if __name__ == "__main__":
    sys.exit(main())
