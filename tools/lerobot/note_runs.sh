#!/usr/bin/env bash
# The LeRobot runs of docs/lerobot.md ("Runs on a LeRobot dataset", "Throughput"), on the demo
# sizes: LeRobot datasets written by the reference world, an evaluation suite and a training run
# on them through the mapping file, and the data-generation throughput of imagined rollouts
# written as LeRobot datasets. Usage: tools/lerobot/note_runs.sh WORK_DIR [PELICAN_BINARY]
set -euo pipefail
cd "$(dirname "$0")/../.."
work=${1:?work folder}
pelican=${2:-target/release/pelican}
mapping=tools/lerobot/franka_pelican_export.toml
n=${EPISODES:-20}
mkdir -p "$work"
t() { local start=$(date +%s.%N); "$@"; echo "seconds: $(echo "$(date +%s.%N) - $start" | bc)" >&2; }

# 1. Two "recorded" policies as LeRobot datasets (the same 20 test conditions).
for k in 1 5; do
  [ -d "$work/lerobot/ckpt_$k" ] || t "$pelican" sim generate --task pick_place --split test \
    --episodes "$n" --policy "ckpt_$k" --format lerobot --out "$work/lerobot/ckpt_$k"
done

# 2. Evaluation suite on them: one clip per episode, the datasets' labels as the reference.
for k in 1 5; do
  [ -d "$work/suite/ckpt_$k" ] || "$pelican" lerobot import --whole-episodes \
    --lerobot "$work/lerobot/ckpt_$k" --mapping "$mapping" --out "$work/suite/ckpt_$k"
done
cat > "$work/suite/lerobot_pick_place.toml" <<TOML
name = "lerobot_pick_place"
description = "Two policies' LeRobot datasets (reference-world recordings) judged by imagination."
robot = "franka_panda"
camera = "tabletop"
conditions = $n
seed = 0
[[policies]]
name = "ckpt_1"
episodes = "ckpt_1"
[[policies]]
name = "ckpt_5"
episodes = "ckpt_5"
TOML
t "$pelican" eval --suite "$work/suite/lerobot_pick_place.toml" --out "$work/eval" \
  --data-dir "$work/data" || echo "eval exit code $?"

# 3. A short world-model training run on a LeRobot dataset through the mapping.
[ -d "$work/lerobot/train" ] || "$pelican" sim generate --task pick_place --split train \
  --episodes 64 --format lerobot --out "$work/lerobot/train"
cat > "$work/wm_train.json" <<JSON
{"model": {"backbone": "pixel_unet", "channels": [24, 48, 96], "mid_blocks": 1},
 "steps": ${WM_STEPS:-300}, "batch": 8, "lr": 0.002, "warmup_steps": 10, "change_weight": 20.0,
 "cond_noise": 0.03, "unroll": 1, "seed": 1, "checkpoint_every": 20}
JSON
t "$pelican" train world-model --config "$work/wm_train.json" --lerobot "$work/lerobot/train" \
  --mapping "$mapping" --out "$work/wm"
# 3b. The same run on the same episodes in pelican's own format (the same seeds, written without
# the LeRobot round trip): the two loss curves differ only by what the video codec changed.
[ -d "$work/episodes_train" ] || "$pelican" sim generate --task pick_place --split train \
  --episodes 64 --out "$work/episodes_train"
t "$pelican" train world-model --config "$work/wm_train.json" --episodes "$work/episodes_train" \
  --out "$work/wm_episodes"

# 4. Throughput: imagined rollouts of the demo world model written as LeRobot v3.0 datasets,
# beside the same rollouts written as episodes-v1 (the export's own cost is the difference).
m=${IMAGINE_EPISODES:-100}
[ -d "$work/episodes" ] || "$pelican" sim generate --task pick_place --split test \
  --episodes "$m" --out "$work/episodes"
rm -rf "$work/imagined_lerobot" "$work/imagined_episodes"
t "$pelican" imagine --episodes "$work/episodes" --world-model models/demo/world_model \
  --out "$work/imagined_episodes"
t "$pelican" imagine --episodes "$work/episodes" --world-model models/demo/world_model \
  --format lerobot --out "$work/imagined_lerobot"
