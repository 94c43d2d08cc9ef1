#!/usr/bin/env bash
# Packs what the offline GPU machine needs into .gpu/ (ignored by git): that machine has
# CUDA, NVIDIA's driver and PyTorch, but no Rust toolchain, no network and no Vulkan loader,
# and a call to it carries the working tree plus named ignored paths, 64 MiB in all
# (tracked files are ~25 MB of it).
#   .gpu/bin/{train,bench,gpu_agreement}.xz   wgpu builds, stripped, xz -9 (~10 MB each)
#   .gpu/deb/libvulkan1_*.deb                 the Vulkan loader (NVIDIA's ICD is on the machine)
# CUDA cannot be packed: cubecl-cuda's build downloads an LLVM bundle from GitHub, unreachable
# here. The device call (see device.sh):
#   run(carry=[".gpu"], command="bash benches/gpu/device.sh", timeout_s=590)
#
#   bash benches/gpu/bundle.sh      # CARGO_TARGET_DIR defaults to target/wgpu (a cold wgpu build
#                                   # is ~25 min on 2 cores; 41 min at -j1)
set -euo pipefail
cd "$(dirname "$0")/../.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/wgpu}"
grep -qxF '/.gpu/' .git/info/exclude 2>/dev/null || echo '/.gpu/' >>.git/info/exclude
rm -rf .gpu && mkdir -p .gpu/bin .gpu/deb

cargo build --release -p citrus-train --features wgpu --bin train --bin bench
test_exe=$(cargo test --release -p citrus-train --features wgpu --test gpu_agreement --no-run \
    --message-format=json 2>/dev/null |
    python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "gpu_agreement" and m.get("executable"):
        print(m["executable"])')
[ -x "$test_exe" ] || { echo "bundle.sh: the gpu_agreement test executable was not built" >&2; exit 1; }
strip_xz() { strip -o ".gpu/bin/$2" "$1" && xz -9 -T0 ".gpu/bin/$2"; }
strip_xz "$CARGO_TARGET_DIR/release/train" train
strip_xz "$CARGO_TARGET_DIR/release/bench" bench
strip_xz "$test_exe" gpu_agreement

# The loader only: the driver's ICD json and libraries are the machine's own.
(cd .gpu/deb && apt-get download libvulkan1)

tracked=$(git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -n1 | cut -f1)
untracked=$(git ls-files -z --others --exclude-standard | xargs -0 -r du -cb 2>/dev/null | tail -n1 | cut -f1)
carried=$(du -sb .gpu | cut -f1)
total=$((tracked + ${untracked:-0} + carried))
ls -l .gpu/bin .gpu/deb
echo "travels: tracked $((tracked >> 20)) MiB + untracked $((${untracked:-0} >> 20)) MiB + .gpu $((carried >> 20)) MiB = $((total >> 20)) MiB (limit 64)"
[ "$total" -le $((64 << 20)) ] || { echo "bundle.sh: over the 64 MiB a call carries" >&2; exit 1; }
