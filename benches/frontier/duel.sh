#!/usr/bin/env bash
# Issue 19's claim checked with both sides timed in alternation: one of our checkpoints and one
# ultralytics model (trained by run.sh), batch 1 at 320 px (or --batch/--imgsz), ROUNDS rounds;
# each round times ours (bench_predict, the network's forward as run.sh takes it), then
# PyTorch fused at both OpenMP wait policies. This VM drifts 10-30 % from minute to minute, so
# one sequential pass (run.sh) can put the same network at 30 or 45 ms; alternating rounds
# expose both sides to the same drift. Writes runs/frontier/duel/<ours>-<theirs>-<size>-b<batch>.json
# and prints the medians over rounds (benches/frontier/duel-*.json: copies of results quoted in the README).
#
#   bash benches/frontier/duel.sh --ours checkpoints/ac-yolo-n-applebbch81-30e.safetensors \
#        [--theirs yolov8n] [--rounds 7] [--imgsz 320] [--batch 1] [--threads 2]
set -euo pipefail
cd "$(dirname "$0")/../.."
ours="" theirs=yolov8n rounds=7 imgsz=320 batch=1 threads=2
while [ $# -gt 0 ]; do
    case "$1" in
        --ours) ours=$2; shift 2 ;;
        --theirs) theirs=$2; shift 2 ;;
        --rounds) rounds=$2; shift 2 ;;
        --imgsz) imgsz=$2; shift 2 ;;
        --batch) batch=$2; shift 2 ;;
        --threads) threads=$2; shift 2 ;;
        *) echo "duel.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
[ -n "$ours" ] || { echo "duel.sh: --ours W.safetensors is required" >&2; exit 2; }
w="runs/frontier/$theirs/weights/best.pt"
[ -f "$w" ] || { echo "duel.sh: $w not found: train it with benches/frontier/run.sh" >&2; exit 1; }
py="${CITRUS_TORCH_VENV:-benches/pytorch/.venv}/bin/python"
fr=benches/frontier/frontier.py
export RAYON_NUM_THREADS=$threads OMP_NUM_THREADS=$threads
cargo build --release --bin bench_predict
name=$(basename "$ours" .safetensors)
dir="runs/frontier/duel/$name-$theirs-$imgsz-b$batch"
mkdir -p "$dir"
runs=$((batch == 1 ? 30 : 8))
for r in $(seq 1 "$rounds"); do
    target/release/bench_predict --weights "$ours" --imgsz "$imgsz" --batch "$batch" \
        --tile-runs 0 --runs "$runs" --warmup 3 --out "$dir/bench-$r.json" > /dev/null
    "$py" "$fr" bench --json "$dir/bench-$r.json" --out "$dir/ours-$r.json"
    env -u OMP_WAIT_POLICY "$py" "$fr" torch --weights "$w" --imgsz "$imgsz" --batch "$batch" \
        --threads "$threads" --reps "$runs" --out "$dir/torch-default-$r.json" > /dev/null
    OMP_WAIT_POLICY=PASSIVE "$py" "$fr" torch --weights "$w" --imgsz "$imgsz" --batch "$batch" \
        --threads "$threads" --reps "$runs" --out "$dir/torch-PASSIVE-$r.json" > /dev/null
    echo "round $r done"
done
"$py" - "$dir" "$rounds" "$name" "$theirs" <<'PY'
import json, statistics, sys, pathlib
d, rounds, ours, theirs = pathlib.Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
ms = lambda f: json.loads((d / f).read_text())["median_ms_per_image"]
rows = {k: [ms(f"{k}-{r}.json") for r in range(1, rounds + 1)]
        for k in ("ours", "torch-default", "torch-PASSIVE")}
med = {k: statistics.median(v) for k, v in rows.items()}
best = min(("torch-default", "torch-PASSIVE"), key=med.get)
loads = [json.loads((d / f"ours-{r}.json").read_text())["loadavg"] for r in range(1, rounds + 1)]
doc = {"ours": ours, "theirs": theirs, "rounds": rows, "median_over_rounds": med,
       "peer_best_policy": best, "ratio_ours_to_peer": med["ours"] / med[best],
       "loadavg_per_round": loads}
(d.parent / f"{d.name}.json").write_text(json.dumps(doc, indent=1) + "\n")
for k, v in rows.items():
    print(f"{k:14s} median {med[k]:6.1f} ms  rounds: {' '.join(f'{x:.1f}' for x in v)}")
print(f"ours / {theirs} ({best}): {med['ours'] / med[best]:.2f}; written {d.parent / (d.name + '.json')}")
PY
