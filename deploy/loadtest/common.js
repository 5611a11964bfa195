// Shared settings of graspd's k6 scripts: where the server is, which frame to
// send, how hard to push, and the pass/fail thresholds. Every value can be set
// with k6's -e NAME=value (or the environment).

export const HTTP = __ENV.GRASPD_HTTP || '127.0.0.1:8080';
export const GRPC = __ENV.GRASPD_GRPC || '127.0.0.1:50051';
// A depth image as Detect accepts it (TIFF float metres or 16-bit PNG).
export const FRAME = __ENV.GRASPD_FRAME || '../../../shared/data/cornell/01/pcd0100d.tiff';
// Optional colour image sent with it (RGB-D networks need one).
export const RGB = __ENV.GRASPD_RGB || '';
export const CAMERA = __ENV.GRASPD_CAMERA || '';
export const TOP_K = parseInt(__ENV.GRASPD_TOP_K || '5');
export const TOKEN = __ENV.GRASPD_TOKEN || '';
const P95_MS = __ENV.GRASPD_P95_MS || '2000';
const MAX_ERROR_RATE = __ENV.GRASPD_MAX_ERROR_RATE || '0.01';

// A closed loop of VUS clients, each sending its next frame when the last is
// answered: GRASPD_ITERATIONS in all if set (a bounded smoke), else for
// GRASPD_DURATION.
export function options(durationMetric, failedMetric) {
  const vus = parseInt(__ENV.GRASPD_VUS || '4');
  const scenario = __ENV.GRASPD_ITERATIONS
    ? { executor: 'shared-iterations', vus, iterations: parseInt(__ENV.GRASPD_ITERATIONS), maxDuration: __ENV.GRASPD_MAX_DURATION || '5m' }
    : { executor: 'constant-vus', vus, duration: __ENV.GRASPD_DURATION || '30s' };
  const thresholds = {
    checks: [`rate>${1 - parseFloat(MAX_ERROR_RATE)}`],
  };
  thresholds[durationMetric] = [`p(95)<${P95_MS}`];
  if (failedMetric) {
    thresholds[failedMetric] = [`rate<${MAX_ERROR_RATE}`];
  }
  return {
    scenarios: { detect: scenario },
    thresholds,
    summaryTrendStats: ['avg', 'min', 'med', 'p(90)', 'p(95)', 'p(99)', 'max'],
  };
}

export function authHeaders() {
  return TOKEN ? { authorization: `Bearer ${TOKEN}` } : {};
}
