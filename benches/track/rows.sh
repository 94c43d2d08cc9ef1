#!/usr/bin/env bash
# Tracking and counting on synthetic row sequences, tracker against tracker on the same boxes.
#
#   benches/track/rows.sh OUT SEQ [SEQ ...]      (SEQ: a `dataset synth --sequence row` folder)
#
# Per sequence: the detector once (`predict --track --conf 0.05`, its detections.txt), then on
# those same boxes, and on the true boxes (gt.txt as detections), our tracker in 2D and in 3D
# (`deploy count`, with --poses and --truth for 3D) and, when PEERS_PY names a Python with
# Roboflow's `trackers` (pip install trackers==2.6.1), the peers (benches/track/peers.py).
# Every track file is scored by `eval --mot-gt --mot-dt`. Writes OUT/rows.csv.
# Needs: cargo build --release --bin predict --bin deploy --bin eval.
# WEIGHTS defaults to the released citrus file.
set -euo pipefail
out=$1; shift
weights=${WEIGHTS:-checkpoints/ac-yolo-n-citrus-joint.safetensors}
bin=target/release
mkdir -p "$out"
csv="$out/rows.csv"
echo "sequence,fps,boxes,tracker,mota,idf1,hota,id_switches,gt_ids,pred_ids,counted,truth,truth_countable,count_error,count_error_countable" > "$csv"
score() { # seq fps boxes tracker tracks.txt [count.json]
    "$bin/eval" --mot-gt "$1/gt/gt.txt" --mot-dt "$5" --json "$5.mot.json" > /dev/null
    python3 - "$@" <<'PY' >> "$csv"
import json, sys
seq, fps, boxes, name, tracks = sys.argv[1:6]
m = json.load(open(tracks + ".mot.json"))
c = json.load(open(sys.argv[6])) if len(sys.argv) > 6 else {}
r = c.get("row", {})
f = lambda v: "" if v is None else (f"{v:.4f}" if isinstance(v, float) else str(v))
print(",".join([seq.rstrip("/").split("/")[-1], fps, boxes, name] + [f(m[k]) for k in
      ["mota", "idf1", "hota", "id_switches", "num_gt_ids", "num_pred_ids"]] +
      [f(c.get("counted")), f(r.get("truth")), f(c.get("truth_countable")),
       f(r.get("count_error")), f(c.get("count_error_countable"))]))
PY
}
for seq in "$@"; do
    name=$(basename "$seq")
    fps=$(python3 -c "import json; print(json.load(open('$seq/poses.json'))['fps'])")
    d="$out/$name"
    mkdir -p "$d"
    "$bin/predict" --track --source "$seq/images" --weights "$weights" --conf 0.05 \
        --save-dir "$d/detector" > "$d/predict.log"
    awk -F, '{printf "%s,-1,%s,%s,%s,%s,0.9,-1,-1,-1\n",$1,$3,$4,$5,$6}' "$seq/gt/gt.txt" \
        > "$d/true-boxes.txt"
    for boxes in detector true; do
        det="$d/detector/detections.txt"
        [ "$boxes" = true ] && det="$d/true-boxes.txt"
        for mode in 2d 3d; do
            extra=()
            [ "$mode" = 3d ] && extra=(--poses "$seq/poses.json" --truth "$seq/gt/fruits.csv")
            o="$d/$boxes-ours-$mode"
            "$bin/deploy" count --frames "$seq/images" --detections "$det" "${extra[@]}" \
                --out "$o" > "$o.log" 2>&1
            score "$seq" "$fps" "$boxes" "ours-$mode" "$o/tracks.txt" "$o/count.json"
        done
        if [ -n "${PEERS_PY:-}" ]; then
            "$PEERS_PY" benches/track/peers.py --det "$det" --frames "$seq/images" --fps "$fps" \
                --out "$d/$boxes-peers" > "$d/$boxes-peers.log" 2>&1
            for t in "$d/$boxes-peers"/*.txt; do
                score "$seq" "$fps" "$boxes" "$(basename "$t" .txt)" "$t"
            done
        fi
    done
    echo "$name done"
done
column -s, -t < "$csv"
