#!/usr/bin/env bash
# How often a checkpoint's top-1 grasp is that of each published network
# (GR-ConvNet3 ch16, Cornell weights; GG-CNN2, Jacquard weights), by `graspd
# agree` on `graspd eval --format json` reports: on the held-out synthetic
# scenes 100-199 (`graspd synth --count 200 --seed 7`, split object:0.5), the
# Jacquard samples and Cornell folder 01, under both protocols, one thread
# each. Also prints each network's own accuracy. Reports go to OUT.
#
#   tools/agree_teachers.sh BIN [WEIGHTS|default] [SYNTH_DIR] [SHARED_DIR] [OUT]
set -euo pipefail
bin=$1
weights=${2:-default}
synth=${3:-synth-train}
shared=${4:-$(dirname "$0")/../../shared}
out=${5:-agree}
mkdir -p "$out"
[ -d "$synth" ] || "$bin" synth --out "$synth" --count 200 --seed 7 >/dev/null
student=(--model mcfg-net)
[ "$weights" = default ] || student+=(--weights "$weights")
for p in deploy reference; do
  for d in "synth:cornell:$synth --split object:0.5" "jacquard:jacquard:$shared/data/jacquard" \
           "cornell:cornell:$shared/data/cornell"; do
    tag=${d%%:*}; data=${d#*:}
    # shellcheck disable=SC2086 # the synthetic entry carries its --split
    {
      "$bin" eval "${student[@]}" --threads 1 --protocol "$p" --dataset $data --format json >"$out/student-$tag-$p.json"
      "$bin" eval --model grconvnet3 --weights "$shared/weights/grconvnet3-cornell-rgbd-ch16.safetensors" \
        --threads 1 --protocol "$p" --dataset $data --format json >"$out/grconvnet3-$tag-$p.json"
      "$bin" eval --model ggcnn2 --weights "$shared/weights/ggcnn2-jacquard-d.safetensors" \
        --threads 1 --protocol "$p" --dataset $data --format json >"$out/ggcnn2-$tag-$p.json"
    } 2>/dev/null
    for t in grconvnet3 ggcnn2; do
      echo "$p $tag vs $t: $("$bin" agree "$out/student-$tag-$p.json" "$out/$t-$tag-$p.json" | tail -1)"
    done
    for m in student grconvnet3 ggcnn2; do
      echo "$p $tag $m accuracy: $(python3 -c 'import json, sys; s = json.load(open(sys.argv[1]))["summary"]; print(s["success"], "/", s["total"])' "$out/$m-$tag-$p.json")"
    done
  done
done
