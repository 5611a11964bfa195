"""GET /healthz at a fixed rate over one keep-alive HTTP/1.1 connection and
print each latency in ms, one per line, until DURATION seconds have passed.
A probe far lighter than the load it watches (tools/burst_bench.sh runs it
beside k6 and `graspd load`), so its numbers are the server's, not a
starved client's.

    python3 tools/healthz_probe.py HOST:PORT DURATION_S [RATE_PER_S]
"""

import http.client
import sys
import time

host, port = sys.argv[1].rsplit(":", 1)
duration = float(sys.argv[2])
period = 1.0 / float(sys.argv[3]) if len(sys.argv) > 3 else 0.02
conn = http.client.HTTPConnection(host, int(port), timeout=30)
end = time.monotonic() + duration
next_at = time.monotonic()
while time.monotonic() < end:
    t0 = time.perf_counter()
    try:
        conn.request("GET", "/healthz")
        r = conn.getresponse()
        r.read()
        ok = r.status == 200
    except (OSError, http.client.HTTPException):
        conn.close()
        conn = http.client.HTTPConnection(host, int(port), timeout=30)
        ok = False
    ms = (time.perf_counter() - t0) * 1000
    print(f"{ms:.3f}" if ok else f"fail {ms:.3f}", flush=True)
    next_at += period
    time.sleep(max(0.0, next_at - time.monotonic()))
