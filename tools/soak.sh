#!/usr/bin/env bash
# Soak (issue 20, part 4): MINUTES (default 30) of mixed traffic at FRACTION
# (default 0.8) of the measured capacity against one `graspd serve`
# (GR-ConvNet3 ch16, RGB-D, 2 inference threads) on loopback, then
# tools/soak_report.py: RSS growth after warm-up, p99 drift per stream, every
# status seen, and soak.png (RSS and p99 per minute).
#
# Streams, each `graspd load` in back-to-back one-minute segments so every
# minute has its own exact client-side percentiles:
#   grpc-cornell   gRPC Detect, camera cornell,        55 % of the target rate
#   http-realsense HTTP multipart, camera realsense,    38 %
#   grpc-expired   gRPC with a 15 ms deadline (DEADLINE_EXCEEDED intended), 4 %
#   http-cancelled HTTP, client gives up after 15 ms (server sees cancels),   3 %
#   grpc-unknown   gRPC, a camera id that does not exist (NOT_FOUND),   1 per s
#   bad-http       curl: garbage image, malformed JSON, wrong content type, 2 per s
# Cornell frame pcd0100 (640x480) for every detect stream.
#
# Usage: tools/soak.sh OUTDIR [BIN]   (MINUTES=30 FRACTION=0.8 THREADS=2)
# Run it on otherwise idle cores: the numbers are a benchmark.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?output directory}
BIN=${2:-target/release/graspd}
MINUTES=${MINUTES:-30}
FRACTION=${FRACTION:-0.8}
SHARED=${GRASPD_SHARED:-../shared}
W=$SHARED/weights/grconvnet3-cornell-rgbd-ch16.safetensors
F=$SHARED/data/cornell/01/pcd0100
HTTP=127.0.0.1:38280
GRPC=127.0.0.1:38251
rm -rf "$OUT/streams" "$OUT/metrics"
mkdir -p "$OUT/streams" "$OUT/metrics"
tools/overload_serve_config.sh "$OUT" "$HTTP" "$GRPC" "$W" 32

"$BIN" serve --config "$OUT/serve.toml" 2>"$OUT/serve.log" &
SRV=$!
trap 'kill $SRV 2>/dev/null || true' EXIT
for _ in $(seq 600); do curl -sf "http://$HTTP/readyz" >/dev/null 2>&1 && break; sleep 0.2; done
curl -sf "http://$HTTP/readyz" >/dev/null

# Capacity: a closed loop of 8 gRPC workers for 20 s.
"$BIN" load --target "grpc://$GRPC" -c 8 -z 20s --rgb "${F}r.png" --depth "${F}d.tiff" \
  --camera cornell --format json >"$OUT/capacity.json" 2>/dev/null
CAP=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["rps"])' "$OUT/capacity.json")
rate() { python3 -c "import sys; print(max(0.5, round($CAP * $FRACTION * $1, 2)))"; }
echo "capacity ${CAP} frames/s; target $(python3 -c "print(round($CAP * $FRACTION, 2))") req/s for ${MINUTES} min"

# stream NAME TARGET RPS TIMEOUT CAMERA CONCURRENCY
stream() {
  local name=$1 target=$2 rps=$3 timeout=$4 camera=$5 c=$6
  for m in $(seq -w 1 "$MINUTES"); do
    "$BIN" load --target "$target" -c "$c" -z 60s --rps "$rps" --timeout "$timeout" \
      --rgb "${F}r.png" --depth "${F}d.tiff" --camera "$camera" --format json \
      >"$OUT/streams/$name-$m.json" 2>>"$OUT/streams/$name.err" || true
  done
}
stream grpc-cornell "grpc://$GRPC" "$(rate 0.55)" 20s cornell 8 &
P1=$!
stream http-realsense "http://$HTTP" "$(rate 0.38)" 20s realsense-d435 6 &
P2=$!
stream grpc-expired "grpc://$GRPC" "$(rate 0.04)" 15ms cornell 2 &
P3=$!
stream http-cancelled "http://$HTTP" "$(rate 0.03)" 15ms cornell 2 &
P4=$!
stream grpc-unknown "grpc://$GRPC" 1 20s no-such-camera 1 &
P5=$!

# Bad HTTP inputs, 2 per second, each answer's status logged.
(
  end=$((SECONDS + MINUTES * 60))
  printf 'not an image' >"$OUT/garbage.bin"
  while [ $SECONDS -lt $end ]; do
    for kind in garbage json ctype; do
      case $kind in
        garbage) code=$(curl -s -o /dev/null -w '%{http_code}' -F rgb=@"$OUT/garbage.bin" \
                   -F depth=@"$OUT/garbage.bin" "http://$HTTP/v1/detect") ;;
        json) code=$(curl -s -o /dev/null -w '%{http_code}' -H 'content-type: application/json' \
                -d '{"rgb": ' "http://$HTTP/v1/detect") ;;
        ctype) code=$(curl -s -o /dev/null -w '%{http_code}' -H 'content-type: text/plain' \
                 -d 'hello' "http://$HTTP/v1/detect") ;;
      esac
      echo "$SECONDS $kind $code" >>"$OUT/streams/bad-http.tsv"
      sleep 0.5
    done
  done
) &
P6=$!

# Every 10 s: the server's RSS and its /metrics.
(
  t0=$SECONDS
  while kill -0 $P1 2>/dev/null; do
    t=$((SECONDS - t0))
    echo "$t $(ps -o rss= -p $SRV | tr -d ' ')" >>"$OUT/rss.tsv"
    curl -s "http://$HTTP/metrics" >"$OUT/metrics/$(printf %05d $t).txt" || true
    sleep 10
  done
) &
P7=$!

wait $P1 $P2 $P3 $P4 $P5 $P6
wait $P7 || true
curl -s "http://$HTTP/metrics" >"$OUT/metrics-final.txt"
curl -sf "http://$HTTP/readyz" >/dev/null && echo "ready after the soak"
kill -TERM $SRV
wait $SRV && echo "serve exited 0 after SIGTERM"
trap - EXIT

[ -x "$OUT/venv/bin/python" ] || { python3 -m venv "$OUT/venv" && "$OUT/venv/bin/pip" install -q --disable-pip-version-check matplotlib; }
"$OUT/venv/bin/python" tools/soak_report.py "$OUT"
