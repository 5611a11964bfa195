"""grpcio with client-side round robin over two graspd replicas, one of which
gets SIGTERM under load: the balanced setup that docs/fleet.md describes.

Run by tests/integration/fleet.rs with: REQUEST_FILE ADDR_A ADDR_B HTTP_A HTTP_B PID_A.
REQUEST_FILE holds one encoded graspd.v1.DetectRequest (no generated stubs
needed: bytes in, bytes out). Prints one JSON line and exits non-zero on a
failed request.
"""
import json
import os
import signal
import sys
import threading
import time
import urllib.request

import grpc

req_file, addr_a, addr_b, http_a, http_b, pid_a = sys.argv[1:7]
request = open(req_file, "rb").read()

# The service config a fleet client uses (docs/fleet.md): round robin over
# every address the name resolves to, and UNAVAILABLE retried on another
# replica. A draining replica refuses new work with UNAVAILABLE.
SERVICE_CONFIG = {
    "loadBalancingConfig": [{"round_robin": {}}],
    "methodConfig": [
        {
            "name": [{"service": "graspd.v1.GraspDetector"}],
            "retryPolicy": {
                "maxAttempts": 5,
                "initialBackoff": "0.05s",
                "maxBackoff": "1s",
                "backoffMultiplier": 2,
                "retryableStatusCodes": ["UNAVAILABLE"],
            },
        }
    ],
}
channel = grpc.insecure_channel(
    f"ipv4:{addr_a},{addr_b}",
    options=[
        ("grpc.service_config", json.dumps(SERVICE_CONFIG)),
        ("grpc.enable_retries", 1),
        # Without it grpcio sends "ADDR_A,ADDR_B" as the :authority, which
        # HTTP/2 servers refuse (RST_STREAM PROTOCOL_ERROR); dns:/// targets
        # send their host name instead (docs/fleet.md).
        ("grpc.default_authority", "graspd"),
        # A call is retried only while its request fits the retry buffer
        # (256 KiB by default); a depth frame is over a megabyte.
        ("grpc.per_rpc_retry_buffer_size", 16 << 20),
    ],
)
# As a Kubernetes readiness probe would: no replica gets traffic before its
# /readyz says it is warm.
for http in (http_a, http_b):
    for _ in range(600):
        try:
            if urllib.request.urlopen(f"http://{http}/readyz", timeout=5).status == 200:
                break
        except OSError:
            pass
        time.sleep(0.1)
    else:
        sys.exit(f"replica {http} never became ready")
grpc.channel_ready_future(channel).result(timeout=120)
detect = channel.unary_unary(
    "/graspd.v1.GraspDetector/Detect",
    request_serializer=lambda b: b,
    response_deserializer=lambda b: b,
)


def batches(http):
    """graspd_batch_size_count of one replica's /metrics."""
    text = urllib.request.urlopen(f"http://{http}/metrics", timeout=30).read().decode()
    for line in text.splitlines():
        if line.startswith("graspd_batch_size_count "):
            return float(line.split()[1])
    return 0.0


failures = []


def one():
    try:
        detect(request, timeout=120)
        return True
    except grpc.RpcError as e:
        failures.append(f"{e.code().name}: {e.details()}")
        return False


# Phase 1: both replicas up; round robin spreads sequential calls over both.
for _ in range(12):
    one()
spread = {"a": batches(http_a), "b": batches(http_b)}

# Phase 2: four callers at once; replica A gets SIGTERM after 8 answers and
# the callers go on until 32 more have been answered.
done = 0
lock = threading.Lock()
killed = threading.Event()


def caller():
    global done
    while True:
        with lock:
            if done >= 40:
                return
        ok = one()
        with lock:
            done += 1 if ok else 0
            if done >= 8 and not killed.is_set():
                killed.set()
                os.kill(int(pid_a), signal.SIGTERM)
        if not ok and len(failures) > 20:
            return


threads = [threading.Thread(target=caller) for _ in range(4)]
for t in threads:
    t.start()
for t in threads:
    t.join()
after = batches(http_b)
print(json.dumps({"spread": spread, "answered": done, "b_batches_after": after,
                  "killed": killed.is_set(), "failures": failures}))
sys.exit(1 if failures else 0)
