#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 600) one after another, then minimises its corpus.
# Needs cargo-fuzz (`cargo install cargo-fuzz`) and a nightly compiler or RUSTC_BOOTSTRAP=1.
# Logs (with libFuzzer's final stats) go to fuzz/logs/<target>.log; crashes to fuzz/artifacts/.
#   bash fuzz/run.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")"
export RUSTC_BOOTSTRAP=${RUSTC_BOOTSTRAP:-1}
SECONDS_PER_TARGET=${1:-600}
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -gt 0 ] || mapfile -t TARGETS < <(cargo fuzz list)
mkdir -p logs
cargo fuzz build
for t in "${TARGETS[@]}"; do
  mkdir -p "corpus/$t"
  echo "== $t: ${SECONDS_PER_TARGET}s, $(ls "corpus/$t" | wc -l) inputs before" | tee "logs/$t.log"
  cargo fuzz run "$t" -- -max_total_time="$SECONDS_PER_TARGET" -print_final_stats=1 \
    2>&1 | grep -v '^#[0-9]*\s*\(NEW\|REDUCE\|pulse\)' | tee -a "logs/$t.log"
  cargo fuzz cmin "$t" >>"logs/$t.cmin.log" 2>&1
  echo "== $t: $(ls "corpus/$t" | wc -l) inputs after cmin" | tee -a "logs/$t.log"
done
