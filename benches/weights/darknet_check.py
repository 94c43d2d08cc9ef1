"""Cross-check of our darknet `.weights` writer and our forward pass against darknet's own
reading of the same files, through OpenCV's darknet importer (`cv2.dnn.readNetFromDarknet`,
OpenCV 4.x; OpenCV 5 dropped it): it parses the `.cfg`, loads the `.weights` in darknet's
order and conventions (BN epsilon, SPP route order, `[yolo]` decoding with `scale_x_y`) and
runs them.

    ${PYTHON:-python3} benches/weights/darknet_check.py [--config CONFIG] [--imgsz 64] [--seed 1]

Builds and runs `cargo run --release -p citrus-model --example darknet_fixture`, which writes a
seeded random net of CONFIG (default: the tiny yolov4 of crates/model/tests/fixtures) as
`model.cfg` + `model.weights` with our writer, a random input and our outputs for it; then
compares (1) the raw output convs, level by level, and (2) the `[yolo]` layers' decoded boxes
and scores with ours (decode = "darknet"). Prints the max abs differences; exits 1 when one is
over --tol, 2 when OpenCV's darknet importer is missing.

Needs numpy and opencv-python-headless<5 (`pip install "opencv-python-headless<5"`).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
TINY = os.path.join(ROOT, "crates/model/tests/fixtures/darknet-yolov4-tiny.toml")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=TINY)
    ap.add_argument("--imgsz", type=int, default=64)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tol", type=float, default=1e-3)
    ap.add_argument("--dir", help="fixture folder (default: a temporary one)")
    args = ap.parse_args()
    try:
        import cv2
    except ImportError:
        print("SKIPPED darknet_check: no cv2 (pip install 'opencv-python-headless<5')")
        return 2
    if not hasattr(cv2.dnn, "readNetFromDarknet"):
        print(f"SKIPPED darknet_check: OpenCV {cv2.__version__} has no darknet importer (<5)")
        return 2

    out = args.dir or tempfile.mkdtemp(prefix="citrus-darknet-check-")
    cmd = ["cargo", "run", "--quiet", "--release", "-p", "citrus-model", "--example",
           "darknet_fixture", "--", args.config, out, str(args.imgsz), str(args.seed)]
    subprocess.run(cmd, cwd=ROOT, check=True)
    with open(os.path.join(out, "meta.json")) as f:
        meta = json.load(f)

    print(f"OpenCV {cv2.__version__}, {meta['config']} at {args.imgsz}, seed {args.seed}")
    worst = 0.0
    # OpenCV normalizes BN with epsilon 1e-6 where darknet uses 1e-5: model.weights as
    # darknet has it, and model-opencv-eps.weights with the variances raised by the gap, which
    # OpenCV then normalizes exactly as darknet does (the figure of the arithmetic alone).
    for weights, label in [("model.weights", "OpenCV's eps 1e-6"),
                           ("model-opencv-eps.weights", "darknet's eps 1e-5")]:
        d = compare(cv2, out, meta, weights, args.imgsz, label)
        worst = max(worst, d) if weights != "model.weights" else worst
    ok = worst <= args.tol
    print(f"{'ok' if ok else 'FAILED'}: worst {worst:.3g} at darknet's eps (tolerance {args.tol:g})")
    return 0 if ok else 1


def compare(cv2, out, meta, weights, imgsz, label):
    """Runs OpenCV on `weights` and returns the worst difference to our outputs."""
    nc = meta["num_classes"]
    no = 5 + nc
    net = cv2.dnn.readNetFromDarknet(os.path.join(out, "model.cfg"), os.path.join(out, weights))
    net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
    net.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)
    net.setInput(np.load(os.path.join(out, "input.npy")))
    conv_names = [f"conv_{i}" for i in meta["out_layers"]]
    yolo_names = [f"yolo_{i}" for i in meta["yolo_layers"]]
    got = net.forward(conv_names + yolo_names)
    raws, yolos = got[: len(conv_names)], got[len(conv_names):]
    print(f"{weights} ({label}):")
    worst = 0.0
    for i, raw in enumerate(raws):
        ours = np.load(os.path.join(out, f"out{i}.npy"))
        d = float(np.abs(raw - ours).max())
        scale = float(np.abs(ours).max())
        worst = max(worst, d)
        print(f"  raw level {i} {tuple(ours.shape)}: max abs diff {d:.3g} (values up to {scale:.3g})")

    # OpenCV's [yolo] rows are (row, column, anchor) per level; x, y, w, h over the input
    # size, objectness, then objectness * class probability (zeroed under its threshold).
    decoded = np.load(os.path.join(out, "decoded.npy"))
    s = float(imgsz)
    start = 0
    box_d = obj_d = cls_d = 0.0
    for i, y in enumerate(yolos):
        h, w = raws[i].shape[2], raws[i].shape[3]
        n = 3 * h * w
        ours = decoded[start:start + n].reshape(3, h, w, no).transpose(1, 2, 0, 3).reshape(-1, no)
        start += n
        theirs = y.reshape(-1, no)
        box_d = max(box_d, float(np.abs(theirs[:, :4] * s - ours[:, :4]).max()))
        obj_d = max(obj_d, float(np.abs(theirs[:, 4] - ours[:, 4]).max()))
        prob = ours[:, 4:5] * ours[:, 5:]
        kept = theirs[:, 5:] > 0
        if kept.any():
            cls_d = max(cls_d, float(np.abs(theirs[:, 5:][kept] - prob[kept]).max()))
    print(f"  decoded: boxes max abs diff {box_d:.3g} px, objectness {obj_d:.3g}, "
          f"scores {cls_d:.3g}")
    return max(worst, obj_d, cls_d, box_d / s)


if __name__ == "__main__":
    sys.exit(main())
