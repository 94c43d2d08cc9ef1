#!/usr/bin/env bash
# GPU agreement check: builds each GPU feature and runs crates/train/tests/gpu_agreement.rs
# (ac-yolo-n and ca-yolov7-n, forward at 64x64 and one training step, GPU against Flex,
# within 1e-3 relative) on it.
#
#   bash benches/gpu/check.sh [wgpu] [cuda]      (default: both)
#
# wgpu runs on an NVIDIA card's Vulkan driver where there is one (nvidia_icd.json), else
# on Mesa's software Vulkan (lavapipe; installed with apt where missing and allowed), so this
# runs anywhere. The cuda feature needs no CUDA toolkit (cudarc loads libcuda and NVRTC at run
# time), but cubecl-cuda's build downloads a prebuilt LLVM (tracel-llvm, from GitHub) into
# ~/.local/share/tracel on first build: without it and without network the cuda part is
# skipped with a message. Its test runs only where the NVIDIA driver (libcuda) is present.
#
# Environment: CARGO_TARGET_DIR and CARGO_BUILD_JOBS as cargo reads them;
# CITRUS_WGPU_SOFTWARE=1 forces lavapipe even beside a GPU; CITRUS_CHECK_DEPLOY=1 builds
# citrus-deploy's binaries with the feature too; CITRUS_CHECK_LOG=FILE appends the
# test output there too. Exit status: non-zero when a build or an agreement test fails.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"

features=("$@")
[ ${#features[@]} -gt 0 ] || features=(wgpu cuda)
log="${CITRUS_CHECK_LOG:-/dev/null}"

have_nvidia() { command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; }
have_libcuda() { ldconfig -p 2>/dev/null | grep -q 'libcuda\.so'; }
# cubecl-cuda's build-time LLVM: installed already, or GitHub reachable to fetch it.
tracel_llvm="$HOME/.local/share/tracel/tracel-llvm-23.1.0-4/.tracel-llvm-installed"
cuda_buildable() {
    [ -e "$tracel_llvm" ] || timeout 10 curl -sfI https://github.com >/dev/null 2>&1
}
# Vulkan loaders and Mesa print "XDG_RUNTIME_DIR is invalid" on a machine without a session.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

# The Vulkan ICD of lavapipe, installing Mesa's Vulkan drivers where it is missing.
lavapipe_icd() {
    local icd
    icd="$(ls /usr/share/vulkan/icd.d/lvp_icd*.json 2>/dev/null | head -n1 || true)"
    if [ -z "$icd" ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "check: installing mesa-vulkan-drivers (lavapipe)" >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q mesa-vulkan-drivers libvulkan1 >&2 ||
            { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive \
                apt-get install -y -q mesa-vulkan-drivers libvulkan1 >&2; } || true
        icd="$(ls /usr/share/vulkan/icd.d/lvp_icd*.json 2>/dev/null | head -n1 || true)"
    fi
    echo "$icd"
}

status=0
summary=()
for f in "${features[@]}"; do
    case "$f" in
        wgpu | cuda) ;;
        *) echo "check: unknown feature '$f' (wgpu, cuda)" >&2; exit 2 ;;
    esac
    if [ "$f" = cuda ] && ! cuda_buildable; then
        summary+=("cuda: NOT BUILT: cubecl-cuda's build needs its LLVM bundle ($tracel_llvm) or network to download it")
        continue
    fi
    echo "== $f: build ==" >&2
    t0=$SECONDS
    # The test target and citrus-train's binaries with the feature (`cargo test` builds the
    # package's bins for its integration tests). citrus-deploy's only with CITRUS_CHECK_DEPLOY=1:
    # its dependencies unify other features into shared crates, so it rebuilds burn and
    # cubecl a second time (as long again as the first build).
    if ! cargo test --release -p citrus-train --features "$f" --test gpu_agreement --no-run ||
        { [ "${CITRUS_CHECK_DEPLOY:-0}" = 1 ] &&
            ! cargo build --release -p citrus-deploy --features "$f" --bins; }; then
        summary+=("$f: BUILD FAILED after $((SECONDS - t0)) s")
        status=1
        continue
    fi
    summary+=("$f: built in $((SECONDS - t0)) s")

    env_run=(env "CITRUS_GPU_DEVICE=$f")
    if [ "$f" = wgpu ]; then
        nvidia_icd="$(ls /usr/share/vulkan/icd.d/nvidia_icd*.json /etc/vulkan/icd.d/nvidia_icd*.json 2>/dev/null | head -n1 || true)"
        if [ "${CITRUS_WGPU_SOFTWARE:-0}" != 1 ] && have_nvidia && [ -n "$nvidia_icd" ]; then
            # Pinned, so a software adapter beside the card is never what gets checked.
            echo "check: wgpu on the NVIDIA Vulkan driver ($nvidia_icd)" >&2
            env_run+=("VK_ICD_FILENAMES=$nvidia_icd")
        else
            icd="$(lavapipe_icd)"
            if [ -z "$icd" ]; then
                summary+=("wgpu: NOT RUN: no NVIDIA Vulkan driver and no lavapipe (apt-get install mesa-vulkan-drivers)")
                status=1
                continue
            fi
            echo "check: wgpu on lavapipe ($icd)" >&2
            env_run+=("VK_ICD_FILENAMES=$icd")
        fi
    elif ! have_libcuda; then
        summary+=("cuda: test skipped: no NVIDIA driver (libcuda) on this machine")
        continue
    fi
    echo "== $f: agreement ==" >&2
    t0=$SECONDS
    if "${env_run[@]}" cargo test --release -p citrus-train --features "$f" --test gpu_agreement \
        -- --nocapture --test-threads 1 2>&1 | tee -a "$log"; then
        summary+=("$f: agreement PASSED in $((SECONDS - t0)) s")
    else
        summary+=("$f: agreement FAILED after $((SECONDS - t0)) s")
        status=1
    fi
done
printf '%s\n' "${summary[@]}" | tee -a "$log" >&2
exit $status
