# Alerting rules for graspd. Checked by `promtool check rules` and unit-tested
# by `promtool test rules alerts_test.yml` in cargo test (tests/integration/prometheus.rs).
# Thresholds are starting points: set them from the cell's cycle time.
groups:
  - name: graspd
    rules:
      # Share of requests refused for overload (gRPC RESOURCE_EXHAUSTED, HTTP 429):
      # the batcher's queue or the front door is full. Add capacity or slow the cells.
      - alert: GraspdOverloadRejections
        expr: |
          sum by (instance) (rate(graspd_requests_total{code=~"ResourceExhausted|429"}[5m]))
            / sum by (instance) (rate(graspd_requests_total[5m])) > 0.05
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "graspd {{ $labels.instance }} refuses {{ $value | humanizePercentage }} of requests as overloaded"

      # Detection latency as the cells see it (gRPC Detect, HTTP /v1/detect, OIP infer).
      - alert: GraspdP99LatencyHigh
        expr: |
          histogram_quantile(0.99, sum by (instance, le) (rate(graspd_request_duration_seconds_bucket{method=~"Detect|/v1/detect|ModelInfer|/v2/models/infer"}[5m]))) > 0.5
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "graspd {{ $labels.instance }} p99 detect latency is {{ $value | humanizeDuration }}"

      # Warming up, draining or failed: load balancers send it nothing.
      - alert: GraspdNotReady
        expr: graspd_model_ready == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "graspd {{ $labels.instance }} has not been ready for 2 minutes"

      - alert: GraspdDown
        expr: up{job="graspd"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "graspd {{ $labels.instance }} cannot be scraped"

      # Frames dropped before inference: deadline (queued past the client's
      # deadline), cancelled (the client went away), stale_stream (a newer frame
      # replaced it in latest-frame-wins streaming).
      - alert: GraspdDroppingFrames
        expr: sum by (instance, reason) (rate(graspd_dropped_total[5m])) > 0.1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "graspd {{ $labels.instance }} drops {{ $value | humanize }} frames/s ({{ $labels.reason }})"

      # The network failed or panicked on frames (each answered INTERNAL). Any
      # sustained rate is a bug or a broken device, not load: page.
      - alert: GraspdBackendErrors
        expr: sum by (instance) (rate(graspd_backend_errors_total[5m])) > 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: 'graspd {{ $labels.instance }} network fails on {{ printf "%.2f" $value }} frames/s'
