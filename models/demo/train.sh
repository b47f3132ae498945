#!/usr/bin/env bash
# Reproduces every demo model in models/demo/ from a fresh clone on a 2-core CPU (not run in
# CI). Each stage is resumable: rerunning the script skips finished work. Logs go to
# models/demo/logs/ (appended to, so a resumed run's logs hold every invocation). Seeds are
# fixed in the commands and in world_model_train.json.
set -euo pipefail
cd "$(dirname "$0")/../.."

DATA=${PELICAN_DEMO_DATA:-target/demo-data}
OUT=models/demo
LOGS=$OUT/logs
BIN=target/release/pelican
mkdir -p "$DATA" "$LOGS"
# Each stage's start and end go to $LOGS/train_sh_times.log (UTC), so the script's time can be
# summed across interrupted and resumed invocations.
stamp() { echo "$(date -u +%FT%TZ) $*" | tee -a "$LOGS/train_sh_times.log"; }
stamp "invocation start (data: $DATA)"
trap 'stamp "invocation end (exit $?)"' EXIT

stamp "build"
cargo build --release -p pelican-cli

stamp "1. episodes"
# 1. Reference-world episodes (disjoint seed ranges per split), every policy of the mix
#    (the five checkpoints, the Best-of-N candidate sampler and near-miss grasps), both outcomes.
[ -f "$DATA/train/manifest.json" ] ||
  $BIN sim generate --task pick_place --episodes 2400 --split train --out "$DATA/train"
[ -f "$DATA/train_pixel/manifest.json" ] ||
  $BIN sim generate --task pick_place --episodes 3000 --split train --policy all \
    --out "$DATA/train_pixel"
[ -f "$DATA/validation/manifest.json" ] ||
  $BIN sim generate --task pick_place --episodes 300 --split validation --out "$DATA/validation"

# 2b and 3 (the latent DiT, then the evaluator) need only the episodes, so they run beside the
# pixel chain of stage 2, each on one thread: two one-thread jobs use the 2 cores better than
# either job on both (docs/benchmarks.md: a second thread waits on descheduled peers). Their
# output goes to their logs; the script waits for them at the end and fails if they failed.
(
  stamp "2b. latent DiT"
  # 2b. The report's latent DiT, kept beside it for the side-by-side measurement: patch
  #     tokenizer fitted on the episodes, then bidirectional flow matching, causal teacher
  #     forcing and 4-step ODE distillation (report Sec. 3.1 and 3.4).
  RAYON_NUM_THREADS=1 $BIN train world-model --config $OUT/world_model_train.json \
    --episodes "$DATA/train" --out "$DATA/world_model" >> "$LOGS/world_model.log" 2>&1
  LAST=$(ls -d "$DATA"/world_model/*_ode_distillation)
  mkdir -p $OUT/world_model_dit
  cp "$LAST"/{config.json,model.safetensors,buffers.safetensors,tasks.json} $OUT/world_model_dit/
  rm -rf $OUT/world_model_dit/tokenizer && cp -r "$LAST/tokenizer" $OUT/world_model_dit/tokenizer
  for stage in "$DATA"/world_model/*_*/; do
    [ -f "$stage/loss_log.jsonl" ] &&
      cp "$stage/loss_log.jsonl" "$LOGS/world_model_$(basename "$stage").loss.jsonl"
  done

  stamp "3. evaluator"
  # 3. Evaluator: a Qwen3-VL-architecture model trained from scratch on simulator videos
  #    (without corrupted clips: see evaluator_full_train.json and models/demo/README.md).
  RAYON_NUM_THREADS=1 $BIN train evaluator --stage full --data "$DATA/train" \
    --val-data "$DATA/validation" --out $OUT/evaluator --steps 600 --seed 0 \
    --config $OUT/evaluator_full_train.json \
    >> "$LOGS/evaluator_full.log" 2>&1
  stamp "2b and 3 done"
) &
side=$!
trap 'rc=$?; pkill -P "$side" 2>/dev/null || true; stamp "invocation end (exit $rc)"' EXIT

# One run of the pixel chain on one thread: config $OUT/world_model_pixel_$1.json into
# $DATA/$2, from the weights in $DATA/$3 when given; its output appended to the run's log.
pixel_run() {
  local config=$1 out=$2 init=${3:-} log=world_model_pixel_$1
  [ "$config" = train ] && log=world_model_pixel
  stamp "2. pixel: $config"
  RAYON_NUM_THREADS=1 \
    $BIN train world-model --config "$OUT/world_model_pixel_$config.json" \
      --episodes "$DATA/train_pixel" ${init:+--init-from "$DATA/$init"} --out "$DATA/$out" \
      2>&1 | tee -a "$LOGS/$log.log"
}

# 2. The embedded default world model: the pixel-space convolutional backbone (one-step
#    regression weighted on changing pixels, noise on the conditioning frame; see
#    docs/ARCHITECTURE.md). One thread measured fastest on 2 cores; the binary keeps glibc
#    from returning and re-faulting the large activation buffers every step itself
#    (crates/pelican-cli/src/allocator.rs).
pixel_run train world_model_pixel
#    Then 5,000 more steps in the same folder (a warm restart: peak 1e-3, cosine to 5 % at step
#    10,000); the trainer resumes a folder with a larger step count, each step's randomness
#    coming from the seed and the step number.
pixel_run continue world_model_pixel
#    Then two fine-tuning stages of 5,000 steps, each from the previous weights (its own
#    schedule: peak 1e-3, cosine to 5 %; fresh optimiser moments; a new seed, so new batches),
#    each into its own folder: on pelican demo each raised the evaluator's AUROC on
#    world-model video (models/demo/README.md).
pixel_run more world_model_pixel_more world_model_pixel
pixel_run more2 world_model_pixel_more2 world_model_pixel_more
#    Then 2,500 steps of two-step unrolls from those weights (each sample fed its own first
#    prediction, gradients through both steps; seed 4): against the drift that compounds over
#    a rollout, the cube fading during a carry.
pixel_run unroll world_model_pixel_unroll world_model_pixel_more2
#    Last, 2,500 more two-step unrolls with half of each batch drawn from contact transitions
#    (at and two after a gripper opens or closes: grasps, near-misses, releases; peak 5e-4,
#    seed 6): the moments that decide the outcome.
pixel_run unroll_contact world_model_pixel_unroll_contact world_model_pixel_unroll
mkdir -p $OUT/world_model
cp "$DATA"/world_model_pixel_unroll_contact/{config.json,model.safetensors,tasks.json} \
  $OUT/world_model/
chmod 644 $OUT/world_model/*
cp "$DATA/world_model_pixel/loss_log.jsonl" "$LOGS/world_model_pixel.loss.jsonl"
for stage in more more2 unroll unroll_contact; do
  cp "$DATA/world_model_pixel_$stage/loss_log.jsonl" "$LOGS/world_model_pixel_$stage.loss.jsonl"
done

# The evaluator's second stage (LoRA on world-model videos, report Sec. 4.1) is not part of
# the embedded default (models/demo/README.md); models/demo/evaluator_lora.sh reruns it on
# these models and this data.

stamp "2. done; waiting for 2b and 3"
wait "$side"
stamp "done"
du -sh $OUT
