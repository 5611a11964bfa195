// gRPC graspd.v1.GraspDetector/Detect through server reflection: the client
// needs no .proto. Run: k6 run -e GRASPD_GRPC=host:50051 grpc-detect.js
import grpc from 'k6/net/grpc';
import encoding from 'k6/encoding';
import { check } from 'k6';
import { GRPC, FRAME, RGB, CAMERA, TOP_K, TOKEN, options as opts } from './common.js';

export const options = opts('grpc_req_duration', null);

const client = new grpc.Client();
const request = { camera_id: CAMERA, depth: { data: encoding.b64encode(open(FRAME, 'b')) }, top_k: TOP_K };
if (RGB) {
  request.rgb = { data: encoding.b64encode(open(RGB, 'b')) };
}

export default function () {
  if (__ITER === 0) {
    client.connect(GRPC, { plaintext: !__ENV.GRASPD_TLS, reflect: true, timeout: '30s' });
  }
  const params = { timeout: '30s', metadata: TOKEN ? { authorization: `Bearer ${TOKEN}` } : {} };
  const r = client.invoke(
    'graspd.v1.GraspDetector/Detect',
    request,
    params,
  );
  check(r, {
    'status OK': (x) => x && x.status === grpc.StatusOK,
    'answered by the model': (x) => x && x.message && x.message.modelId !== '',
  });
}

export function teardown() {
  client.close();
}
