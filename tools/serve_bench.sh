#!/usr/bin/env bash
# Loopback numbers for the service closing note:
#   served:  `graspd load` (gRPC) against `graspd serve` at c = 1, 4, 16 on one
#            Cornell RGB-D frame with the cornell camera (GR-ConvNet3, ch16);
#   offline: `graspd forward` on [b, 4, 224, 224] at b = 1, 4, 16, timed from
#            outside; the fixed cost (start-up, weight load) is the wall time of
#            the same command on a [1, 4, 16, 16] input, and is subtracted.
# Usage: BIN=/path/to/release/graspd tools/serve_bench.sh OUTDIR
set -euo pipefail
BIN=${BIN:-target/release/graspd}
SHARED=${GRASPD_SHARED:-../shared}
OUT=${1:?output directory}
N=${N:-120}
REPS=${REPS:-3}
W=$SHARED/weights/grconvnet3-cornell-rgbd-ch16.safetensors
F=$SHARED/data/cornell/01/pcd0100
HTTP=127.0.0.1:38080
GRPC=127.0.0.1:38051
mkdir -p "$OUT/cameras"
cp config/cameras/*.toml "$OUT/cameras/"
cat >"$OUT/serve.toml" <<EOF
[server]
http_addr = "$HTTP"
grpc_addr = "$GRPC"
[model]
arch = "grconvnet3"
weights = "$W"
[batching]
max_batch_size = ${MAXB:-16}
max_wait_ms = 2.0
queue_capacity = 64
max_in_flight = 128
[cameras]
dir = "$OUT/cameras"
[logging]
level = "warn"
EOF

"$BIN" serve --config "$OUT/serve.toml" 2>"$OUT/serve.log" &
SERVE=$!
trap 'kill -TERM $SERVE 2>/dev/null || true' EXIT
# Warm-up runs every batch size 1..=16 before readiness: minutes on a busy machine.
for _ in $(seq 1200); do
    curl -sf "http://$HTTP/readyz" >/dev/null && break
    sleep 0.5
done
curl -sf "http://$HTTP/readyz" >/dev/null
load() {
    "$BIN" load --target "grpc://$GRPC" --rgb "${F}r.png" --depth "${F}d.tiff" \
        --camera cornell "$@"
}
load -c 4 -n 24 >/dev/null # warm the allocator and the connection
for c in 1 4 16; do
    load -c "$c" -n "$N" --format json >"$OUT/load_c$c.json"
done
curl -sf "http://$HTTP/metrics" | grep -E '^graspd_(batch_size|inferences)' >"$OUT/metrics.txt"
kill -TERM $SERVE
wait $SERVE || true
trap - EXIT

python3 - "$OUT" <<'EOF'
import sys, numpy as np
from safetensors.numpy import save_file
out = sys.argv[1]
rng = np.random.default_rng(0)
for b, s in [(1, 224), (4, 224), (16, 224), (0, 16)]:
    x = rng.standard_normal((max(b, 1), 4, s, s)).astype(np.float32)
    save_file({"x": x}, f"{out}/x_b{b}.safetensors")
EOF
for b in 0 1 4 16; do
    for r in $(seq "$REPS"); do
        s=$(date +%s.%N)
        "$BIN" forward --model grconvnet3 --weights "$W" --input "$OUT/x_b$b.safetensors" \
            --output "$OUT/y.safetensors" 2>/dev/null
        e=$(date +%s.%N)
        echo "$b $(echo "$e - $s" | bc)"
    done
done | tee "$OUT/forward_times.txt"
