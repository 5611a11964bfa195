#!/usr/bin/env bash
# The six accuracy numbers that models/default/README.md and
# models/checkpoints/README.md report for a checkpoint: top-1 successes under
# the reference and the deploy protocol on Cornell folder 01, the Jacquard
# samples and the held-out synthetic scenes 100-199 (`graspd synth --count 200
# --seed 7`, split object:0.5), one thread each.
#
#   tools/eval_checkpoint.sh BIN WEIGHTS [SYNTH_DIR] [SHARED_DIR]
#   tools/eval_checkpoint.sh target/release/graspd runs/r12/epoch_001.ema.safetensors
set -euo pipefail
bin=$1
weights=$2
synth=${3:-synth-train}
shared=${4:-$(dirname "$0")/../../shared}
[ -d "$synth" ] || "$bin" synth --out "$synth" --count 200 --seed 7 >/dev/null
for protocol in reference deploy; do
  for data in "cornell:$shared/data/cornell" "jacquard:$shared/data/jacquard" \
              "cornell:$synth --split object:0.5"; do
    # shellcheck disable=SC2086 # the synthetic entry carries its --split
    result=$("$bin" eval --model mcfg-net --weights "$weights" --threads 1 \
      --protocol "$protocol" --dataset $data --format json 2>/dev/null |
      python3 -c 'import json, sys; s = json.load(sys.stdin)["summary"]; print(s["success"], "/", s["total"])')
    echo "$protocol ${data%% *} -> $result"
  done
done
