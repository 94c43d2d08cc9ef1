"""Runs every benchmark row on both implementations, row by row (ours, then PyTorch, so both
see the same machine load), and prints time(ours) / time(PyTorch) for each.

    python3 benches/compare.py --bench target/release/bench --python benches/pytorch/.venv/bin/python
        [--rows a,b] [--threads 2] [--out benches/results] [-- extra args for both]

Standard library only, so it runs outside the PyTorch venv too.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run_json(cmd, path):
    out = subprocess.run(cmd + ["--json", str(path)], capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{out.stdout}\n{out.stderr}")
    return json.loads(Path(path).read_text())["rows"][0]


def fmt(v, prec=2):
    return "-" if v is None else f"{v:.{prec}f}"


def table(pairs):
    lines = [
        "| row | shape | ours ms | PyTorch ms | ours/PyTorch | CPU ms ours | CPU ms PyTorch | "
        "CPU ratio | ours MiB | PyTorch MiB | params (ours = PyTorch) | GFLOPs | ours GFLOP/s | "
        "PyTorch GFLOP/s | PyTorch OMP wait |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---|",
    ]
    for o, t in pairs:
        ratio = o["median_ms"] / t["median_ms"]
        if o["params"] is None:
            params = "-"
        else:
            params = f"{o['params']} = {t['params']}"
        g = o["gflops"]
        t_gfs = g / (t["median_ms"] / 1e3) if g else None
        oc, tc = o.get("cpu_ms"), t.get("cpu_ms")
        cpu_ratio = oc / tc if oc and tc else None
        lines.append(
            f"| {o['row']} | {o['shape']} | {o['median_ms']:.2f} | {t['median_ms']:.2f} | "
            f"{ratio:.2f} | {fmt(oc)} | {fmt(tc)} | {fmt(cpu_ratio)} | "
            f"{fmt(o['peak_rss_mib'], 0)} | {fmt(t['peak_rss_mib'], 0)} | {params} | "
            f"{fmt(g)} | {fmt(o['gflops_per_s'], 1)} | {fmt(t_gfs, 1)} | "
            f"{t.get('omp_wait_policy', '-')} |")
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bench", required=True, help="the citrus bench binary")
    p.add_argument("--python", required=True, help="python of the PyTorch venv")
    p.add_argument("--rows", help="comma-separated (default: all of bench --list)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=str(HERE / "results"))
    p.add_argument("extra", nargs="*", help="arguments passed to both (after --)")
    a = p.parse_args()
    rows = a.rows.split(",") if a.rows else subprocess.run(
        [a.bench, "--list"], capture_output=True, text=True, check=True).stdout.split()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    common = ["--threads", str(a.threads)] + a.extra
    pairs = []
    for r in rows:
        tmp = out / f".{stamp}.row.json"
        o = run_json([a.bench, "--rows", r] + common, tmp)
        t = run_json([a.python, "-W", "ignore", str(HERE / "pytorch" / "bench.py"), "--rows", r]
                     + common, tmp)
        tmp.unlink()
        # The ratio only means something for the same network: a mirror in models.py that
        # drifted from crates/model (a layer more or less) must stop the run, not print.
        if o["params"] != t["params"]:
            sys.exit(f"row {r}: parameter counts differ, ours {o['params']} vs PyTorch "
                     f"{t['params']}: benches/pytorch/models.py no longer mirrors crates/model")
        print(f"{r:<24} ours {o['median_ms']:>10.2f} ms  PyTorch {t['median_ms']:>10.2f} ms  "
              f"ratio {o['median_ms'] / t['median_ms']:.2f}", file=sys.stderr, flush=True)
        pairs.append((o, t))
    text = table(pairs)
    print(text)
    load = Path("/proc/loadavg").read_text().split()[:3]
    (out / f"{stamp}.json").write_text(json.dumps(
        {"threads": a.threads, "loadavg_after": load, "rows": [{"ours": o, "pytorch": t}
                                                               for o, t in pairs]}, indent=1))
    (out / f"{stamp}.md").write_text(text + "\n")
    print(f"\nload average after the run: {' '.join(load)}; written {out}/{stamp}.{{json,md}}",
          file=sys.stderr)


if __name__ == "__main__":
    main()
