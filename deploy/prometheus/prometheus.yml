# Scrape every wmwatch process of a host. Ports are the services' metrics_listen defaults.
global:
  scrape_interval: 5s
  evaluation_interval: 15s
# Alerting and recording rules (relative to this file).
rule_files:
  - rules.yml
scrape_configs:
  - job_name: wmwatch-ingest
    static_configs:
      - targets: ["127.0.0.1:9101"]
        labels: { site: "site-a" }
  - job_name: wmwatch-tokenizer
    static_configs:
      - targets: ["127.0.0.1:9102"]
  - job_name: wmwatch-scorer
    static_configs:
      - targets: ["127.0.0.1:9103"]
  - job_name: wmwatch-alerter
    static_configs:
      - targets: ["127.0.0.1:9104"]
  # The clip recorder of a robot host (its ring buffers' and clip folder's bytes, clips written,
  # removed by the disk bound, frames evicted by the memory bound); no rule or panel reads it yet.
  - job_name: wmwatch-recorder
    static_configs:
      - targets: ["127.0.0.1:9105"]
