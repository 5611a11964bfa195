// k6: a burst of BURST concurrent gRPC Detect calls (one connection per
// virtual user, one call each, a real Cornell RGB-D frame), while a second
// scenario polls /healthz. Run by tools/burst_bench.sh; writes SUMMARY (JSON).
import grpc from 'k6/net/grpc';
import http from 'k6/http';
import encoding from 'k6/encoding';
import { Trend, Counter } from 'k6/metrics';

const GRPC = __ENV.GRPC_ADDR;
const HTTP = __ENV.HTTP_ADDR;
const BURST = parseInt(__ENV.BURST || '128');
const rgb = encoding.b64encode(open(__ENV.RGB, 'b'));
const depth = encoding.b64encode(open(__ENV.DEPTH, 'b'));

const client = new grpc.Client();
client.load([__ENV.PROTO_DIR], 'graspd/v1/graspd.proto');

const okMs = new Trend('detect_ok_ms', true);
const rejectedMs = new Trend('detect_rejected_ms', true);
const healthMs = new Trend('healthz_ms', true);
const ok = new Counter('detect_ok');
const rejected = new Counter('detect_rejected');
const other = new Counter('detect_other');

export const options = {
  scenarios: {
    burst: { executor: 'shared-iterations', vus: BURST, iterations: BURST, maxDuration: '120s', exec: 'burst' },
    health: { executor: 'constant-arrival-rate', rate: 50, timeUnit: '1s', duration: __ENV.HEALTH_FOR || '8s',
              preAllocatedVUs: 4, exec: 'health' },
  },
  summaryTrendStats: ['min', 'med', 'p(90)', 'p(99)', 'max', 'count'],
};

export function burst() {
  client.connect(GRPC, { plaintext: true, timeout: '60s' });
  const req = { camera_id: __ENV.CAMERA || 'cornell', top_k: 5, rgb: { data: rgb }, depth: { data: depth } };
  const t0 = Date.now();
  const res = client.invoke('graspd.v1.GraspDetector/Detect', req, { timeout: '110s' });
  const ms = Date.now() - t0;
  if (res.status === grpc.StatusOK) { ok.add(1); okMs.add(ms); }
  else if (res.status === grpc.StatusResourceExhausted) { rejected.add(1); rejectedMs.add(ms); }
  else { other.add(1); console.error(`status ${res.status}: ${JSON.stringify(res.error)}`); }
  client.close();
}

export function health() {
  const r = http.get(`http://${HTTP}/healthz`);
  if (r.status === 200) healthMs.add(r.timings.duration); else other.add(1);
}

export function handleSummary(data) {
  return { [__ENV.SUMMARY]: JSON.stringify(data.metrics) };
}
