"""Reference SPARC values pinned by crates/ml/baselines/src/sparc.rs's tests.

`sparc` is the authors' reference implementation (Balasubramanian et al. 2015, the `sparc`
function of their public SPARC code), copied verbatim. `sparc_capped` is the same with the
cut-off frequency capped at the Nyquist frequency, as wmwatch computes it (the reference
function would otherwise take the spectrum's mirrored half when fs < 2 fc, as at 10 fps).

Run: python3 sparc_reference.py   (numpy 2.x)
"""
import numpy as np


def sparc(movement, fs, padlevel=4, fc=10.0, amp_th=0.05):
    # Number of zeros to be padded.
    nfft = int(pow(2, np.ceil(np.log2(len(movement))) + padlevel))
    # Frequency
    f = np.arange(0, fs, fs / nfft)
    # Normalized magnitude spectrum
    Mf = abs(np.fft.fft(movement, nfft))
    Mf = Mf / max(Mf)
    # Indices to choose only the spectrum within the given cut off frequency Fc.
    fc_inx = ((f <= fc) * 1).nonzero()
    f_sel = f[fc_inx]
    Mf_sel = Mf[fc_inx]
    # Choose the amplitude threshold based cut off frequency.
    inx = ((Mf_sel >= amp_th) * 1).nonzero()[0]
    fc_inx = range(inx[0], inx[-1] + 1)
    f_sel = f_sel[fc_inx]
    Mf_sel = Mf_sel[fc_inx]
    # Calculate arc length
    new_sal = -sum(np.sqrt(pow(np.diff(f_sel) / (f_sel[-1] - f_sel[0]), 2) + pow(np.diff(Mf_sel), 2)))
    return new_sal, (f, Mf), (f_sel, Mf_sel)


def sparc_capped(movement, fs, padlevel=4, fc=10.0, amp_th=0.05):
    return sparc(movement, fs, padlevel, min(fc, fs / 2), amp_th)


def bell(t, centre, width):
    return np.exp(-0.5 * ((t - centre) / width) ** 2)


# 1 s at 100 Hz: one smooth bell, and the same bell with an 8 Hz tremor.
t = np.arange(100) / 100.0
smooth = bell(t, 0.5, 0.12)
jerky = smooth * (1.0 + 0.4 * np.sin(2 * np.pi * 8.0 * t))
print("smooth 100 Hz", repr(sparc(smooth, 100.0)[0]))
print("jerky 100 Hz", repr(sparc(jerky, 100.0)[0]))

# 10 fps, a 20-step window (the stream's default), speed from (x, y) positions: an agent
# moving along a diagonal with a bell speed profile, then the same with a zig-zag.
k = np.arange(21)
speed = bell(k[1:] / 10.0, 1.0, 0.4)  # speed of steps 1..20, units per second
step_len = speed / 10.0
x = np.concatenate([[0.5], 0.5 + np.cumsum(step_len) * np.cos(0.3)])
y = np.concatenate([[-1.0], -1.0 + np.cumsum(step_len) * np.sin(0.3)])
# The state vector is f32: round the positions as the cache stores them.
x, y = x.astype(np.float32).astype(np.float64), y.astype(np.float32).astype(np.float64)
v = np.hypot(np.diff(x), np.diff(y)) * 10.0
print("positions", [repr(float(a)) for a in x[:3]], "...")
print("stream 10 fps", repr(sparc_capped(v, 10.0)[0]))
print("capped equals reference below Nyquist", sparc_capped(smooth, 100.0)[0] == sparc(smooth, 100.0)[0])
