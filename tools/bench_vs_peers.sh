#!/usr/bin/env bash
# graspd against PyTorch eager (NCHW, channels_last) and ONNX Runtime, side by
# side on this machine: same weights (checked for parity first), same thread
# count, the tools alternating per model, batch and round so drifting load
# hits all of them alike. Prints a markdown table, the sgemm peak measured by
# graspd in the same runs, and MCFG-Net's per-layer timings in graspd and PyTorch.
#
#   tools/bench_vs_peers.sh [--threads 2] [--rounds 2] [--runs 5] [--warmup 1]
#                           [--batches 1,8] [--models mcfg,grc16,grc32] [--no-build]
#                           [--graspd BIN] [--keep DIR]
#
# --graspd BIN runs that binary instead of building (implies --no-build).
#
# Needs: cargo, python3 with torch, onnx, onnxruntime, onnxscript, safetensors, numpy.
set -euo pipefail

THREADS=2 ROUNDS=2 RUNS=5 WARMUP=1 BATCHES=1,8 MODELS=mcfg,grc16,grc32 BUILD=1 KEEP= BIN=
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) THREADS=$2; shift 2 ;;
    --rounds) ROUNDS=$2; shift 2 ;;
    --runs) RUNS=$2; shift 2 ;;
    --warmup) WARMUP=$2; shift 2 ;;
    --batches) BATCHES=$2; shift 2 ;;
    --models) MODELS=$2; shift 2 ;;
    --no-build) BUILD=0; shift ;;
    --keep) KEEP=$2; shift 2 ;;
    --graspd) BIN=$2; BUILD=0; shift 2 ;;
    -h|--help) sed -n 2,15p "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
if [ "$BUILD" = 1 ]; then
  cargo build --release --quiet
fi
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
if [ -n "$KEEP" ]; then mkdir -p "$KEEP"; WORK=$(cd "$KEEP" && pwd); else WORK=$(mktemp -d); fi
# A private copy: a shared target dir may be rebuilt under us by another build.
cp "${BIN:-$TARGET/release/graspd}" "$WORK/graspd"
G="$WORK/graspd"
PY="python3 $ROOT/tools/bench_torch.py"
LOG="$WORK/stderr.log"
mkdir -p "$WORK/onnx"

# name | graspd flags | bench_torch.py flags
spec() {
  case "$1" in
    mcfg) echo "--model mcfg-net --variant full --modality rgbd --input-size 224|--model mcfg-net --variant full --modality rgbd --size 224" ;;
    grc16) echo "--model grconvnet3 --channel-size 16 --modality rgbd --input-size 224|--model grconvnet3 --channel-size 16 --modality rgbd --size 224" ;;
    grc32) echo "--model grconvnet3 --channel-size 32 --modality rgbd --input-size 224|--model grconvnet3 --channel-size 32 --modality rgbd --size 224" ;;
    *) echo "unknown model $1 (mcfg, grc16, grc32)" >&2; exit 2 ;;
  esac
}

echo "# work dir $WORK; threads $THREADS, rounds $ROUNDS, runs $RUNS, warm-up $WARMUP, batches $BATCHES" >&2
IFS=, read -r -a MODEL_LIST <<< "$MODELS"
IFS=, read -r -a BATCH_LIST <<< "$BATCHES"
for m in "${MODEL_LIST[@]}"; do
  IFS='|' read -r GF TF <<< "$(spec "$m")"
  W="$WORK/$m.safetensors"
  # shellcheck disable=SC2086
  {
    "$G" bench forward $GF --save-weights "$W"
    $PY $TF --weights "$W" --make-input "$WORK/$m.x.safetensors" --batch-input 2
    "$G" forward $GF --weights "$W" --input "$WORK/$m.x.safetensors" --output "$WORK/$m.y.safetensors"
  } 2>>"$LOG"
  echo "# parity $m" >&2
  # shellcheck disable=SC2086
  $PY $TF --weights "$W" --threads "$THREADS" --check "$WORK/$m.x.safetensors" "$WORK/$m.y.safetensors" \
    > "$WORK/parity_$m.json" 2>>"$LOG" || { tail -n 3 "$LOG" >&2; exit 1; }
  for r in $(seq 1 "$ROUNDS"); do
    for b in "${BATCH_LIST[@]}"; do
      echo "# round $r: $m batch $b: graspd, then peers" >&2
      # shellcheck disable=SC2086
      "$G" bench forward $GF --weights "$W" --batch "$b" --runs "$RUNS" --warmup "$WARMUP" \
        --threads "$THREADS" --format json > "$WORK/g_${m}_r${r}_b${b}.json" 2>>"$LOG"
      # shellcheck disable=SC2086
      $PY $TF --weights "$W" --batch "$b" --runs "$RUNS" --warmup "$WARMUP" --threads "$THREADS" \
        --onnx-dir "$WORK/onnx" --format json > "$WORK/t_${m}_r${r}_b${b}.json" 2>>"$LOG"
    done
  done
