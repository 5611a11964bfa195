"""The report of tools/soak.sh OUTDIR: per-minute client-side latency of each
stream, the server's RSS, every status seen, the targets of issue 20 part 4
(RSS growth after warm-up <= 5 %, p99 drift <= 10 %, no error other than the
intended ones) and OUTDIR/soak.png.

Warm-up is the first WARMUP minutes (default 2). RSS growth compares the
median RSS of the minute after warm-up with the median of the last minute.
p99 drift compares the median of the per-minute p99 over the first three
minutes after warm-up with that of the last three.
"""

import collections
import glob
import json
import os
import statistics
import sys

OUT = sys.argv[1]
WARMUP = int(os.environ.get("WARMUP", "2"))

# What each stream may answer. Anything else is an error of the soak.
INTENDED = {
    "grpc-cornell": {"OK"},
    "http-realsense": {"200"},
    "grpc-expired": {"OK", "DEADLINE_EXCEEDED"},
    "http-cancelled": {"200", "timeout", "504"},
    "grpc-unknown": {"NOT_FOUND"},
}
MEASURED = ["grpc-cornell", "http-realsense"]


def minutes(name):
    rows = []
    for path in sorted(glob.glob(f"{OUT}/streams/{name}-*.json")):
        try:
            s = json.load(open(path))
        except (json.JSONDecodeError, OSError):
            continue
        p = dict((int(k) if k == int(k) else k, v) for k, v in s["percentiles"])
        rows.append({"count": s["count"], "rps": s["rps"], "p50": p[50], "p99": p[99],
                     "status": s["status"], "errors": s.get("errors", {})})
    return rows


def main():
    streams = {n: minutes(n) for n in INTENDED}
    rss = [tuple(map(int, l.split())) for l in open(f"{OUT}/rss.tsv") if len(l.split()) == 2]
    cap = json.load(open(f"{OUT}/capacity.json"))
    print(f"capacity probe: {cap['rps']:.1f} frames/s (8 gRPC workers, 20 s)")
    print()
    print("| stream | minutes | requests | req/s | p50 ms (median of minutes) | p99 ms first 3 / last 3 after warm-up | statuses |")
    print("|---|---|---|---|---|---|---|")
    failures = []
    drift = {}
    for name, rows in streams.items():
        if not rows:
            failures.append(f"{name}: no minute recorded")
            continue
        status = collections.Counter()
        for r in rows:
            status.update(r["status"])
        bad = {k: v for k, v in status.items() if k not in INTENDED[name]}
        if bad:
            failures.append(f"{name}: unintended statuses {bad}")
        after = [r["p99"] for r in rows[WARMUP:]]
        first = statistics.median(after[:3]) if len(after) >= 3 else float("nan")
        last = statistics.median(after[-3:]) if len(after) >= 3 else float("nan")
        if name in MEASURED:
            drift[name] = (last - first) / first
        total = sum(r["count"] for r in rows)
        rps = statistics.mean(r["rps"] for r in rows)
        p50 = statistics.median(r["p50"] for r in rows)
        print(f"| {name} | {len(rows)} | {total} | {rps:.2f} | {p50:.1f} | {first:.1f} / {last:.1f} | "
              + ", ".join(f"{k} {v}" for k, v in sorted(status.items())) + " |")
    bad_http = collections.Counter()
    for line in open(f"{OUT}/streams/bad-http.tsv"):
        _, kind, code = line.split()
        bad_http[(kind, code)] += 1
    print("| bad-http (curl) | | " + str(sum(bad_http.values())) + " | | | | "
          + ", ".join(f"{k} {c}: {n}" for (k, c), n in sorted(bad_http.items())) + " |")
    for (kind, code), n in bad_http.items():
        if not code.startswith("4"):
            failures.append(f"bad-http {kind}: {n} answered {code}")
    print()

    t_warm = WARMUP * 60
    warm = [r for t, r in rss if t_warm <= t < t_warm + 60]
    end_t = rss[-1][0]
    last = [r for t, r in rss if t > end_t - 60]
    rss_warm, rss_last = statistics.median(warm), statistics.median(last)
    growth = (rss_last - rss_warm) / rss_warm
    print(f"RSS: {rss[0][1] / 1024:.0f} MiB at start, {rss_warm / 1024:.0f} MiB after warm-up, "
          f"{rss_last / 1024:.0f} MiB in the last minute, max {max(r for _, r in rss) / 1024:.0f} MiB: "
          f"growth {100 * growth:+.2f} % (target <= 5 %)")
    for name, d in drift.items():
        print(f"p99 drift {name}: {100 * d:+.1f} % (target <= 10 %)")
    checks = [("RSS growth <= 5 %", growth <= 0.05)]
    checks += [(f"p99 drift {n} <= 10 %", d <= 0.10) for n, d in drift.items()]
    checks += [("no unintended status", not failures)]
    for f in failures:
        print("unintended:", f)
    for what, passed in checks:
        print(f"{'PASS' if passed else 'FAIL'}: {what}")
    plot(streams, rss)


def plot(streams, rss):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a.plot([t / 60 for t, _ in rss], [r / 1024 for _, r in rss], color="tab:blue")
    a.set_ylabel("server RSS (MiB)")
    a.axvline(WARMUP, color="grey", linestyle=":")
    a.grid(alpha=0.3)
    for name in MEASURED + ["grpc-expired", "http-cancelled"]:
        rows = streams[name]
        b.plot([i + 0.5 for i in range(len(rows))], [r["p99"] for r in rows], marker=".", label=f"{name} p99")
    b.axvline(WARMUP, color="grey", linestyle=":")
    b.set_ylabel("client p99 per minute (ms)")
    b.set_xlabel("minutes")
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.suptitle("graspd soak: mixed traffic at ~80 % of capacity")
    fig.tight_layout()
    fig.savefig(f"{OUT}/soak.png", dpi=100)
    print(f"plot: {OUT}/soak.png")


if __name__ == "__main__":
    main()
