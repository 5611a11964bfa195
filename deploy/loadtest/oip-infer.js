// Open Inference Protocol REST infer with the binary tensor data extension, as
// tritonclient sends it: a JSON header, then the frame as one BYTES element
// (4-byte little-endian length, then the file). Run:
// k6 run -e GRASPD_HTTP=host:8080 oip-infer.js
import http from 'k6/http';
import { check } from 'k6';
import { HTTP, FRAME, CAMERA, TOP_K, authHeaders, options as opts } from './common.js';

export const options = opts('http_req_duration', 'http_req_failed');

const file = new Uint8Array(open(FRAME, 'b'));
const parameters = { top_k: TOP_K };
if (CAMERA) {
  parameters.camera_id = CAMERA;
}
const header = JSON.stringify({
  inputs: [{ name: 'DEPTH_ENCODED', datatype: 'BYTES', shape: [1], parameters: { binary_data_size: file.length + 4 } }],
  outputs: [{ name: 'GRASPS' }, { name: 'GRASP_COUNT' }],
  parameters,
});

function requestBody() {
  const head = new Uint8Array(header.length);
  for (let i = 0; i < header.length; i++) {
    head[i] = header.charCodeAt(i); // the header is ASCII
  }
  const out = new Uint8Array(head.length + 4 + file.length);
  out.set(head, 0);
  new DataView(out.buffer).setUint32(head.length, file.length, true);
  out.set(file, head.length + 4);
  return out.buffer;
}

const body = requestBody();
const model = __ENV.GRASPD_MODEL || 'graspd';
const scheme = __ENV.GRASPD_TLS ? 'https' : 'http';

export default function () {
  const headers = Object.assign(
    { 'content-type': 'application/octet-stream', 'inference-header-content-length': `${header.length}` },
    authHeaders(),
  );
  const r = http.post(`${scheme}://${HTTP}/v2/models/${model}/infer`, body, { headers, timeout: '30s' });
  check(r, {
    'status 200': (x) => x.status === 200,
    'GRASPS answered': (x) => x.status === 200 && x.json('outputs.0.name') === 'GRASPS',
  });
}
