#!/usr/bin/env bash
# The GPU check (docs/gpu.md): runs on a GPU machine with no network and no Rust toolchain,
# from the repository root, on the bundle tools/gpu/build.sh made beforehand
# (target/gpu/bundle.tar.xz, unpacked here into target/gpu/bundle, or the folder itself).
# Prints the figures; writes them under $OUT (default target/gpu/out).
#
#   bash tools/gpu/check.sh [--device cuda:0] [--repeats 5] [--skip-demo]
#
# 1. the machine: GPU, driver, and the CUDA 12 libraries the bundle links (PyTorch's wheels
#    install them; their folders go on LD_LIBRARY_PATH);
# 2. parity on the GPU: the world models against their PyTorch twin and the evaluator against
#    transformers, the committed fixtures and the CPU's tolerances (f32: max abs error 1e-4;
#    the evaluator in bf16 0.25 and f16 0.03 of transformers' f32, reduced_precision_runs_close_to_f32);
# 3. the side-by-side benchmark's Rust half on the GPU and on the CPU, and the ratios of the
#    issue's table (Best-of-10 vs M = 1, 35-step vs 4-step);
# 4. `pelican demo` at default sizes with the embedded models on the GPU (its figures and
#    wall time), unless --skip-demo.
set -uo pipefail
cd "$(dirname "$0")/../.."
REPO=$PWD
BUNDLE=${PELICAN_GPU_BUNDLE:-target/gpu/bundle}
OUT=${OUT:-target/gpu/out}
DEVICE=cuda:0
DEMO=1
REPEATS=5
while [ $# -gt 0 ]; do
  case $1 in
    --device) DEVICE=$2; shift 2 ;;
    --skip-demo) DEMO=0; shift ;;
    --repeats) REPEATS=$2; shift 2 ;;
    *) echo "unknown argument $1 (expected --device cuda:N, --repeats N, --skip-demo)" >&2; exit 2 ;;
  esac
done
mkdir -p "$OUT"
ARCHIVE=${BUNDLE%/}.tar.xz
if [ -f "$ARCHIVE" ] && { [ ! -x "$BUNDLE/bin/pelican" ] || [ "$ARCHIVE" -nt "$BUNDLE/bin/pelican" ]; }; then
  rm -rf "$BUNDLE" && mkdir -p "$BUNDLE"
  python3 -c 'import sys, tarfile; tarfile.open(sys.argv[1]).extractall(sys.argv[2])' \
    "$ARCHIVE" "$BUNDLE" || { echo "cannot unpack $ARCHIVE" >&2; exit 2; }
fi
[ -x "$BUNDLE/bin/pelican" ] || { echo "no bundle at $BUNDLE: run tools/gpu/build.sh first" >&2; exit 2; }
BUNDLE=$(cd "$BUNDLE" && pwd)
BIN=$BUNDLE/bin
status=0
section() { echo; echo "== $*"; }

section "machine"
cat "$BUNDLE/BUILD.txt"
nvidia-smi --query-gpu=name,driver_version,memory.total,compute_cap --format=csv || status=1
nproc

