#!/usr/bin/env python3
"""PyTorch and ONNX Runtime peers of graspd's networks, for side-by-side timing.

The modules below mirror src/model/mcfg/*.rs (MCFG-Net, all four variants; see
docs/mcfg-net.md) and src/model/grconvnet.rs (GR-ConvNet3, the original
`GenerativeResnet`) layer for layer, with the same state_dict key names, so a
safetensors file written by `graspd bench forward --save-weights` loads with
strict=True. GELU is the tanh approximation, BatchNorm eps 1e-5, bilinear
resizing align_corners=False, pooling adaptive max.

    # parity against graspd's own forward (asserts max |diff| <= tol)
    python3 tools/bench_torch.py --model mcfg-net --weights w.safetensors \
        --make-input x.safetensors --batch-input 2           # writes x
    graspd forward --model mcfg-net --weights w.safetensors --input x.safetensors --output y.safetensors
    python3 tools/bench_torch.py --model mcfg-net --weights w.safetensors \
        --check x.safetensors y.safetensors
    # timing: PyTorch eager NCHW, channels_last, ONNX Runtime (CPU EP)
    python3 tools/bench_torch.py --model mcfg-net --weights w.safetensors \
        --batch 1,8 --threads 2 --runs 5 --warmup 1 --format json
    # the torch peers on a GPU (tools/gpu_check.sh): eager, synchronised per forward
    python3 tools/bench_torch.py --model mcfg-net --weights w.safetensors \
        --device cuda --peers torch_nchw,torch_channels_last --batch 1,8,32 --format json
    # per-layer times of channels_last (leaf modules; compare `graspd bench forward --layers`)
    python3 tools/bench_torch.py --model mcfg-net --weights w.safetensors --batch 1 --layers

Needs: pip install torch onnx onnxruntime onnxscript safetensors numpy
"""

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time

import numpy as np


def _torch():
    import torch  # imported late so --help works without torch

    return torch


# ---------------------------------------------------------------- networks


