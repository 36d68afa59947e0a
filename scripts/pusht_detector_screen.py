#!/usr/bin/env python3
"""Screening of alarm rules that `wmwatch eval` does not run itself (docs/pusht/ablation.md,
"Alarms within a second"): the losers of the deployment-detector search, from files wmwatch
wrote.

    .local/venv/bin/python scripts/pusht_detector_screen.py REFERENCE_SCORES EVENTS_SCORES \
        [--tokens REF_TOKENS.bin REF_IDS.txt EVENT_TOKENS.bin EVENT_IDS.txt]

REFERENCE_SCORES: `wmwatch score` of the model's training data set with `--splits train`
(the standardisation's reference); EVENTS_SCORES: `wmwatch score` of a data set with
calibration and evaluation splits and faults (first evidence in its metadata). The token
files come from `cargo run --release -p wmwatch-model --example token_dump`.

Every rule is calibrated as the deployment detector is: its per-episode maximum over the
calibration nominal episodes, the split-conformal (1 - alpha) quantile, and alarms replayed
through the alerter's state machine (raised above the threshold, cleared after 2 s below).
Rules screened:
  - the paper's triangular filter on one raw score, windows 50, 10, 1;
  - a one-sided CUSUM of a score standardised globally (one mean and std over every
    reference step) or per episode step (the nominal step profile: tied to the clock);
  - the largest per-token z-score of the prediction error, surprise and 5/10-step summed
    residual (token files only).
Prints one table per rule: per mode the alarms before the onset, detections after it (all,
and of the episodes whose fault showed) and the median / p90 delay from the first evidence.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

FPS = 10.0
ALPHA = 0.01
HOLD = 20  # clear after 2 s at 10 fps


def load(path):
    eps = json.loads(Path(path).read_text())["episodes"]
    for e in eps:
        e["s"] = {k: np.array([np.nan if x is None else x for x in v]) for k, v in e["scores"].items()}
    return eps


def conformal_threshold(stats, alpha):
    n = len(stats)
    x = (n + 1) * (1 - alpha)
    k = round(x) if abs(x - round(x)) < 1e-9 else math.ceil(x)
    return np.inf if k > n else np.sort(stats)[k - 1]


def raises(g, thr):
    """The alerter's AlarmState over a series: a new run of exceedances raises an alarm once the
    last one cleared (HOLD steps at or below)."""
    ex = np.asarray(g) > thr
    if not ex.any():
        return []
    d = np.diff(np.concatenate([[0], ex.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    out = [int(starts[0])]
    out += [int(starts[i]) for i in range(1, len(starts)) if starts[i] - ends[i - 1] >= HOLD + 2]
    return out


def tri(x, w):
    x = np.nan_to_num(x, nan=0.0)
    wts = np.arange(w, 0, -1, dtype=float)
    return np.convolve(x, wts)[: len(x)] / wts.sum()


def cusum(u, k):
    c, out = 0.0, np.empty(len(u))
    for i, v in enumerate(np.nan_to_num(u, nan=0.0)):
        c = max(0.0, c + v - k)
        out[i] = c
    return out


def report(eps, rule, title):
    cal = [e for e in eps if e["label"] == "nominal" and e["split"] == "calibration"]
    held = [e for e in eps if e["label"] == "nominal" and e["split"] == "evaluation"]
    thr = conformal_threshold([np.nanmax(rule(e)) for e in cal], ALPHA)
    fa = sum(len(raises(rule(e), thr)) > 0 for e in held)
    print(f"\n{title}: threshold {thr:.4g}; held-out nominal with an alarm {fa} of {len(held)} ({100 * fa / max(len(held), 1):.2f} %)")
    print(f"  {'mode':<16}{'n':>4}{'before onset %':>16}{'detected %':>12}{'of evidenced %':>16}{'median s':>10}{'p90 s':>8}")
    modes = sorted({e["fault_mode"] for e in eps if e["label"] == "failure"})
    for m in modes:
        fe = [e for e in eps if e["fault_mode"] == m]
        pre = det = det_ev = n_ev = 0
        delays = []
        for e in fe:
            onset, ev = e.get("fault_onset_step") or 0, e.get("first_evidence_step")
            r = raises(rule(e), thr)
            pre += any(t < onset for t in r)
            first = next((t for t in r if t >= onset), None)
            n_ev += ev is not None
            if first is not None:
                det += 1
                if ev is not None:
                    det_ev += 1
                    delays.append((first - ev) / FPS)
        d = np.array(delays) if delays else np.array([np.nan])
        print(
            f"  {m:<16}{len(fe):>4}{100 * pre / len(fe):>16.1f}{100 * det / len(fe):>12.1f}"
            f"{100 * det_ev / max(n_ev, 1):>16.1f}{np.median(d):>10.1f}{np.percentile(d, 90):>8.1f}"
        )


def main():
    ref, eps = load(sys.argv[1]), load(sys.argv[2])
    ref = [e for e in ref if e["split"] == "train" and e["label"] == "nominal"]
    names = ["wm_surprise", "wm_prediction_error", "wm_uncertainty", "wm_disagreement"]
    for n in names:
        for w in (50, 10, 1):
            report(eps, lambda e, n=n, w=w: tri(e["s"][n], w), f"paper rule: {n}, triangular filter of {w}")
    g = {n: (np.nanmean(np.concatenate([e["s"][n] for e in ref])), np.nanstd(np.concatenate([e["s"][n] for e in ref]))) for n in names}
    prof = {}
    for n in names:
        a = np.array([e["s"][n] for e in ref])
        sd = np.nanstd(a, 0)
        prof[n] = (np.nanmean(a, 0), np.maximum(sd, 0.1 * np.nanmedian(sd)))
    for k in (0.5, 1.0, 2.0):
        for n in ("wm_surprise", "wm_prediction_error"):
            report(eps, lambda e, n=n, k=k: cusum((e["s"][n] - g[n][0]) / g[n][1], k), f"CUSUM (drift {k}) of {n}, global standardisation")
            def phase(e, n=n, k=k):
                m, sd = prof[n]
                x = e["s"][n]
                return cusum((x - m[: len(x)]) / sd[: len(x)], k)
            report(eps, phase, f"CUSUM (drift {k}) of {n}, standardised per episode step (clock)")
    if "--tokens" in sys.argv:
        i = sys.argv.index("--tokens")
        rt, rids, et, eids = sys.argv[i + 1 : i + 5]
        nt = 16
        rtok = np.fromfile(rt, "<f4").reshape(-1, 300, 4, nt)
        etok = np.fromfile(et, "<f4").reshape(-1, 300, 4, nt)
        mu, sd = np.nanmean(rtok, axis=(0, 1)), np.nanstd(rtok, axis=(0, 1))
        by_id = {e["id"]: e for e in eps}
        sub = []
        for j, id in enumerate(Path(eids).read_text().split()):
            e = dict(by_id[id])
            e["tok"] = etok[j]
            sub.append(e)
        for m, what in enumerate(["prediction error", "surprise", "5-step summed residual", "10-step summed residual"]):
            report(sub, lambda e, m=m: np.nan_to_num(np.nanmax((e["tok"][:, m, :] - mu[m]) / sd[m], axis=1), nan=0.0), f"largest per-token z of the {what}")


if __name__ == "__main__":
    main()
