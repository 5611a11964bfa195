// k6: a burst of BURST concurrent HTTP POST /v1/detect calls (one connection
// per virtual user, one call each), the frame as a multipart body that every
// VU builds once in its init code, so a call costs k6 no per-call encoding
// (unlike gRPC, whose JSON-to-protobuf marshalling of the frame runs in
// k6's JavaScript on every call). Run by tools/burst_bench.sh; writes SUMMARY.
import http from 'k6/http';
import { Trend, Counter } from 'k6/metrics';

const HTTP = __ENV.HTTP_ADDR;
const BURST = parseInt(__ENV.BURST || '128');
const BOUNDARY = 'graspd-k6-burst-5d21';

function bytes(s) {
  const out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}

function multipart(parts) {
  const chunks = [];
  for (const [name, value, file] of parts) {
    const head = file
      ? `--${BOUNDARY}\r\nContent-Disposition: form-data; name="${name}"; filename="${name}"\r\n` +
        'Content-Type: application/octet-stream\r\n\r\n'
      : `--${BOUNDARY}\r\nContent-Disposition: form-data; name="${name}"\r\n\r\n`;
    chunks.push(bytes(head), file ? new Uint8Array(value) : bytes(value), bytes('\r\n'));
  }
  chunks.push(bytes(`--${BOUNDARY}--\r\n`));
  const body = new Uint8Array(chunks.reduce((n, c) => n + c.length, 0));
  let at = 0;
  for (const c of chunks) { body.set(c, at); at += c.length; }
  return body.buffer;
}

const body = multipart([
  ['camera_id', __ENV.CAMERA || 'cornell', false],
  ['top_k', '5', false],
  ['rgb', open(__ENV.RGB, 'b'), true],
  ['depth', open(__ENV.DEPTH, 'b'), true],
]);

const okMs = new Trend('detect_ok_ms', true);
const rejectedMs = new Trend('detect_rejected_ms', true);
const ok = new Counter('detect_ok');
const rejected = new Counter('detect_rejected');
const other = new Counter('detect_other');

export const options = {
  scenarios: {
    burst: { executor: 'shared-iterations', vus: BURST, iterations: BURST, maxDuration: '120s' },
  },
  summaryTrendStats: ['min', 'med', 'p(90)', 'p(99)', 'max', 'count'],
};

export default function () {
  const t0 = Date.now();
  const r = http.post(`http://${HTTP}/v1/detect`, body, {
    headers: { 'content-type': `multipart/form-data; boundary=${BOUNDARY}` },
    timeout: '110s',
  });
  const ms = Date.now() - t0;
  if (r.status === 200) { ok.add(1); okMs.add(ms); }
  else if (r.status === 429) { rejected.add(1); rejectedMs.add(ms); }
  else { other.add(1); console.error(`status ${r.status} ${r.error || ''}: ${String(r.body).slice(0, 200)}`); }
}

export function handleSummary(data) {
  return { [__ENV.SUMMARY]: JSON.stringify(data.metrics) };
}
