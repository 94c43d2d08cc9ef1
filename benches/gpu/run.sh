#!/usr/bin/env bash
# The measured GPU run, prepared for one NVIDIA machine (an H100, 16 cores, no network, about
# 10 minutes): build with CUDA (or wgpu, see below), check agreement with Flex, train ac-yolo on applebbch81 at 640
# for a fixed number of steps, and time the bench rows (ours on CUDA, PyTorch eager and bf16
# autocast on the same GPU where its venv has CUDA). Everything lands under $OUT (default
# runs/gpu): a log per step, steps.csv (step, exit status, seconds), nvidia-smi.csv (memory and
# utilisation every 0.5 s), the JSON of each benchmark, and summary.{json,csv,md}.
#
#   bash benches/gpu/run.sh [STEP...]    steps: build check train bench torch summary
#                                        (default: all, in that order)
#
# Time budget (each step has its own timeout; a step that fails or runs out does not stop the
# others): build 360 s, check 60 s, train 150 s, bench 120 s, torch 2 x 60 s, summary 10 s.
# A cold build of the workspace with CUDA takes several minutes even on 16 cores: where the
# build step has not run on this machine before, run `bash benches/gpu/run.sh build` in one
# call and `bash benches/gpu/run.sh check train bench torch summary` in the next (cargo keeps
# target/ between calls on the same machine). With CITRUS_GPU_BIN=DIR holding prebuilt `train`,
# `bench` and `gpu_agreement` executables (built elsewhere with `--features cuda`), the build
# step is skipped.
#
# The backend: CUDA where cubecl-cuda can build, which needs its LLVM bundle
# (~/.local/share/tracel/tracel-llvm-23.1.0-4, downloaded from GitHub by the first CUDA build
# on a machine with network); otherwise wgpu on the card's Vulkan driver (NVIDIA's Vulkan ICD,
# pinned with VK_ICD_FILENAMES so a software adapter is never what gets timed). CITRUS_GPU=cuda
# or wgpu forces one. The choice is kept in $OUT/backend for the later steps.
#
# Environment: OUT, CITRUS_DATA (default ../shared/datasets/applebbch81/data.yaml, or
# `synthetic`: the built-in orchard, CITRUS_SYNTH_IMAGES of them),
# CITRUS_TRAIN_IMAGES (images per training epoch, default 480: 30 steps of batch 16, two
# epochs), CITRUS_PYTHON (a python with CUDA torch; default benches/pytorch/.venv/bin/python,
# then python3).
set -uo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"

OUT="${OUT:-runs/gpu}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
data="${CITRUS_DATA:-../shared/datasets/applebbch81/data.yaml}"
train_images="${CITRUS_TRAIN_IMAGES:-480}"
threads="$(nproc)"
# No network on the GPU machine: cargo uses the registry already on disk or fails at once.
export CARGO_NET_OFFLINE=true
bin="${CITRUS_GPU_BIN:-$root/${CARGO_TARGET_DIR:-target}/release}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
tracel_llvm="$HOME/.local/share/tracel/tracel-llvm-23.1.0-4/.tracel-llvm-installed"
# The driver's Vulkan ICD: the distribution's places, or the mounted driver folder of the
# lent machines (/usr/local/nvidia).
nvidia_icd="$(ls /usr/share/vulkan/icd.d/nvidia_icd*.json /etc/vulkan/icd.d/nvidia_icd*.json \
    /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd*.json 2>/dev/null | head -n1)"
rows="infer/ac-yolo,infer/ca-yolov7,train/ac-yolo,train/ca-yolov7"
sizes=(--imgsz 640 --train-imgsz 640 --train-batch 16 --full-width-batch 16)
timing=(--warmup 3 --reps 10 --min-reps 3 --budget 4 --threads "$threads")

steps=("$@")
[ ${#steps[@]} -gt 0 ] || steps=(build check train bench torch summary)
[ -f "$OUT/steps.csv" ] || echo "step,status,seconds" >"$OUT/steps.csv"

# step NAME SECONDS CMD...: runs CMD under a timeout (SIGINT first, so a training run can write
# what it has), its output in $OUT/NAME.log, and records how it ended in steps.csv.
step() {
    local name="$1" limit="$2"
    shift 2
    echo "== $name (at most ${limit} s) ==" >&2
    local t0=$SECONDS
    timeout --signal=INT --kill-after=15 "$limit" "$@" >"$OUT/$name.log" 2>&1
    local rc=$?
    echo "$name,$rc,$((SECONDS - t0))" >>"$OUT/steps.csv"
    tail -n 15 "$OUT/$name.log" >&2
    [ $rc -eq 124 ] && echo "$name: ran out of its ${limit} s" >&2
    return $rc
}

# The CUDA version cudarc binds to: nvcc's where there is one (cudarc asks it), else the
# newest version cudarc supports that the driver does too (nvidia-smi's "CUDA Version").
cuda_version() {
    command -v nvcc >/dev/null 2>&1 && return
    local v
    v="$(nvidia-smi 2>/dev/null | sed -n 's/.*CUDA Version: *\([0-9]*\)\.\([0-9]*\).*/\1 \2/p' | head -n1)"
    [ -n "$v" ] || return
    set -- $v
    local want=$(($1 * 1000 + $2 * 10))
    for s in 13040 13030 13020 13010 13000 12090 12080 12060 12050 12040 12030 12020 12010 12000; do
        if [ "$s" -le "$want" ]; then
            export CUDARC_CUDA_VERSION=$s
            echo "CUDARC_CUDA_VERSION=$s (driver CUDA $1.$2, no nvcc)" >&2
            return
        fi
    done
}

# The backend: CITRUS_GPU, else what an earlier call chose, else CUDA where it can build.
backend() {
    if [ -n "${CITRUS_GPU:-}" ]; then
        echo "$CITRUS_GPU"
    elif [ -s "$OUT/backend" ]; then
        cat "$OUT/backend"
    elif [ -e "$tracel_llvm" ] || timeout 10 curl -sfI https://github.com >/dev/null 2>&1; then
        echo cuda
    else
        echo wgpu
    fi
}
gpu="$(backend)"
case "$gpu" in
    cuda) ;;
    wgpu)
        if [ -z "$nvidia_icd" ]; then
            echo "wgpu: no NVIDIA Vulkan ICD (nvidia_icd.json) on this machine: the GPU is not reachable through Vulkan" >&2
        else
            export VK_ICD_FILENAMES="$nvidia_icd"
        fi
        ;;
    *) echo "CITRUS_GPU must be cuda or wgpu, not '$gpu'" >&2; exit 2 ;;
