"""Average the weights of checkpoints of one architecture, tensor by tensor
(a "model soup" / stochastic weight averaging along one run's trajectory).
Float32 tensors are averaged, with optional weights; any other dtype (e.g. a
BatchNorm's int64 step counter) is taken from the first file. Every file must
hold the same tensor names, dtypes and shapes. Pure standard library: the
safetensors layout is an 8-byte little-endian header length, a JSON header and
the raw little-endian tensor bytes.

    python3 tools/average_weights.py OUT.safetensors A.safetensors[:W] B.safetensors[:W] ...
"""

import array
import json
import struct
import sys


def read(path):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    meta = header.pop("__metadata__", None)
    return header, data, meta


def main():
    out = sys.argv[1]
    specs = []
    for arg in sys.argv[2:]:
        path, _, w = arg.partition(":")
        specs.append((path, float(w) if w else 1.0))
    if len(specs) < 2:
        sys.exit("give at least two checkpoints")
    total = sum(w for _, w in specs)
    files = [(read(p), w / total) for p, w in specs]
    (header0, data0, meta0), _ = files[0]
    for (h, _, _), _ in files[1:]:
        for name, t in header0.items():
            u = h.get(name)
            if u is None or u["dtype"] != t["dtype"] or u["shape"] != t["shape"]:
                sys.exit(f"tensor {name} differs between the checkpoints")
        if set(h) != set(header0):
            sys.exit("the checkpoints hold different tensor names")
    pieces = []
    offset = 0
    new_header = {}
    for name in sorted(header0, key=lambda k: header0[k]["data_offsets"][0]):
        t = header0[name]
        a, b = t["data_offsets"]
        if t["dtype"] == "F32":
            acc = None
            for (h, data, _), w in files:
                s, e = h[name]["data_offsets"]
                v = array.array("f")
                v.frombytes(data[s:e])
                if sys.byteorder != "little":
                    v.byteswap()
                if acc is None:
                    acc = [x * w for x in v]
                else:
                    for i, x in enumerate(v):
                        acc[i] += x * w
            v = array.array("f", acc)
            if sys.byteorder != "little":
                v.byteswap()
            raw = v.tobytes()
        else:
            raw = data0[a:b]
        new_header[name] = {"dtype": t["dtype"], "shape": t["shape"],
                            "data_offsets": [offset, offset + len(raw)]}
        pieces.append(raw)
        offset += len(raw)
    meta = dict(meta0 or {})
    meta["averaged_from"] = ", ".join(f"{p} x{w / total:.3f}" for p, w in specs)
    new_header["__metadata__"] = {k: str(v) for k, v in meta.items()}
    h = json.dumps(new_header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(out, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for p in pieces:
            f.write(p)
    print(f"{out}: {len(header0)} tensors averaged from {len(specs)} checkpoints")


if __name__ == "__main__":
    main()
