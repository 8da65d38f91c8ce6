"""Reference trajectories `(x, dx, ddx)` [m, m/s, m/s^2] sampled at given times
(NumPy; the closed loop takes them as arrays).

Both start at rest at `offset`, so a rig that starts at rest is on the
reference at t = 0.
"""

from __future__ import annotations

import numpy as np


def sine(t, amplitude: float, period: float, offset: float = 0.0) -> np.ndarray:
    """`x = offset + amplitude (1 - cos(2 pi t / period))`: a sinusoid of
    `amplitude` about `offset + amplitude` (2 x amplitude peak to peak), shape
    `(N, 3)`."""
    t = np.asarray(t, float)
    w = 2.0 * np.pi / period
    return np.stack(
        [
            offset + amplitude * (1.0 - np.cos(w * t)),
            amplitude * w * np.sin(w * t),
            amplitude * w * w * np.cos(w * t),
        ],
        axis=-1,
    )


def velocity_profile(t, segments, offset: float = 0.0, periodic: bool = True) -> np.ndarray:
    """Position, velocity and acceleration of a piecewise velocity profile.

    `segments` is a sequence of `(duration, v_start, v_end)`: on each, the
    velocity goes from `v_start` to `v_end` along a raised cosine (constant when
    they are equal), so the acceleration is continuous within a segment and
    zero at its ends. With `periodic` the profile repeats.
    """
    t = np.asarray(t, float)
    dur = np.array([s[0] for s in segments], float)
    v0 = np.array([s[1] for s in segments], float)
    v1 = np.array([s[2] for s in segments], float)
    starts = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
    # distance covered by each full segment: (v0 + v1) T / 2
    dist = np.concatenate([[0.0], np.cumsum((v0 + v1) * dur / 2.0)])
    cycle, rise = dur.sum(), dist[-1]
    n_cyc = np.floor(t / cycle) if periodic else np.zeros_like(t)
    tc = np.clip(t - n_cyc * cycle, 0.0, cycle)
    k = np.clip(np.searchsorted(starts, tc, side="right") - 1, 0, len(dur) - 1)
    tau, T, a, b = tc - starts[k], dur[k], v0[k], v1[k]
    s = np.pi * tau / T
    x = offset + n_cyc * rise + dist[k] + a * tau + (b - a) * (tau - (T / np.pi) * np.sin(s)) / 2.0
    dx = a + (b - a) * (1.0 - np.cos(s)) / 2.0
    ddx = (b - a) * np.pi / (2.0 * T) * np.sin(s)
    return np.stack([x, dx, ddx], axis=-1)


def trapezoid(
    t, height: float, rise: float = 3.0, hold: float = 3.0, blend: float = 0.75, offset: float = 0.0
) -> np.ndarray:
    """A trapezoid of `height` [m]: rise over `rise` s, hold `hold` s at the top,
    fall over `rise` s, hold `hold` s at the bottom (period 2 (rise + hold)).
    The ramps have constant speed between raised-cosine blends of `blend` s."""
    if not 0.0 < blend <= rise / 2.0:
        raise ValueError("blend must lie in (0, rise/2]")
    v = height / (rise - blend)
    segs = [
        (blend, 0.0, v),
        (rise - 2 * blend, v, v),
        (blend, v, 0.0),
        (hold, 0.0, 0.0),
        (blend, 0.0, -v),
        (rise - 2 * blend, -v, -v),
        (blend, -v, 0.0),
        (hold, 0.0, 0.0),
    ]
    segs = [s for s in segs if s[0] > 0]
    return velocity_profile(t, segs, offset)
