"""Writes the small seed corpora of the fuzz targets (fuzz/corpus/TARGET/).

python3 fuzz/make_seeds.py   (needs pillow and numpy; run from the repo root)
Each seed is a tiny valid input of its target's format: 8x6 images in every
encoding, a protobuf DetectRequest, JSON and multipart bodies, label lines, a
camera profile, the shipped config and a token file, and OIP infer requests
(protobuf with raw tensors, REST JSON, REST JSON + binary data).
"""
import base64
import io
import json
import shutil
import struct

import numpy as np
from PIL import Image

C = "fuzz/corpus/"


def enc(img, fmt, **kw):
    b = io.BytesIO()
    img.save(b, fmt, **kw)
    return b.getvalue()


rgb = Image.fromarray((np.arange(8 * 6 * 3).reshape(6, 8, 3) * 5 % 256).astype("uint8"), "RGB")
png, jpg = enc(rgb, "PNG"), enc(rgb, "JPEG", quality=80)
png16 = enc(Image.fromarray((np.arange(48).reshape(6, 8) * 20 + 500).astype("uint16")), "PNG")
tif = enc(Image.fromarray((np.arange(48).reshape(6, 8) * 0.01 + 0.5).astype("float32"), "F"), "TIFF")
raw_f32 = np.full(48, 0.7, "<f4").tobytes()

# image_decode: byte 0 = slot/encoding selector, bytes 1-4 = raw width, height.
hdr = lambda sel: bytes([sel]) + struct.pack("<HH", 8, 6)
seeds = {
    "rgb-png": hdr(0x40 | 1) + png,
    "rgb-jpeg": hdr(0x40 | 2) + jpg,
    "rgb-auto-declared": hdr(0xC0) + png,
    "depth-png16": hdr(3) + png16,
    "depth-tiff": hdr(4) + tif,
    "depth-raw-u16": hdr(5) + np.full(48, 700, "<u2").tobytes(),
    "depth-raw-f32": hdr(6) + raw_f32,
    "rgb-raw": hdr(0x40 | 7) + bytes(144),
}
for k, v in seeds.items():
    open(C + "image_decode/" + k, "wb").write(v)


def varint(x):
    out = b""
    while True:
        b, x = x & 0x7F, x >> 7
        if x:
            out += bytes([b | 0x80])
        else:
            return out + bytes([b])


def field(n, wire, v):
    key = varint((n << 3) | wire)
    return key + (varint(len(v)) + v if wire == 2 else varint(v))


def image(data, e=0, w=0, h=0):
    out = field(1, 2, data)
    for n, v in ((2, e), (3, w), (4, h)):
        if v:
            out += field(n, 0, v)
    return out


# DetectRequest: rgb = 2, depth = 3 (graspd.proto).
open(C + "grpc_request/png-tiff", "wb").write(field(2, 2, image(png)) + field(3, 2, image(tif)))
open(C + "grpc_request/raw-f32", "wb").write(field(3, 2, image(raw_f32, 6, 8, 6)))

b64 = lambda b: base64.b64encode(b).decode()
json.dump({"rgb": {"data": b64(png)}, "depth": {"data": b64(tif)}, "top_k": 3, "client_id": "c"},
          open(C + "http_json/png-tiff", "w"))
json.dump({"depth": {"data": b64(raw_f32), "encoding": "raw_f32", "width": 8, "height": 6}, "roi": [0, 0, 4, 4]},
          open(C + "http_json/raw", "w"))

part = lambda name, body, fn="": (
    b"--XyZ\r\nContent-Disposition: form-data; name=\"" + name.encode() + b"\""
    + (b"; filename=\"" + fn.encode() + b"\"" if fn else b"") + b"\r\n\r\n" + body + b"\r\n")
open(C + "http_multipart/tiff-topk", "wb").write(
    b"XyZ\n" + part("depth", tif, "d.tiff") + part("rgb", png, "r.png") + part("top_k", b"3") + b"--XyZ--\r\n")

open(C + "labels/cornell", "w").write("253.0 319.7\n309.0 324.0\n307.0 350.0\n251.0 345.0\n")
open(C + "labels/jacquard", "w").write("512.3;400.1;-32.5;60.0;20.0\n510.0;401.0;10.0;55.5;20.0\n")
open(C + "config_and_tokens/tokens", "w").write(
    "robot detect " + "ab" * 32 + "\nops detect+admin " + "cd" * 32 + " # people\n")
shutil.copy("config/graspd.toml", C + "config_and_tokens/graspd.toml")
shutil.copy("config/cameras/cornell.toml", C + "camera_profile/cornell.toml")
import tomllib  # noqa: E402 (the camera API's JSON form of the same profile)

json.dump(tomllib.load(open("config/cameras/cornell.toml", "rb")), open(C + "camera_profile/cornell.json", "w"))

# oip_request: byte 0 = binding (0 gRPC, 1 REST JSON, 3 REST JSON + binary
# after the u16 JSON length). ModelInferRequest: model_name = 1, inputs = 5
# (name 1, datatype 2, shape 3 packed), raw_input_contents = 7, parameters = 4.
packed = lambda xs: b"".join(varint(x) for x in xs)
tensor = lambda name, dt, shape: field(1, 2, name.encode()) + field(2, 2, dt.encode()) + field(3, 2, packed(shape))
param_str = lambda k, v: field(1, 2, k.encode()) + field(2, 2, field(3, 2, v.encode()))
rgb_raw = np.asarray(rgb).tobytes()
open(C + "oip_request/grpc-raw", "wb").write(
    b"\x00" + field(1, 2, b"graspd") + field(4, 2, param_str("camera_id", "cornell"))
    + field(5, 2, tensor("RGB", "UINT8", [1, 6, 8, 3])) + field(5, 2, tensor("DEPTH", "FP32", [1, 6, 8]))
    + field(7, 2, rgb_raw) + field(7, 2, raw_f32))
blob = lambda b: struct.pack("<I", len(b)) + b
open(C + "oip_request/grpc-encoded", "wb").write(
    b"\x00" + field(5, 2, tensor("RGB_ENCODED", "BYTES", [1])) + field(5, 2, tensor("DEPTH_ENCODED", "BYTES", [1]))
    + field(7, 2, blob(png)) + field(7, 2, blob(tif)))
rest = {"inputs": [{"name": "DEPTH", "datatype": "FP32", "shape": [1, 6, 8], "data": [0.7] * 48}],
        "parameters": {"top_k": 3}, "outputs": [{"name": "GRASPS"}]}
open(C + "oip_request/rest-json", "wb").write(b"\x01" + json.dumps(rest).encode())
head = json.dumps({"inputs": [{"name": "RGB_ENCODED", "datatype": "BYTES", "shape": [1],
                               "parameters": {"binary_data_size": len(png) + 4}}]}).encode()
open(C + "oip_request/rest-binary", "wb").write(b"\x03" + struct.pack("<H", len(head)) + head + blob(png))
