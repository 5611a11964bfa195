#!/usr/bin/env bash
# Fuzz smoke (CI) and long runs: builds the cargo-fuzz targets in fuzz/ and runs
# each for SECONDS (default 20) from its committed seed corpus, with libFuzzer's
# limits set to the issue's: no input over 1 s, no allocation over 1 GiB. Any
# crash, timeout or OOM fails the script (libFuzzer exits non-zero and leaves
# the input in fuzz/artifacts/TARGET/). Prints one line per target: executions,
# coverage (libFuzzer's "cov" edges) and the corpus size it ended with.
# Usage: tools/fuzz_smoke.sh [SECONDS] [TARGET ...]
set -euo pipefail
cd "$(dirname "$0")/.."
SECS=${1:-20}; shift || true
# cargo-fuzz needs nightly -Z flags; the machine's one toolchain is stable.
export RUSTC_BOOTSTRAP=1
t0=$SECONDS
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked --version 0.13.2
echo "fuzz: cargo-fuzz ready after $((SECONDS - t0)) s"
# No sanitizer: the targets are safe Rust, so what is looked for is panics,
# timeouts and huge allocations, which libFuzzer catches on its own; coverage
# guidance (sancov) is on either way.
FLAGS=(--sanitizer none -O)
t0=$SECONDS
cargo fuzz build "${FLAGS[@]}"
echo "fuzz: targets built in $((SECONDS - t0)) s"
TARGETS=("$@")
[ ${#TARGETS[@]} -gt 0 ] || mapfile -t TARGETS < <(cargo fuzz list)
WORK=$(mktemp -d)
for t in "${TARGETS[@]}"; do
  # A scratch copy of the seeds: the committed corpus stays small.
  mkdir -p "$WORK/$t"; cp -r "fuzz/corpus/$t/." "$WORK/$t/"
  log="$WORK/$t.log"
  if ! cargo fuzz run "${FLAGS[@]}" "$t" "$WORK/$t" -- -max_total_time="$SECS" -timeout=1 \
      -rss_limit_mb=2048 -malloc_limit_mb=1024 -print_final_stats=1 >"$log" 2>&1; then
    tail -40 "$log"; echo "FUZZ FAILURE: $t (artifact in fuzz/artifacts/$t/)" >&2; exit 1
  fi
  execs=$(grep -oE 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -oE '[0-9]+$' || echo ?)
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -1 | grep -oE '[0-9]+' || echo ?)
  echo "fuzz $t: ${SECS}s, $execs executions, cov $cov, corpus $(ls "$WORK/$t" | wc -l) inputs"
done
rm -rf "$WORK"