# The CUDA 12 libraries: from the Python environment's NVIDIA wheels, else the system's.
LIBDIRS=$(python3 - <<'EOF' 2>/dev/null
import glob, os, site, sys
roots = site.getsitepackages() + [site.getusersitepackages()] + sys.path
seen = []
for root in roots:
    for d in sorted(glob.glob(os.path.join(root, "nvidia", "*", "lib"))):
        if d not in seen:
            seen.append(d)
print(":".join(seen))
EOF
)
export LD_LIBRARY_PATH=$BUNDLE/lib${LIBDIRS:+:$LIBDIRS}${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
missing=$(for exe in "$BIN"/*; do ldd "$exe" | awk '/not found/ {print $1}'; done | sort -u)
if [ -n "$missing" ]; then
  echo "libraries not found: $missing (searched the NVIDIA wheels of $(command -v python3) and the system)" >&2
  exit 2
fi
ldd "$BIN/pelican" | grep -E "cublas|curand|nvrtc|libcuda"

section "parity on $DEVICE (f32 bound 1e-4; evaluator bf16 0.25, f16 0.03)"
for test in world_model_twin evaluator_parity; do
  PELICAN_TEST_DEVICE=$DEVICE CARGO_MANIFEST_DIR=$REPO/crates/pelican-models \
    "$BIN/$test" --test-threads 1 --nocapture > "$OUT/parity_$test.log" 2>&1
  rc=$?
  grep -E "max abs error|max\|diff\||differs|test result|panicked" "$OUT/parity_$test.log"
  [ $rc -eq 0 ] || { echo "$test FAILED on $DEVICE (rc $rc): $OUT/parity_$test.log"; status=1; }
done

section "benchmark (Rust, $DEVICE and cpu)"
ONLY=gemm,dit_train,pixel_train,dit_rollout,pixel_rollout
"$BIN/side_by_side" --device "$DEVICE" --repo "$REPO" --repeats "$REPEATS" --only $ONLY \
  > "$OUT/bench_gpu.log" 2>&1 || { echo "benchmark on $DEVICE failed: $OUT/bench_gpu.log"; status=1; }
"$BIN/side_by_side" --device cpu --repo "$REPO" --repeats "$REPEATS" --only $ONLY \
  > "$OUT/bench_cpu.log" 2>&1 || { echo "benchmark on cpu failed: $OUT/bench_cpu.log"; status=1; }
python3 - "$OUT" <<'EOF' || status=1
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
def last_json(name):
    lines = [l for l in (out / name).read_text().splitlines() if l.startswith("{")]
    return json.loads(lines[-1]) if lines else {}
gpu, cpu = last_json("bench_gpu.log"), last_json("bench_cpu.log")
(out / "bench.json").write_text(json.dumps({"gpu": gpu, "cpu": cpu}, indent=1))
def s(r, k):
    return r.get(k, {}).get("seconds", float("nan"))
print(f"{'figure':34} {'gpu s':>10} {'cpu s':>10} {'cpu/gpu':>8}")
keys = ["dit_train_p1_b4", "dit_train_demo_b8", "pixel_train_b16", "dit_student_m1",
        "dit_student_m10", "dit_teacher35_m1", "pixel_rollout_m1", "pixel_rollout_m10"]
for k in keys:
    g, c = s(gpu, k), s(cpu, k)
    print(f"{k:34} {g:10.4f} {c:10.4f} {c / g:8.2f}")
for r, dev in [(gpu, "gpu"), (cpu, "cpu")]:
    print(f"{dev}: Best-of-10 / M=1: DiT student {s(r, 'dit_student_m10') / s(r, 'dit_student_m1'):.2f}x, "
          f"pixel {s(r, 'pixel_rollout_m10') / s(r, 'pixel_rollout_m1'):.2f}x (goal on a GPU <= 2x); "
          f"35-step teacher / 4-step student {s(r, 'dit_teacher35_m1') / s(r, 'dit_student_m1'):.2f}x")
    peak = max((g["gflops"] for g in r.get("gemm", [])), default=float("nan"))
    print(f"{dev}: best f32 GEMM {peak:.0f} GFLOP/s")
EOF

if [ $DEMO -eq 1 ]; then
  section "pelican demo, default sizes, seed 0, $DEVICE"
  start=$(date +%s)
  "$BIN/pelican" demo --models models/demo --device "$DEVICE" --seed 0 --out "$OUT/demo" \
    > "$OUT/demo.log" 2>&1 || { echo "demo failed: $OUT/demo.log"; status=1; }
  echo "demo wall time: $(( $(date +%s) - start )) s"
  tail -40 "$OUT/demo.log"
fi

section "result"
[ $status -eq 0 ] && echo "GPU check passed" || echo "GPU check FAILED (see above)"
exit $status
