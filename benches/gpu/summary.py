"""Collects what benches/gpu/run.sh wrote under OUT into summary.{json,csv,md}: per bench row
ours (on the GPU: CUDA, or wgpu where CUDA could not build) and PyTorch (eager, bf16 autocast) medians, images/s, device memory and the
ratios ours / PyTorch; the training run's images/s per epoch; the GPU's peak memory as
nvidia-smi saw it.

    python3 benches/gpu/summary.py OUT

Standard library only. A missing input (a step that did not run) leaves its columns empty.
"""

import csv
import json
import re
import sys
from pathlib import Path


def rows_of(path):
    try:
        return {r["row"]: r for r in json.loads(path.read_text())["rows"]}
    except (OSError, ValueError, KeyError):
        return {}


def batch_of(shape):
    m = re.match(r"\[(\d+)", shape or "")
    return int(m.group(1)) if m else None


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = Path(sys.argv[1])
    ours = rows_of(out / "bench-citrus-gpu.json")
    eager = rows_of(out / "bench-torch-cuda.json")
    bf16 = rows_of(out / "bench-torch-cuda-bf16.json")
    table = []
    for row in list(dict.fromkeys([*ours, *eager, *bf16])):
        o, e, b = ours.get(row), eager.get(row), bf16.get(row)
        shape = (o or e or b)["shape"]
        n = batch_of(shape)
        ms = lambda r: r["median_ms"] if r else None
        ips = lambda r: n * 1e3 / r["median_ms"] if r and n else None
        ratio = lambda r: o["median_ms"] / r["median_ms"] if o and r else None
        table.append(dict(
            row=row, shape=shape, ours_ms=ms(o), ours_images_per_s=ips(o),
            ours_device_mib=o.get("device_reserved_mib") if o else None,
            torch_ms=ms(e), torch_images_per_s=ips(e),
            torch_device_mib=e.get("device_reserved_mib") if e else None,
            ratio_vs_torch=ratio(e), torch_bf16_ms=ms(b), ratio_vs_torch_bf16=ratio(b)))

    train = []
    results = out / "runs" / "ac-yolo-640" / "results.csv"
    if results.is_file():
        with results.open() as f:
            for r in csv.DictReader(f):
                train.append({k.strip(): v.strip() for k, v in r.items() if k})

    peak_mib, gpu = None, None
    smi = out / "nvidia-smi.csv"
    if smi.is_file():
        for line in smi.read_text().splitlines():
            parts = [p.strip() for p in line.split(",")]
            if len(parts) >= 3 and parts[2].endswith("MiB"):
                gpu = parts[1]
                used = float(parts[2].split()[0])
                peak_mib = used if peak_mib is None else max(peak_mib, used)

    backend = (out / "backend").read_text().strip() if (out / "backend").is_file() else None
    doc = dict(gpu=gpu, backend=backend, nvidia_smi_peak_used_mib=peak_mib, bench=table, train_epochs=train)
    (out / "summary.json").write_text(json.dumps(doc, indent=1))
    if table:
        with (out / "summary.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)

    f = lambda v, p=1: "-" if v is None else f"{v:.{p}f}"
    md = [f"GPU: {gpu or 'unknown'}, ours on {backend or '?'}; peak memory used (nvidia-smi, whole run): {f(peak_mib, 0)} MiB",
          "", "| row | shape | ours ms | ours img/s | ours MiB | torch ms | torch img/s | torch MiB "
          "| ours/torch | torch bf16 ms | ours/bf16 |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table:
        md.append(f"| {r['row']} | {r['shape']} | {f(r['ours_ms'], 2)} | {f(r['ours_images_per_s'])} "
                  f"| {f(r['ours_device_mib'], 0)} | {f(r['torch_ms'], 2)} | {f(r['torch_images_per_s'])} "
                  f"| {f(r['torch_device_mib'], 0)} | {f(r['ratio_vs_torch'], 2)} "
                  f"| {f(r['torch_bf16_ms'], 2)} | {f(r['ratio_vs_torch_bf16'], 2)} |")
    if train:
        md += ["", "Training (ac-yolo, applebbch81, 640, batch 16), per epoch:", ""]
        keys = [k for k in ("epoch", "images_per_s", "epoch_s", "val_images_per_s", "val_s",
                            "metrics/mAP50") if k in train[0]]
        md += ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        md += ["| " + " | ".join(r[k] for k in keys) + " |" for r in train]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
