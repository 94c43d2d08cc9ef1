#!/usr/bin/env bash
# What each of AC-YOLO's parts costs in forward time (issue 19): ac-yolo-n with one switch
# turned off at a time (Mish -> SiLU, no CBAM, no AC fusion, levels P3-P5 instead of P2-P4),
# all four off, and the yolov7 family's nano configs beside them, timed by bench_predict at
# 320 px (batch 1 and 8, 2 threads). This VM's times drift by 10-20 % from minute to minute, so
# every config is timed in ROUNDS interleaved rounds and the table gives the median of its
# rounds' medians. Latency does not depend on the weights: random-init nets stand for trained
# ones. What each switch gives in mAP is the ablation table's (benches/ablation/ac-yolo.md).
#
#   bash benches/frontier/switches.sh          # [ROUNDS=3] [BATCHES="1 8"]
#
# Writes benches/frontier/switches.{md,json}; the variant configs go to runs/frontier/switches/.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROUNDS=${ROUNDS:-3}
BATCHES=${BATCHES:-1 8}
export RAYON_NUM_THREADS=${THREADS:-2}
cargo build --release --bin bench_predict
dir=runs/frontier/switches
mkdir -p "$dir"
base=configs/ac-yolo-n.toml
# name|sed program on ac-yolo-n.toml
variants=(
  "ac-yolo-n|"
  "silu|s/\"mish\"/\"silu\"/g"
  "no-cbam|s/^cbam = true/cbam = false/"
  "no-ac|s/^ac = true/ac = false/"
  "p3-p5|s/^levels = \[2, 3, 4\]/levels = [3, 4, 5]/"
  "none|s/\"mish\"/\"silu\"/g; s/^cbam = true/cbam = false/; s/^ac = true/ac = false/; s/^levels = \[2, 3, 4\]/levels = [3, 4, 5]/"
)
configs=()
for v in "${variants[@]}"; do
    name=${v%%|*}
    prog=${v#*|}
    out="$dir/$name.toml"
    sed "$prog; s/^name = \"ac-yolo-n\"/name = \"$name\"/" "$base" > "$out"
    configs+=("$out")
done
configs+=(configs/ca-yolov7-n.toml configs/ablation/ca-yolov7-mobilenet-n.toml)
for b in $BATCHES; do
    for r in $(seq 1 "$ROUNDS"); do
        target/release/bench_predict --configs "${configs[@]}" --imgsz 320 --batch "$b" \
            --runs $((b == 1 ? 20 : 6)) --warmup 2 --tile-runs 0 --out "$dir/b$b-round$r.json"
    done
done
python3 - "$dir" "$BATCHES" <<'PY'
import json, statistics, sys, pathlib
d, batches = pathlib.Path(sys.argv[1]), sys.argv[2].split()
rows, loads = {}, []
for b in batches:
    for f in sorted(d.glob(f"b{b}-round*.json")):
        doc = json.loads(f.read_text())
        loads.append(doc["loadavg_before"])
        for m in doc["models"]:
            r = rows.setdefault(m["name"], {"params": m["params"]})
            r.setdefault(f"b{b}", []).append(m["median_ms"])
med = {n: {k: statistics.median(v) if isinstance(v, list) else v for k, v in r.items()}
       for n, r in rows.items()}
base = med["ac-yolo-n"]
what = {"ac-yolo-n": "AC-YOLO nano (Mish, CBAM, AC fusion, P2-P4)", "silu": "Mish -> SiLU",
        "no-cbam": "without CBAM", "no-ac": "without the AC fusion",
        "p3-p5": "levels P3-P5 instead of P2-P4", "none": "all four off (YOLOv4-like, SiLU)",
        "ca-yolov7-n": "CA-YOLOv7 nano", "ca-yolov7-mobilenet-n": "CA-YOLOv7-MobileNet nano"}
head = "| config | what | params | " + " | ".join(
    f"ms/image b{b} | vs ac-yolo-n b{b}" for b in batches) + " |"
lines = [head, "|" + "---|" * (3 + 2 * len(batches))]
for n, r in med.items():
    cells = [n, what.get(n, ""), f"{r['params'] / 1e6:.2f} M"]
    for b in batches:
        cells += [f"{r[f'b{b}']:.1f}", f"{r[f'b{b}'] - base[f'b{b}']:+.1f}"]
    lines.append("| " + " | ".join(cells) + " |")
table = "\n".join(lines)
pathlib.Path("benches/frontier/switches.md").write_text(
    table + f"\n\nMedian of {len(loads) // len(batches)} interleaved rounds per batch "
    "(bench_predict, 320 px, 2 threads, whole call per image); load averages before each "
    "round: " + "; ".join(loads) + "\n")
pathlib.Path("benches/frontier/switches.json").write_text(
    json.dumps({"models": med, "rounds": {n: r for n, r in rows.items()}, "loadavg": loads},
               indent=1) + "\n")
print(table)
PY
