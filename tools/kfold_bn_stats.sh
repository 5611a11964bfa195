#!/usr/bin/env bash
# Precise BatchNorm statistics on the runs of tools/kfold.sh: for each fold of
# one split, `graspd bn-stats` recomputes the last epoch's running statistics
# over the deploy views of that fold's training part only (the validation
# fold stays unseen), then both weights are scored on the validation fold
# under both protocols.
#
#   BIN=target/release/graspd EPOCHS=4 tools/kfold_bn_stats.sh runs/kfold-full-none-s1 cornell
#
# Writes OUT_DIR/<dataset>-object-F/epoch_NNN.bn.safetensors and prints one
# line per fold and protocol: successes before and after.
set -euo pipefail
out=${1:?usage: tools/kfold_bn_stats.sh OUT_DIR cornell|jacquard}
ds=${2:?usage: tools/kfold_bn_stats.sh OUT_DIR cornell|jacquard}
BIN=${BIN:-target/release/graspd}
SHARED=${GRASPD_SHARED:-../shared}
EPOCHS=${EPOCHS:-10}
K=${K:-5}
MODEL=${MODEL:-mcfg-net}
data="$ds:$SHARED/data/$ds"
epoch=$(printf 'epoch_%03d' "$EPOCHS")
score() { # weights protocol fold -> "successes/total"
  "$BIN" eval --threads 1 --model "$MODEL" --weights "$1" --protocol "$2" \
    --dataset "$data" --split "object:$3/$K" --format json 2>/dev/null |
    python3 -c 'import json, sys; s = json.load(sys.stdin)["summary"]; print("%d/%d" % (s["success"], s["total"]))'
}
printf '| fold | protocol | as trained | BatchNorm statistics recomputed |\n|---|---|---|---|\n'
for ((f = 0; f < K; f++)); do
  run="$out/$ds-object-$f"
  [[ -f $run/$epoch.safetensors ]] || continue
  bn="$run/$epoch.bn.safetensors"
  if [[ ! -f $bn ]]; then
    "$BIN" bn-stats --threads 1 --model "$MODEL" --weights "$run/$epoch.safetensors" \
      --dataset "$data" --split "object:$f/$K" --out "$bn" >&2 2>/dev/null
  fi
  for protocol in reference deploy; do
    echo "| $f | $protocol | $(score "$run/$epoch.safetensors" $protocol $f) | $(score "$bn" $protocol $f) |"
  done
done
