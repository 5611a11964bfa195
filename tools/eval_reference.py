"""An independent re-implementation of the reference grasp evaluation, for parity
with `graspd eval`.

Mirrors, from their published behaviour (own code, nothing copied), the dataset
classes and evaluation of dougsm/ggcnn and skumra/robotic-grasping:
- `GraspRectangles.load_from_cornell_file` (x y lines -> integer (row, col), NaN
  rectangles skipped) and `load_from_jacquard_file` (x;y;theta;w;h ->
  Grasp((y, x), -theta/180*pi, w, h).as_gr, scaled by out/1024);
- the Cornell/Jacquard `get_depth` / `get_rgb` / `get_gtbb` with rot 0, zoom 1
  (crop around the GT centre, clamped; `normalise()`; the no-op rotate/zoom that
  truncate the GT with `astype(int)`);
- `post_process_output`, `detect_grasps` (peak_local_max(min_distance=20,
  threshold_abs=0.2, num_peaks=k)) and `evaluation.calculate_iou_match`
  (`Grasp.max_iou` -> `GraspRectangle.iou`, angle gate pi/6, IoU > 0.25).

The network itself is run by `graspd forward` on the inputs built here (torch is not
needed); its parity with PyTorch is checked elsewhere (tests/integration/reference_networks.rs).

Usage (numpy 2.x, scipy, scikit-image 0.26, tifffile, safetensors):
  python3 tools/eval_reference.py --graspd target/release/graspd --model ggcnn \
      --weights ../shared/weights/ggcnn-cornell-d.safetensors \
      --dataset cornell:../shared/data/cornell --protocol reference > out.json
"""

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import tifffile
from safetensors.numpy import load_file, save_file
from skimage.draw import polygon
from skimage.feature import peak_local_max
from skimage.filters import gaussian
from skimage.io import imread
from skimage.transform import resize

SIZES = {"grconvnet3": 224, "ggcnn": 300, "ggcnn2": 300}


# ---- rectangles, as the reference's GraspRectangle / Grasp -------------------------

def rect_angle(p):
    dx = p[1, 1] - p[0, 1]
    dy = p[1, 0] - p[0, 0]
    return (np.arctan2(-dy, dx) + np.pi / 2) % np.pi - np.pi / 2


def grasp_as_gr(center, angle, length, width):
    """Corners (row, col) of a grasp; `center` = (row, col)."""
    xo = np.cos(angle)
    yo = np.sin(angle)
    y1 = center[0] + length / 2 * yo
    x1 = center[1] - length / 2 * xo
    y2 = center[0] - length / 2 * yo
    x2 = center[1] + length / 2 * xo
    return np.array([
        [y1 - width / 2 * xo, x1 - width / 2 * yo],
        [y2 - width / 2 * xo, x2 - width / 2 * yo],
        [y2 + width / 2 * xo, x2 + width / 2 * yo],
        [y1 + width / 2 * xo, x1 + width / 2 * yo],
    ]).astype(np.float64)


def rect_iou(a, b, angle_threshold=np.pi / 6):
    if abs((rect_angle(a) - rect_angle(b) + np.pi / 2) % np.pi - np.pi / 2) > angle_threshold:
        return 0.0
    rr1, cc1 = polygon(a[:, 0], a[:, 1])
    rr2, cc2 = polygon(b[:, 0], b[:, 1])
    if len(rr1) == 0 or len(rr2) == 0:
        return 0.0
    r_max = max(rr1.max(), rr2.max()) + 1
    c_max = max(cc1.max(), cc2.max()) + 1
    canvas = np.zeros((r_max, c_max))
    canvas[rr1, cc1] += 1
    canvas[rr2, cc2] += 1
    union = np.sum(canvas > 0)
    if union == 0:
        return 0.0
    return float(np.sum(canvas == 2) / union)


def trunc_int(p):
    return p.astype(np.int64)


# ---- ground truth ------------------------------------------------------------------

def load_cornell(path):
    rects = []
    with open(path) as f:
        lines = [l for l in f.read().splitlines() if l.strip()]
    for k in range(0, len(lines), 4):
        try:
            pts = []
            for l in lines[k:k + 4]:
                x, y = l.split()
                pts.append([int(round(float(y))), int(round(float(x)))])
            rects.append(np.array(pts))
        except ValueError:
            continue
    return rects


def load_jacquard(path, scale):
    rects = []
    with open(path) as f:
        for l in f:
            if not l.strip():
                continue
            x, y, theta, w, h = [float(v) for v in l.strip().split(";")]
            if not all(np.isfinite([x, y, theta, w, h])):
                continue
            rects.append(grasp_as_gr(np.array([y, x]), -theta / 180.0 * np.pi, w, h) * scale)
    return rects


# ---- dataset inputs ----------------------------------------------------------------

