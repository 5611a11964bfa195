# A scrape job for graspd (the alert rules above name job="graspd"). On
# Kubernetes, deploy/k8s's pods carry prometheus.io annotations instead.
global:
  scrape_interval: 15s
rule_files:
  - alerts.yml
scrape_configs:
  - job_name: graspd
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:8080"]
