#!/usr/bin/env python3
"""One Markdown row per (run, score) from `wmwatch eval` reports: per-mode AUROC and the
Table I weighted total. Usage: scripts/ablation_rows.py SCORE REPORT_DIR..."""
import json
import os
import sys

score = sys.argv[1]
modes = ["friction-half", "friction-zero", "recolor-green", "recolor-orange"]
print(f"| run ({score}) | filter start | " + " | ".join(modes) + " | nominal | failure | weighted |")
print("|---|---|" + "---:|" * (len(modes) + 3))
for d in sys.argv[2:]:
    r = json.load(open(os.path.join(d, "report.json")))
    m = next((m for m in r["methods"] if m["score"] == score), None)
    if m is None:
        continue
    name = os.path.basename(d.rstrip("/")).removesuffix("-report")
    f = lambda x: f"{100 * x['mean']:.1f} ± {100 * x['std']:.1f}"
    au = " | ".join(f"{m['auroc'][k]:.3f}" for k in modes)
    print(f"| {name} | {r.get('filter_start', 'renormalised')} | {au} | {f(m['nominal'])} | {f(m['failure'])} | {f(m['weighted'])} |")
