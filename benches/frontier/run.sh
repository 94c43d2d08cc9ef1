#!/usr/bin/env bash
# The accuracy-latency frontier on applebbch81 (issue 19): our released checkpoints and
# ultralytics' YOLOv8n and YOLO11n (trained here from scratch at the same budget), all scored
# on the same test split by our COCO code (pycocotools-exact) and timed the same way on this
# CPU. Writes benches/frontier/{table.md,results.json,frontier.png}; RESULTS.md reads them.
#
#   bash benches/frontier/setup.sh                      # once: ultralytics, onnxruntime, matplotlib
#   bash benches/frontier/run.sh [--epochs 30] [--ours A.safetensors,B.safetensors]
#        [--theirs yolov8n,yolo11n] [--sizes 320,640] [--batches 1,8] [--threads 2] [--no-train]
#        [--iou 0.7] [--papers configs/ac-yolo.toml,configs/ca-yolov7.toml]
#
# The papers' own full-width configs (--papers) are timed only: no applebbch81 checkpoint of
# them exists at this budget on 2 cores, so the plot shows their latency as a line.
#
# Both sides' test predictions use the same NMS IoU, ultralytics' validation default 0.7 (on
# applebbch81's val split it also gave our ac-yolo-n-30e a higher mAP50-95 than our own
# default 0.6: 0.534 against 0.530).
#
# Resumable: every step writes one file under runs/frontier/<model>/ and is skipped when that
# file exists (ultralytics' training resumes from its last.pt). Time it on an idle machine:
# the load average is recorded beside every latency.
set -euo pipefail
cd "$(dirname "$0")/../.."
data=../shared/datasets/applebbch81
runs=runs/frontier
epochs=30
ours=$(ls checkpoints/*applebbch81*.safetensors | paste -sd, -)
theirs=yolov8n,yolo11n
sizes=320,640
batches=1,8
threads=2
train=1
iou=0.7
papers=configs/ac-yolo.toml,configs/ca-yolov7.toml
while [ $# -gt 0 ]; do
    case "$1" in
        --epochs) epochs=$2; shift 2 ;;
        --ours) ours=$2; shift 2 ;;
        --theirs) theirs=$2; shift 2 ;;
        --sizes) sizes=$2; shift 2 ;;
        --batches) batches=$2; shift 2 ;;
        --threads) threads=$2; shift 2 ;;
        --no-train) train=0; shift ;;
        --iou) iou=$2; shift 2 ;;
        --papers) papers=$2; shift 2 ;;
        *) echo "run.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
[ -f "$data/data.yaml" ] || { echo "run.sh: $data not found (../shared beside the checkout)" >&2; exit 1; }
venv="${CITRUS_TORCH_VENV:-benches/pytorch/.venv}"
py="$venv/bin/python"
"$py" -c 'import ultralytics, onnxruntime, matplotlib' 2>/dev/null ||
    { echo "run.sh: run benches/frontier/setup.sh first" >&2; exit 1; }
fr=benches/frontier/frontier.py
export RAYON_NUM_THREADS=$threads OMP_NUM_THREADS=$threads
cargo build --release --bin eval --bin bench_predict --bin export --bin dataset
bin=target/release
mkdir -p "$runs"

# The test split as COCO ground truth (file names relative to the dataset folder).
gt="$runs/gt/test.json"
[ -f "$gt" ] || "$bin/dataset" convert --from yolo --to coco --input "$data/data.yaml" \
    --split test --output "$runs/gt"

# ultralytics reads list entries relative to the working directory: give it absolute ones.
abs=$(cd "$data" && pwd)
mkdir -p "$runs/data"
for s in train val test; do sed "s|^|$abs/|" "$data/$s.txt" > "$runs/data/$s.txt"; done
printf 'path: %s\ntrain: train.txt\nval: val.txt\ntest: test.txt\nnames:\n  0: apple\n' \
    "$(cd "$runs/data" && pwd)" > "$runs/data/data.yaml"

# ONNX Runtime on DIR/model-SIZE.onnx at every batch (each side's exported graph).
ort_latency() {
    local d=$1 s=$2 b out
    for b in ${batches//,/ }; do
        out="$d/latency-onnxruntime-$s-b$b.json"
        [ -f "$out" ] || "$py" "$fr" onnx --onnx "$d/model-$s.onnx" --imgsz "$s" --batch "$b" \
            --threads "$threads" --out "$out"
    done
}

# Our latency at size S, every batch, into DIR/latency-flex-S-bB.json: bench_predict on the
# network SOURCE... names (--weights W or --configs C), RUNS1 runs at batch 1 and RUNSB above.
flex_latency() {
    local d=$1 s=$2 runs1=$3 runsb=$4 warmup=$5 b out
    shift 5
    for b in ${batches//,/ }; do
        out="$d/latency-flex-$s-b$b.json"
        [ -f "$out" ] && continue
        "$bin/bench_predict" "$@" --imgsz "$s" --batch "$b" --tile-runs 0 \
            --runs $((b == 1 ? runs1 : runsb)) --warmup "$warmup" --out "$d/bench-$s-b$b.json"
        "$py" "$fr" bench --json "$d/bench-$s-b$b.json" --out "$out"
    done
}
# Our latency: bench_predict on the checkpoint (its own config and weights), and its ONNX
# export through ONNX Runtime.
for ck in ${ours//,/ }; do
    name=$(basename "$ck" .safetensors)
    d="$runs/$name"
    mkdir -p "$d"
    if [ ! -f "$d/test-metrics.json" ]; then
        "$bin/eval" --weights "$ck" --data "$data/data.yaml" --split test --imgsz 320 \
            --iou "$iou" --project "$d" --name eval
        cp "$d/eval/metrics.json" "$d/test-metrics.json"
    fi
    "$py" - "$d" "$name" <<'PY'
import json, sys, pathlib
d, name = pathlib.Path(sys.argv[1]), sys.argv[2]
m = json.loads((d / "test-metrics.json").read_text())["model"]
(d / "model.json").write_text(json.dumps({"name": name, "source": "citrus", "params": m["params"]}) + "\n")
PY
    for s in ${sizes//,/ }; do
        flex_latency "$d" "$s" 30 8 3 --weights "$ck"
        [ -f "$d/model-$s.onnx" ] || "$bin/export" --weights "$ck" --imgsz "$s" --dynamic-batch \
            --out "$d/model-$s.onnx"
        ort_latency "$d" "$s"
    done
done

# The papers' configs: latency only (random weights time the same as trained ones).
for cfg in ${papers//,/ }; do
    name="$(basename "$cfg" .toml) (paper's, untrained)"
    d="$runs/paper-$(basename "$cfg" .toml)"
    mkdir -p "$d"
    echo "{\"name\": \"$name\", \"source\": \"citrus\"}" > "$d/model.json"
    for s in ${sizes//,/ }; do
        flex_latency "$d" "$s" 10 3 1 --configs "$cfg"
    done
done

# ultralytics: train from scratch, predict the test split, score it with our eval, time it.
for m in ${theirs//,/ }; do
    d="$runs/$m"
    mkdir -p "$d"
    if [ ! -f "$d/finished" ]; then
        [ "$train" = 1 ] || { echo "run.sh: $m not trained (--no-train): skipped"; continue; }
        "$py" "$fr" train --model "$m" --data "$runs/data/data.yaml" --imgsz 320 \
            --epochs "$epochs" --out "$d"
    fi
    w="$d/weights/best.pt"
    [ -f "$d/dt-test.json" ] || "$py" "$fr" predict --weights "$w" --gt "$gt" --images "$data" \
        --imgsz 320 --iou "$iou" --out "$d/dt-test.json"
    [ -f "$d/test-metrics.json" ] || "$bin/eval" --coco-gt "$gt" --coco-dt "$d/dt-test.json" \
        --json "$d/test-metrics.json"
    echo "{\"name\": \"$m\", \"source\": \"ultralytics\", \"epochs\": $epochs}" > "$d/model.json"
    for s in ${sizes//,/ }; do
        for b in ${batches//,/ }; do
            # PyTorch at both OpenMP wait policies; the report keeps the faster.
            for policy in default PASSIVE; do
                out="$d/latency-pytorch-$s-b$b-$policy.json"
                [ -f "$out" ] && continue
                if [ "$policy" = default ]; then
                    env -u OMP_WAIT_POLICY "$py" "$fr" torch --weights "$w" --imgsz "$s" \
                        --batch "$b" --threads "$threads" --out "$out"
                else
                    OMP_WAIT_POLICY=PASSIVE "$py" "$fr" torch --weights "$w" --imgsz "$s" \
                        --batch "$b" --threads "$threads" --out "$out"
                fi
            done
        done
        [ -f "$d/model-$s.onnx" ] || "$py" "$fr" export --weights "$w" --imgsz "$s" \
            --out "$d/model-$s.onnx"
        ort_latency "$d" "$s"
    done
done

"$py" "$fr" report --runs "$runs" --out benches/frontier
