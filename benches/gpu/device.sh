#!/usr/bin/env bash
# The command for the GPU machine, after bundle.sh (`device.sh [STEP...]`, run.sh's steps;
# default check train bench torch summary): unpacks .gpu/ (the Vulkan loader into /tmp/vulkan,
# the binaries into /tmp/gpubin) and runs run.sh's steps on wgpu with them, the machine's own
# python3 (CUDA PyTorch) for the PyTorch rows. Training uses the built-in synthetic orchard:
# ../shared does not travel and 64 MiB holds no applebbch81 copy beside the binaries (the
# images/s of a step does not depend on what the images show).
set -uo pipefail
cd "$(dirname "$0")/../.."
# The loader beside, not into /: no root needed, nothing of the image replaced.
for f in .gpu/deb/*.deb; do dpkg -x "$f" /tmp/vulkan; done
export LD_LIBRARY_PATH="/tmp/vulkan/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
mkdir -p /tmp/gpubin
for f in .gpu/bin/*.xz; do
    out="/tmp/gpubin/$(basename "$f" .xz)"
    python3 -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.argv[1]), open(sys.argv[2], "wb"))' "$f" "$out"
    chmod +x "$out"
done
export CITRUS_GPU_BIN=/tmp/gpubin CITRUS_GPU=wgpu CITRUS_DATA=synthetic CITRUS_PYTHON=python3
export OUT="${OUT:-runs/gpu}"
steps=("$@")
[ ${#steps[@]} -gt 0 ] || steps=(check train bench torch summary)
bash benches/gpu/run.sh "${steps[@]}"
