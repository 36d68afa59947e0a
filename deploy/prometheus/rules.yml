# Recording and alerting rules for wmwatch, loaded by prometheus.yml (`rule_files`).
#
# Every metric named here is one the services export: tests/ops_prometheus.rs runs
# `promtool check rules` on this file and checks its metric names against the /metrics pages of
# running services. The jobs are prometheus.yml's: wmwatch-ingest, wmwatch-tokenizer,
# wmwatch-scorer, wmwatch-alerter. Drop and alarm counters exist at zero from a robot's first
# sample on, so a `rate()` sees the first drop or alarm.
groups:
  - name: wmwatch-recording
    rules:
      # Each stage's throughput per robot: frames in, latents out, scores out, scores taken in.
      - record: robot:wmwatch_ingest_frames_published:rate1m
        expr: sum by (job, instance, robot) (rate(wmwatch_ingest_frames_published_total[1m]))
      - record: robot:wmwatch_tokenizer_frames_encoded:rate1m
        expr: sum by (job, instance, robot) (rate(wmwatch_tokenizer_frames_encoded_total[1m]))
      - record: robot:wmwatch_scorer_scores_published:rate1m
        expr: sum by (job, instance, robot) (rate(wmwatch_scorer_scores_published_total[1m]))
      - record: robot:wmwatch_alerter_scores_received:rate1m
        expr: sum by (job, instance, robot) (rate(wmwatch_alerter_scores_received_total[1m]))

      # Latency quantiles per stage. The tokenizer's breakdown is per pipeline stage
      # (frame_hop, batch_wait, preprocess, encode, publish, capture_to_latent).
      - record: stage:wmwatch_tokenizer_stage_seconds:p50_1m
        expr: histogram_quantile(0.5, sum by (job, instance, stage, le) (rate(wmwatch_tokenizer_stage_seconds_bucket[1m])))
      - record: stage:wmwatch_tokenizer_stage_seconds:p99_1m
        expr: histogram_quantile(0.99, sum by (job, instance, stage, le) (rate(wmwatch_tokenizer_stage_seconds_bucket[1m])))
      - record: job:wmwatch_ingest_fill_seconds:p99_1m
        expr: histogram_quantile(0.99, sum by (job, instance, le) (rate(wmwatch_ingest_fill_seconds_bucket[1m])))
      - record: job:wmwatch_scorer_forward_seconds:p99_1m
        expr: histogram_quantile(0.99, sum by (job, instance, le) (rate(wmwatch_scorer_forward_seconds_bucket[1m])))
      - record: job:wmwatch_scorer_capture_to_score_seconds:p50_1m
        expr: histogram_quantile(0.5, sum by (job, instance, le) (rate(wmwatch_scorer_capture_to_score_seconds_bucket[1m])))
      - record: job:wmwatch_scorer_capture_to_score_seconds:p99_1m
        expr: histogram_quantile(0.99, sum by (job, instance, le) (rate(wmwatch_scorer_capture_to_score_seconds_bucket[1m])))
      # Alarms are rare: a longer window.
      - record: job:wmwatch_alerter_capture_to_alarm_seconds:p99_5m
        expr: histogram_quantile(0.99, sum by (job, instance, le) (rate(wmwatch_alerter_capture_to_alarm_seconds_bucket[5m])))

      # How far each robot's filtered score is above (> 0) or below its score's threshold.
      - record: robot_score:wmwatch_alerter_filtered_score:minus_threshold
        expr: wmwatch_alerter_filtered_score - on (job, instance, score) group_left () wmwatch_alerter_threshold

  - name: wmwatch-alerts
    rules:
      # A stage Prometheus cannot scrape: crashed, restarting in a loop, or unreachable.
      - alert: WmwatchStageDown
        expr: up{job=~"wmwatch-.+"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.job }} on {{ $labels.instance }} is down"
          description: "Prometheus has not scraped {{ $labels.instance }} for a minute; see `systemctl status {{ $labels.job }}` and its journal."

      # A robot the alerter has scored before and hears nothing from now. The alerter's own
      # stale alarm (`stale_after_s`) is faster; this one fires also when the alerter is the
      # part that stopped taking scores in.
      - alert: WmwatchRobotStale
        expr: rate(wmwatch_alerter_scores_received_total[2m]) == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.robot }}: no scores for 3 minutes"
          description: "The alerter has received no score of {{ $labels.robot }} for 3 minutes: the robot, ingest, tokenizer or scorer stopped for it. Unwatched, a failure goes unnoticed."

      # A robot whose frames come in but whose scores never reach the alerter (not even once,
      # which WmwatchRobotStale cannot see).
      - alert: WmwatchRobotNotScored
        expr: |
          sum by (robot) (rate(wmwatch_ingest_frames_published_total[2m])) > 0
          unless sum by (robot) (rate(wmwatch_alerter_scores_received_total[2m])) > 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.robot }}: frames are published but not scored"
          description: "Ingest publishes frames of {{ $labels.robot }} and the alerter receives no score of it: see the tokenizer's and the scorer's drops."

      # An alarm: a robot's filtered score is above its conformal threshold.
      - alert: WmwatchAlarmActive
        expr: wmwatch_alerter_alarm_active == 1
        labels:
          severity: page
        annotations:
          summary: "{{ $labels.robot }}: failure alarm on {{ $labels.score }}"
          description: "The alerter raised an alarm for {{ $labels.robot }} ({{ $labels.score }} above its threshold); `wmwatch alarms --follow` shows it. It clears when the filtered score falls back below the threshold."

      # Drops: any frame, latent or score lost or refused on the way, per stage.
      - alert: WmwatchIngestFramesDropped
        expr: rate(wmwatch_ingest_frames_dropped_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: ingest drops frames ({{ $labels.reason }})"
          description: "source_behind: the source missed its schedule; no_free_slot: every shared-memory slot is loaned (a slow tokenizer); others: bad input or a failed send."
      - alert: WmwatchTokenizerFramesLost
        expr: rate(wmwatch_tokenizer_in_frames_dropped_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: the tokenizer loses frames ({{ $labels.reason }})"
          description: "overflow: frames overwritten in shared memory before the tokenizer read them (it falls behind); others: malformed frames."
      - alert: WmwatchTokenizerFramesDropped
        expr: rate(wmwatch_tokenizer_frames_dropped_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: the tokenizer drops frames ({{ $labels.reason }})"
          description: "Pre-processing, encoder or publishing failures in the tokenizer."
      - alert: WmwatchScorerLatentsLost
        expr: rate(wmwatch_scorer_in_latents_dropped_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: the scorer loses latents ({{ $labels.reason }})"
          description: "overflow: latents overwritten in shared memory before the scorer read them (it falls behind); others: malformed latents."
      - alert: WmwatchScorerLatentsDropped
        expr: rate(wmwatch_scorer_latents_dropped_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: the scorer drops latents ({{ $labels.reason }})"
          description: "encoder_mismatch or shape_mismatch: the tokenizer runs another encoder than the model's; score_error: the world model failed on a step."
      # Only a scorer with --baseline methods exports this counter.
      - alert: WmwatchScorerBaselineErrors
        expr: rate(wmwatch_scorer_baseline_errors_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: baseline {{ $labels.reason }} fails"
          description: "A baseline method failed to score steps of {{ $labels.robot }}; the steps' other scores still go out."
      - alert: WmwatchAlerterJournalErrors
        expr: rate(wmwatch_alerter_journal_errors_total[5m]) > 0
        labels:
          severity: critical
        annotations:
          summary: "the alerter on {{ $labels.instance }} cannot write alarms to its journal"
          description: "Alarms still go out (marked journaled: false) and stay in the history in memory, but a restart of the alerter loses them: free space on the journal's disk (StateDirectory /var/lib/wmwatch)."
      - alert: WmwatchAlerterScoresDropped
        expr: rate(wmwatch_alerter_scores_dropped_total[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.robot }}: the alerter refuses scores ({{ $labels.reason }})"
          description: "`model_mismatch`: the scorer runs other weights than the thresholds were calibrated on; `key_mismatch`: a score put under another robot's key; `too_many_robots` (robot _overflow): more robots than max_robots; not a score message: `too_short`, `bad_magic`, `unsupported_version`, `wrong_kind`, `reserved`, `malformed_body`, `trailing_bytes`, `invalid`."
