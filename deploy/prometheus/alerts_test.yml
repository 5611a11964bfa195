# `promtool test rules alerts_test.yml`: each alert fires on a series that
# should trip it and stays quiet on one that should not.
rule_files:
  - alerts.yml
evaluation_interval: 1m
tests:
  - interval: 1m
    input_series:
      # 10 % of requests refused as overloaded on a, none on b.
      - series: 'graspd_requests_total{instance="a",protocol="grpc",method="Detect",code="Ok"}'
        values: '0+90x20'
      - series: 'graspd_requests_total{instance="a",protocol="grpc",method="Detect",code="ResourceExhausted"}'
        values: '0+10x20'
      - series: 'graspd_requests_total{instance="b",protocol="http",method="/v1/detect",code="200"}'
        values: '0+100x20'
      # a answers everything in 1-2 s, b in under 5 ms.
      - series: 'graspd_request_duration_seconds_bucket{instance="a",protocol="grpc",method="Detect",code="Ok",le="0.005"}'
        values: '0x20'
      - series: 'graspd_request_duration_seconds_bucket{instance="a",protocol="grpc",method="Detect",code="Ok",le="2"}'
        values: '0+90x20'
      - series: 'graspd_request_duration_seconds_bucket{instance="a",protocol="grpc",method="Detect",code="Ok",le="+Inf"}'
        values: '0+90x20'
      - series: 'graspd_request_duration_seconds_bucket{instance="b",protocol="http",method="/v1/detect",code="200",le="0.005"}'
        values: '0+100x20'
      - series: 'graspd_request_duration_seconds_bucket{instance="b",protocol="http",method="/v1/detect",code="200",le="+Inf"}'
        values: '0+100x20'
      - series: 'graspd_model_ready{instance="a"}'
        values: '0x5'
      - series: 'graspd_model_ready{instance="b"}'
        values: '1x5'
      - series: 'up{job="graspd",instance="a"}'
        values: '0x5'
      - series: 'graspd_dropped_total{instance="a",reason="deadline"}'
        values: '0+60x20'
      - series: 'graspd_dropped_total{instance="b",reason="cancelled"}'
        values: '0+1x20'
      # a's network fails on 30 frames a minute; b's never.
      - series: 'graspd_backend_errors_total{instance="a"}'
        values: '0+30x20'
      - series: 'graspd_backend_errors_total{instance="b"}'
        values: '0x20'
    alert_rule_test:
      - eval_time: 10m
        alertname: GraspdOverloadRejections
        exp_alerts:
          - exp_labels: { severity: warning, instance: a }
            exp_annotations:
              summary: "graspd a refuses 10% of requests as overloaded"
      - eval_time: 15m
        alertname: GraspdP99LatencyHigh
        exp_alerts:
          - exp_labels: { severity: warning, instance: a }
            exp_annotations:
              summary: "graspd a p99 detect latency is 1.98s"
      - eval_time: 4m
        alertname: GraspdNotReady
        exp_alerts:
          - exp_labels: { severity: critical, instance: a }
            exp_annotations:
              summary: "graspd a has not been ready for 2 minutes"
      - eval_time: 4m
        alertname: GraspdDown
        exp_alerts:
          - exp_labels: { severity: critical, job: graspd, instance: a }
            exp_annotations:
              summary: "graspd a cannot be scraped"
      - eval_time: 15m
        alertname: GraspdDroppingFrames
        exp_alerts:
          - exp_labels: { severity: warning, instance: a, reason: deadline }
            exp_annotations:
              summary: "graspd a drops 1 frames/s (deadline)"
      - eval_time: 10m
        alertname: GraspdBackendErrors
        exp_alerts:
          - exp_labels: { severity: critical, instance: a }
            exp_annotations:
              summary: "graspd a network fails on 0.50 frames/s"
