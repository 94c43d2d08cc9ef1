"""A/B of one change to our runtime, drift-proof: two settings of an environment variable
(or two `bench_predict` builds), timed in alternating short processes, ROUNDS rounds; reports
per model the median over rounds of B's time over A's (each round's pair ran within seconds
of each other, so the machine's minute-scale drift cancels).

    python3 benches/onnx/ab.py --var CITRUS_POOL_FORWARD --a 0 --b 1 --weights W1 W2 \\
        [--imgsz 320] [--batch 1] [--rounds 10] [--runs 30] [--threads 2]
    python3 benches/onnx/ab.py --var BIN --a /tmp/bench_predict.before \\
        --b target/release/bench_predict --weights W1     (--var BIN: the values are binaries)
"""
import argparse, json, os, statistics, subprocess, sys, tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
p = argparse.ArgumentParser()
p.add_argument("--var", required=True)
p.add_argument("--a", required=True)
p.add_argument("--b", required=True)
p.add_argument("--weights", nargs="+", required=True)
p.add_argument("--imgsz", type=int, default=320)
p.add_argument("--batch", type=int, default=1)
p.add_argument("--rounds", type=int, default=10)
p.add_argument("--runs", type=int, default=30)
p.add_argument("--threads", type=int, default=2)
p.add_argument("--stat", choices=["median_model_ms", "min_model_ms"], default="min_model_ms")
a = p.parse_args()
out = Path(tempfile.mkdtemp(prefix="ab-"))
ms = {v: {w: [] for w in a.weights} for v in (a.a, a.b)}
peak = {v: {w: [] for w in a.weights} for v in (a.a, a.b)}
for r in range(a.rounds):
    for v in ((a.a, a.b) if r % 2 == 0 else (a.b, a.a)):
        env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads))
        binary = v if a.var == "BIN" else str(ROOT / "target/release/bench_predict")
        if a.var != "BIN":
            env[a.var] = v
        f = out / f"{'a' if v == a.a else 'b'}-{r}.json"
        subprocess.run([binary, "--weights", *a.weights,
                        "--imgsz", str(a.imgsz), "--batch", str(a.batch), "--runs",
                        str(a.runs), "--warmup", "3", "--tile-runs", "0", "--out", str(f)],
                       env=env, check=True, capture_output=True)
        for m, w in zip(json.loads(f.read_text())["models"], a.weights):
            ms[v][w].append(m[a.stat])
            peak[v][w].append(m.get("peak_rss_mib") or 0)
    print(f"round {r + 1} (load {open('/proc/loadavg').read().split()[0]})", file=sys.stderr)
for w in a.weights:
    ratios = [b / x for x, b in zip(ms[a.a][w], ms[a.b][w])]
    print(f"{Path(w).stem} ({a.stat}): {a.var}={a.a} {statistics.median(ms[a.a][w]):.2f} ms, "
          f"={a.b} {statistics.median(ms[a.b][w]):.2f} ms; B/A median {statistics.median(ratios):.3f} "
          f"(range {min(ratios):.3f}-{max(ratios):.3f}, {a.rounds} rounds); peak RSS MiB "
          f"{max(peak[a.a][w]):.0f} / {max(peak[a.b][w]):.0f}")
