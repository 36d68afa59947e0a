#!/usr/bin/env python3
"""Screen the open-loop rollout error as a friction detector (issue 22, ablation "s10").

Reads the `rollout_dump` example's output (raw f32 `[episodes, steps, K]`, in the order of its
IDS file) and the events set's scores file (for each episode's split, fault, onset, first
evidence and agent motion). For each rollout horizon j and each rule, one conformal threshold
on the calibration split's nominal episodes (the largest of their per-episode maxima: alpha
1 / (n + 1)), then: held-out nominal episodes with an alarm, and friction-half / friction-zero
episodes detected at or after the onset (of those with evidence) with the median delay from the
first evidence.

Rules: the raw error (`raw`), the error standardised per agent-motion bin (five bins fitted on
the calibration episodes: exactly still, then the quartiles of the moving steps; median and
(p99 - median) / 2.326), as a spike (`ctx`) and in a one-sided CUSUM of drift 1 and 2.

    .local/venv/bin/python scripts/pusht_rollout_screen.py IDS.txt ROLL.bin K SCORES.json
"""

import json
import sys

import numpy as np


def main():
    ids_file, roll_file, k, scores_file = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    ids = [line.strip() for line in open(ids_file) if line.strip()]
    eps = {e["id"]: e for e in json.load(open(scores_file))["episodes"]}
    steps = len(eps[ids[0]]["scores"]["agent_motion"])
    roll = np.fromfile(roll_file, dtype="<f4").reshape(len(ids), steps, k)
    meta = [eps[i] for i in ids]
    motion = np.array([[np.nan if v is None else v for v in e["scores"]["agent_motion"]] for e in meta], dtype=float)
    cal = [i for i, e in enumerate(meta) if e["split"] == "calibration" and e["fault_mode"] == "none"]
    held = [i for i, e in enumerate(meta) if e["split"] == "evaluation" and e["fault_mode"] == "none"]
    faults = {m: [i for i, e in enumerate(meta) if e["fault_mode"] == m] for m in ("friction-half", "friction-zero")}
    # Motion bins from the calibration episodes' steps.
    mv = motion[cal].ravel()
    mv = mv[np.isfinite(mv)]
    moving = mv[mv > 0]
    edges = np.quantile(moving, [0.25, 0.5, 0.75])

    def bin_of(m):
        b = np.where(~np.isfinite(m) | (m <= 0), 0, 1 + np.searchsorted(edges, m))
        return b

    bins = bin_of(motion)
    print(f"{len(cal)} calibration, {len(held)} held-out nominal; " + ", ".join(f"{m} {len(v)}" for m, v in faults.items()))
    print("| horizon | rule | held-out FA | friction-half | friction-zero |")
    print("|---:|---|---:|---:|---:|")
    for j in range(k):
        x = roll[:, :, j].astype(float)
        # Standardised per motion bin on the calibration steps.
        z = np.full_like(x, np.nan)
        for b in range(5):
            sel = np.zeros_like(x, dtype=bool)
            sel[cal] = True
            vals = x[sel & (bins == b)]
            vals = vals[np.isfinite(vals)]
            if len(vals) < 100:
                continue
            med, p99 = np.median(vals), np.quantile(vals, 0.99)
            scale = max((p99 - med) / 2.326, 1e-9)
            m = bins == b
            z[m] = (x[m] - med) / scale
        rules = {"raw": x, "ctx": z}
        for drift in (1.0, 2.0):
            c = np.zeros_like(z)
            acc = np.zeros(z.shape[0])
            for t in range(z.shape[1]):
                v = np.nan_to_num(z[:, t], nan=0.0)
                acc = np.maximum(0.0, acc + v - drift)
                c[:, t] = acc
            rules[f"ctx cusum{drift:g}"] = c
        for name, s in rules.items():
            s = np.nan_to_num(s, nan=-np.inf)
            thr = s[cal].max(axis=1).max()
            fa = (s[held].max(axis=1) > thr).mean()
            cells = []
            for mode, idx in faults.items():
                det, delays, evid = 0, [], 0
                for i in idx:
                    e = meta[i]
                    onset, ev = e["fault_onset_step"], e.get("first_evidence_step")
                    if ev is None:
                        continue
                    evid += 1
                    if (s[i, :onset] > thr).any():
                        continue
                    hit = np.nonzero(s[i, onset:] > thr)[0]
                    if len(hit):
                        det += 1
                        delays.append((onset + hit[0] - ev) / e["fps"])
                med = f" · {np.median(delays):.1f} s" if delays else ""
                cells.append(f"{100 * det / max(evid, 1):.1f} %{med}")
            print(f"| {j + 1} | {name} | {100 * fa:.1f} % | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
