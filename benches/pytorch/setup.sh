#!/usr/bin/env bash
# Creates benches/pytorch/.venv with CPU PyTorch for the reference benchmark (not part of CI).
#
# PyTorch's own CPU wheel index is tried first (small, no CUDA libraries); where only PyPI is
# reachable, the PyPI wheel is installed instead (larger: it brings CUDA libraries that stay
# unused on a CPU machine). Re-running is cheap: an existing venv with torch is kept.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${CITRUS_TORCH_VENV:-$here/.venv}"
py="${PYTHON:-python3}"

if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import torch' 2>/dev/null; then
    echo "torch already in $venv: $("$venv/bin/python" -c 'import torch; print(torch.__version__)')"
    exit 0
fi
"$py" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
if ! "$venv/bin/python" -m pip install --quiet --retries 0 --timeout 15 torch \
        --index-url https://download.pytorch.org/whl/cpu; then
    echo "CPU wheel index not reachable; installing torch from PyPI" >&2
    "$venv/bin/python" -m pip install --quiet torch
fi
"$venv/bin/python" -c 'import torch; print("torch", torch.__version__, "threads", torch.get_num_threads())'
