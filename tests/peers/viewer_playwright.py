"""The web viewer in a real browser: Debian's Chromium, headless, driven by
Playwright (PyPI), against a real graspd server. Run by
tests/integration/web_viewer.rs:

    python viewer_playwright.py BASE_URL CHROMIUM RGB_PNG DEPTH_TIFF OUT_DIR

It uploads a Cornell frame, waits for the answer, checks the drawn rectangles
in the screenshot's pixels and the pose table against the API's own JSON for
the same frame, toggles each overlay, reads the live service panel, checks the
layout at 1024 px and on a phone, imports a ROS calibration on the cameras
page, and saves every screenshot in OUT_DIR. Prints one "ok: ..." line per
check; any failure raises (non-zero exit).
"""

import io
import json
import math
import sys
import tempfile
from pathlib import Path

from PIL import Image
from playwright.sync_api import expect, sync_playwright

BASE, CHROMIUM, RGB, DEPTH, OUT = sys.argv[1:6]
OUT = Path(OUT)
OUT.mkdir(parents=True, exist_ok=True)

OPENING = (0, 128, 255)
FILTERED = (128, 128, 128)


def quality_colour(q):
    q = min(1.0, max(0.0, q))
    return (round(min(1.0, 2 * (1 - q)) * 255), round(min(1.0, 2 * q) * 255), 0)


def ok(msg):
    print(f"ok: {msg}", flush=True)


def shot(locator, name):
    png = locator.screenshot(path=str(OUT / name))
    return Image.open(io.BytesIO(png)).convert("RGB")


def near(img, x, y, colour, radius=2, tol=60):
    """Some pixel within `radius` of (x, y) has `colour` (per-channel sum of
    differences at most `tol`)."""
    w, h = img.size
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            px, py = int(round(x + dx)), int(round(y + dy))
            if 0 <= px < w and 0 <= py < h:
                p = img.getpixel((px, py))
                if sum(abs(a - b) for a, b in zip(p, colour)) <= tol:
                    return True
    return False


def edge_hits(img, scale, a, b, colour):
    """Of nine points along the edge a-b (image pixels), how many have the colour."""
    hits = 0
    for i in range(1, 10):
        t = i / 10
        x = (a[0] + (b[0] - a[0]) * t) * scale
        y = (a[1] + (b[1] - a[1]) * t) * scale
        hits += near(img, x, y, colour)
    return hits


def check_rectangles(img, answer):
    scale = img.size[0] / answer["image"]["width"]
    grasps = answer["grasps"]
    assert grasps, "the Cornell frame gave no grasps"
    accepted = [g for g in grasps if not g.get("filtered_reason")]
    # The best accepted grasp is drawn after every other one, so its edges are on top.
    g = accepted[0] if accepted else grasps[0]
    c = g["corners_px"]
    if accepted:
        for (i, j) in [(0, 1), (2, 3)]:
            n = edge_hits(img, scale, c[i], c[j], OPENING)
            assert n >= 6, f"opening edge {i}-{j} of the best grasp: {n}/9 blue points"
        jaw = quality_colour(g["quality"])
        for (i, j) in [(1, 2), (3, 0)]:
            n = edge_hits(img, scale, c[i], c[j], jaw)
            assert n >= 6, f"jaw edge {i}-{j}: {n}/9 points of {jaw}"
        ok(f"best accepted grasp drawn: blue opening edges and {jaw} jaw edges at its JSON corners")
    else:
        n = sum(edge_hits(img, scale, c[i], c[(i + 1) % 4], FILTERED) for i in range(4))
        assert n >= 12, f"filtered grasp: {n}/36 grey points"
        ok("the (filtered) best grasp is drawn dashed grey at its JSON corners")
    # The check can fail: the same rectangle moved off every grasp has no blue edge.
    xs = [p[0] for gr in grasps for p in gr["corners_px"]]
    far = [[p[0] - min(xs) + max(xs) + 40, p[1]] for p in c]
    if max(p[0] for p in far) * scale < img.size[0]:
        n = edge_hits(img, scale, far[0], far[1], OPENING)
        assert n <= 2, f"blue found where no grasp is: {n}/9"
        ok("no rectangle colour where no grasp is")


