"""tests/server_oip.rs's peer: NVIDIA's tritonclient (PyPI) against a running
graspd, over both of its transports, as an integrator's code would call it.

Usage: tritonclient_oip.py HTTP_ADDR GRPC_ADDR MODEL_ID WORKDIR

WORKDIR holds what the Rust test wrote: frames.json (file names and sizes),
raw float32 depth (metres), raw uint8 RGB and the frames' TIFF files. The
protocol checks are asserted here; every inference result is also written to
WORKDIR/results.json for the Rust side to compare with graspd's own Detect.
"""

import json
import math
import os
import sys

import numpy as np
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from tritonclient.utils import InferenceServerException

http_addr, grpc_addr, model_id, work = sys.argv[1:5]
frames = json.load(open(os.path.join(work, "frames.json")))
results = {}


def raw_depth(f):
    a = np.fromfile(os.path.join(work, f["depth_f32"]), dtype="<f4")
    return a.reshape(f["height"], f["width"])


def raw_rgb(f):
    a = np.fromfile(os.path.join(work, f["rgb_u8"]), dtype=np.uint8)
    return a.reshape(f["height"], f["width"], 3)


def tiff(f):
    return open(os.path.join(work, f["tiff"]), "rb").read()


def record(name, res, n):
    grasps = res.as_numpy("GRASPS")
    count = res.as_numpy("GRASP_COUNT")
    poses = res.as_numpy("POSES")
    assert grasps.dtype == np.float32 and grasps.shape[0] == n and grasps.shape[2] == 6, grasps.shape
    assert count.dtype == np.int32 and count.shape == (n,), count.shape
    assert poses.dtype == np.float64 and poses.shape[:2] == grasps.shape[:2] and poses.shape[2] == 8
    k = grasps.shape[1]
    for r in range(n):
        c = int(count[r])
        assert 0 <= c <= k
        # Rows past the grasps found are zero and their poses NaN.
        assert not grasps[r, c:].any(), grasps[r, c:]
        assert np.isnan(poses[r, c:]).all()
    results[name] = {
        "grasps": [grasps[r, : int(count[r])].tolist() for r in range(n)],
        "poses": [
            [[None if math.isnan(v) else v for v in p] for p in poses[r, : int(count[r])].tolist()]
            for r in range(n)
        ],
    }


def expect_error(what, fn, needle, status):
    try:
        fn()
    except InferenceServerException as e:
        msg = e.message()
        assert needle in msg, f"{what}: {msg!r} lacks {needle!r}"
        assert status in str(e.status()), f"{what}: status {e.status()!r}, wanted {status!r}"
        print(f"{what}: refused as expected: {e.status()} {msg}")
        return
    raise AssertionError(f"{what}: no error")


def check_server(c, proto):
    assert c.is_server_live(), proto
    assert c.is_server_ready(), proto
    for name in ("graspd", model_id):
        assert c.is_model_ready(name), (proto, name)
    meta = c.get_server_metadata()
    meta = meta if isinstance(meta, dict) else grpc_json(meta)
    assert meta["name"] == "graspd" and "binary_tensor_data" in meta["extensions"], meta
    m = c.get_model_metadata("graspd")
    m = m if isinstance(m, dict) else grpc_json(m)
    assert m["name"] == model_id, m
    names = [t["name"] for t in m["inputs"]]
    assert names == ["RGB", "DEPTH", "RGB_ENCODED", "DEPTH_ENCODED"], names
    cfg = c.get_model_config("graspd")
    cfg = cfg if isinstance(cfg, dict) else grpc_json(cfg)["config"]
    assert int(cfg["max_batch_size"]) == 4, cfg
    assert "dynamic_batching" in cfg, cfg
    outs = {o["name"]: o for o in cfg["output"]}
    assert [int(d) for d in outs["GRASPS"]["dims"]] == [-1, 6], outs["GRASPS"]
    try:
        ready = c.is_model_ready("no-such-model")
    except InferenceServerException:
        ready = False
    assert not ready, "an unknown model is not ready"


def grpc_json(msg):
    from google.protobuf.json_format import MessageToDict

    return MessageToDict(msg, preserving_proto_field_name=True)


def http_inputs(tensors, binary=True):
    out = []
    for name, dt, arr in tensors:
        i = httpclient.InferInput(name, list(arr.shape), dt)
        i.set_data_from_numpy(arr, binary_data=binary)
        out.append(i)
    return out


def grpc_inputs(tensors):
    out = []
    for name, dt, arr in tensors:
        i = grpcclient.InferInput(name, list(arr.shape), dt)
        i.set_data_from_numpy(arr)
        out.append(i)
    return out


h = httpclient.InferenceServerClient(http_addr)
g = grpcclient.InferenceServerClient(grpc_addr)
check_server(h, "http")
check_server(g, "grpc")

f0, f1, f2 = frames["frames"]
crop = frames["crop"]
one = [("DEPTH", "FP32", raw_depth(f0)[None])]
params = {"top_k": 5, "camera_id": "cornell"}

