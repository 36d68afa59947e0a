#!/usr/bin/env python3
"""Per-step differences between two `wmwatch score` files of the same episodes.

    scripts/compare_scores.py BEFORE/scores.json AFTER/scores.json

For each score and measurement, over every step both files hold a value for: the relative
difference |a - b| / max(|a|, |b|, 1e-3) and the absolute one |a - b|, each's median, p99 and
max (the absolute one for scores near 0, such as the phase-normalised one; e.g. the f32 scores of a model
against its bf16 ones, README "Load"). Episodes are matched by id; one missing from AFTER is an
error.
"""
import json, sys

a, b = (json.load(open(p)) for p in sys.argv[1:3])
before = {e["id"]: e["scores"] for e in a["episodes"]}
rel, absolute = {}, {}
for e in b["episodes"]:
    if e["id"] not in before:
        sys.exit(f"{sys.argv[1]}: no episode {e['id']}")
    for name, values in e["scores"].items():
        for p, q in zip(before[e["id"]].get(name, []), values):
            if p is None or q is None:
                continue
            rel.setdefault(name, []).append(abs(p - q) / max(abs(p), abs(q), 1e-3))
            absolute.setdefault(name, []).append(abs(p - q))


def spread(v):
    v.sort()
    return f"median {v[len(v) // 2]:.2e}, p99 {v[int(len(v) * 0.99)]:.2e}, max {v[-1]:.2e}"


for name in sorted(rel):
    print(f"{name}: {len(rel[name])} steps; relative difference {spread(rel[name])}; "
          f"absolute {spread(absolute[name])}")