def fmt(v, d):
    return "—" if v is None else f"{v:.{d}f}"


def deg(r):
    return f"{r * 180 / math.pi:.1f}"


def expected_rows(answer):
    rows = []
    for i, g in enumerate(answer["grasps"]):
        p = g.get("pose")
        rows.append([
            str(i + 1), fmt(g["quality"], 3),
            f"{fmt(g['center_px'][0], 1)}, {fmt(g['center_px'][1], 1)}",
            deg(g["angle_rad"]), fmt(g["opening_px"], 1),
            ", ".join(f"{v:.4f}" for v in p["position_m"]) if p else "—",
            deg(p["yaw_rad"]) if p else "—", fmt(p["opening_m"], 4) if p else "—",
            fmt(p["depth_m"], 4) if p else "—",
            g.get("filtered_reason") or ("" if p else "no camera profile: no pose"),
        ])
    return rows


def table_rows(page, selector):
    return page.eval_on_selector_all(
        f"{selector} tbody tr",
        "trs => trs.map(tr => [...tr.cells].map(td => td.textContent))",
    )


def diff_stats(a, b, box):
    """Mean absolute difference inside box (x0, y0, x1, y1) and outside it."""
    inside = outside = 0.0
    n_in = n_out = 0
    w, h = a.size
    pa, pb = a.load(), b.load()
    for y in range(0, h, 2):
        for x in range(0, w, 2):
            d = sum(abs(p - q) for p, q in zip(pa[x, y], pb[x, y]))
            if box[0] + 3 <= x < box[2] - 3 and box[1] + 3 <= y < box[3] - 3:
                inside += d
                n_in += 1
            elif not (box[0] - 3 <= x < box[2] + 3 and box[1] - 3 <= y < box[3] + 3):
                outside += d
                n_out += 1
    return inside / max(1, n_in), outside / max(1, n_out)


ROS_OST = """\
# ost.yaml as ROS camera_calibration writes it
image_width: 640
image_height: 480
camera_name: cell_cam
camera_matrix:
  rows: 3
  cols: 3
  data: [612.5, 0, 321.0, 0, 611.0, 239.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0, 0, 0, 0, 0]
"""
CAMERA_POSE = """\
1 0 0 0.5
0 -1 0 0.0
0 0 -1 0.9
0 0 0 1
"""


