#!/usr/bin/env bash
# Both papers' ablation tables on applebbch81 and the OTA vs ComputeLoss pair on the
# CA-YOLOv7 row, at one budget (issue 13). Resumable: run it again after an interruption and
# finished runs are read back (runs/ablation*/).
#
#   EPOCHS=3 SEEDS=2 IMGSZ=320 bash benches/ablation/run.sh   [CL_SEEDS=K: seeds of the ComputeLoss side]
#
# Writes benches/ablation/{ac-yolo,ca-yolov7}.{md,json} and
# benches/ablation/computeloss/ca-yolov7.{md,json} (the CA-YOLOv7 row with YOLOv5's ComputeLoss;
# the OTA side is that row of ca-yolov7.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
EPOCHS=${EPOCHS:-3}
SEEDS=${SEEDS:-2}
IMGSZ=${IMGSZ:-320}
DATA=${DATA:-../shared/datasets/applebbch81/data.yaml}
[ -f "$DATA" ] || { echo "no $DATA: this needs the applebbch81 dataset beside the checkout" >&2; exit 2; }
cargo build --release --bin ablate
common=(--data "$DATA" --imgsz "$IMGSZ" --epochs "$EPOCHS" --seeds "$SEEDS")
target/release/ablate --table ac-yolo "${common[@]}"
# The OTA vs ComputeLoss pair first (the CA-YOLOv7 row both ways: its OTA runs are the
# table's own, read back below), then the rest of the CA-YOLOv7 table.
target/release/ablate --table ca-yolov7 --rows ca-yolov7 "${common[@]}" --out runs/ablation/ota-row
target/release/ablate --table ca-yolov7 --rows ca-yolov7 "${common[@]:0:6}" --seeds "${CL_SEEDS:-$SEEDS}" \
  --set loss.assigner=yolov5 \
  --runs runs/ablation-computeloss --out benches/ablation/computeloss
target/release/ablate --table ca-yolov7 "${common[@]}"
