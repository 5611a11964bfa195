#!/usr/bin/env bash
# k-fold accuracy of one network trained by graspd on the shared data.
#
#   MODEL=grconvnet3 EPOCHS=6 SPLITS="cornell:image cornell:object jacquard:object" \
#     tools/kfold.sh OUT_DIR
#
# Trains one run per fold (graspd train --split KIND:F/K) into OUT_DIR/<dataset>-<kind>-<F>,
# then prints per-fold validation accuracy (last epoch and best epoch, from each
# run's log.csv), the mean over folds, and per split the mean accuracy and
# training loss by epoch and the seconds per epoch. A fold whose log already has EPOCHS rows
# is not trained again, so the script can be re-run after an interruption (a
# fold cut short resumes from its last checkpoint). FOLDS="2 4" trains only those
# folds, so two processes can share the folds of one table; the table lists
# every fold found in OUT_DIR.
set -euo pipefail
out=${1:?usage: tools/kfold.sh OUT_DIR}
BIN=${BIN:-target/release/graspd}
SHARED=${GRASPD_SHARED:-../shared}
MODEL=${MODEL:-mcfg-net}
K=${K:-5}
EPOCHS=${EPOCHS:-10}
BATCH=${BATCH:-8}
THREADS=${THREADS:-2}
SPLITS=${SPLITS:-"cornell:image cornell:object jacquard:object"}
FOLDS=${FOLDS:-$(seq -s ' ' 0 $((K - 1)))}
EXTRA=${EXTRA:-}
mkdir -p "$out"
for s in $SPLITS; do
  ds=${s%%:*}; kind=${s##*:}
  for f in $FOLDS; do
    run="$out/$ds-$kind-$f"
    if [[ -f $run/log.csv ]] && (( $(tail -n +2 "$run/log.csv" | wc -l) >= EPOCHS )); then
      continue
    fi
    resume=()
    [[ -f $run/log.csv ]] && resume=(--resume "$run")
    # shellcheck disable=SC2086
    "$BIN" train --model "$MODEL" $EXTRA --dataset "$ds:$SHARED/data/$ds" \
      --split "$kind:$f/$K" --epochs "$EPOCHS" --batch-size "$BATCH" \
      --threads "$THREADS" --out "$run" "${resume[@]}" -q
  done
done
printf '| split | fold | last epoch | best epoch |\n|---|---|---|---|\n'
for s in $SPLITS; do
  ds=${s%%:*}; kind=${s##*:}
  for ((f = 0; f < K; f++)); do
    log="$out/$ds-$kind-$f/log.csv"
    [[ -f $log ]] || continue
    # log.csv columns: epoch,...,val_accuracy (9th),seconds
    awk -F, -v s="$ds $kind" -v f="$f" 'NR > 1 { last = $9; if ($9 > best) best = $9; n = NR - 1 }
      END { printf "| %s | %d | %.4f | %.4f (%d epochs) |\n", s, f, last, best, n }' "$log"
  done
  cat "$out/$ds-$kind"-*/log.csv 2>/dev/null | awk -F, -v s="$ds $kind" -v e="$EPOCHS" \
    '$1 == e { sum += $9; n++ } END { if (n) printf "| %s | mean of %d | %.4f | |\n", s, n, sum / n }'
done
# Per split, over the folds that reached each epoch: mean validation accuracy,
# mean training loss and the range of seconds per epoch (log.csv: loss is the
# 8th column, seconds the 10th).
echo
for s in $SPLITS; do
  ds=${s%%:*}; kind=${s##*:}
  cat "$out/$ds-$kind"-*/log.csv 2>/dev/null | awk -F, -v s="$ds $kind" '
    $1 ~ /^[0-9]+$/ { e = $1; acc[e] += $9; loss[e] += $8; n[e]++; if (e > last) last = e
      if (lo == "" || $10 < lo) lo = $10; if ($10 > hi) hi = $10 }
    END { if (!last) exit
      printf "%s: mean accuracy by epoch", s
      for (i = 1; i <= last; i++) printf " %.2f", acc[i] / n[i]
      printf "; mean loss by epoch"
      for (i = 1; i <= last; i++) printf " %.3f", loss[i] / n[i]
      printf "; %.0f-%.0f s/epoch\n", lo, hi }'
done
