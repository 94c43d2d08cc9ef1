#!/usr/bin/env bash
# One command for the side-by-side benchmark: builds `bench`, makes the PyTorch venv if it is
# missing, then runs every row on both (same thread count) and prints ours/PyTorch per row.
#
#   benches/run.sh [--rows infer/ac-yolo-n,gemm] [--threads 2] [-- extra bench args]
# Not part of CI (PyTorch is a multi-GB download).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
cargo build --release -p citrus-train --bin bench
bash benches/pytorch/setup.sh
exec python3 benches/compare.py --bench target/release/bench \
    --python benches/pytorch/.venv/bin/python "$@"