# Raw depth, one frame: HTTP binary (tritonclient's default), gRPC raw contents.
record("http_raw_f0", h.infer("graspd", http_inputs(one), parameters=params), 1)
record("grpc_raw_f0", g.infer("graspd", grpc_inputs(one), parameters=params), 1)

# Raw colour and depth together (the colour is decoded, and unused by a depth network).
both = [("RGB", "UINT8", raw_rgb(f0)[None]), ("DEPTH", "FP32", raw_depth(f0)[None])]
record("grpc_rgbd_f0", g.infer(model_id, grpc_inputs(both), parameters=params), 1)

# JSON tensors both ways (no binary data) on a smaller crop.
small = [("DEPTH", "FP32", raw_depth(crop)[None])]
outs = [httpclient.InferRequestedOutput(n, binary_data=False) for n in ("GRASPS", "GRASP_COUNT", "POSES")]
# A crop is not the calibrated camera's frame: no camera_id, so no poses.
record("http_json_crop", h.infer("graspd", http_inputs(small, binary=False), outputs=outs, parameters={"top_k": 5}), 1)

# Encoded TIFF as BYTES, both transports.
enc = [("DEPTH_ENCODED", "BYTES", np.array([tiff(f1)], dtype=np.object_))]
record("http_encoded_f1", h.infer("graspd", http_inputs(enc), parameters=params), 1)
record("grpc_encoded_f1", g.infer("graspd", grpc_inputs(enc), parameters=params), 1)

# A batch of three frames: each row is one frame through the batcher.
batch = np.stack([raw_depth(f) for f in (f0, f1, f2)])
three = [("DEPTH", "FP32", batch)]
record("http_batch", h.infer("graspd", http_inputs(three), parameters=params), 3)
record("grpc_batch", g.infer("graspd", grpc_inputs(three), parameters=params), 3)

# Only the outputs asked for, maps included.
res = g.infer(
    "graspd",
    grpc_inputs(one),
    outputs=[grpcclient.InferRequestedOutput("QUALITY"), grpcclient.InferRequestedOutput("GRASP_COUNT")],
    parameters=params,
)
q = res.as_numpy("QUALITY")
assert q.dtype == np.float32 and q.shape == (1, 300, 300), q.shape
# The best grasp sits on the quality map's peak.
best = results["grpc_raw_f0"]["grasps"][0][0][0]
assert np.isfinite(q).all() and abs(float(q.max()) - best) < 1e-6, (q.max(), best)
assert res.as_numpy("GRASPS") is None, "GRASPS was not requested"
res = h.infer("graspd", http_inputs(one), outputs=[httpclient.InferRequestedOutput("WIDTH")], parameters=params)
assert res.as_numpy("WIDTH").shape == (1, 300, 300)

# Precise refusals.
bad_shape = [("DEPTH", "FP32", raw_depth(f0).reshape(1, -1))]
bad_type = [("DEPTH", "FP64", raw_depth(f0)[None].astype(np.float64))]
bad_name = [("IMAGE", "FP32", raw_depth(f0)[None])]
too_many = [("DEPTH", "FP32", np.stack([raw_depth(crop)] * 5))]
for proto, c, mk in (("http", h, http_inputs), ("grpc", g, grpc_inputs)):
    code = {"http": "400", "grpc": "INVALID_ARGUMENT"}[proto]
    nf = {"http": "404", "grpc": "NOT_FOUND"}[proto]
    expect_error(f"{proto} bad shape", lambda: c.infer("graspd", mk(bad_shape)), "must have shape [N, H, W]", code)
    expect_error(f"{proto} bad datatype", lambda: c.infer("graspd", mk(bad_type)), "must be FP32 or UINT16, got FP64", code)
    expect_error(f"{proto} bad name", lambda: c.infer("graspd", mk(bad_name)), 'unknown input "IMAGE"', code)
    expect_error(f"{proto} batch too large", lambda: c.infer("graspd", mk(too_many)), "batch size 5 outside 1..=4", code)
    expect_error(f"{proto} unknown model", lambda: c.infer("nope", mk(one)), 'unknown model "nope"', nf)
    expect_error(
        f"{proto} unknown parameter",
        lambda: c.infer("graspd", mk(one), parameters={"topk": 3}),
        'unknown parameter "topk"',
        code,
    )
expect_error(
    "grpc unknown output",
    lambda: g.infer("graspd", grpc_inputs(one), outputs=[grpcclient.InferRequestedOutput("SCORES")]),
    'unknown output "SCORES"',
    "INVALID_ARGUMENT",
)

# Statistics count what ran.
st = h.get_inference_statistics("graspd")["model_stats"][0]
assert st["name"] == model_id, st
assert int(st["inference_count"]) >= 12 and int(st["execution_count"]) >= 1, st
assert int(st["inference_stats"]["success"]["count"]) >= 12, st
assert int(st["inference_stats"]["compute_infer"]["ns"]) > 0, st
gs = grpc_json(g.get_inference_statistics("graspd"))["model_stats"][0]
assert int(gs["inference_count"]) >= int(st["inference_count"]), gs
assert gs["batch_stats"], gs

json.dump(results, open(os.path.join(work, "results.json"), "w"))
print("tritonclient: all checks passed")
