#!/usr/bin/env python3
"""Why the deployment detector misses green recolours (docs/pusht/ablation.md, "Pooled
calibration, a conditional guarantee, the scene's jump"): for every recolor-green episode of an
events set, whether the numpy copy of the four-channel detector of
`pusht_detector_floor_screen.py` (floor 0.5, no waiting bin) catches it after the onset, the
largest standardised surprise spike in the 10 steps from the onset, the raw surprise and the
motion bins around the onset, and `latent_motion` from the step before the onset to two after.

    .local/venv/bin/python scripts/pusht_green_misses.py REFERENCE_SCORES EVENTS_SCORES
"""
import os, sys
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pusht_detector_floor_screen as S  # noqa: E402  (reads sys.argv[1:3] on import)

CH = ['stillness', 'wm_surprise:spike', 'wm_surprise:cusum2', 'wm_disagreement:cusum2']
det = S.fit(CH, floor=0.5)
thr = S.calibrate(det, 0.01)
print('thresholds', np.round(thr, 3))
for e in S.FAIL:
    if e['fault_mode'] != 'recolor-green':
        continue
    on = e['fault_onset_step']
    post = [t for t in S.raises(S.stat(det, thr, e)) if t >= on]
    spike = S.chvals(det, e)[1][on:on + 10]
    print(e['id'], on, 'caught' if post else 'MISSED', 'spike max10 %.2f' % np.nanmax(spike),
          'raw surprise', np.round(e['s']['wm_surprise'][on - 2:on + 4], 2).tolist(),
          'bins', e['bin'][on:on + 6].tolist(),
          'latent_motion', np.round(e['s']['latent_motion'][on - 1:on + 3], 3).tolist())
