"""Our runtime against ONNX Runtime and OpenVINO on the same exported graph (issue 41).

For every model config (random weights, seed 0, where no checkpoint is given) `export` writes
the graph once per input side (`--dynamic-batch`, BN folded, decode in the graph) and saves the
same network as a checkpoint; then, in rounds, each cell (config, side, batch) is timed by
every runtime in a process of its own, in an order that rotates from round to round so no
runtime always runs first after another's caches:

- ours:      `bench_predict --weights W`: the forward pass + decode per image
             (`median_model_ms`; letterbox and NMS are timed apart and left out, since the
             ONNX graph has neither);
- ort-seq:   ONNX Runtime, graph optimisation ALL, intra-op threads = --threads,
             sequential execution;
- ort-par:   the same with parallel execution (inter-op threads = --threads);
- openvino:  OpenVINO CPU, f32 precision, latency hint, --threads inference threads, the
             graph reshaped to the cell's static batch.

Each timing is the median per image after a warm-up, over up to --runs calls or --budget-s
seconds (at least 3). Memory: the process's resident peak (`VmHWM`, reset after imports and
input set-up) and that peak less the resident size just before the model was loaded, i.e.
what the model, its arena and its activations added.

    python benches/onnx/race.py run --out-dir runs/onnx-race [--configs C ...] \\
        [--imgsz 320 640] [--batch 1 8] [--rounds 3] [--threads 2] [--no-openvino]
    python benches/onnx/race.py report --dir runs/onnx-race --out benches/onnx/race.md

Needs numpy, onnxruntime and openvino (a venv: `python3 -m venv V && V/bin/pip install
onnxruntime openvino numpy`); never run in CI. `run` builds `export` and `bench_predict`
(release) first unless --no-build.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = [
    "configs/ac-yolo-n.toml", "configs/ac-yolo-s.toml", "configs/ac-yolo.toml",
    "configs/yolov4.toml", "configs/yolov7.toml", "configs/ca-yolov7.toml",
    "configs/ca-yolov7-n.toml", "configs/ca-yolov7-mobilenet.toml",
    "configs/ablation/ca-yolov7-mobilenet-n.toml",
]
PEERS = ("ort-seq", "ort-par", "openvino")


def write_json(path, doc):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(path)  # atomic: a half-written file never looks finished


def status_mib(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key):
            return int(line.split()[1]) / 1024
    return None


def reset_peak():
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def timed(run, warmup, runs, budget_s):
    """Milliseconds of each timed `run()` after `warmup` untimed ones."""
    for _ in range(warmup):
        run()
    times, start = [], time.perf_counter()
    while len(times) < runs and (len(times) < 3 or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        run()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def peer_doc(a, runtime, times, rss_before):
    return {
        "runtime": runtime, "imgsz": a.imgsz, "batch": a.batch, "threads": a.threads,
        "median_ms_per_image": statistics.median(times) / a.batch,
        "min_ms_per_image": min(times) / a.batch, "runs": len(times),
        "rss_before_model_mib": rss_before, "peak_rss_mib": status_mib("VmHWM:"),
        "loadavg": Path("/proc/loadavg").read_text().strip(),
    }


def cmd_ort(a):
    import numpy as np
    import onnxruntime as ort

    x = np.random.default_rng(0).random((a.batch, 3, a.imgsz, a.imgsz), dtype=np.float32)
    reset_peak()
    rss_before = status_mib("VmRSS:")
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = a.threads
    if a.mode == "parallel":
        so.execution_mode = ort.ExecutionMode.ORT_PARALLEL
        so.inter_op_num_threads = a.threads
    else:
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.inter_op_num_threads = 1
    sess = ort.InferenceSession(a.onnx, so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    times = timed(lambda: sess.run(None, {name: x}), a.warmup, a.runs, a.budget_s)
    write_json(a.out, peer_doc(a, f"onnxruntime {ort.__version__} {a.mode}", times, rss_before))


def cmd_openvino(a):
    import numpy as np
    import openvino as ov

    x = np.random.default_rng(0).random((a.batch, 3, a.imgsz, a.imgsz), dtype=np.float32)
    reset_peak()
    rss_before = status_mib("VmRSS:")
    core = ov.Core()
    model = core.read_model(a.onnx)
    model.reshape({model.inputs[0].get_any_name(): [a.batch, 3, a.imgsz, a.imgsz]})
    compiled = core.compile_model(model, "CPU", {
        "INFERENCE_NUM_THREADS": a.threads, "PERFORMANCE_HINT": "LATENCY",
        "INFERENCE_PRECISION_HINT": "f32",
    })
    req = compiled.create_infer_request()
    times = timed(lambda: req.infer({0: x}), a.warmup, a.runs, a.budget_s)
    write_json(a.out, peer_doc(a, f"openvino {ov.__version__}", times, rss_before))


def sh(cmd, env=None):
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if p.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stderr[-4000:]}")
    return p.stdout


def prepare(a, out):
    """Per config: the checkpoint and one ONNX file per side; returns {name: (W, {side: M})}."""
    models = {}
    for cfg in a.configs:
        name = Path(cfg).stem
        d = out / "models"
        d.mkdir(parents=True, exist_ok=True)
        w = d / f"{name}.safetensors"
        files = {}
        for side in a.imgsz:
            m = d / f"{name}-{side}.onnx"
            if not m.exists():
                src = (["--weights", str(w)] if w.exists() else
                       ["--config", cfg, "--seed", "0", "--save-weights", str(w)])
                sh([str(ROOT / "target/release/export"), *src, "--imgsz", str(side),
                    "--dynamic-batch", "--out", str(m)])
            files[side] = m
        models[name] = (w, files)
        print(f"{name}: exported", flush=True)
    return models


def time_cell(a, who, w, m, side, batch, out):
    env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads), OMP_NUM_THREADS=str(a.threads))
    common = ["--runs", str(a.runs), "--warmup", str(a.warmup)]
    if who == "ours":
        raw = out.with_suffix(".bench.json")
        sh([str(ROOT / "target/release/bench_predict"), "--weights", str(w), "--imgsz",
            str(side), "--batch", str(batch), "--tile-runs", "0", "--budget-s",
            str(a.budget_s), *common, "--out", str(raw)], env)
        doc = json.loads(raw.read_text())
        (r,) = doc["models"]
        write_json(out, {
            "runtime": "ours (Flex)", "imgsz": side, "batch": batch, "threads": a.threads,
            "median_ms_per_image": r["median_model_ms"],
            "whole_call_median_ms_per_image": r["median_ms"], "runs": r["runs"],
            "rss_before_model_mib": r["rss_before_model_mib"],
            "peak_rss_mib": r["peak_rss_mib"], "loadavg": doc["loadavg_before"],
        })
        return
    sub = {"ort-seq": ["ort", "--mode", "sequential"], "ort-par": ["ort", "--mode", "parallel"],
           "openvino": ["openvino"]}[who]
    sh([sys.executable, __file__, *sub, "--onnx", str(m), "--imgsz", str(side), "--batch",
        str(batch), "--threads", str(a.threads), "--budget-s", str(a.budget_s), *common,
        "--out", str(out)], env)


def cmd_run(a):
    out = Path(a.out_dir)
    if not a.no_build:
        subprocess.run(["cargo", "build", "--release", "--bin", "export", "--bin",
                        "bench_predict"], cwd=ROOT, check=True)
    models = prepare(a, out)
    who = ["ours", "ort-seq", "ort-par"] + ([] if a.no_openvino else ["openvino"])
    for r in range(1, a.rounds + 1):
        order = who[r % len(who):] + who[: r % len(who)]
        for name, (w, files) in models.items():
            for side in a.imgsz:
                for batch in a.batch:
                    for k in order:
                        f = out / "cells" / f"{name}-{side}-b{batch}" / f"{k}-{r}.json"
                        if not f.exists():  # a rerun keeps what an interrupted one finished
                            time_cell(a, k, w, files[side], side, batch, f)
                    print(f"round {r}: {name} {side} b{batch} done "
                          f"(load {Path('/proc/loadavg').read_text().split()[0]})", flush=True)
    cmd_report(argparse.Namespace(dir=a.out_dir, out=str(out / "race.md")))


def cmd_report(a):
    rows = []
    for cell in sorted((Path(a.dir) / "cells").iterdir()):
        by = {}
        for f in cell.glob("*-*.json"):
            if f.name.endswith(".bench.json"):
                continue
            k, _ = f.stem.rsplit("-", 1)
            by.setdefault(k, []).append(json.loads(f.read_text()))
        if "ours" not in by:
            continue
        med = {k: statistics.median(d["median_ms_per_image"] for d in v) for k, v in by.items()}
        peak = {k: max(d["peak_rss_mib"] or 0 for d in v) for k, v in by.items()}
        added = {k: max((d["peak_rss_mib"] or 0) - (d["rss_before_model_mib"] or 0) for d in v)
                 for k, v in by.items()}
        ort = min((k for k in ("ort-seq", "ort-par") if k in med), key=med.get, default=None)
        name, side, batch = cell.name.rsplit("-", 2)
        loads = [float(d["loadavg"].split()[0]) for v in by.values() for d in v]
        rows.append({
            "model": name, "imgsz": int(side), "batch": int(batch[1:]), "ms": med,
            "ort_best": ort, "ratio_ours_to_ort": med["ours"] / med[ort] if ort else None,
            "ratio_ours_to_openvino": med["ours"] / med["openvino"] if "openvino" in med else None,
            "peak_rss_mib": peak, "added_rss_mib": added, "rounds": len(by["ours"]),
            "loadavg_max": max(loads),
        })
    write_json(Path(a.out).with_suffix(".json"), rows)
    f = lambda v, p=1: "-" if v is None else f"{v:.{p}f}"
    lines = [
        "| model | side | batch | ours ms | ORT ms (mode) | ours/ORT | OpenVINO ms | ours/OV "
        "| peak MiB ours / ORT | added MiB ours / ORT | rounds | max load |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        o, m = r["ort_best"], r["ms"]
        lines.append(
            f"| {r['model']} | {r['imgsz']} | {r['batch']} | {f(m['ours'])} | "
            f"{f(m.get(o))} ({(o or '-').removeprefix('ort-')}) | {f(r['ratio_ours_to_ort'], 2)} | "
            f"{f(m.get('openvino'))} | {f(r['ratio_ours_to_openvino'], 2)} | "
            f"{f(r['peak_rss_mib']['ours'], 0)} / {f(r['peak_rss_mib'].get(o), 0)} | "
            f"{f(r['added_rss_mib']['ours'], 0)} / {f(r['added_rss_mib'].get(o), 0)} | "
            f"{r['rounds']} | {r['loadavg_max']:.2f} |")
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for n in ("ort", "openvino"):
        s = sub.add_parser(n)
        s.add_argument("--onnx", required=True)
        s.add_argument("--imgsz", type=int, required=True)
        s.add_argument("--batch", type=int, default=1)
        s.add_argument("--threads", type=int, default=2)
        s.add_argument("--runs", type=int, default=20)
        s.add_argument("--warmup", type=int, default=2)
        s.add_argument("--budget-s", type=float, default=3.0)
        s.add_argument("--out", required=True)
        if n == "ort":
            s.add_argument("--mode", choices=["sequential", "parallel"], default="sequential")
    s = sub.add_parser("run")
    s.add_argument("--configs", nargs="+", default=CONFIGS)
    s.add_argument("--imgsz", type=int, nargs="+", default=[320, 640])
    s.add_argument("--batch", type=int, nargs="+", default=[1, 8])
    s.add_argument("--rounds", type=int, default=3)
    s.add_argument("--threads", type=int, default=2)
    s.add_argument("--runs", type=int, default=20)
    s.add_argument("--warmup", type=int, default=2)
    s.add_argument("--budget-s", type=float, default=3.0)
    s.add_argument("--out-dir", default="runs/onnx-race")
    s.add_argument("--no-openvino", action="store_true")
    s.add_argument("--no-build", action="store_true")
    s = sub.add_parser("report")
    s.add_argument("--dir", required=True)
    s.add_argument("--out", required=True)
    a = p.parse_args()
    {"ort": cmd_ort, "openvino": cmd_openvino, "run": cmd_run, "report": cmd_report}[a.cmd](a)


if __name__ == "__main__":
    main()