done
if [ -f "$WORK/mcfg.safetensors" ]; then
  echo "# per-layer timings of MCFG-Net" >&2
  "$G" bench forward --model mcfg-net --variant full --weights "$WORK/mcfg.safetensors" --batch 1 \
    --runs 3 --warmup 1 --threads "$THREADS" --layers > "$WORK/layers_mcfg.txt" 2>>"$LOG"
  python3 "$ROOT/tools/bench_torch.py" --model mcfg-net --variant full --modality rgbd --size 224 \
    --weights "$WORK/mcfg.safetensors" --batch 1 --runs 3 --warmup 1 --threads "$THREADS" \
    --layers > "$WORK/layers_mcfg_torch.txt" 2>>"$LOG"
fi

python3 - "$WORK" "$THREADS" <<'EOF'
import glob, json, os, statistics, sys
work, threads = sys.argv[1], sys.argv[2]
med = statistics.median
rows, sgemm, nonnet, versions = {}, [], [], {}
for path in sorted(glob.glob(os.path.join(work, "g_*.json"))):
    d = json.load(open(path))
    sgemm.append(d["sgemm_peak_gflops"])
    if d["non_network"].get("percent_of_mcfg_forward") is not None:
        nonnet.append(d["non_network"])
    for r in d["results"]:
        e = rows.setdefault((r["model"], r["batch"]), {})
        e.setdefault("graspd", []).append(r["ms_per_frame_median"])
        e.setdefault("gflops", []).append(r["gflops"])
for path in sorted(glob.glob(os.path.join(work, "t_*.json"))):
    d = json.load(open(path))
    versions = d["versions"]
    for r in d["results"]:
        rows.setdefault((r["model"], r["batch"]), {}).setdefault(r["peer"], []).append(
            r["ms_per_frame_median"])
peak = med(sgemm) if sgemm else float("nan")
print(f"threads {threads}; ms per frame, median over rounds of each run's median")
print()
print("| model | batch | graspd | PyTorch NCHW | PyTorch channels_last | ONNX Runtime "
      "| graspd/NCHW | graspd/CL | graspd/ORT | graspd GFLOP/s | % of sgemm peak |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
def f(v):
    return f"{v:.1f}" if v == v else "-"
for (model, b), e in sorted(rows.items()):
    g = med(e["graspd"]) if "graspd" in e else float("nan")
    peers = [med(e[p]) if p in e else float("nan")
             for p in ("torch_nchw", "torch_channels_last", "ort")]
    gf = med(e["gflops"]) if "gflops" in e else float("nan")
    ratios = [f"{g / p:.2f}" if p == p and g == g else "-" for p in peers]
    print(f"| {model} | {b} | {f(g)} | " + " | ".join(f(p) for p in peers) + " | "
          + " | ".join(ratios) + f" | {f(gf)} | {100 * gf / peak:.0f} % |")
print()
print(f"sgemm peak (graspd, candle f32 matmul 2048^3, best of 3; median over runs): {peak:.1f} GFLOP/s")
if nonnet:
    n = nonnet[-1]
    print(f"non-network per {n['frame']} frame -> {n['network_input']}: decode PNG "
          f"{n['decode_rgb_png_ms']:.2f} ms, TIFF {n['decode_depth_tiff_ms']:.2f} ms, preprocess "
          f"{n['preprocess_ms']:.2f} ms, postprocess {n['postprocess_ms']:.2f} ms, total "
          f"{n['total_ms']:.2f} ms = {n['percent_of_mcfg_forward']:.2f} % of the MCFG-Net forward")
for path in sorted(glob.glob(os.path.join(work, "parity_*.json"))):
    p = json.load(open(path))
    print(f"parity {p['model']}: worst |torch or ORT - graspd| / max(1, |y|) = "
          f"{p['worst_scaled_diff']:.2e} (tol {p['tol']})")
print("versions:", json.dumps(versions))
layers = os.path.join(work, "layers_mcfg.txt")
if os.path.exists(layers):
    print()
    print("MCFG-Net per-layer timings (batch 1):")
    print(open(layers).read())
torch_layers = os.path.join(work, "layers_mcfg_torch.txt")
if os.path.exists(torch_layers):
    print("The same layers in PyTorch (BatchNorm separate, not folded):")
    print(open(torch_layers).read())
EOF
