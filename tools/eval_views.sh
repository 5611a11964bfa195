#!/usr/bin/env bash
# Where the network looks, measured (docs/evaluation.md, "Centre crop,
# workspace ROI and full frame"): top-1 successes on Cornell folder 01 and the
# Jacquard samples for the published GR-ConvNet3 ch16 and the embedded default
# MCFG-Net, under
#   - deploy: the centre crop (Cornell) / the whole frame resized (Jacquard);
#   - workspace: config/cameras/cornell.toml with roi = "workspace" (its
#     workspace box projected into the image; Cornell only: Jacquard's renders
#     have no camera);
#   - full: the whole frame at native scale (`--protocol full`).
# Then the forward's cost per frame at each input: the network size, 640x480
# and 1024x1024 full frames (`graspd bench forward --frame`), batch 1.
#
#   tools/eval_views.sh BIN [SHARED_DIR]
#
# Accuracy runs use one thread each; the bench uses every core (set
# RAYON_NUM_THREADS to limit it). Time it only on otherwise idle cores.
set -euo pipefail
bin=$1
repo=$(cd "$(dirname "$0")/.." && pwd)
shared=${2:-$repo/../shared}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# The Cornell profile with its workspace as the region.
sed 's/^description = .*/&\nroi = "workspace"/' "$repo/config/cameras/cornell.toml" > "$tmp/cornell-ws.toml"

models=(
  "grconvnet3 --weights $shared/weights/grconvnet3-cornell-rgbd-ch16.safetensors"
  "mcfg-net"
)
score() {
  python3 -c 'import json, sys; s = json.load(sys.stdin)["summary"]; print(s["success"], "/", s["total"])'
}
for m in "${models[@]}"; do
  name=${m%% *}
  for data in "cornell:$shared/data/cornell" "jacquard:$shared/data/jacquard"; do
    kind=${data%%:*}
    for view in deploy workspace full; do
      case $view in
        deploy) args=(--protocol deploy) ;;
        full) args=(--protocol full) ;;
        workspace)
          [ "$kind" = cornell ] || { echo "$name $kind $view -> n/a"; continue; }
          args=(--protocol deploy --camera "$tmp/cornell-ws.toml") ;;
      esac
      # shellcheck disable=SC2086 # the model entry carries its --weights
      result=$("$bin" eval --model $m --threads 1 "${args[@]}" --dataset "$data" \
        --format json 2>/dev/null | score)
      echo "$name $kind $view -> $result"
    done
  done
done

echo "forward cost per frame, batch 1, ${RAYON_NUM_THREADS:-$(nproc)} threads:"
for m in "${models[@]}"; do
  name=${m%% *}
  for input in "" "--frame 640x480" "--frame 1024x1024"; do
    # shellcheck disable=SC2086
    ms=$("$bin" bench forward --model $m --batch 1 --runs 5 --sgemm-size 256 $input \
      --format json 2>/dev/null |
      python3 -c 'import json, sys; r = json.load(sys.stdin)["results"][0]; print(round(r["ms_per_frame_median"], 1))')
    echo "$name ${input:-network size} -> $ms ms"
  done
done