def main():
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{BASE}/")
        # The default model's warm-up runs on one thread while the rest of the
        # suite shares CI's two cores; 60 s was once not enough (2026-12-23).
        # The page polls readiness itself, so a longer bound only waits.
        expect(page.locator("#svc-ready")).to_have_text("ready", timeout=300_000)
        expect(page.locator("#model option")).to_have_count(1)
        expect(page.locator("#camera option[value=cornell]")).to_have_count(1)
        ok("viewer loaded: model " + page.locator("#model option").first.text_content())

        # Every form control has a label a screen reader can read.
        unlabelled = page.evaluate(
            "[...document.querySelectorAll('input,select,button')]"
            ".filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label')"
            " && !(e.tagName === 'BUTTON' && e.textContent.trim())).map(e => e.id || e.name)"
        )
        assert not unlabelled, f"controls without a label: {unlabelled}"
        ok("every control is labelled")

        # Upload a Cornell frame; run it from the keyboard.
        page.set_input_files("#rgb", RGB)
        page.set_input_files("#depth", DEPTH)
        page.select_option("#camera", "cornell")
        page.fill("#top-k", "5")
        page.focus("#run")
        page.keyboard.press("Enter")
        expect(page.locator("#status")).to_contain_text("found", timeout=60_000)
        ok("detect ran: " + page.locator("#status").text_content())

        # The API's own answer for the same frame and options.
        api = page.request.post(f"{BASE}/v1/detect", multipart={
            "rgb": {"name": "rgb.png", "mimeType": "image/png", "buffer": Path(RGB).read_bytes()},
            "depth": {"name": "d.tiff", "mimeType": "image/tiff", "buffer": Path(DEPTH).read_bytes()},
            "camera_id": "cornell", "top_k": "5", "min_quality": "0",
        })
        assert api.ok, api.text()
        answer = api.json()
        (OUT / "api-answer.json").write_text(json.dumps(answer, indent=2))
        got = table_rows(page, "#grasps")
        want = expected_rows(answer)
        assert got == want, f"pose table differs from the API:\n{got}\n{want}"
        poses = sum(1 for g in answer["grasps"] if g.get("pose"))
        ok(f"pose table equals the API's JSON: {len(got)} rows, {poses} with a robot-frame pose")
        stages = [r[0] for r in table_rows(page, "#timings")]
        assert "inference" in stages and "wait for a batch" in stages, stages
        ok("timing breakdown shown: " + ", ".join(stages))

        canvas = page.locator("#view")
        base = shot(canvas, "viewer-grasps.png")
        page.screenshot(path=str(OUT / "viewer-detect-1280.png"), full_page=True)
        check_rectangles(base, answer)

        # The same frame without a camera: pixel grasps only, none filtered, so
        # the solid colours of accepted grasps are checked too.
        page.select_option("#camera", "")
        page.click("#run")
        expect(page.locator("#status")).to_contain_text("found", timeout=60_000)
        bare = page.request.post(f"{BASE}/v1/detect", multipart={
            "rgb": {"name": "rgb.png", "mimeType": "image/png", "buffer": Path(RGB).read_bytes()},
            "depth": {"name": "d.tiff", "mimeType": "image/tiff", "buffer": Path(DEPTH).read_bytes()},
            "top_k": "5", "min_quality": "0",
        }).json()
        assert table_rows(page, "#grasps") == expected_rows(bare), "pose table without a camera"
        assert not any(g.get("filtered_reason") for g in bare["grasps"]), bare["grasps"]
        check_rectangles(shot(canvas, "viewer-grasps-no-camera.png"), bare)
        page.select_option("#camera", "cornell")
        page.click("#run")
        expect(page.locator("#status")).to_contain_text("found", timeout=60_000)
        again = shot(canvas, "viewer-grasps.png")
        assert diff_stats(base, again, (0, 0, 0, 0))[1] < 1, "the same request drew differently"

        # Each overlay changes the crop the network saw and nothing outside it.
        crop = answer["image"]["crop"]
        s = base.size[0] / answer["image"]["width"]
        box = (crop["x"] * s, crop["y"] * s, (crop["x"] + crop["width"]) * s,
               (crop["y"] + crop["height"]) * s)
        seen = {}
        for name in ["quality", "angle", "opening"]:
            page.check(f"input[name=overlay][value={name}]")
            expect(page.locator("#legend")).to_contain_text(name if name != "angle" else "grasp angle")
            img = shot(canvas, f"viewer-overlay-{name}.png")
            inside, outside = diff_stats(base, img, box)
            assert inside > 20, f"{name} overlay: the crop barely changed ({inside:.1f})"
            assert outside < 2, f"{name} overlay: pixels outside the crop changed ({outside:.1f})"
            seen[name] = img
            ok(f"{name} overlay drawn over the crop (mean change {inside:.0f} inside, {outside:.1f} outside)")
        d, _ = diff_stats(seen["quality"], seen["angle"], box)
        assert d > 10, "the quality and angle overlays look the same"
        page.check("input[name=overlay][value=none]")
        back = shot(canvas, "viewer-overlay-none.png")
        inside, outside = diff_stats(base, back, box)
        assert inside < 1 and outside < 1, "switching the overlay off did not restore the frame"
        ok("overlay off restores the frame")

        # The live panel reads the server's metrics.
        expect(page.locator("#svc-p50")).not_to_have_text("—", timeout=10_000)
        expect(page.locator("#svc-batch")).not_to_have_text("—", timeout=10_000)
        panel = {k: page.locator(f"#svc-{k}").text_content()
                 for k in ["ready", "queue", "inflight", "batch", "batches", "rate", "p50", "p99"]}
        assert panel["queue"].isdigit(), panel
        ok(f"service panel: {panel}")

        # The example frames work too.
        page.select_option("#example", "0")
        expect(page.locator("#status")).to_contain_text("Example chosen")
        page.click("#run")
        expect(page.locator("#status")).to_contain_text("found", timeout=60_000)
        page.screenshot(path=str(OUT / "viewer-example.png"), full_page=True)
        ok("example frame detected: " + page.locator("#status").text_content())

        # No sideways scrolling at 1024 px or on a phone.
        for label, size in [("1024", (1024, 768)), ("phone", (390, 844))]:
            page.set_viewport_size({"width": size[0], "height": size[1]})
            page.wait_for_timeout(200)
            over = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            assert over <= 0, f"{label}: the page is {over} px wider than the window"
            page.screenshot(path=str(OUT / f"viewer-detect-{label}.png"), full_page=True)
            ok(f"no horizontal overflow at {size[0]} px")
        page.set_viewport_size({"width": 1280, "height": 900})

        # Cameras page: import a ROS calibration with a camera_pose.txt matrix.
        page.click("#nav-cameras")
        expect(page.locator("#page-cameras")).to_be_visible()
        expect(page.locator("#cameras tbody tr")).not_to_have_count(0)
        tmp = Path(tempfile.mkdtemp())
        (tmp / "ost.yaml").write_text(ROS_OST)
        (tmp / "camera_pose.txt").write_text(CAMERA_POSE)
        page.fill("#import-id", "cell-viewer")
        page.set_input_files("#intrinsics", str(tmp / "ost.yaml"))
        page.set_input_files("#extrinsics", str(tmp / "camera_pose.txt"))
        page.fill("#import-depth-scale", "0.001")
        page.click("#import")
        # A new camera needs its gripper: the server says so, the page shows it.
        expect(page.locator("#import-status")).to_contain_text("needs the gripper", timeout=20_000)
        ok("import without a gripper refused: " + page.locator("#import-status").text_content())
        page.fill("#import-max-opening", "0.085")
        page.fill("#import-jaw-length", "0.02")
        page.fill("#import-robot-frame", "base_link")
        page.click("#import")
        expect(page.locator("#import-status")).to_contain_text("created", timeout=20_000)
        expect(page.locator("#cameras tbody tr", has_text="cell-viewer")).to_have_count(1)
        cam = page.request.get(f"{BASE}/v1/cameras/cell-viewer").json()
        k = cam["intrinsics"]
        assert (k["fx"], k["fy"], k["cx"], k["cy"]) == (612.5, 611.0, 321.0, 239.5), k
        assert cam["depth_scale"] == 0.001 and cam["width"] == 640, cam
        assert cam["gripper"]["max_opening_m"] == 0.085, cam
        # camera_pose.txt is robot <- camera: the camera sits 0.9 m above the base.
        assert abs(cam["extrinsics"]["translation"][2] - 0.9) < 1e-9, cam["extrinsics"]
        page.screenshot(path=str(OUT / "viewer-cameras.png"), full_page=True)
        ok("camera imported from the page: " + page.locator("#import-status").text_content())
        # A bad file is refused with the server's message, shown on the page.
        (tmp / "bad.yaml").write_text("camera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 2]\n")
        page.fill("#import-id", "cell-bad")
        page.set_input_files("#intrinsics", str(tmp / "bad.yaml"))
        page.set_input_files("#extrinsics", [])
        page.click("#import")
        expect(page.locator("#import-status")).to_contain_text("Refused: 400", timeout=20_000)
        ok("bad calibration refused on the page: " + page.locator("#import-status").text_content())
        # The new profile is offered on the detect page.
        page.click("#nav-detect")
        expect(page.locator("#camera option[value=cell-viewer]")).to_have_count(1)
        ok("imported camera offered on the detect page")

        assert not errors, f"script errors on the page: {errors}"
        ok("no script errors")
        browser.close()


if __name__ == "__main__":
    main()
