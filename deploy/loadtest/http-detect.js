// HTTP POST /v1/detect with a JSON body (the frame base64-encoded).
// Run: k6 run -e GRASPD_HTTP=host:8080 http-detect.js
import http from 'k6/http';
import encoding from 'k6/encoding';
import { check } from 'k6';
import { HTTP, FRAME, RGB, CAMERA, TOP_K, authHeaders, options as opts } from './common.js';

export const options = opts('http_req_duration', 'http_req_failed');

const body = JSON.stringify({
  camera_id: CAMERA || undefined,
  depth: encoding.b64encode(open(FRAME, 'b')),
  rgb: RGB ? encoding.b64encode(open(RGB, 'b')) : undefined,
  top_k: TOP_K,
});
const scheme = __ENV.GRASPD_TLS ? 'https' : 'http';

export default function () {
  const headers = Object.assign({ 'content-type': 'application/json' }, authHeaders());
  const r = http.post(`${scheme}://${HTTP}/v1/detect`, body, { headers, timeout: '30s' });
  check(r, {
    'status 200': (x) => x.status === 200,
    'grasps listed': (x) => x.status === 200 && Array.isArray(x.json('grasps')),
  });
}
