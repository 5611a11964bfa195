#!/usr/bin/env python3
"""Side-by-side preview of `graspd synth` scenes: RGB with the cpos.txt
rectangles (opening edges red, jaw edges blue) next to the depth image.

usage: tools/synth_preview.py DIR/01/pcds7_00000 [more stems...] -o preview.png
"""
import argparse

import numpy as np
import tifffile
from PIL import Image, ImageDraw


def panel(stem):
    rgb = Image.open(stem + "r.png").convert("RGB")
    depth = tifffile.imread(stem + "d.tiff").astype(np.float32)
    valid = depth > 0
    lo, hi = (np.percentile(depth[valid], [1, 99]) if valid.any() else (0.0, 1.0))
    g = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    g = (255 * (1 - g)).astype(np.uint8)
    g[~valid] = 0
    dimg = Image.fromarray(np.stack([g, g, g], -1))
    pts = np.loadtxt(stem + "cpos.txt").reshape(-1, 4, 2) if open(stem + "cpos.txt").read().strip() else []
    draw = ImageDraw.Draw(rgb)
    for r in pts:
        c = [tuple(p) for p in r]
        draw.line([c[0], c[1]], fill=(255, 0, 0), width=1)
        draw.line([c[2], c[3]], fill=(255, 0, 0), width=1)
        draw.line([c[1], c[2]], fill=(0, 0, 255), width=1)
        draw.line([c[3], c[0]], fill=(0, 0, 255), width=1)
    out = Image.new("RGB", (rgb.width * 2, rgb.height))
    out.paste(rgb, (0, 0))
    out.paste(dimg, (rgb.width, 0))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("stems", nargs="+")
    ap.add_argument("-o", "--out", required=True)
    a = ap.parse_args()
    panels = [panel(s) for s in a.stems]
    w, h = panels[0].size
    sheet = Image.new("RGB", (w, h * len(panels)))
    for i, p in enumerate(panels):
        sheet.paste(p, (0, i * h))
    sheet.save(a.out)


if __name__ == "__main__":
    main()
