#!/usr/bin/env bash
# One training step (train-mode forward, smooth-L1 on the four maps, backward,
# Adam) of graspd against the PyTorch mirror's, side by side on this machine:
# same network, batch, input size and thread count, one process per tool, model
# and batch (so each peak RSS is that configuration's), the tools alternating
# per model, batch and round so drifting load hits both alike. Prints a markdown
# table of ms per step (median over rounds of each run's median), the ratio
# graspd / PyTorch, and both peak resident sets.
#
#   tools/bench_train_vs_torch.sh [--threads 2] [--rounds 2] [--runs 3] [--warmup 1]
#                                 [--batches 4,16] [--models mcfg,grc16] [--size 224]
#                                 [--graspd BIN] [--python PY] [--keep DIR]
#
# Both networks train without dropout (the PyTorch mirrors have none; graspd
# runs with --dropout 0), from their own random initialisations, on random
# inputs and targets: a step's cost does not depend on the values.
#
# Needs: cargo (unless --graspd), python3 with torch, numpy and safetensors.
set -euo pipefail

THREADS=2 ROUNDS=2 RUNS=3 WARMUP=1 BATCHES=4,16 MODELS=mcfg,grc16 SIZE=224 BIN= PY=python3 KEEP=
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) THREADS=$2; shift 2 ;;
    --rounds) ROUNDS=$2; shift 2 ;;
    --runs) RUNS=$2; shift 2 ;;
    --warmup) WARMUP=$2; shift 2 ;;
    --batches) BATCHES=$2; shift 2 ;;
    --models) MODELS=$2; shift 2 ;;
    --size) SIZE=$2; shift 2 ;;
    --graspd) BIN=$2; shift 2 ;;
    --python) PY=$2; shift 2 ;;
    --keep) KEEP=$2; shift 2 ;;
    -h|--help) sed -n 2,18p "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
if [ -z "$BIN" ]; then
  cargo build --release --quiet
  BIN=${CARGO_TARGET_DIR:-$ROOT/target}/release/graspd
fi
if [ -n "$KEEP" ]; then mkdir -p "$KEEP"; WORK=$(cd "$KEEP" && pwd); else WORK=$(mktemp -d); fi
# A private copy: a shared target dir may be rebuilt under us by another build.
cp "$BIN" "$WORK/graspd"

# name | graspd flags | train_torch.py flags
spec() {
  case "$1" in
    mcfg) echo "--model mcfg-net --variant full --modality rgbd|--model mcfg-net --variant full --modality rgbd" ;;
    grc16) echo "--model grconvnet3 --channel-size 16 --modality rgbd|--model grconvnet3 --channel-size 16 --modality rgbd" ;;
    grc32) echo "--model grconvnet3 --channel-size 32 --modality rgbd|--model grconvnet3 --channel-size 32 --modality rgbd" ;;
    *) echo "unknown model $1 (mcfg, grc16, grc32)" >&2; exit 2 ;;
  esac
}

echo "# work dir $WORK; threads $THREADS, rounds $ROUNDS, runs $RUNS, warm-up $WARMUP, batches $BATCHES, size $SIZE" >&2
IFS=, read -r -a MODEL_LIST <<< "$MODELS"
IFS=, read -r -a BATCH_LIST <<< "$BATCHES"
for r in $(seq 1 "$ROUNDS"); do
  for m in "${MODEL_LIST[@]}"; do
    IFS='|' read -r GFLAGS TFLAGS <<< "$(spec "$m")"
    for b in "${BATCH_LIST[@]}"; do
      echo "# round $r: $m batch $b" >&2
      # shellcheck disable=SC2086
      "$WORK/graspd" bench train $GFLAGS --dropout 0 --size "$SIZE" --batch "$b" \
        --runs "$RUNS" --warmup "$WARMUP" --threads "$THREADS" --format json \
        > "$WORK/graspd-$m-$b-$r.json"
      # shellcheck disable=SC2086
      "$PY" tools/train_torch.py $TFLAGS --bench "$b" --size "$SIZE" --runs "$RUNS" \
        --warmup "$WARMUP" --threads "$THREADS" > "$WORK/torch-$m-$b-$r.json"
    done
  done
done

python3 - "$WORK" <<'PY'
import glob, json, os, statistics, sys
work = sys.argv[1]
rows = {}
for path in sorted(glob.glob(os.path.join(work, "*-*-*-*.json"))):
    tool, m, b, _ = os.path.basename(path)[:-5].split("-")
    for rec in json.load(open(path)):
        rows.setdefault((m, int(b)), {}).setdefault(tool, []).append(rec)
print("| model | batch | threads | graspd ms/step | PyTorch ms/step | graspd / PyTorch "
      "| graspd first step | PyTorch first step | graspd peak RSS MiB | PyTorch peak RSS MiB |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
for (m, b), t in sorted(rows.items()):
    g, p = t["graspd"], t["torch"]
    med = lambda rs, k: statistics.median(r[k] for r in rs)
    rss = lambda rs: max((r["peak_rss_mib"] or 0) for r in rs)
    gm, pm = med(g, "ms_per_step_median"), med(p, "ms_per_step_median")
    print(f"| {g[0]['model']} | {b} | {g[0]['threads']} | {gm:.0f} | {pm:.0f} | {gm / pm:.2f} "
          f"| {med(g, 'ms_first_step'):.0f} | {med(p, 'ms_first_step'):.0f} "
          f"| {rss(g):.0f} | {rss(p):.0f} |")
print(f"\n{len(next(iter(rows.values()))['graspd'])} round(s); {p[0]['implementation']}")
PY
