#!/usr/bin/env bash
# The first checks of a CUDA build of graspd on a GPU machine (docs/gpu.md).
#
#   tools/gpu_check.sh pack            # here, after tools/cuda_build.sh: fills
#                                      # target/gpu-bundle (< 64 MiB) with the
#                                      # binary, 5 weights files, 6 fixtures, 1 frame
#   tools/gpu_check.sh run [OUTDIR]    # on the GPU machine (needs nvidia-smi,
#                                      # python3 with numpy; torch for the peer)
#
# `run` needs no Rust toolchain. Its three parts, each under `timeout`, in
# about 6 minutes on an H100 (BUDGET_S, default 480, caps the whole run):
#  1. parity: `graspd forward` on the inputs of ../shared/reference (GR-ConvNet3
#     x3, GG-CNN, GG-CNN2 x2) with --device cpu and --device cuda; max |diff|
#     per output, cuda vs cpu and each vs the PyTorch reference;
#  2. `graspd bench forward --device cuda` for GR-ConvNet3 ch16, ch32 and
#     MCFG-Net full at batch 1, 8, 32 (random weights, also saved for the peer),
#     beside tools/bench_torch.py --device cuda (PyTorch eager, NCHW and
#     channels_last) on the same weights when torch with CUDA is there;
#  3. `graspd serve --device cuda` (GR-ConvNet3 ch16, max_batch_size 32) driven
#     by `graspd load` over gRPC at c = 1, 8, 32 on a Cornell frame.
# Everything lands in OUTDIR ($OUT if set, else gpu-check-out) and a summary
# is printed at the end.
#
# The binary links the CUDA 13 libraries dynamically: libcuda.so.1 comes with
# the driver; libcudart.so.13, libcublas(Lt).so.13, libcurand.so.10 and
# libnvrtc.so.13 are looked for in CUDA_LIBS, the Python packages (PyTorch's
# nvidia-* wheels), /usr/local/cuda*/ and the loader's default paths.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
bundle=${GPU_BUNDLE:-$repo/target/gpu-bundle}
mode=${1:-run}

# --------------------------------------------------------------------- pack
if [ "$mode" = pack ]; then
  bin=${BIN:-${CARGO_TARGET_DIR:-$repo/target/cuda}/release/graspd}
  shared=${GRASPD_SHARED:-$repo/../shared}
  [ -x "$bin" ] || { echo "gpu_check pack: no CUDA binary at $bin (tools/cuda_build.sh)" >&2; exit 1; }
  rm -rf "$bundle"
  mkdir -p "$bundle/shared/weights" "$bundle/shared/data/cornell/01" "$bundle/cameras"
  # Symbols are not needed there; stripping keeps the bundle small.
  strip -o "$bundle/graspd" "$bin" 2>/dev/null || cp "$bin" "$bundle/graspd"
  for w in grconvnet3-cornell-rgbd-ch16 ggcnn-cornell-d ggcnn2-cornell-d ggcnn2-jacquard-d; do
    cp "$shared/weights/$w.safetensors" "$shared/weights/$w.json" "$bundle/shared/weights/" 2>/dev/null ||
      cp "$shared/weights/$w.safetensors" "$bundle/shared/weights/"
  done
  cp -r "$shared/reference" "$bundle/shared/"
  rm -rf "$bundle/shared/reference/grconvnet3/src"
  cp "$shared/data/cornell/01/pcd0100r.png" "$shared/data/cornell/01/pcd0100d.tiff" \
    "$bundle/shared/data/cornell/01/"
  cp "$repo"/config/cameras/*.toml "$bundle/cameras/"
  du -sh "$bundle"
  size=$(du -sb "$bundle" | cut -f1)
  [ "$size" -lt $((64 << 20)) ] || echo "gpu_check pack: WARNING: $size bytes, over 64 MiB" >&2
  echo "carry target/gpu-bundle and run: tools/gpu_check.sh run"
  exit 0
fi
[ "$mode" = run ] || { echo "usage: $0 pack | run [OUTDIR]" >&2; exit 2; }

# ---------------------------------------------------------------------- run
out=${2:-${OUT:-gpu-check-out}}
mkdir -p "$out"
out=$(cd "$out" && pwd)
BIN=${BIN:-$bundle/graspd}
SHARED=${GRASPD_SHARED:-$bundle/shared}
budget=${BUDGET_S:-480}
t0=$(date +%s)
left() { echo $((budget - ($(date +%s) - t0))); }
log() { echo "[gpu_check +$(($(date +%s) - t0))s] $*" | tee -a "$out/summary.txt"; }
# `step SECONDS CMD...`: run under timeout, never past the overall budget.
step() {
  local s=$1; shift
  local l; l=$(left)
  [ "$l" -gt 10 ] || { log "SKIPPED (budget spent): $*"; return 124; }
  [ "$s" -le "$l" ] || s=$l
  timeout -k 5 "$s" "$@"
}
: >"$out/summary.txt"

# Libraries: the first directory that has libcublasLt.so.13 provides them.
if [ -z "${CUDA_LIBS:-}" ]; then
  for d in $(python3 - <<'PY' 2>/dev/null
import glob, os, site, sys
roots = site.getsitepackages() + [site.getusersitepackages()]
for r in roots:
    for p in sorted(glob.glob(os.path.join(r, "nvidia", "cu13", "lib")) +
                    glob.glob(os.path.join(r, "nvidia", "*", "lib"))):
        print(p)
PY
  ) /usr/local/cuda/lib64 /usr/local/cuda-13*/lib64 /usr/local/cuda-13*/targets/x86_64-linux/lib; do
    [ -e "$d/libcublasLt.so.13" ] && { CUDA_LIBS=$d; break; }
  done
