#!/usr/bin/env bash
# Loopback numbers for the service closing note:
#   served:  `graspd load` (gRPC) against `graspd serve` at c = 1, 4, 16 on one
#            Cornell RGB-D frame with the cornell camera (GR-ConvNet3, ch16);
#   offline: `graspd bench forward` on the same weights at b = 1, 4, 16
#            (in-process median of REPS forwards per batch size).
# It ends with a table: served rps, p50, p99 per c, offline frames/s at b = c, the
# ratio served/offline, and the server's mean time per stage (from /metrics).
# Usage: BIN=/path/to/release/graspd tools/serve_bench.sh OUTDIR
set -euo pipefail
BIN=${BIN:-target/release/graspd}
SHARED=${GRASPD_SHARED:-../shared}
OUT=${1:?output directory}
N=${N:-120}
REPS=${REPS:-5}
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
curl -sf "http://$HTTP/metrics" | grep -E '^graspd_(batch_size|inferences|stage_duration_seconds_(sum|count))' >"$OUT/metrics.txt"
kill -TERM $SERVE
wait $SERVE || true
trap - EXIT

# Offline: the same network and weights in-process, median of 5 timed forwards
# per batch size after a warm-up (no decode, no post-processing, no transport).
"$BIN" bench forward --model grconvnet3 --weights "$W" --batch 1,4,16 --runs "$REPS" \
    --warmup 1 --format json >"$OUT/offline.json"

python3 - "$OUT" <<'EOF'
import json, re, sys
out = sys.argv[1]
offline = {r["batch"]: 1e3 / r["ms_per_frame_median"]
           for r in json.load(open(f"{out}/offline.json"))["results"]}
print("| c | served rps | p50 ms | p99 ms | OK | offline frames/s (b = c) | served/offline |")
print("|---|---|---|---|---|---|---|")
for c in (1, 4, 16):
    d = json.load(open(f"{out}/load_c{c}.json"))
    pct = dict(d["percentiles"])
    print(f"| {c} | {d['rps']:.2f} | {pct[50.0]:.1f} | {pct[99.0]:.1f} | "
          f"{d['status'].get('OK', 0)}/{d['count']} | {offline[c]:.2f} | "
          f"{d['rps'] / offline[c]:.2f} |")
sums, counts = {}, {}
for line in open(f"{out}/metrics.txt"):
    m = re.match(r'graspd_stage_duration_seconds_(sum|count)\{stage="(\w+)"\} (\S+)', line)
    if m:
        (sums if m[1] == "sum" else counts)[m[2]] = float(m[3])
print("server mean per frame: " + ", ".join(
    f"{k} {sums[k] / counts[k] * 1e3:.1f} ms" for k in sums if counts.get(k)))
EOF
