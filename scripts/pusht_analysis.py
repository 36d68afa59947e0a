#!/usr/bin/env python3
"""The figures behind the README's Push-T diagnosis, from files wmwatch wrote.

1. The latent MSE of predicting "no change" (z_{t+1} = z_t) over the val split, in the model's
   standardised units (the model card's latent_mean/latent_std): the bar the world model's
   validation latent MSE is compared with.
2. From an eval report's scores.json, per fault mode: the mean WM uncertainty over steps 0-29,
   30-59 and 200-299, and the median trajectory statistic (maximum of the causal triangular
   filter of window 50, renormalised over the samples that exist at an episode's start, as in
   crates/ml/conformal).

    .local/venv/bin/python scripts/pusht_analysis.py out/pusht out/pusht-cache out/pusht-model \
        out/pusht-report/scores.json

Reads the latent cache format of crates/data/dataset/src/latent_cache.rs. Needs numpy (in the
venv that scripts/setup makes).
"""

import json
import struct
import sys
from pathlib import Path

import numpy as np

WINDOW = 50


def cached_latents(cache: Path, episode: str) -> np.ndarray:
    """An episode's latents [S, V*C, h, w] from its cache file."""
    raw = (cache / f"{episode}.latents").read_bytes()
    if raw[:8] != b"WMWLATC1":
        sys.exit(f"{cache / episode}.latents: not a wmwatch latent cache file")
    n = struct.unpack("<Q", raw[8:16])[0]
    header = json.loads(raw[16 : 16 + n])
    offset = (16 + n + 63) // 64 * 64
    c, h, w = header["encoder"]["latent"]
    steps, views = header["steps"], header["views"]
    return np.frombuffer(raw, np.float32, steps * views * c * h * w, offset).reshape(steps, views * c, h, w)


def triangular_max(x: np.ndarray) -> float:
    weights = np.arange(WINDOW, 0, -1, dtype=float)
    best = -np.inf
    for t in range(len(x)):
        seg = x[max(0, t - WINDOW + 1) : t + 1][::-1]
        w = weights[: len(seg)]
        best = max(best, float((seg * w).sum() / w.sum()))
    return best


def main() -> None:
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    dataset, cache, model, scores = (Path(a) for a in sys.argv[1:])
    manifest = json.loads((dataset / "manifest.json").read_text())
    config = json.loads((model / "model.json").read_text())["config"]
    mean = np.array(config["latent_mean"], np.float32)[None, :, None, None]
    std = np.array(config["latent_std"], np.float32)[None, :, None, None]
    total, count = 0.0, 0
    for e in manifest["episodes"]:
        if e["split"] == "val":
            z = (cached_latents(cache, e["id"]) - mean) / std
            d = z[1:] - z[:-1]
            total += float((d.astype(np.float64) ** 2).sum())
            count += d.size
    print(f"val split: latent MSE of predicting no change {total / count:.4f} (standardised units)")

    report = json.loads(scores.read_text())
    groups: dict[str, list[np.ndarray]] = {}
    for e in report["episodes"]:
        if e["split"] != "evaluation":
            continue
        key = e["fault_mode"] if e["label"] == "failure" else "nominal"
        u = np.array([np.nan if v is None else v for v in e["scores"]["wm_uncertainty"]], float)
        groups.setdefault(key, []).append(u)
    print("WM uncertainty, evaluation split: mean over steps, and the median trajectory statistic")
    print(f"{'mode':16} {'0-29':>7} {'30-59':>7} {'200-299':>8} {'statistic':>10}")
    for key in sorted(groups, key=lambda k: (k != "nominal", k)):
        series = groups[key]
        m = np.nanmean(np.stack(series), axis=0)
        stat = np.median([triangular_max(s[~np.isnan(s)]) for s in series])
        print(f"{key:16} {np.nanmean(m[0:30]):7.3f} {np.nanmean(m[30:60]):7.3f} {np.nanmean(m[200:]):8.3f} {stat:10.3f}")


if __name__ == "__main__":
    main()