fi
# PyTorch's cu13 wheels put each library in its own nvidia/<name>/lib: add them all.
extra=$(python3 -c 'import glob, site; print(":".join(sorted(glob.glob(site.getsitepackages()[0] + "/nvidia/*/lib"))))' 2>/dev/null || true)
export LD_LIBRARY_PATH=${CUDA_LIBS:-}${extra:+:$extra}${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
{
  echo "== machine"
  nvidia-smi --query-gpu=name,driver_version,memory.total,compute_cap --format=csv || true
  nproc
  echo "LD_LIBRARY_PATH=$LD_LIBRARY_PATH"
  ldd "$BIN" | grep -E "cuda|cublas|curand|nvrtc|not found"
} 2>&1 | tee "$out/machine.txt"
if ldd "$BIN" | grep -q "not found"; then
  log "FAIL: libraries missing (above); set CUDA_LIBS to a directory with libcublasLt.so.13 etc."
  exit 1
fi
"$BIN" model-info --model ggcnn --device cuda >"$out/model_info_cuda.txt" 2>&1 ||
  { log "FAIL: graspd cannot open the GPU:"; tail -3 "$out/model_info_cuda.txt" | tee -a "$out/summary.txt"; exit 1; }
log "graspd opens cuda:0"

# ------------------------------------------------------------ 1. parity
cat >"$out/maxdiff.py" <<'PY'
"""max |a - b| per output of two or three safetensors files (f32 only)."""
import json, struct, sys
import numpy as np

def load(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        head = json.loads(f.read(n))
        data = f.read()
    out = {}
    for k, v in head.items():
        if k == "__metadata__" or v["dtype"] != "F32":
            continue
        a, b = v["data_offsets"]
        out[k] = np.frombuffer(data[a:b], dtype="<f4").reshape(v["shape"])
    return out

cpu, cuda, ref = load(sys.argv[1]), load(sys.argv[2]), load(sys.argv[3])
row = {}
for k in ("pos", "cos", "sin", "width"):
    row[k] = {"cuda_vs_cpu": float(np.abs(cuda[k] - cpu[k]).max()),
              "cuda_vs_torch": float(np.abs(cuda[k] - ref["out." + k]).max()),
              "cpu_vs_torch": float(np.abs(cpu[k] - ref["out." + k]).max())}
print(json.dumps(row))
PY
log "== 1. parity, max |diff| per output (cuda vs cpu; cuda vs the PyTorch reference)"
parity() { # arch weights fixture
  local arch=$1 w=$SHARED/weights/$2.safetensors fx=$SHARED/reference/$1/$3.safetensors
  local tag=$1-$3
  for d in cpu cuda; do
    step 60 "$BIN" forward --model "$arch" --weights "$w" --input "$fx" --tensor x \
      --output "$out/parity_${tag}_$d.safetensors" --device "$d" 2>>"$out/parity.log" ||
      { log "parity $tag: forward --device $d FAILED (parity.log)"; return 0; }
  done
  local r
  r=$(python3 "$out/maxdiff.py" "$out/parity_${tag}_cpu.safetensors" \
    "$out/parity_${tag}_cuda.safetensors" "$fx") || { log "parity $tag: compare FAILED"; return 0; }
  echo "$tag $r" >>"$out/parity.jsonl"
  log "parity $tag: $(python3 -c 'import json,sys; r=json.loads(sys.argv[1]); print(" ".join(f"{k} {v["cuda_vs_cpu"]:.2e}/{v["cuda_vs_torch"]:.2e}" for k,v in r.items()))' "$r")"
}
parity grconvnet3 grconvnet3-cornell-rgbd-ch16 cornell_pcd0100
parity grconvnet3 grconvnet3-cornell-rgbd-ch16 cornell_pcd0100_altdepthnorm
parity grconvnet3 grconvnet3-cornell-rgbd-ch16 jacquard_1a1ec1cf_0
parity ggcnn ggcnn-cornell-d cornell_pcd0100
parity ggcnn2 ggcnn2-cornell-d cornell_pcd0100
parity ggcnn2 ggcnn2-jacquard-d jacquard_1a9fa4c2_0

# ------------------------------------------------------------ 2. bench forward
log "== 2. bench forward at batch 1, 8, 32 (ms per frame, median of 10 after 3 warm-ups)"
have_torch=$(python3 -c 'import torch; print(int(torch.cuda.is_available()))' 2>/dev/null || echo 0)
[ "$have_torch" = 1 ] || log "no PyTorch with CUDA here: graspd only"
bench() { # name graspd-model-flags... -- bench_torch-flags...
  local name=$1; shift
  local gflags=() tflags=()
  while [ "$1" != -- ]; do gflags+=("$1"); shift; done; shift
  tflags=("$@")
  local w=$out/bench_$name.safetensors
  step 60 "$BIN" bench forward "${gflags[@]}" --save-weights "$w" 2>>"$out/bench.log" ||
    { log "bench $name: --save-weights FAILED"; return 0; }
  if step 120 "$BIN" bench forward "${gflags[@]}" --weights "$w" --device cuda \
      --batch 1,8,32 --runs 10 --warmup 3 --format json >"$out/bench_${name}_graspd.json" 2>>"$out/bench.log"; then
    log "bench $name graspd cuda: $(python3 -c 'import json,sys; print(" ".join(f"b{r["batch"]} {r["ms_per_frame_median"]:.3f}" for r in json.load(open(sys.argv[1]))["results"]))' "$out/bench_${name}_graspd.json")"
  else
    log "bench $name graspd cuda FAILED (bench.log)"
  fi
  if [ "$have_torch" = 1 ]; then
    if step 120 python3 "$repo/tools/bench_torch.py" "${tflags[@]}" --weights "$w" --device cuda \
        --peers torch_nchw,torch_channels_last --batch 1,8,32 --runs 10 --warmup 3 \
        --format json >"$out/bench_${name}_torch.json" 2>>"$out/bench.log"; then
      log "bench $name torch cuda: $(python3 -c 'import json,sys; print(" ".join(f"{r["peer"][6:]}-b{r["batch"]} {r["ms_per_frame_median"]:.3f}" for r in json.load(open(sys.argv[1]))["results"]))' "$out/bench_${name}_torch.json")"
    else
      log "bench $name torch cuda FAILED (bench.log)"
    fi
  fi
}
bench grconvnet3-ch16 --model grconvnet3 --channel-size 16 -- --model grconvnet3 --channel-size 16
bench grconvnet3-ch32 --model grconvnet3 --channel-size 32 -- --model grconvnet3 --channel-size 32
bench mcfg-net-full --model mcfg-net --variant full -- --model mcfg-net --variant full

# ------------------------------------------------------------ 3. serve + load
log "== 3. serve --device cuda (GR-ConvNet3 ch16), graspd load over gRPC, 10 s per c"
http=127.0.0.1:38080 grpc=127.0.0.1:38051
mkdir -p "$out/cameras"
cp "$bundle"/cameras/*.toml "$out/cameras/" 2>/dev/null || cp "$repo"/config/cameras/*.toml "$out/cameras/"
cat >"$out/serve.toml" <<EOF
[server]
http_addr = "$http"
grpc_addr = "$grpc"
[model]
arch = "grconvnet3"
weights = "$SHARED/weights/grconvnet3-cornell-rgbd-ch16.safetensors"
device = "cuda"
[batching]
max_batch_size = 32
max_wait_ms = 2.0
queue_capacity = 128
max_in_flight = 256
[cameras]
dir = "$out/cameras"
[logging]
level = "info"
EOF
"$BIN" serve --config "$out/serve.toml" 2>"$out/serve.log" &
serve_pid=$!
trap 'kill -TERM $serve_pid 2>/dev/null || true' EXIT
ready=0
for _ in $(seq 240); do
  kill -0 $serve_pid 2>/dev/null || break
  if python3 -c "import urllib.request as u; u.urlopen('http://$http/readyz', timeout=1)" 2>/dev/null; then
    ready=1; break
  fi
  sleep 0.5
done
if [ $ready = 1 ]; then
  log "serve ready after $(($(date +%s) - t0))s (warm-up of batch sizes 1..32 included)"
  frame=$SHARED/data/cornell/01/pcd0100
  load() { step 30 "$BIN" load --target "grpc://$grpc" --rgb "${frame}r.png" --depth "${frame}d.tiff" --camera cornell "$@"; }
  load -c 8 -n 64 >/dev/null 2>&1 || true # connections and allocator warm
  for c in 1 8 32; do
    if load -c "$c" -z 10s --format json >"$out/load_c$c.json" 2>>"$out/load.log"; then
      log "load c=$c: $(python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); p=dict((str(a), b) for a, b in d.get("percentiles", [])); print(f"{d.get("rps", 0):.1f} rps, p50 {p.get("50.0", 0):.2f} ms, p99 {p.get("99.0", 0):.2f} ms, status {d.get("status")}")' "$out/load_c$c.json")"
    else
      log "load c=$c FAILED (load.log)"
    fi
  done
  python3 -c "import urllib.request as u; print(u.urlopen('http://$http/metrics', timeout=5).read().decode())" 2>/dev/null |
    grep -E '^graspd_(batch_size|inferences|stage_duration_seconds_(sum|count))' >"$out/metrics.txt" || true
else
  log "serve did not become ready (serve.log):"; tail -5 "$out/serve.log" | tee -a "$out/summary.txt"
fi
kill -TERM $serve_pid 2>/dev/null || true
wait $serve_pid 2>/dev/null || true
trap - EXIT
log "done in $(($(date +%s) - t0))s; results in $out"
