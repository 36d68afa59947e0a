#!/usr/bin/env python3
"""Per-mode AUROC and Table I accuracy of two `wmwatch eval` reports, side by side.

    scripts/compare_reports.py BEFORE/report.json AFTER/report.json

One line per score: the weighted accuracy (the paper's, in %) and each mode's AUROC before -> after
(change); last, each score's smallest change over the modes (its largest fall, where negative).
"""
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
ma = {m["score"]: m for m in a["methods"]}; mb = {m["score"]: m for m in b["methods"]}
worst = {}
for s in ma:
    if s not in mb: continue
    row = []
    for mode, x in ma[s]["auroc"].items():
        y = mb[s]["auroc"].get(mode)
        if y is None: continue
        row.append(f"{mode} {x:.3f}->{y:.3f} ({y-x:+.3f})")
        worst[s] = min(worst.get(s, 1), y - x)
    wa, wb = ma[s]["weighted"]["mean"], mb[s]["weighted"]["mean"]
    print(f"{s}: weighted {100*wa:.1f}->{100*wb:.1f} | " + "; ".join(row))
print("worst AUROC change per score:", {k: round(v, 3) for k, v in worst.items()})
