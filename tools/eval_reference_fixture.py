"""Collects tools/eval_reference.py outputs into tests/fixtures/eval_reference.json.

  for each (model, weights, dataset) and protocol in reference, deploy:
    python3 tools/eval_reference.py --graspd target/release/graspd --model M \
        --weights ../shared/weights/W.safetensors --dataset D:../shared/data/D \
        --protocol P > py_W_P.json
  python3 tools/eval_reference_fixture.py py_*.json > tests/fixtures/eval_reference.json
"""
import json
import sys

runs = []
for path in sorted(sys.argv[1:]):
    r = json.load(open(path))
    runs.append({
        "model": r["model"],
        "weights": r["weights"].removesuffix(".safetensors"),
        "dataset": r["dataset"],
        "protocol": r["protocol"],
        "top_k": r["top_k"],
        "success": r["success"],
        "total": r["total"],
        # id -> [success, best IoU rounded to 1e-9]
        "images": {i["id"]: [i["success"], round(i["best_iou"], 9)] for i in r["images"]},
    })
print(json.dumps({"generated_by": "tools/eval_reference.py + tools/eval_reference_fixture.py",
                  "runs": runs}, indent=1))
