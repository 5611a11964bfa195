#!/usr/bin/env bash
# What tools/kfold.sh does not print for a k-fold run: each fold's last-epoch
# weights scored by `graspd eval` on that fold's validation frames under the
# reference AND the deploy protocol, on the held-out synthetic scenes 100-199
# (`graspd synth --count 200 --seed 7`, split object:0.5: no network trained on
# them), and the top-1 agreement (`graspd agree`) with the two published
# networks on those held-out scenes. One thread per eval; reports go to
# OUT_DIR/<fold>/eval-*.json.
#
#   MODEL=mcfg-net EPOCHS=4 tools/kfold_eval.sh OUT_DIR [SYNTH_DIR]
#
# With EPOCHS set, a fold whose log.csv has fewer epochs (still training) is
# left out, so its reports are not cached from a half-trained checkpoint.
#
# The last epoch, not the best: the best epoch is picked on the validation fold
# itself. "mean" is successes over all folds' frames (pooled). Frames of a
# Cornell or Jacquard validation fold are not "unseen" for the published networks (trained on random splits of the whole datasets), so
# agreement is measured on the synthetic scenes only.
set -euo pipefail
out=${1:?usage: tools/kfold_eval.sh OUT_DIR [SYNTH_DIR]}
synth=${2:-synth-train}
BIN=${BIN:-target/release/graspd}
SHARED=${GRASPD_SHARED:-../shared}
MODEL=${MODEL:-mcfg-net}
K=${K:-5}
[ -d "$synth" ] || "$BIN" synth --out "$synth" --count 200 --seed 7 >/dev/null
heldout=(--dataset "cornell:$synth" --split object:0.5)
summary() {
  python3 -c 'import json, sys; s = json.load(open(sys.argv[1]))["summary"]; print(s["success"], s["total"])' "$1"
}
evaluate() { # REPORT ARGS... (cached: a report already written is kept)
  local report=$1
  shift
  [ -s "$report" ] || "$BIN" eval --threads 1 --format json "$@" >"$report" 2>/dev/null
}
teachers=(
  "grconvnet3 --model grconvnet3 --weights $SHARED/weights/grconvnet3-cornell-rgbd-ch16.safetensors"
  "ggcnn2 --model ggcnn2 --weights $SHARED/weights/ggcnn2-jacquard-d.safetensors"
)
for p in deploy reference; do
  for t in "${teachers[@]}"; do
    # shellcheck disable=SC2086 # the teacher's entry carries its flags
    evaluate "$out/teacher-${t%% *}-heldout-$p.json" ${t#* } --protocol "$p" "${heldout[@]}"
  done
done
printf '| split | frames | protocol | per-fold successes (fold 0 first) | mean |\n|---|---|---|---|---|\n'
declare -A folds sums totals
add() { # KEY SUCCESSES FRAMES: one fold's count into a table row
  folds[$1]="${folds[$1]:-} $2/$3"
  sums[$1]=$(( ${sums[$1]:-0} + $2 )); totals[$1]=$(( ${totals[$1]:-0} + $3 ))
}
for run in "$out"/*-*-[0-9]*; do
  [ -f "$run/last.safetensors" ] || continue
  if [ -n "${EPOCHS:-}" ] && (( $(tail -n +2 "$run/log.csv" | wc -l) < EPOCHS )); then
    echo "${run##*/}: fewer than $EPOCHS epochs, left out" >&2
    continue
  fi
  name=${run##*/}; f=${name##*-}; split=${name%-*}; ds=${split%%-*}; kind=${split#*-}
  student=(--model "$MODEL" --weights "$run/last.safetensors")
  for p in reference deploy; do
    evaluate "$run/eval-val-$p.json" "${student[@]}" --protocol "$p" \
      --dataset "$ds:$SHARED/data/$ds" --split "$kind:$f/$K"
    evaluate "$run/eval-heldout-$p.json" "${student[@]}" --protocol "$p" "${heldout[@]}"
    for what in val heldout; do
      read -r ok n < <(summary "$run/eval-$what-$p.json")
      add "$split|$what|$p" "$ok" "$n"
    done
    for t in grconvnet3 ggcnn2; do
      read -r ok n < <("$BIN" agree "$run/eval-heldout-$p.json" "$out/teacher-$t-heldout-$p.json" |
        tail -1 | grep -oE '[0-9]+ */ *[0-9]+' | head -1 | tr -d ' ' | tr / ' ')
      add "$split|agree-$t|$p" "$ok" "$n"
    done
  done
done
for split in $(printf '%s\n' "${!folds[@]}" | cut -d'|' -f1 | sort -u); do
  for what in val heldout agree-grconvnet3 agree-ggcnn2; do
    for p in reference deploy; do
      key="$split|$what|$p"
      awk -v s="$split" -v w="$what" -v p="$p" -v f="${folds[$key]}" -v a="${sums[$key]}" -v b="${totals[$key]}" \
        'BEGIN { printf "| %s | %s | %s |%s | %.3f |\n", s, w, p, f, a / b }'
    done
  done
done
for t in grconvnet3 ggcnn2; do
  for p in deploy reference; do
    read -r ok n < <(summary "$out/teacher-$t-heldout-$p.json")
    echo "$t on the held-out scenes, $p: $ok / $n"
  done
done