def cornell_item(pos, size, protocol, use_depth, use_rgb):
    gt = load_cornell(pos)
    depth = tifffile.imread(pos.replace("cpos.txt", "d.tiff")).astype(np.float32)
    rgb = imread(pos.replace("cpos.txt", "r.png"))[:, :, :3]
    h, w = depth.shape
    if protocol == "reference":
        center = np.mean(np.vstack(gt), axis=0).astype(np.int64)
        left = max(0, min(center[1] - size // 2, w - size))
        top = max(0, min(center[0] - size // 2, h - size))
    else:
        left, top = (w - size) // 2, (h - size) // 2
    chans = []
    if use_depth:
        d = depth[top:top + size, left:left + size]
        chans.append(np.clip(d - d.mean(), -1, 1)[None])
    if use_rgb:
        c = rgb[top:top + size, left:left + size].astype(np.float32) / 255.0
        c -= c.mean()
        chans.append(c.transpose((2, 0, 1)))
    x = np.concatenate(chans, 0).astype(np.float32)
    # offset((-top, -left)); the no-op rotate/zoom keep integers as they are.
    gt_net = [g - np.array([[top, left]]) for g in gt]
    return x, gt_net


def jacquard_item(grasps, size, protocol, use_depth, use_rgb):
    depth = tifffile.imread(grasps.replace("grasps.txt", "perfect_depth.tiff")).astype(np.float32)
    rgb = imread(grasps.replace("grasps.txt", "RGB.png"))[:, :, :3]
    h, w = depth.shape
    chans = []
    if use_depth:
        if protocol == "reference":
            # get_depth: normalise() on the whole frame, then resize().
            d = np.clip(depth - depth.mean(), -1, 1)
            d = resize(d, (size, size), preserve_range=True).astype(np.float32)
        else:
            d = resize(depth, (size, size), preserve_range=True).astype(np.float32)
            d = np.clip(d - d.mean(), -1, 1)
        chans.append(d[None])
    if use_rgb:
        c = resize(rgb, (size, size), preserve_range=True).astype(rgb.dtype)
        c = c.astype(np.float32) / 255.0
        c -= c.mean()
        chans.append(c.transpose((2, 0, 1)))
    x = np.concatenate(chans, 0).astype(np.float32)
    if protocol == "reference":
        c = size // 2
        gt = load_jacquard(grasps, size / 1024.0)
        # rotate(0, (c, c)) then zoom(1.0, (c, c)): (p - c) + c, astype(int), twice.
        gt_net = [trunc_int(trunc_int((g - c) + c) - c + c) for g in gt]
    else:
        gt_net = [g / (w / size) for g in load_jacquard(grasps, 1.0)]
    return x, gt_net


# ---- post-processing and the decision ----------------------------------------------

def post_process(pos, cos, sin, width):
    q = gaussian(pos, 2.0, preserve_range=True)
    ang = gaussian(np.arctan2(sin, cos) / 2.0, 2.0, preserve_range=True)
    wid = gaussian(width * 150.0, 1.0, preserve_range=True)
    return q, ang, wid


def detect_grasps(q, ang, wid, k):
    out = []
    for p in peak_local_max(q, min_distance=20, threshold_abs=0.2, num_peaks=k):
        p = tuple(p)
        length = wid[p]
        out.append((p, ang[p], length, length / 2))
    return out


def decide(maps, gt, k):
    gs = detect_grasps(*maps, k)
    best = 0.0
    success = False
    for center, angle, length, width in gs:
        pred = grasp_as_gr(center, angle, length, width)
        m = max([rect_iou(pred, g) for g in gt] + [0.0])
        best = max(best, m)
        success = success or m > 0.25
    top = None
    if gs:
        (r, c), a, l, _ = gs[0]
        top = {"row": int(r), "col": int(c), "angle": float(a), "length": float(l)}
    return success, best, top


def forward(graspd, model, weights, x):
    with tempfile.TemporaryDirectory() as d:
        inp, out = os.path.join(d, "x.safetensors"), os.path.join(d, "y.safetensors")
        save_file({"x": np.ascontiguousarray(x)}, inp)
        subprocess.run([graspd, "forward", "--model", model, "--weights", weights,
                        "--input", inp, "--output", out], check=True,
                       stderr=subprocess.DEVNULL)
        y = load_file(out)
    return [y[k][:, 0] for k in ("pos", "cos", "sin", "width")]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--graspd", required=True)
    ap.add_argument("--model", required=True, choices=sorted(SIZES))
    ap.add_argument("--weights", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--protocol", default="reference", choices=["reference", "deploy"])
    ap.add_argument("--top-k", type=int, default=1)
    ap.add_argument("--chunk", type=int, default=10)
    a = ap.parse_args()
    kind, root = a.dataset.split(":", 1)
    size = SIZES[a.model]
    use_rgb = a.model == "grconvnet3"
    if kind == "cornell":
        files = sorted(glob.glob(os.path.join(root, "*", "pcd*cpos.txt")))
        item = cornell_item
        ids = [os.path.basename(f)[:-len("cpos.txt")] for f in files]
    else:
        files = sorted(glob.glob(os.path.join(root, "*", "*_grasps.txt")))
        item = jacquard_item
        ids = [os.path.basename(f)[:-len("_grasps.txt")] for f in files]
    images = []
    for s in range(0, len(files), a.chunk):
        batch = [item(f, size, a.protocol, True, use_rgb) for f in files[s:s + a.chunk]]
        pos, cos, sin, wid = forward(a.graspd, a.model, a.weights, np.stack([b[0] for b in batch]))
        for j, (_, gt) in enumerate(batch):
            maps = post_process(pos[j], cos[j], sin[j], wid[j])
            ok, best, top = decide(maps, gt, a.top_k)
            images.append({"id": ids[s + j], "success": bool(ok), "best_iou": best, "top": top})
        print(f"{len(images)}/{len(files)}", file=sys.stderr)
    n_ok = sum(i["success"] for i in images)
    print(json.dumps({
        "model": a.model, "weights": os.path.basename(a.weights), "dataset": kind,
        "protocol": a.protocol, "top_k": a.top_k, "success": n_ok, "total": len(images),
        "accuracy": n_ok / len(images), "images": images}, indent=1))


if __name__ == "__main__":
    main()
