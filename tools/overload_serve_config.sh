#!/usr/bin/env bash
# The server that tools/burst_bench.sh and tools/soak.sh load: GR-ConvNet3
# ch16 RGB-D, batches of up to 8 (2 ms wait), queue 64, MAX_IN_FLIGHT
# admitted, THREADS inference threads (default 2), the shipped camera
# profiles copied into OUTDIR/cameras. Writes OUTDIR/serve.toml.
#   tools/overload_serve_config.sh OUTDIR HTTP_ADDR GRPC_ADDR WEIGHTS MAX_IN_FLIGHT
set -euo pipefail
OUT=$1 HTTP=$2 GRPC=$3 W=$4 M=$5
mkdir -p "$OUT/cameras"
cp "$(dirname "$0")"/../config/cameras/*.toml "$OUT/cameras/"
cat >"$OUT/serve.toml" <<TOML
[server]
http_addr = "$HTTP"
grpc_addr = "$GRPC"
threads = ${THREADS:-2}
[model]
arch = "grconvnet3"
weights = "$W"
[batching]
max_batch_size = 8
max_wait_ms = 2.0
queue_capacity = 64
max_in_flight = $M
[limits]
default_deadline_ms = 30000
[cameras]
dir = "$OUT/cameras"
[logging]
level = "warn"
TOML