def build_modules():
    torch = _torch()
    nn = torch.nn
    F = torch.nn.functional

    def gelu(x):
        return F.gelu(x, approximate="tanh")

    class CBG(nn.Module):
        """conv + BN + GELU; keys conv.*, bn.* (blocks.rs CbgBlock)."""

        def __init__(self, cin, cout, k, stride=1, padding=0):
            super().__init__()
            self.conv = nn.Conv2d(cin, cout, k, stride=stride, padding=padding)
            self.bn = nn.BatchNorm2d(cout, eps=1e-5, momentum=0.1)

        def forward(self, x):
            return gelu(self.bn(self.conv(x)))

    class TBG(nn.Module):
        """transposed conv + BN + GELU (blocks.rs TbgBlock)."""

        def __init__(self, cin, cout, k, stride=1, padding=0):
            super().__init__()
            self.conv = nn.ConvTranspose2d(cin, cout, k, stride=stride, padding=padding)
            self.bn = nn.BatchNorm2d(cout, eps=1e-5, momentum=0.1)

        def forward(self, x):
            return gelu(self.bn(self.conv(x)))

    class ResBlock(nn.Module):
        """x + BN(conv(GELU(BN(conv(x))))), 3x3 same (blocks.rs ResBlock)."""

        def __init__(self, c):
            super().__init__()
            self.conv1 = nn.Conv2d(c, c, 3, padding=1)
            self.bn1 = nn.BatchNorm2d(c)
            self.conv2 = nn.Conv2d(c, c, 3, padding=1)
            self.bn2 = nn.BatchNorm2d(c)

        def forward(self, x):
            y = gelu(self.bn1(self.conv1(x)))
            return x + self.bn2(self.conv2(y))

    def resize(x, h, w):
        if x.shape[-2:] == (h, w):
            return x
        return F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)

    class MsfemBranch(nn.Module):
        def __init__(self, c, factor):
            super().__init__()
            self.factor = factor
            self.dw = nn.Conv2d(c, c, 3, padding=1, groups=c)
            self.pw = nn.Conv2d(c, c, 1)
            self.bn = nn.BatchNorm2d(c)
            self.conv1x5 = nn.Conv2d(c, c, (1, 5), padding=(0, 2))
            self.conv5x1 = nn.Conv2d(c, c, (5, 1), padding=(2, 0))

        def forward(self, x):
            h, w = x.shape[-2:]
            f = self.factor
            p = x if f == 1 else F.adaptive_max_pool2d(x, (h // f, w // f))
            d = gelu(self.bn(self.pw(self.dw(p))))
            y = d + self.conv5x1(self.conv1x5(d))
            return y if f == 1 else resize(y, h, w)

    class Msfem(nn.Module):
        def __init__(self, channels, groups):
            super().__init__()
            self.gc = channels // groups
            self.branches = nn.ModuleList(MsfemBranch(self.gc, 1 << i) for i in range(groups))
            self.fuse = nn.Conv2d(channels, channels, 1)

        def forward(self, x):
            parts = torch.split(x, self.gc, dim=1)
            outs = [b(p) for b, p in zip(self.branches, parts)]
            return x + self.fuse(torch.cat(outs, 1))

    class Cfam(nn.Module):
        def __init__(self, in_ch, reduced, fc_ratio, out_ch):
            super().__init__()
            fused = 3 * reduced
            hidden = max(fused // max(fc_ratio, 1), 1)
            self.reduce_x1 = nn.Conv2d(in_ch[0], reduced, 1)
            self.reduce_x2 = nn.Conv2d(in_ch[1], reduced, 1)
            self.reduce_x3 = nn.Conv2d(in_ch[2], reduced, 1)
            self.dilated = nn.ModuleList(
                nn.Conv2d(fused, fused, 3, padding=d, dilation=d) for d in (1, 2, 3)
            )
            self.spatial = nn.Conv2d(2, 1, 1)
            self.fc1 = nn.Linear(fused, hidden)
            self.fc2 = nn.Linear(hidden, fused)
            self.out_x4 = nn.Conv2d(fused, out_ch[0], 1)
            self.out_x5 = nn.Conv2d(fused, out_ch[1], 1)

        def forward(self, x1, x2, x3):
            h, w = x1.shape[-2:]
            h2, w2 = x2.shape[-2:]
            r1 = self.reduce_x1(x1)
            r2 = resize(self.reduce_x2(x2), h, w)
            r3 = resize(self.reduce_x3(x3), h, w)
            f = torch.cat([r1, r2, r3], 1)
            s = self.dilated[0](f) + self.dilated[1](f) + self.dilated[2](f)
            pooled = torch.cat([s.mean(1, keepdim=True), s.amax(1, keepdim=True)], 1)
            fs = s * torch.sigmoid(self.spatial(pooled))
            flat = f.flatten(2)
            n = f.shape[0]
            both = self.fc2(gelu(self.fc1(torch.cat([flat.mean(-1), flat.amax(-1)], 0))))
            ch = torch.sigmoid(both[:n] + both[n:])
            g = fs + f * ch[:, :, None, None]
            x5 = self.out_x5(g)
            x4 = self.out_x4(F.adaptive_max_pool2d(g, (h2, w2)))
            return x4, x5

    class McfgNet(nn.Module):
        # The widths are McfgConfig's (src/model/mcfg/mod.rs); the defaults are
        # the paper's, tools/train_torch.py --tiny-mcfg passes smaller ones.
        def __init__(self, in_ch=4, variant="full", enc=(64, 128, 256), dec=(128, 64, 32),
                     msfem_groups=4, cfam_reduced=16, cfam_fc_ratio=16):
            super().__init__()
            e1, e2, e3 = enc
            d1, d2, d3 = dec
            self.enc1 = CBG(in_ch, e1, 9, padding=4)
            self.enc2 = CBG(e1, e2, 4, stride=2, padding=1)
            self.enc3 = CBG(e2, e3, 4, stride=2, padding=1)
            self.res = ResBlock(e3)
            self.msfem = Msfem(e3, msfem_groups) if variant in ("full", "ii") else None
            self.cfam = (Cfam((e1, e2, e3), cfam_reduced, cfam_fc_ratio, (e2, e1))
                         if variant in ("full", "iii") else None)
            self.dec1 = TBG(e3, d1, 4, stride=2, padding=1)
            self.dec2 = TBG(d1 + e2, d2, 4, stride=2, padding=1)
            self.fuse3 = CBG(d2 + e1, d2, 1)
            self.dec3 = TBG(d2, d3, 9, padding=4)
            self.pos_output = nn.Conv2d(d3, 1, 1)
            self.cos_output = nn.Conv2d(d3, 1, 1)
            self.sin_output = nn.Conv2d(d3, 1, 1)
            self.width_output = nn.Conv2d(d3, 1, 1)

        def forward(self, x):
            x1 = self.enc1(x)
            x2 = self.enc2(x1)
            x3 = self.enc3(x2)
            b = self.res(x3)
            if self.msfem is not None:
                b = self.msfem(b)
            if self.cfam is not None:
                half, full = self.cfam(x1, x2, x3)
            else:
                half, full = x2, x1
            y = self.dec1(b)
            y = self.dec2(torch.cat([y, half], 1))
            y = self.fuse3(torch.cat([y, full], 1))
            y = self.dec3(y)
            return (self.pos_output(y), self.cos_output(y), self.sin_output(y),
                    self.width_output(y))

    class ResidualBlock(nn.Module):
        """GR-ConvNet's: ReLU between, none after the addition."""

        def __init__(self, c):
            super().__init__()
            self.conv1 = nn.Conv2d(c, c, 3, padding=1)
            self.bn1 = nn.BatchNorm2d(c)
            self.conv2 = nn.Conv2d(c, c, 3, padding=1)
            self.bn2 = nn.BatchNorm2d(c)

        def forward(self, x_in):
            x = F.relu(self.bn1(self.conv1(x_in)))
            x = self.bn2(self.conv2(x))
            return x + x_in

    class GrConvNet3(nn.Module):
        def __init__(self, in_ch=4, c=16):
            super().__init__()
            self.conv1 = nn.Conv2d(in_ch, c, 9, stride=1, padding=4)
            self.bn1 = nn.BatchNorm2d(c)
            self.conv2 = nn.Conv2d(c, 2 * c, 4, stride=2, padding=1)
            self.bn2 = nn.BatchNorm2d(2 * c)
            self.conv3 = nn.Conv2d(2 * c, 4 * c, 4, stride=2, padding=1)
            self.bn3 = nn.BatchNorm2d(4 * c)
            for i in range(1, 6):
                setattr(self, f"res{i}", ResidualBlock(4 * c))
            self.conv4 = nn.ConvTranspose2d(4 * c, 2 * c, 4, stride=2, padding=1, output_padding=1)
            self.bn4 = nn.BatchNorm2d(2 * c)
            self.conv5 = nn.ConvTranspose2d(2 * c, c, 4, stride=2, padding=2, output_padding=1)
            self.bn5 = nn.BatchNorm2d(c)
            self.conv6 = nn.ConvTranspose2d(c, c, 9, stride=1, padding=4)
            self.pos_output = nn.Conv2d(c, 1, 2)
            self.cos_output = nn.Conv2d(c, 1, 2)
            self.sin_output = nn.Conv2d(c, 1, 2)
            self.width_output = nn.Conv2d(c, 1, 2)

        def forward(self, x):
            x = F.relu(self.bn1(self.conv1(x)))
            x = F.relu(self.bn2(self.conv2(x)))
            x = F.relu(self.bn3(self.conv3(x)))
            for i in range(1, 6):
                x = getattr(self, f"res{i}")(x)
            x = F.relu(self.bn4(self.conv4(x)))
            x = F.relu(self.bn5(self.conv5(x)))
            x = self.conv6(x)
            return (self.pos_output(x), self.cos_output(x), self.sin_output(x),
                    self.width_output(x))

    return McfgNet, GrConvNet3


CHANNELS = {"rgbd": 4, "depth": 1, "rgb": 3}
OUTPUTS = ("pos", "cos", "sin", "width")


def build(args):
    McfgNet, GrConvNet3 = build_modules()
    c = CHANNELS[args.modality]
    if args.model == "mcfg-net":
        net = McfgNet(c, args.variant)
        name = f"mcfg-net/{args.variant}/{args.modality}"
    elif args.model == "grconvnet3":
        net = GrConvNet3(c, args.channel_size)
        name = f"grconvnet3-ch{args.channel_size}/{args.modality}"
    else:
        sys.exit(f"unknown --model {args.model} (mcfg-net, grconvnet3)")
    return net, name, c


def load_weights(net, path):
    torch = _torch()
    from safetensors.torch import load_file

    sd = load_file(path)
    # graspd does not store BatchNorm step counters; every other key must match.
    for k, v in net.state_dict().items():
        if k.endswith("num_batches_tracked") and k not in sd:
            sd[k] = torch.zeros_like(v)
    net.load_state_dict(sd, strict=True)
    return net.eval()


# ------------------------------------------------------------------ timing


def time_fn(fn, warmup, runs):
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def layer_times(net, x, warmup, runs):
    """Median wall time of every leaf module's forward (ms), in call order,
    and of the whole forward. Eager CPU ops are synchronous, so a forward
    hook's clock brackets the module's own work; what runs between modules
    (concatenations, additions, resizes, activations written as functions)
    is the gap between the leaves' sum and the whole forward."""
    torch = _torch()
    times, order, start = {}, [], {}

    def pre(name):
        def hook(_module, _inputs):
            start[name] = time.perf_counter()
        return hook

    def post(name):
        def hook(_module, _inputs, _output):
            times.setdefault(name, []).append((time.perf_counter() - start[name]) * 1e3)
            if name not in order:
                order.append(name)
        return hook

    handles = []
    for name, m in net.named_modules():
        if name and not list(m.children()):
            handles += [m.register_forward_pre_hook(pre(name)), m.register_forward_hook(post(name))]
    try:
        with torch.inference_mode():
            for _ in range(warmup):
                net(x)
            times.clear()
            total = time_fn(lambda: net(x), 0, runs)
    finally:
        for h in handles:
            h.remove()
    return [(n, statistics.median(times[n])) for n in order], statistics.median(total)


def export_onnx(net, x, path):
    # The exporter reports progress on stdout, which carries our JSON.
    with contextlib.redirect_stdout(sys.stderr):
        _export_onnx(net, x, path)


def _export_onnx(net, x, path):
    torch = _torch()
    try:
        torch.onnx.export(net, (x,), path, input_names=["x"], output_names=list(OUTPUTS),
                          opset_version=18, dynamo=True)
    except Exception as e:  # older exporters, or a dynamo failure: the TorchScript one
        print(f"dynamo ONNX export failed ({type(e).__name__}: {e}); trying dynamo=False",
              file=sys.stderr)
        torch.onnx.export(net, (x,), path, input_names=["x"], output_names=list(OUTPUTS),
                          opset_version=17, dynamo=False)


def ort_session(path, threads):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def versions():
    torch = _torch()
    v = {"torch": torch.__version__, "numpy": np.__version__,
         "python": sys.version.split()[0]}
    try:
        import onnxruntime
        import onnx

        v["onnxruntime"] = onnxruntime.__version__
        v["onnx"] = onnx.__version__
    except ImportError:
        pass
    return v


def stats(samples, batch):
    per = [s / batch for s in samples]
    return statistics.median(per), min(per), max(per)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="mcfg-net")
    ap.add_argument("--variant", default="full", choices=["full", "i", "ii", "iii"])
    ap.add_argument("--modality", default="rgbd", choices=list(CHANNELS))
    ap.add_argument("--channel-size", type=int, default=16)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--make-input", metavar="X", help="write a random input tensor x and exit")
    ap.add_argument("--batch-input", type=int, default=2)
    ap.add_argument("--check", nargs=2, metavar=("X", "Y"),
                    help="assert torch(x) matches graspd's outputs y, then exit")
    ap.add_argument("--tol", type=float, default=1e-4,
                    help="max |diff| allowed, relative to max(1, max |y|)")
    ap.add_argument("--batch", default="1,8")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--peers", default="torch_nchw,torch_channels_last,ort")
    ap.add_argument("--device", default="cpu",
                    help="torch device of the torch_* timing peers (e.g. cuda); ort is CPU only")
    ap.add_argument("--format", default="text", choices=["text", "json"])
    ap.add_argument("--onnx-dir", help="keep exported ONNX files here and reuse them")
    ap.add_argument("--layers", action="store_true",
                    help="per-layer times of PyTorch channels_last at the first --batch")
    args = ap.parse_args()

    torch = _torch()
    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    net, name, c = build(args)
    load_weights(net, args.weights)

    if args.make_input:
        from safetensors.numpy import save_file

        rng = np.random.default_rng(0)
        x = rng.uniform(-1, 1, (args.batch_input, c, args.size, args.size)).astype(np.float32)
        save_file({"x": x}, args.make_input)
        return

    if args.check:
        from safetensors.numpy import load_file

        x = torch.from_numpy(load_file(args.check[0])["x"])
        want = load_file(args.check[1])
        report = {"model": name, "input": list(x.shape)}
        with torch.inference_mode():
            got_nchw = net(x)
            cl = net.to(memory_format=torch.channels_last)
            got_cl = cl(x.to(memory_format=torch.channels_last))
            net.to(memory_format=torch.contiguous_format)
        worst = 0.0
        for label, got in (("torch_nchw", got_nchw), ("torch_channels_last", got_cl)):
            d = {}
            for k, g in zip(OUTPUTS, got):
                ref = want[k]
                if tuple(g.shape) != ref.shape:
                    sys.exit(f"{label} {k}: shape {tuple(g.shape)} vs graspd {ref.shape}")
                d[k] = float(np.abs(g.numpy() - ref).max())
                scale = max(1.0, float(np.abs(ref).max()))
                worst = max(worst, d[k] / scale)
            report[label + "_max_abs_diff"] = d
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "net.onnx")
            export_onnx(net, x, path)
            outs = ort_session(path, args.threads).run(None, {"x": x.numpy()})
        d = {k: float(np.abs(o - want[k]).max()) for k, o in zip(OUTPUTS, outs)}
        report["ort_max_abs_diff"] = d
        report["graspd_max_abs_output"] = {k: float(np.abs(want[k]).max()) for k in OUTPUTS}
        worst = max(worst, max(d[k] / max(1.0, float(np.abs(want[k]).max())) for k in d))
        report["worst_scaled_diff"] = worst
        report["tol"] = args.tol
        print(json.dumps(report))
        if worst > args.tol:
            sys.exit(f"parity FAILED for {name}: worst scaled diff {worst:.3g} > {args.tol}")
        return

    if args.layers:
        b = int(args.batch.split(",")[0])
        x = torch.from_numpy(
            np.random.default_rng(b).uniform(-1, 1, (b, c, args.size, args.size)).astype(np.float32))
        cl = net.to(memory_format=torch.channels_last)
        rows, total = layer_times(cl, x.to(memory_format=torch.channels_last), args.warmup, args.runs)
        print(f"PyTorch channels_last {name} at {args.size}x{args.size}, batch {b}, "
              f"{args.threads} threads, ms per frame (median of {args.runs})")
        for n, ms in rows:
            print(f"{n:<30} {ms / b:9.3f}")
        leaves = sum(ms for _, ms in rows)
        print(f"{'sum of layers':<30} {leaves / b:9.3f}")
        print(f"{'between layers':<30} {(total - leaves) / b:9.3f}")
        print(f"{'forward':<30} {total / b:9.3f}")
        return

    peers = [p for p in args.peers.split(",") if p]
    dev = torch.device(args.device)
    if dev.type != "cpu" and "ort" in peers:
        sys.exit("--device: the ort peer runs on CPU only; pick --peers torch_nchw,torch_channels_last")
    net.to(dev)
    # GPU kernels run asynchronously: each timed forward waits for its work.
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    results = []
    for b in [int(s) for s in args.batch.split(",")]:
        x = torch.from_numpy(
            np.random.default_rng(b).uniform(-1, 1, (b, c, args.size, args.size)).astype(np.float32))
        x = x.to(dev)
        for peer in peers:
            if peer == "torch_nchw":
                with torch.inference_mode():
                    t = time_fn(lambda: (net(x), sync()), args.warmup, args.runs)
            elif peer == "torch_channels_last":
                cl = net.to(memory_format=torch.channels_last)
                xc = x.to(memory_format=torch.channels_last)
                with torch.inference_mode():
                    t = time_fn(lambda: (cl(xc), sync()), args.warmup, args.runs)
                net.to(memory_format=torch.contiguous_format)
            elif peer == "ort":
                with tempfile.TemporaryDirectory() as tmp:
                    stem = name.replace("/", "_") + f"_{args.size}_b{b}.onnx"
                    path = os.path.join(args.onnx_dir or tmp, stem)
                    # A cached export is only valid for the same weights.
                    if not (args.onnx_dir and os.path.exists(path)
                            and os.path.getmtime(path) >= os.path.getmtime(args.weights)):
                        export_onnx(net, x, path)
                    sess = ort_session(path, args.threads)
                xn = x.numpy()
                t = time_fn(lambda: sess.run(None, {"x": xn}), args.warmup, args.runs)
            else:
                sys.exit(f"unknown peer {peer}")
            med, lo, hi = stats(t, b)
            results.append({"peer": peer, "model": name, "batch": b, "threads": args.threads,
                            "device": str(dev),
                            "ms_per_frame_median": med, "ms_per_frame_min": lo,
                            "ms_per_frame_max": hi})
    if args.format == "json":
        print(json.dumps({"results": results, "versions": versions()}))
    else:
        print(f"{'peer':<22} {'model':<26} {'batch':>5} {'ms/frame med':>12} {'min':>9} {'max':>9}")
        for r in results:
            print(f"{r['peer']:<22} {r['model']:<26} {r['batch']:>5} "
                  f"{r['ms_per_frame_median']:>12.2f} {r['ms_per_frame_min']:>9.2f} "
                  f"{r['ms_per_frame_max']:>9.2f}")
        print(versions())


if __name__ == "__main__":
    main()
