#!/usr/bin/env bash
# SIGINT at N random instants of a short training run (issue 39): each interrupted run is
# resumed to the end and its final weights compared byte for byte with an uninterrupted
# run's. Outside CI (it trains 2N+1 tiny runs); the in-CI version is
# crates/train/tests/hostile_resume.rs (one signal inside the first save, one before it).
#
#   benches/reliability/sigint.sh [N=50] [CSV=benches/reliability/sigint.csv]
#
# Needs target/release/train (cargo build --release -p citrus-train --bin train), or TRAIN.
# Prints one summary line; writes one CSV row per instant:
#   instant_s,exit,epochs_saved,resume_exit,same_last,same_best
# "same" compares the tensors' bytes with cmp and the header as JSON (its metadata table is
# a hash map, written in an order that varies run to run).
set -euo pipefail
N=${1:-50}
CSV=${2:-benches/reliability/sigint.csv}
TRAIN=${TRAIN:-target/release/train}
W=$(mktemp -d /tmp/citrus-sigint.XXXXXX)
trap 'rm -rf "$W"' EXIT
# configs/default.toml's AC-YOLO at width 0.125 on 12 synthetic images of 64 px, 2 epochs.
ARGS=(--config configs/default.toml
  --set train.name=s --set train.epochs=2 --set train.imgsz=64 --set train.batch=4
  --set train.nbs=4 --set train.warmup_epochs=0.0 --set train.close_mosaic=0
  --set train.cache_images=false --set train.patience=0 --set model.width=0.125
  --set "train.synth.dir=\"$W/ds\"" --set train.synth.images=12)

same() { # same A B: tensors byte for byte, headers as JSON
  python3 - "$1" "$2" <<'PY' || return 1
import json, struct, sys, subprocess, tempfile
parts = []
for p in sys.argv[1:]:
    b = open(p, 'rb').read()
    n = struct.unpack('<Q', b[:8])[0]
    parts.append((json.loads(b[8:8 + n]), b[8 + n:]))
files = []
for _, data in parts:
    f = tempfile.NamedTemporaryFile(delete=False); f.write(data); f.close(); files.append(f.name)
same_data = subprocess.run(['cmp', '-s', *files]).returncode == 0
sys.exit(0 if same_data and parts[0][0] == parts[1][0] else 1)
PY
}

# The first run also generates the synthetic dataset; the instants are drawn over a second,
# warm run's length (what every interrupted run takes), so none falls after the end.
"$TRAIN" "${ARGS[@]}" --runs "$W/cold" >/dev/null 2>"$W/cold.log"
t0=$(date +%s.%N)
"$TRAIN" "${ARGS[@]}" --runs "$W/straight" >/dev/null 2>"$W/straight.log"
T=$(echo "$(date +%s.%N) - $t0" | bc)
echo "uninterrupted (warm) run: $T s" >&2

echo "instant_s,exit,epochs_saved,resume_exit,same_last,same_best" >"$CSV"
ok=0
for i in $(seq 1 "$N"); do
  at=$(python3 -c "import random; print(f'{random.uniform(0.05, $T):.3f}')")
  runs="$W/r$i"
  "$TRAIN" "${ARGS[@]}" --runs "$runs" >/dev/null 2>"$W/r$i.log" &
  pid=$!
  sleep "$at"
  kill -INT "$pid" 2>/dev/null || true
  code=0; wait "$pid" || code=$?
  saved=$(grep -o 'interrupted with [0-9]* epochs saved' "$W/r$i.log" | grep -o '[0-9]*' || echo -)
  rcode=-
  if [ "$code" -ne 0 ]; then
    rcode=0; "$TRAIN" --resume "$runs/s" >/dev/null 2>>"$W/r$i.log" || rcode=$?
  fi
  sl=no; sb=no
  same "$W/straight/s/weights/last.safetensors" "$runs/s/weights/last.safetensors" 2>/dev/null && sl=yes
  same "$W/straight/s/weights/best.safetensors" "$runs/s/weights/best.safetensors" 2>/dev/null && sb=yes
  [ "$sl$sb" = yesyes ] && ok=$((ok + 1))
  echo "$at,$code,$saved,$rcode,$sl,$sb" >>"$CSV"
  echo "  $i: SIGINT at $at s -> exit $code (epochs saved $saved), resume exit $rcode, same weights: last $sl best $sb" >&2
  rm -rf "$runs"
done
echo "sigint: $ok/$N interrupted runs resumed to the uninterrupted run's weights (run $T s; $CSV)"
[ "$ok" -eq "$N" ]
