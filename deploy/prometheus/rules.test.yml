# Unit tests of rules.yml, on made-up series with the services' metric names and labels:
# `promtool test rules deploy/prometheus/rules.test.yml` (tests/ops_prometheus.rs runs it).
rule_files:
  - rules.yml
evaluation_interval: 15s
tests:
  - name: a stage that stops answering is down after a minute
    interval: 15s
    input_series:
      # Scraped at 0 s and 15 s, down from 30 s on.
      - series: 'up{job="wmwatch-scorer", instance="127.0.0.1:9103"}'
        values: "1 1 0x8"
    alert_rule_test:
      - eval_time: 1m
        alertname: WmwatchStageDown
        exp_alerts: []
      - eval_time: 1m45s
        alertname: WmwatchStageDown
        exp_alerts:
          - exp_labels: { severity: critical, job: wmwatch-scorer, instance: "127.0.0.1:9103" }
            exp_annotations:
              summary: "wmwatch-scorer on 127.0.0.1:9103 is down"
              description: "Prometheus has not scraped 127.0.0.1:9103 for a minute; see `systemctl status wmwatch-scorer` and its journal."

  - name: a robot whose scores stop is stale; one still scored is not
    interval: 15s
    input_series:
      # pusht-0: 10 scores per 15 s until 2 m, none after. pusht-1: scored throughout.
      - series: 'wmwatch_alerter_scores_received_total{job="wmwatch-alerter", instance="127.0.0.1:9104", robot="pusht-0"}'
        values: "0+10x8 80x20"
      - series: 'wmwatch_alerter_scores_received_total{job="wmwatch-alerter", instance="127.0.0.1:9104", robot="pusht-1"}'
        values: "0+10x28"
    alert_rule_test:
      - eval_time: 4m30s
        alertname: WmwatchRobotStale
        exp_alerts: []
      - eval_time: 5m30s
        alertname: WmwatchRobotStale
        exp_alerts:
          - exp_labels: { severity: critical, job: wmwatch-alerter, instance: "127.0.0.1:9104", robot: pusht-0 }
            exp_annotations:
              summary: "pusht-0: no scores for 3 minutes"
              description: "The alerter has received no score of pusht-0 for 3 minutes: the robot, ingest, tokenizer or scorer stopped for it. Unwatched, a failure goes unnoticed."

  - name: a robot with frames and no score at all is not scored
    interval: 15s
    input_series:
      - series: 'wmwatch_ingest_frames_published_total{job="wmwatch-ingest", instance="127.0.0.1:9101", robot="pusht-0"}'
        values: "0+150x20"
      - series: 'wmwatch_ingest_frames_published_total{job="wmwatch-ingest", instance="127.0.0.1:9101", robot="pusht-1"}'
        values: "0+150x20"
      - series: 'wmwatch_alerter_scores_received_total{job="wmwatch-alerter", instance="127.0.0.1:9104", robot="pusht-0"}'
        values: "0+150x20"
    alert_rule_test:
      - eval_time: 3m
        alertname: WmwatchRobotNotScored
        exp_alerts:
          - exp_labels: { severity: critical, robot: pusht-1 }
            exp_annotations:
              summary: "pusht-1: frames are published but not scored"
              description: "Ingest publishes frames of pusht-1 and the alerter receives no score of it: see the tokenizer's and the scorer's drops."

  - name: one dropped frame fires the stage's drop alert
    interval: 15s
    input_series:
      # The counter exists at zero before the first drop (as the services create it).
      - series: 'wmwatch_tokenizer_frames_dropped_total{job="wmwatch-tokenizer", instance="127.0.0.1:9102", robot="pusht-0", reason="no_free_slot"}'
        values: "0 0 0 1x10"
      - series: 'wmwatch_tokenizer_frames_dropped_total{job="wmwatch-tokenizer", instance="127.0.0.1:9102", robot="pusht-0", reason="encoder_error"}'
        values: "0x13"
    alert_rule_test:
      - eval_time: 30s
        alertname: WmwatchTokenizerFramesDropped
        exp_alerts: []
      - eval_time: 1m
        alertname: WmwatchTokenizerFramesDropped
        exp_alerts:
          - exp_labels:
              { severity: warning, job: wmwatch-tokenizer, instance: "127.0.0.1:9102", robot: pusht-0, reason: no_free_slot }
            exp_annotations:
              summary: "pusht-0: the tokenizer drops frames (no_free_slot)"
              description: "Pre-processing, encoder or publishing failures in the tokenizer."

  - name: an active alarm alerts at once
    interval: 15s
    input_series:
      - series: 'wmwatch_alerter_alarm_active{job="wmwatch-alerter", instance="127.0.0.1:9104", robot="pusht-1", score="wm_uncertainty_phase"}'
        values: "0 0 1 1 1 0"
    alert_rule_test:
      - eval_time: 15s
        alertname: WmwatchAlarmActive
        exp_alerts: []
      - eval_time: 45s
        alertname: WmwatchAlarmActive
        exp_alerts:
          - exp_labels:
              { severity: page, job: wmwatch-alerter, instance: "127.0.0.1:9104", robot: pusht-1, score: wm_uncertainty_phase }
            exp_annotations:
              summary: "pusht-1: failure alarm on wm_uncertainty_phase"
              description: "The alerter raised an alarm for pusht-1 (wm_uncertainty_phase above its threshold); `wmwatch alarms --follow` shows it. It clears when the filtered score falls back below the threshold."
      - eval_time: 75s
        alertname: WmwatchAlarmActive
        exp_alerts: []

  - name: the score's margin over its threshold is recorded per robot
    interval: 15s
    input_series:
      - series: 'wmwatch_alerter_filtered_score{job="wmwatch-alerter", instance="127.0.0.1:9104", robot="pusht-0", score="wm_uncertainty_phase"}'
        values: "2"
      - series: 'wmwatch_alerter_threshold{job="wmwatch-alerter", instance="127.0.0.1:9104", score="wm_uncertainty_phase"}'
        values: "1.5"
    promql_expr_test:
      - expr: robot_score:wmwatch_alerter_filtered_score:minus_threshold
        eval_time: 0s
        exp_samples:
          - labels: 'robot_score:wmwatch_alerter_filtered_score:minus_threshold{job="wmwatch-alerter", instance="127.0.0.1:9104", robot="pusht-0", score="wm_uncertainty_phase"}'
            value: 0.5
