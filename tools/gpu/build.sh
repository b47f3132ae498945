#!/usr/bin/env bash
# Builds the CUDA bundle that tools/gpu/check.sh runs on a GPU machine (docs/gpu.md). Run it
# here, on the CPU machine with the Rust toolchain: the GPU machine has no network and no
# promised Rust toolchain. Not run in CI.
#
#   bash tools/gpu/build.sh    # -> target/gpu/bundle and target/gpu/bundle.tar.xz (24 MB)
#
# What it does, and why:
# 1. nvcc: the CUDA 11.8 toolkit of Debian bookworm's non-free component (the only nvcc the
#    package registries carry that runs with the drivers of today's GPU machines). candle's
#    kernels are compiled to PTX for compute_$CUDA_COMPUTE_CAP, which the driver JIT-compiles
#    for the card on first use. The default is 80: PTX of compute capability 8.0 runs on
#    Ampere and on Hopper (H100/H200, 9.0), and the build helper turns a 90 into Hopper's
#    "90a", which CUDA 11.8 does not know. (candle's static GGUF/MoE kernels are built for
#    sm_80 too; pelican's models do not call them.)
# 2. The CUDA 12 libraries the binaries link against (cuBLAS, cuBLASLt, cuRAND, NVRTC), pinned
#    wheels from PyPI: their sonames (libcublas.so.12, ...) are the ones PyTorch's CUDA 12
#    wheels install on the GPU machine, where check.sh finds them. candle's cudarc links them
#    dynamically, built against the CUDA 12.2 API (CUDARC_CUDA_VERSION), which every CUDA 12
#    library and every driver from 535 on provides. libcuda.so.1 comes from the driver there.
# 3. `cargo build --features cuda`: the pelican binary, the parity tests of the world models
#    and the evaluator (pelican-models' world_model_twin and evaluator_parity) and the
#    side-by-side benchmark, stripped into the bundle with the list of libraries they need,
#    and the bundle packed as one xz archive (the binaries carry candle's PTX as text: 240 MB
#    unpacked, 24 MB packed), which check.sh unpacks with Python's own tarfile.
set -euo pipefail
cd "$(dirname "$0")/../.."

WORK=${PELICAN_GPU_WORK:-target/gpu}
BUNDLE=$WORK/bundle
export CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-80}
mkdir -p "$WORK"
WORK=$(cd "$WORK" && pwd)

# 1. The toolkit.
if ! command -v nvcc >/dev/null || ! command -v g++-11 >/dev/null; then
  SOURCES=/etc/apt/sources.list.d/pelican-non-free.sources
  [ -f "$SOURCES" ] || cat > "$SOURCES" <<'EOF'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm
Components: contrib non-free
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  apt-get update
  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
    nvidia-cuda-toolkit g++-11 python3-pip unzip binutils
fi
nvcc --version | tail -1

# 2. The libraries to link against, and a CUDA root holding only them and the driver's
#    libcuda.so.1 (installed with the toolkit), so nothing links the toolkit's CUDA 11 ones.
WHEELS=$WORK/wheels
mkdir -p "$WHEELS"
python3 -m pip download --quiet --no-deps --only-binary=:all: --dest "$WHEELS" \
  --platform manylinux2014_x86_64 --python-version 3.11 \
  nvidia-cublas-cu12==12.4.5.8 nvidia-cuda-nvrtc-cu12==12.4.127 nvidia-curand-cu12==10.3.5.147
ROOT=$WORK/cudaroot
rm -rf "$ROOT" && mkdir -p "$ROOT/lib64" "$WORK/libs"
for wheel in "$WHEELS"/*.whl; do
  unzip -q -o "$wheel" 'nvidia/*/lib/*' -d "$WORK/libs"
done
for lib in "$WORK"/libs/nvidia/*/lib/*.so.*; do
  name=$(basename "$lib")
  ln -sf "$lib" "$ROOT/lib64/$name"
  ln -sf "$lib" "$ROOT/lib64/${name%%.so*}.so"
done
LIBCUDA=$(ldconfig -p | awk '/libcuda\.so\.1 .*x86-64/ {print $NF; exit}')
[ -n "$LIBCUDA" ] || { echo "libcuda.so.1 not found (the toolkit installs libcuda1)" >&2; exit 1; }
ln -sf "$LIBCUDA" "$ROOT/lib64/libcuda.so"

# 3. The build, in its own target folder (the cuda feature changes candle throughout).
export CUDA_ROOT=$ROOT CUDARC_CUDA_VERSION=12020 NVCC_CCBIN=g++-11
export CUDAFORGE_THREADS=${CUDAFORGE_THREADS:-2} CARGO_TARGET_DIR=$WORK/target
export CARGO_INCREMENTAL=0
# Without the `video` feature: the GPU machine has no libav* (LeRobot video is refused there
# with the reason; nothing the check runs reads video).
cargo build --release -p pelican-cli --no-default-features --features cuda
executables() { # the test or bench executables a `cargo ... --no-run` builds
  "$@" --message-format=json | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable"):
        print(m["target"]["name"], m["executable"])'
}
LIST=$WORK/executables.txt
{
  executables cargo test --release --no-run -p pelican-models --features cuda \
    --test world_model_twin --test evaluator_parity
  executables cargo bench --no-run -p pelican-train --features cuda --bench side_by_side
} > "$LIST"

rm -rf "$BUNDLE" && mkdir -p "$BUNDLE/bin" "$BUNDLE/lib"
strip -o "$BUNDLE/bin/pelican" "$CARGO_TARGET_DIR/release/pelican"
while read -r name exe; do strip -o "$BUNDLE/bin/$name" "$exe"; done < "$LIST"
# candle's statically built kernels bring the CUDA 11.8 runtime (libcudart.so.11.0, under a
# megabyte), which PyTorch's CUDA 12 wheels do not install: it travels in the bundle.
for exe in "$BUNDLE"/bin/*; do
  objdump -p "$exe" | awk '/NEEDED/ {print $2}'
done | sort -u | grep '^libcudart\.so' | while read -r lib; do
  cp -L "$(ldconfig -p | awk -v l="$lib" '$1 == l && /x86-64/ {print $NF; exit}')" "$BUNDLE/lib/$lib"
done
{
  echo "built $(date -u +%FT%TZ) from $(git rev-parse HEAD)$(git diff --quiet || echo ' (with uncommitted changes)')"
  echo "nvcc: $(nvcc --version | tail -1); CUDA_COMPUTE_CAP=$CUDA_COMPUTE_CAP; cudarc API $CUDARC_CUDA_VERSION"
  for exe in "$BUNDLE"/bin/*; do
    echo "$(basename "$exe") needs: $(objdump -p "$exe" | awk '/NEEDED/ {printf "%s ", $2}')"
  done
  echo "carried in lib/: $(ls "$BUNDLE/lib" | tr '\n' ' ')"
} > "$BUNDLE/BUILD.txt"
cat "$BUNDLE/BUILD.txt"
tar -C "$BUNDLE" -cf - . | xz -9 -T2 > "$WORK/bundle.tar.xz.part"
mv "$WORK/bundle.tar.xz.part" "$WORK/bundle.tar.xz"
du -sh "$BUNDLE" "$WORK/bundle.tar.xz"
