#!/usr/bin/env python3
"""PyTorch side of graspd's trainer parity check (docs/training.md).

Trains the PyTorch mirror of a graspd network (tools/bench_torch.py) for N
steps from graspd's initial weights on the fixed batches graspd wrote, as
`graspd train` does: smooth-L1 (beta 1, mean) on pos/cos/sin/width summed,
torch.optim.Adam (lr 1e-3, betas 0.9/0.999, eps 1e-8), the paper's LambdaLR
`min((e + 1) / 5, 0.95 ** (e - 5))` stepped every --steps-per-epoch optimizer
steps (1: every step), BatchNorm in train mode, no dropout, no augmentation.
The biases whose exact gradient is zero are frozen (zero_gradient_params;
--train-all trains them too). Writes OUT/losses.json and
OUT/weights.safetensors, the layout of `cargo run --release --example
train_parity -- run`, which takes this run's frozen list with --freeze.

    E="cargo run --release --example train_parity --"; M="--model grconvnet3"
    $E init $M --seed 0 --out init.safetensors
    $E batches $M --dataset cornell:DIR --batch 2 --count 5 --out batches.safetensors
    python3 tools/train_torch.py $M --init init.safetensors \\
        --batches batches.safetensors --steps 20 --out torch_run
    $E run $M --init init.safetensors --batches batches.safetensors --steps 20 \\
        --freeze torch_run/losses.json --out graspd_run
    python3 tools/train_torch.py --compare graspd_run torch_run --init init.safetensors
    # the same steps in f64 (the exact ones, near enough), and a table of runs
    python3 tools/train_torch.py $M ... --f64 --out torch_f64
    python3 tools/train_torch.py --drift torch_run graspd_run torch_f64
    # diagnosis: the first batch's gradients at the initial weights
    $E grads $M --init init.safetensors --batches batches.safetensors --out g_graspd.safetensors
    python3 tools/train_torch.py $M --init init.safetensors --batches batches.safetensors \\
        --grads g_torch.safetensors [--f64]
    python3 tools/train_torch.py --compare-grads g_graspd.safetensors g_torch.safetensors

Differences (b is the reference run):
  loss     per step |a - b| / |b| of the summed loss, and the largest of the
           four terms' (each term is the f32 loss value, read as a double;
           the summed loss is their sum in double on both sides);
  weights  over tensors, max of max|a - b| / max|b| (each tensor against its
           own scale), BatchNorm running statistics included; also
           elementwise max |a - b| / (|b| + 1e-6) and the count of elements
           above 1e-3; with --init, the tensor-scale measure of the updates
           (final - initial), which no large initial weight can hide.

    # training-step timings beside `graspd bench train` (tools/bench_train_vs_torch.sh)
    python3 tools/train_torch.py --model mcfg-net --bench 4,16 --threads 2

Needs: pip install torch safetensors numpy
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_torch import CHANNELS, OUTPUTS, build_modules, load_weights  # noqa: E402

# src/train/parity.rs tiny_mcfg_config: MCFG-Net at an eighth of its widths.
TINY_MCFG = dict(enc=(8, 16, 32), dec=(16, 8, 4), msfem_groups=4, cfam_reduced=4,
                 cfam_fc_ratio=4)


# A parameter whose f64 gradient is below this fraction of the network's
# largest has an exact gradient of zero (see zero_gradient_params).
ZERO_GRADIENT = 1e-12


def paper_factor(epoch):
    """The paper's (section 4.2) LambdaLR multiplier, written independently of
    src/train/schedule.rs."""
    return min((epoch + 1) / 5, 0.95 ** (epoch - 5))


def make_net(args):
    McfgNet, GrConvNet3 = build_modules()
    c = CHANNELS[args.modality]
    if args.model == "mcfg-net":
        extra = TINY_MCFG if args.tiny_mcfg else {}
        return McfgNet(c, args.variant, **extra), c
    if args.model == "grconvnet3":
        return GrConvNet3(c, args.channel_size), c
    sys.exit(f"unknown --model {args.model} (mcfg-net, grconvnet3)")


def smooth_l1_terms(F, preds, targets):
    return [F.smooth_l1_loss(p, t[:, None]) for p, t in zip(preds, targets)]


def zero_gradient_params(net, x, targets):
    """Parameters whose exact gradient is zero: the bias of a conv (or of a
    depthwise conv before a 1x1 one) that feeds a train-mode BatchNorm, which
    subtracts it again. In f32 their gradient is rounding noise, which Adam,
    invariant to the gradient's scale, turns into steps of up to about lr in
    a direction no two implementations (nor PyTorch at two thread counts)
    agree on. One f64 backward on the first batch finds them: their largest
    gradient is ~1e-17 of the network's largest, every other >= ~1e-8 of it.
    Returns their names and (largest ratio among them, smallest among the rest)."""
    import copy

    import torch
    import torch.nn.functional as F

    net64 = copy.deepcopy(net).double().train()
    terms = smooth_l1_terms(F, net64(x.double()), [t.double() for t in targets])
    sum(terms).backward()
    g = {k: (float(p.grad.abs().max()) if p.grad is not None else 0.0)
         for k, p in net64.named_parameters()}
    top = max(g.values())
    zero = sorted(k for k, v in g.items() if v <= ZERO_GRADIENT * top)
    rest = [v / top for k, v in g.items() if k not in zero]
    return zero, [max((g[k] / top for k in zero), default=0.0), min(rest)]


def grads(args):
    """The loss gradients of the first batch at the initial weights, f32 (and,
    with --f64, in double), train mode: what the first Adam step sees."""
    import torch
    import torch.nn.functional as F
    from safetensors.numpy import load_file
    from safetensors.torch import save_file

    torch.set_num_threads(args.threads)
    net, _ = make_net(args)
    load_weights(net, args.init)
    net.train()
    if args.f64:
        net = net.double()
    data = load_file(args.batches)
    dt = torch.float64 if args.f64 else torch.float32
    x = torch.from_numpy(data["x"][0]).to(dt)
    targets = [torch.from_numpy(data[k][0]).to(dt) for k in OUTPUTS]
    sum(smooth_l1_terms(F, net(x), targets)).backward()
    save_file({k: p.grad.detach().contiguous() for k, p in net.named_parameters()
               if p.grad is not None}, args.grads)


def compare_grads(args):
    """Per-tensor max|a-b|/max|b| of two gradient files, worst first."""
    from safetensors.numpy import load_file

    ga, gb = (load_file(p) for p in args.compare_grads)
    rows = sorted(((tensor_scale_diff(ga[k].astype(np.float64), gb[k].astype(np.float64)), k)
                   for k in gb), reverse=True)
    for d, k in rows[: args.top]:
        print(f"{d:10.3e}  {k}  (max|b| {float(np.abs(gb[k]).max()):.3e})")


def train(args):
    import torch
    import torch.nn.functional as F
    from safetensors.numpy import load_file
    from safetensors.torch import save_file

    torch.set_num_threads(args.threads)
    net, c = make_net(args)
    load_weights(net, args.init)
    net.train()
    data = load_file(args.batches)
    x = torch.from_numpy(data["x"])
    count, n, cx, h, w = x.shape
    if cx != c:
        sys.exit(f"{args.batches}: x has {cx} channels, the network takes {c}")
    maps = [torch.from_numpy(data[k]) for k in OUTPUTS]
    if args.f64:
        # The same run in double: how far f32 arithmetic alone takes either
        # implementation from the exact steps.
        net, x, maps = net.double(), x.double(), [m.double() for m in maps]

    zero_grad, separation = zero_gradient_params(net, x[0], [m[0] for m in maps])
    # Frozen, the zero-gradient biases stay where exact arithmetic keeps them
    # (Adam's step for a zero gradient is 0); nothing else changes.
    frozen = [] if args.train_all else zero_grad
    params = [p for k, p in net.named_parameters() if k not in frozen]
    opt = torch.optim.Adam(params, lr=args.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, paper_factor)
    steps = []
    for step in range(args.steps):
        b = step % count
        lr = opt.param_groups[0]["lr"]
        opt.zero_grad(set_to_none=True)
        terms = smooth_l1_terms(F, net(x[b]), [m[b] for m in maps])
        (terms[0] + terms[1] + terms[2] + terms[3]).backward()
        opt.step()
        if (step + 1) % args.steps_per_epoch == 0:
            sched.step()
        vals = [float(t.detach()) for t in terms]
        rec = {"step": step, "lr": lr, **dict(zip(OUTPUTS, vals)), "loss": sum(vals)}
        steps.append(rec)
        print(f"step {step:>3} lr {lr:.6e} loss {rec['loss']:.8e}", flush=True)

    os.makedirs(args.out, exist_ok=True)
    name = (f"mcfg-net/{args.variant}/{args.modality}" if args.model == "mcfg-net"
            else f"grconvnet3-ch{args.channel_size}/{args.modality}")
    name += " (tiny)" if args.tiny_mcfg else ""
    impl = f"torch {torch.__version__}" + (" f64" if args.f64 else "")
    log = {"implementation": impl, "model": name, "steps_per_epoch": args.steps_per_epoch,
           "steps": steps, "frozen": frozen, "zero_gradient": zero_grad,
           "zero_gradient_separation": separation}
    with open(os.path.join(args.out, "losses.json"), "w") as f:
        json.dump(log, f, indent=2)
        f.write("\n")
    # f32 also for an f64 run: graspd's weights are f32, and the rounding
    # (6e-8 relative) is far below anything compared.
    sd = {k: v.detach().float().contiguous() for k, v in net.state_dict().items()
          if not k.endswith("num_batches_tracked")}
    save_file(sd, os.path.join(args.out, "weights.safetensors"))


def bench(args):
    """Training steps of the mirror as `graspd bench train` times graspd's: Adam,
    smooth-L1 on the four maps, train mode, whole batch; random inputs in
    [-1, 1) and random target maps (the step's cost does not depend on their
    values), PyTorch's own initialisation. Prints a JSON list shaped like
    `graspd bench train --format json`."""
    import resource
    import time

    import torch
    import torch.nn.functional as F

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net, c = make_net(args)
    net.train()
    if args.channels_last:
        net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, betas=(0.9, 0.999), eps=1e-8)
    name = (f"mcfg-net/{args.variant}/{args.modality}" if args.model == "mcfg-net"
            else f"grconvnet3-ch{args.channel_size}/{args.modality}")
    out = []
    for n in [int(b) for b in args.bench.split(",")]:
        s = args.size
        batches = []
        for _ in range(2):
            x = torch.rand(n, c, s, s) * 2 - 1
            if args.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            batches.append((x, [torch.rand(n, s, s) for _ in OUTPUTS]))
        times = []
        warm = max(1, args.warmup)
        for i in range(warm + args.runs):
            x, maps = batches[i % 2]
            t = time.perf_counter()
            opt.zero_grad(set_to_none=True)
            terms = smooth_l1_terms(F, net(x), maps)
            (terms[0] + terms[1] + terms[2] + terms[3]).backward()
            opt.step()
            times.append((time.perf_counter() - t) * 1e3)
        timed = sorted(times[warm:])
        k = len(timed)
        median = timed[k // 2] if k % 2 else (timed[k // 2 - 1] + timed[k // 2]) / 2
        out.append({"model": name + (" channels_last" if args.channels_last else ""),
                    "batch": n, "threads": args.threads, "input_size": s,
                    "ms_per_step_median": median, "ms_per_step_min": timed[0],
                    "ms_per_step_max": timed[-1], "ms_first_step": times[0],
                    # ru_maxrss is KiB on Linux.
                    "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                    "implementation": f"torch {torch.__version__}"})
    print(json.dumps(out, indent=2))


def tensor_scale_diff(a, b):
    """max |a - b| / max |b| (b's scale; an all-zero b gives the absolute difference)."""
    scale = float(np.abs(b).max()) if b.size else 0.0
    return float(np.abs(a - b).max()) / (scale if scale > 0 else 1.0)


def read_run(d):
    from safetensors.numpy import load_file

    with open(os.path.join(d, "losses.json")) as f:
        log = json.load(f)
    weights = {k: v.astype(np.float64)
               for k, v in load_file(os.path.join(d, "weights.safetensors")).items()}
    return log, weights


def loss_diffs(sa, sb):
    """Per step: (|loss a - loss b| / |loss b|, the largest of the four terms')."""
    if len(sa) != len(sb):
        sys.exit(f"{len(sa)} steps against {len(sb)}")
    out = []
    for ra, rb in zip(sa, sb):
        if abs(ra["lr"] - rb["lr"]) > 1e-12 * rb["lr"]:
            sys.exit(f"step {ra['step']}: lr {ra['lr']} vs {rb['lr']}: different schedules")
        out.append((abs(ra["loss"] - rb["loss"]) / abs(rb["loss"]),
                    max(abs(ra[k] - rb[k]) / abs(rb[k]) for k in OUTPUTS)))
    return out


def weight_diffs(wa, wb, init=None):
    """(worst tensor-scale diff, its tensor), elementwise, elements over 1e-3, updates."""
    if set(wa) != set(wb):
        sys.exit(f"different tensors: {sorted(set(wa) ^ set(wb))[:5]}")
    worst = {m: (0.0, "") for m in ("weights", "elementwise", "updates")}
    over = total = 0
    for k in sorted(wb):
        a, b = wa[k], wb[k]
        vals = {"weights": tensor_scale_diff(a, b),
                "elementwise": float((np.abs(a - b) / (np.abs(b) + 1e-6)).max())}
        if init is not None:
            vals["updates"] = tensor_scale_diff(a - init[k], b - init[k])
        for m, v in vals.items():
            # A NaN must win: a diverged run may not pass.
            if np.isnan(v) or v > worst[m][0]:
                worst[m] = (v, k)
        over += int((np.abs(a - b) / (np.abs(b) + 1e-6) > 1e-3).sum())
        total += a.size
    return worst, over, total


def nan_max(values):
    return float("nan") if any(np.isnan(v) for v in values) else max(values)


def compare(args):
    from safetensors.numpy import load_file

    (la, wa), (lb, wb) = read_run(args.compare[0]), read_run(args.compare[1])
    if la.get("frozen", []) != lb.get("frozen", []):
        sys.exit("the runs froze different parameters (graspd: --freeze the PyTorch run's log)")
    print(f"{la['model']}: {la['implementation']} (a) vs {lb['implementation']} (b), "
          f"{len(lb.get('frozen', []))} zero-gradient biases frozen")
    print()
    print("| step | lr | loss a | loss b | rel diff | worst term rel diff |")
    print("|---:|---:|---:|---:|---:|---:|")
    diffs = loss_diffs(la["steps"], lb["steps"])
    for ra, rb, (rel, term) in zip(la["steps"], lb["steps"], diffs):
        print(f"| {ra['step']} | {ra['lr']:.4e} | {ra['loss']:.7f} | {rb['loss']:.7f} "
              f"| {rel:.2e} | {term:.2e} |")
    worst_loss = nan_max([max(d) for d in diffs])
    init = ({k: v.astype(np.float64) for k, v in load_file(args.init).items()}
            if args.init else None)
    w, over, total = weight_diffs(wa, wb, init)
    print()
    print(f"max per-step loss/term rel diff         {worst_loss:.2e}")
    print(f"weights, max|a-b|/max|b| per tensor     {w['weights'][0]:.2e} ({w['weights'][1]})")
    print(f"weights, elementwise |a-b|/(|b|+1e-6)   {w['elementwise'][0]:.2e} "
          f"({w['elementwise'][1]}); {over} of {total} elements above 1e-3")
    if init is not None:
        print(f"updates, max|da-db|/max|db| per tensor  {w['updates'][0]:.2e} ({w['updates'][1]})")
    ok = worst_loss <= args.loss_tol and w["weights"][0] <= args.weight_tol
    print(f"{'PASS' if ok else 'FAIL'} (loss tol {args.loss_tol:g}, weight tol {args.weight_tol:g})")
    return 0 if ok else 1


def drift(args):
    """Per-step loss rel diff of every run against the first, and the final
    weights' tensor-scale diff: one column per run (docs/training.md's tables)."""
    ref_dir, runs = args.drift[0], args.drift[1:]
    lr_, wr = read_run(ref_dir)
    cols = []
    for d in runs:
        la, wa = read_run(d)
        cols.append((d, loss_diffs(la["steps"], lr_["steps"]), weight_diffs(wa, wr)[0]))
    print(f"{lr_['model']}, reference {ref_dir} ({lr_['implementation']})")
    print()
    print("| step | lr | loss (ref) | " + " | ".join(d for d, _, _ in cols) + " |")
    print("|---:|---:|---:|" + "---:|" * len(cols))
    for i, r in enumerate(lr_["steps"]):
        print(f"| {r['step']} | {r['lr']:.4e} | {r['loss']:.6f} | "
              + " | ".join(f"{c[i][0]:.1e}" for _, c, _ in cols) + " |")
    print("| weights | | | " + " | ".join(f"{w['weights'][0]:.1e}" for _, _, w in cols) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("--model", default="mcfg-net")
    ap.add_argument("--variant", default="full", choices=["full", "i", "ii", "iii"])
    ap.add_argument("--modality", default="rgbd", choices=list(CHANNELS))
    ap.add_argument("--channel-size", type=int, default=16)
    ap.add_argument("--tiny-mcfg", action="store_true",
                    help="MCFG-Net at an eighth of its widths (the committed test's)")
    ap.add_argument("--init", help="initial weights (graspd safetensors)")
    ap.add_argument("--batches", help="fixed batches (x, pos, cos, sin, width)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--steps-per-epoch", type=int, default=1)
    ap.add_argument("--lr", type=float, default=1e-3, help="base learning rate")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", help="run directory to write")
    ap.add_argument("--train-all", action="store_true",
                    help="do not freeze the zero-gradient biases (see zero_gradient_params)")
    ap.add_argument("--compare", nargs=2, metavar=("RUN_A", "RUN_B"),
                    help="compare two run directories (RUN_B the reference) and exit")
    ap.add_argument("--drift", nargs="+", metavar="RUN",
                    help="per-step loss rel diff of each later run against the first, and exit")
    ap.add_argument("--loss-tol", type=float, default=1e-4)
    ap.add_argument("--weight-tol", type=float, default=1e-3)
    ap.add_argument("--grads", metavar="OUT",
                    help="write the first batch's loss gradients at --init and exit")
    ap.add_argument("--f64", action="store_true",
                    help="train (or --grads) in double precision, the reference for f32 drift")
    ap.add_argument("--compare-grads", nargs=2, metavar=("A", "B"),
                    help="per-tensor differences of two gradient files and exit")
    ap.add_argument("--top", type=int, default=20, help="rows --compare-grads prints")
    ap.add_argument("--bench", metavar="BATCHES",
                    help="time training steps at these comma-separated batch sizes and exit")
    ap.add_argument("--size", type=int, default=224, help="--bench: input side")
    ap.add_argument("--runs", type=int, default=3, help="--bench: timed steps")
    ap.add_argument("--warmup", type=int, default=1, help="--bench: untimed steps (>= 1)")
    ap.add_argument("--channels-last", action="store_true", help="--bench: NHWC memory format")
    args = ap.parse_args()
    if args.bench:
        return bench(args)
    if args.compare_grads:
        return compare_grads(args)
    if args.grads:
        if not (args.init and args.batches):
            ap.error("--grads needs --init and --batches")
        return grads(args)
    if args.compare:
        sys.exit(compare(args))
    if args.drift:
        return drift(args)
    if not (args.init and args.batches and args.out):
        ap.error("training needs --init, --batches and --out")
    train(args)


if __name__ == "__main__":
    main()
