#!/usr/bin/env bash
# The evaluator's second stage on the demo models (report Sec. 4.1; issue-level measurement, not
# part of the embedded default): world-model videos of simulator episodes' own actions,
# labelled by the simulator, and a LoRA adapter trained on them. Run after models/demo/train.sh,
# on its data folder; resumable like it. Not run in CI.
set -euo pipefail
cd "$(dirname "$0")/../.."

DATA=${PELICAN_DEMO_DATA:-target/demo-data}
OUT=models/demo
LOGS=$OUT/logs
BIN=target/release/pelican
mkdir -p "$DATA" "$LOGS"
cargo build --release -p pelican-cli
[ -f "$DATA/train_pixel/manifest.json" ] || {
  echo "run models/demo/train.sh first (it writes $DATA/train_pixel)" >&2
  exit 2
}

# The evaluator's second stage (report Sec. 4.1): world-model videos of simulator episodes'
# own actions (every policy of the mix, both outcomes), labelled by the simulator, and the
# LoRA adapter fine-tuned on them. Written beside the data, not into models/demo: on the
# demo's decisions it raised the ranking figures but lowered Best-of-N recall on two of three
# seeds (models/demo/README.md), so the embedded default serves the base evaluator. Copy
# $DATA/evaluator_lora to models/demo/evaluator_lora to serve it.
[ -f "$DATA/validation_pixel/manifest.json" ] ||
  $BIN sim generate --task pick_place --episodes 300 --split validation --policy all \
    --out "$DATA/validation_pixel"
[ -f "$DATA/train_imagined/manifest.json" ] ||
  $BIN imagine --episodes "$DATA/train_pixel" --world-model $OUT/world_model --limit 800 \
    --out "$DATA/train_imagined" --seed 1
[ -f "$DATA/validation_imagined/manifest.json" ] ||
  $BIN imagine --episodes "$DATA/validation_pixel" --world-model $OUT/world_model --limit 200 \
    --out "$DATA/validation_imagined" --seed 2
$BIN train evaluator --stage lora --base $OUT/evaluator --data "$DATA/train_imagined" \
  --val-data "$DATA/validation_imagined" --out "$DATA/evaluator_lora" --seed 0 \
  --config $OUT/evaluator_full_train.json 2>&1 | tee "$LOGS/evaluator_lora.log"