esac
echo "$gpu" >"$OUT/backend"
echo "backend: $gpu" >&2

build() {
    cargo build --release -p citrus-train --features "$gpu" --bins &&
        cargo test --release -p citrus-train --features "$gpu" --test gpu_agreement --no-run &&
        # A stable name for the test executable (cargo's carries a hash).
        cp "$(ls -t "$bin"/deps/gpu_agreement-* | grep -v '\.d$' | head -n1)" "$bin/gpu_agreement"
}

python_torch() {
    local p
    for p in "${CITRUS_PYTHON:-}" benches/pytorch/.venv/bin/python python3; do
        [ -n "$p" ] && "$p" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' \
            2>/dev/null && { echo "$p"; return; }
    done
}

nvidia-smi >"$OUT/nvidia-smi.txt" 2>&1 || echo "nvidia-smi failed: no NVIDIA driver?" >&2
nvidia-smi --query-gpu=timestamp,name,memory.used,memory.total,utilization.gpu \
    --format=csv -lms 500 >>"$OUT/nvidia-smi.csv" 2>/dev/null &
smi=$!
trap 'kill $smi 2>/dev/null' EXIT

for s in "${steps[@]}"; do
    case "$s" in
        build)
            if [ -n "${CITRUS_GPU_BIN:-}" ]; then
                echo "build: skipped, prebuilt binaries in $CITRUS_GPU_BIN" >&2
            else
                [ "$gpu" = cuda ] && cuda_version
                step build 360 bash -c "$(declare -f build); bin='$bin'; gpu='$gpu'; build"
            fi
            ;;
        check)
            step check 60 env "CITRUS_GPU_DEVICE=$gpu" "$bin/gpu_agreement" --nocapture --test-threads 1
            ;;
        train)
            # Two epochs of $train_images images (the first includes CUDA's kernel compilation,
            # the second is the steady rate), validation on the 192 val images after each.
            rm -rf "$OUT/runs/ac-yolo-640"
            # `CITRUS_DATA=synthetic`: the built-in orchard, generated first (a few seconds on 16
            # cores), 600 images by default (CITRUS_SYNTH_IMAGES).
            synth=()
            [ "$data" = synthetic ] && synth=(--set "train.synth.images=${CITRUS_SYNTH_IMAGES:-600}")
            step train 150 "$bin/train" --config configs/ac-yolo.toml --data "$data" --device "$gpu" \
                --runs "$OUT/runs" --name ac-yolo-640 --epochs 2 --set train.imgsz=640 \
                --set train.batch=16 --set "train.max_train_images=$train_images" \
                --set train.cache_images=true "${synth[@]}"
            ;;
        bench)
            step bench 120 "$bin/bench" --backend "$gpu" --rows "$rows" "${sizes[@]}" "${timing[@]}" \
                --configs configs --json "$OUT/bench-citrus-gpu.json" --table "$OUT/bench-citrus-gpu.md"
            ;;
        torch)
            py="$(python_torch)"
            if [ -z "$py" ]; then
                echo "torch: skipped: no python with CUDA torch (CITRUS_PYTHON, benches/pytorch/.venv, python3)" |
                    tee "$OUT/torch.log" >&2
                echo "torch,skipped,0" >>"$OUT/steps.csv"
                continue
            fi
            step torch-eager 60 "$py" -W ignore benches/pytorch/bench.py --device cuda --rows "$rows" \
                "${sizes[@]}" "${timing[@]}" --json "$OUT/bench-torch-cuda.json"
            step torch-bf16 60 "$py" -W ignore benches/pytorch/bench.py --device cuda --autocast bf16 \
                --rows "$rows" "${sizes[@]}" "${timing[@]}" --json "$OUT/bench-torch-cuda-bf16.json"
            ;;
        summary)
            step summary 10 python3 benches/gpu/summary.py "$OUT"
            ;;
        *)
            echo "unknown step '$s' (build check train bench torch summary)" >&2
            exit 2
            ;;
    esac
done
cat "$OUT/steps.csv" >&2
[ -f "$OUT/summary.md" ] && cat "$OUT/summary.md"
exit 0
