#!/usr/bin/env python3
"""Mean of each score per episode phase and fault mode, from a `wmwatch eval` scores.json:
where in an episode a score is high, which decides the trajectory statistic (the maximum of the
filtered series). Usage: scripts/pusht_phases.py REPORT/scores.json [SCORE ...]"""
import json
import statistics as st
import sys

PHASES = [(0, 5), (5, 30), (30, 60), (60, 100), (100, 150), (150, 200), (200, 300)]

f = json.load(open(sys.argv[1]))
names = sys.argv[2:] or sorted(f["episodes"][0]["scores"])
modes = sorted({e["fault_mode"] or "nominal" for e in f["episodes"]})
for score in names:
    print(f"{score}: mean per phase (steps)")
    print("  mode            n    " + " ".join(f"{a:>3}-{b:<4}" for a, b in PHASES))
    for mode in modes:
        eps = [e for e in f["episodes"] if (e["fault_mode"] or "nominal") == mode and score in e["scores"]]
        row = []
        for a, b in PHASES:
            v = [x for e in eps for x in e["scores"][score][a:b] if x is not None]
            row.append(f"{st.mean(v):8.4f}" if v else "       -")
        print(f"  {mode:15s} {len(eps):3d} " + " ".join(row))
