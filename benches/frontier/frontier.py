"""The ultralytics side of the accuracy-latency frontier (issue 19), and the report.

Runs in the benchmark venv (`bash benches/frontier/setup.sh`), never in CI. `run.sh` calls it;
each subcommand writes one JSON file, so an interrupted run keeps what it finished:

    frontier.py train   --model yolov8n --data DATA.yaml --imgsz 320 --epochs 30 --out DIR
    frontier.py predict --weights best.pt --gt GT.json --images DIR --imgsz 320 --out DT.json
    frontier.py torch   --weights best.pt --imgsz 320 --batch 1 --threads 2 --out T.json
    frontier.py onnx    --onnx M.onnx --imgsz 320 --batch 1 --threads 2 --out T.json
    frontier.py export  --weights best.pt --imgsz 320 --out M.onnx
    frontier.py bench   --json BENCH_PREDICT.json --out T.json   (ours: bench_predict's file)
    frontier.py report  --runs runs/frontier --out benches/frontier

Accuracy is never computed here: `predict` writes COCO detections that our own `eval
--coco-gt --coco-dt` scores (pycocotools-exact), the same code that scores our checkpoints.
Latency is the network's forward pass per image (decoded boxes out, no NMS), the median
after a warm-up, as `bench_predict` times ours; PyTorch runs the fused model (BN folded into
the convs, ultralytics' `fuse()`), ONNX Runtime the exported graph, each with `--threads`
intra-op threads.
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

# No downloads and no telemetry at run time: everything is installed by setup.sh.
os.environ.setdefault("YOLO_AUTOINSTALL", "false")
os.environ.setdefault("YOLO_OFFLINE", "1")


def write_json(path, doc):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(path)  # atomic: a half-written file never looks finished


def ultralytics():
    try:
        import ultralytics
        from ultralytics import settings
    except ImportError:
        sys.exit("frontier.py: ultralytics is not installed (run benches/frontier/setup.sh)")
    settings.update({"sync": False})
    return ultralytics


def cmd_train(a):
    ultralytics()
    from ultralytics import YOLO

    out = Path(a.out).resolve()
    last = out / "weights" / "last.pt"
    best = out / "weights" / "best.pt"
    if best.exists() and (out / "finished").exists():
        print(f"{a.model}: trained already ({best})")
        return
    # From scratch (the .yaml builds an untrained net; no pretrained download), CPU, seeded.
    if last.exists():
        model = YOLO(str(last))
        model.train(resume=True)
    else:
        model = YOLO(f"{a.model}.yaml")
        model.train(
            data=str(Path(a.data).resolve()), epochs=a.epochs, imgsz=a.imgsz, batch=a.batch,
            device="cpu", workers=a.workers, seed=0, deterministic=True, pretrained=False,
            amp=False, plots=False, project=str(out.parent), name=out.name, exist_ok=True,
            fraction=a.fraction,
        )
    (out / "finished").write_text(f"{a.epochs} epochs\n")


def cmd_predict(a):
    ultralytics()
    from ultralytics import YOLO

    gt = json.loads(Path(a.gt).read_text())
    images = Path(a.images)
    model = YOLO(a.weights)
    dets = []
    # COCO's image ids and category ids come from the ground truth our converter wrote
    # (category_id = class + 1).
    for img in gt["images"]:
        path = images / img["file_name"]
        if not path.exists():
            sys.exit(f"frontier.py: {path}: listed in {a.gt} but missing")
        (r,) = model.predict(str(path), imgsz=a.imgsz, conf=a.conf, iou=a.iou,
                             max_det=a.max_det, device="cpu", verbose=False)
        for (x1, y1, x2, y2), s, c in zip(r.boxes.xyxy.tolist(), r.boxes.conf.tolist(),
                                          r.boxes.cls.tolist()):
            dets.append({"image_id": img["id"], "category_id": int(c) + 1,
                         "bbox": [x1, y1, x2 - x1, y2 - y1], "score": s})
    write_json(a.out, dets)
    print(f"{len(dets)} detections on {len(gt['images'])} images -> {a.out}")


def timed(run, warmup, reps, budget_s):
    """Median and minimum ms of `run()` after `warmup` calls: `reps` runs, fewer (at least 3)
    when they would take longer than `budget_s`."""
    for _ in range(warmup):
        run()
    times = []
    start = time.perf_counter()
    while len(times) < reps and (len(times) < 3 or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        run()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times), len(times)


def latency_doc(a, runtime, median_ms, min_ms, reps, params=None):
    return {
        "runtime": runtime, "imgsz": a.imgsz, "batch": a.batch, "threads": a.threads,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
        "median_ms_per_image": median_ms / a.batch, "min_ms_per_image": min_ms / a.batch,
        "reps": reps, "params": params, "loadavg": Path("/proc/loadavg").read_text().strip(),
    }


def cmd_torch(a):
    import torch

    ultralytics()
    from ultralytics import YOLO

    torch.set_num_threads(a.threads)
    net = YOLO(a.weights).model.float().eval()
    net = net.fuse(verbose=False)
    params = sum(p.numel() for p in net.parameters())
    x = torch.rand(a.batch, 3, a.imgsz, a.imgsz)
    with torch.inference_mode():
        med, lo, n = timed(lambda: net(x), a.warmup, a.reps, a.budget)
    write_json(a.out, latency_doc(a, f"pytorch {torch.__version__} fused", med, lo, n, params))
    print(f"{a.weights} pytorch {a.imgsz} b{a.batch}: {med / a.batch:.1f} ms per image")


def cmd_onnx(a):
    import numpy as np
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(a.onnx, so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    x = np.random.default_rng(0).random((a.batch, 3, a.imgsz, a.imgsz), dtype=np.float32)
    med, lo, n = timed(lambda: sess.run(None, {name: x}), a.warmup, a.reps, a.budget)
    write_json(a.out, latency_doc(a, f"onnxruntime {ort.__version__}", med, lo, n))
    print(f"{a.onnx} onnxruntime {a.imgsz} b{a.batch}: {med / a.batch:.1f} ms per image")


def cmd_export(a):
    ultralytics()
    from ultralytics import YOLO

    # Dynamic batch, no onnxslim pass (it is not installed: no install at run time).
    f = YOLO(a.weights).export(format="onnx", imgsz=a.imgsz, dynamic=True, simplify=False,
                               opset=17, device="cpu")
    Path(f).replace(a.out)
    print(f"{a.weights} -> {a.out}")


def cmd_bench(a):
    """Our forward times from `bench_predict --weights W --batch B` in the same format."""
    doc = json.loads(Path(a.json).read_text())
    (m,) = doc["models"]
    t = argparse.Namespace(imgsz=m["imgsz"], batch=m["batch"], threads=doc["threads"])
    # Per image: the network's forward + decode, as the PyTorch and ONNX Runtime rows time
    # it: the whole call's median less the mean letterbox and NMS times (both small).
    split = m["mean_split_ms"]
    other = split["preprocess_ms"] + split["nms_ms"]
    fwd, lo = m["median_ms"] - other, m["min_ms"] - other
    out = latency_doc(t, "flex", fwd * t.batch, lo * t.batch, m["runs"], m["params"])
    out["whole_call_median_ms_per_image"] = m["median_ms"]
    out["loadavg"] = doc["loadavg_before"]
    write_json(a.out, out)


def load_runs(runs):
    """One dict per model from runs/frontier/<model>/: accuracy and every latency found."""
    models = []
    for d in sorted(p for p in Path(runs).iterdir() if (p / "model.json").exists()):
        m = json.loads((d / "model.json").read_text())
        acc = d / "test-metrics.json"
        if acc.exists():
            c = json.loads(acc.read_text())
            c = c.get("coco", c)
            m["map50"], m["map50_95"] = c["AP50"], c["AP"]
        m["latency"] = {}
        for f in sorted(d.glob("latency-*.json")):
            t = json.loads(f.read_text())
            key = f"{t['runtime'].split()[0]}-{t['imgsz']}-b{t['batch']}"
            best = m["latency"].get(key)
            # Both OpenMP wait policies were run: keep the faster (the peer at its best).
            if best is None or t["median_ms_per_image"] < best["median_ms_per_image"]:
                m["latency"][key] = t
            if m.get("params") is None:  # ONNX Runtime's files do not know it
                m["params"] = t.get("params")
        models.append(m)
    return models


def cmd_report(a):
    models = load_runs(a.runs)
    if not models:
        sys.exit(f"frontier.py: no runs under {a.runs}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = [f"{rt}-{s}-b{b}" for rt in ("native", "onnxruntime") for s in (320, 640) for b in (1, 8)]
    native = {"citrus": "flex", "ultralytics": "pytorch"}

    def ms(m, key):
        rt, rest = key.split("-", 1)
        t = m["latency"].get(f"{native[m['source']]}-{rest}" if rt == "native" else key)
        return t["median_ms_per_image"] if t else None

    fmt = lambda v, p=1: "" if v is None else f"{v:.{p}f}"
    head = ["model", "source", "params", "test mAP50", "test mAP50-95"] + [
        f"{'native' if k.startswith('native') else 'ORT'} {k.split('-')[1]} b{k.split('-')[2][1:]} ms"
        for k in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in models:
        row = [m["name"], m["source"], f"{m.get('params') or ''}", fmt(m.get("map50"), 3),
               fmt(m.get("map50_95"), 3)] + [fmt(ms(m, k)) for k in keys]
        lines.append("| " + " | ".join(row) + " |")
    table = "\n".join(lines)
    loads = sorted({t["loadavg"] for m in models for t in m["latency"].values()})
    doc = {"models": models}
    write_json(out / "results.json", doc)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    # Filled: each side's own runtime; hollow: the same model through ONNX Runtime.
    for i, m in enumerate(models):
        colour = f"C{i % 10}"
        if m.get("map50_95") is None:
            # A config without a checkpoint at this budget: its latency as a line.
            x = ms(m, "native-320-b1")
            if x is not None:
                ax.axvline(x, color=colour, ls="--", lw=1, label=f"{m['name']}: latency only")
            continue
        mark = "o" if m["source"] == "citrus" else "s"
        # Named in the legend, not beside the points: models of one accuracy overprint.
        label = m["name"]
        for key, face in (("native-320-b1", colour), ("onnxruntime-320-b1", "none")):
            x = ms(m, key)
            if x is not None:
                ax.scatter([x], [m["map50_95"]], marker=mark, s=55, facecolors=face,
                           edgecolors=colour, label=label)
                label = None
    # Log scale: the full-width configs are ten times slower than the nano ones.
    ax.set_xscale("log")
    ax.legend(loc="center right", fontsize=7)
    ax.set_xlabel("ms per image, batch 1, 320 px, 2 threads\n"
                  "filled: ours on Flex, ultralytics on PyTorch fused; hollow: ONNX Runtime")
    ax.set_ylabel("applebbch81 test mAP50-95")
    ax.set_title("Accuracy against latency on this CPU (up and left is better)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "frontier.png", dpi=120)
    (out / "table.md").write_text(
        table + "\n\nLoad averages seen while timing: " + "; ".join(loads) + "\n")
    print(table)
    print(f"\nwritten: {out / 'table.md'}, {out / 'results.json'}, {out / 'frontier.png'}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--model", required=True)
    t.add_argument("--data", required=True)
    t.add_argument("--imgsz", type=int, default=320)
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--workers", type=int, default=2)
    # Share of the train split (a smoke test of the pipeline; 1.0 for the frontier).
    t.add_argument("--fraction", type=float, default=1.0)
    t.add_argument("--out", required=True)
    pr = sub.add_parser("predict")
    pr.add_argument("--weights", required=True)
    pr.add_argument("--gt", required=True)
    pr.add_argument("--images", required=True)
    pr.add_argument("--imgsz", type=int, default=320)
    # ultralytics' own validation settings.
    pr.add_argument("--conf", type=float, default=0.001)
    pr.add_argument("--iou", type=float, default=0.7)
    pr.add_argument("--max-det", type=int, default=300)
    pr.add_argument("--out", required=True)
    for name in ("torch", "onnx"):
        s = sub.add_parser(name)
        s.add_argument("--weights" if name == "torch" else "--onnx", required=True)
        s.add_argument("--imgsz", type=int, default=320)
        s.add_argument("--batch", type=int, default=1)
        s.add_argument("--threads", type=int, default=2)
        s.add_argument("--warmup", type=int, default=3)
        s.add_argument("--reps", type=int, default=30)
        s.add_argument("--budget", type=float, default=10.0)
        s.add_argument("--out", required=True)
    e = sub.add_parser("export")
    e.add_argument("--weights", required=True)
    e.add_argument("--imgsz", type=int, default=320)
    e.add_argument("--out", required=True)
    b = sub.add_parser("bench")
    b.add_argument("--json", required=True)
    b.add_argument("--out", required=True)
    r = sub.add_parser("report")
    r.add_argument("--runs", default="runs/frontier")
    r.add_argument("--out", default="benches/frontier")
    a = p.parse_args()
    {"train": cmd_train, "predict": cmd_predict, "torch": cmd_torch, "onnx": cmd_onnx,
     "export": cmd_export, "bench": cmd_bench, "report": cmd_report}[a.cmd](a)


if __name__ == "__main__":
    main()
