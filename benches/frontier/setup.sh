#!/usr/bin/env bash
# Adds ultralytics, ONNX Runtime and matplotlib to the PyTorch benchmark venv
# (benches/pytorch/.venv, made by benches/pytorch/setup.sh) for benches/frontier/run.sh.
# Outside CI. Everything the frontier run needs is installed here: it downloads nothing itself.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
bash "$here/../pytorch/setup.sh"
venv="${CITRUS_TORCH_VENV:-$here/../pytorch/.venv}"
if "$venv/bin/python" -c 'import ultralytics, onnx, onnxruntime, matplotlib' 2>/dev/null; then
    echo "frontier packages already in $venv"
    exit 0
fi
# torch stays as installed (no upgrade pulls a CUDA build in).
"$venv/bin/python" -m pip install --quiet ultralytics onnx onnxruntime matplotlib
"$venv/bin/python" -c 'import ultralytics, onnxruntime; print("ultralytics", ultralytics.__version__, "onnxruntime", onnxruntime.__version__)'
