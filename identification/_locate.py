"""Locate a mismatch: where, per channel, the residual exceeds what sensor noise
explains, in time and in the state space.

The residual e_c(t) = measured - predicted of channel c is compared with the
channel's noise sigma_c. Structure is what survives averaging: the mean of e_c
over a set of n samples has, for noise alone, a standard error of
sigma_c sqrt(tau / n) (tau: the noise's correlation time in samples), so the
z-score m sqrt(n / tau) / sigma says how far the set's mean is from noise. Sets
are time intervals (a moving window) and state regions: direction of motion of
load and twist, twist level, load position, speed, voltage, time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._filters import savgol

CHANNELS = ("theta", "i", "x", "f")
UNITS = {"theta": "rad", "i": "A", "x": "m", "f": "N"}
NAMES = {"theta": "twist", "i": "current", "x": "load position", "f": "force"}


@dataclasses.dataclass(frozen=True)
class Pattern:
    channel: str
    variable: str
    where: str  # words
    region: dict  # variable -> [lo, hi]
    mean: float  # mean residual in the region, channel units
    z: float  # significance against noise
    share: float  # fraction of the channel's residual energy the region's mean explains
    mask: np.ndarray = dataclasses.field(repr=False, compare=False)


def state_variables(t, u, theta, x, dt) -> dict[str, np.ndarray]:
    """Conditioning variables from the measurements (Savitzky-Golay, 0.2 s)."""
    w = max(7, int(round(0.2 / dt)) | 1)
    return {
        "v": savgol(x, w, 3, deriv=1, dt=dt),
        "omega": savgol(theta, w, 3, deriv=1, dt=dt),
        "theta": savgol(theta, w, 3),
        "x": savgol(x, w, 3),
        "u": np.asarray(u, float),
        "t": np.asarray(t, float),
    }


def _regions(states: dict, v_eps: float = 2e-3, w_eps: float = 1.0):
    """(variable, words, mask, region) for every state region examined."""
    out = []
    v, om = states["v"], states["omega"]
    out.append(("v", "the load rises (v > 0)", v > v_eps, {"v": [v_eps, float(v.max())]}))
    out.append(("v", "the load falls (v < 0)", v < -v_eps, {"v": [float(v.min()), -v_eps]}))
    out.append(("v", "the load is still", np.abs(v) <= v_eps, {"v": [-v_eps, v_eps]}))
    moving = np.abs(v) > v_eps
    out.append(("v", "the load moves (either direction)", moving, {"|v|": [v_eps, float(np.abs(v).max())]}))
    out.append(("omega", "the string twists (omega > 0)", om > w_eps, {"omega": [w_eps, float(om.max())]}))
    out.append(("omega", "the string untwists (omega < 0)", om < -w_eps, {"omega": [float(om.min()), -w_eps]}))
    for var, words, unit, k in (
        ("theta", "twist", "rad", 1.0),
        ("x", "load position", "mm", 1e3),
        ("u", "voltage", "V", 1.0),
        ("t", "time", "s", 1.0),
    ):
        a = states[var]
        edges = np.quantile(a, [0, 1 / 3, 2 / 3, 1])
        for j, part in enumerate(("low", "middle", "high")):
            m = (a >= edges[j]) & (a <= edges[j + 1])
            out.append(
                (
                    var,
                    f"{words} {_span(k * edges[j], k * edges[j + 1], unit)} ({part} third)",
                    m,
                    {var: [float(edges[j]), float(edges[j + 1])]},
                )
            )
    # where along the stroke, by direction: a friction that depends on position
    # shows with opposite signs rising and falling, and cancels in a plain bin.
    # In sixths too: a sticky stretch of 4 mm (blind run 16) is a third of a
    # third, whose mean it barely moved (|z| 3.3).
    for var, words, unit, k in (("x", "load position", "mm", 1e3), ("theta", "twist", "rad", 1.0)):
        a = states[var]
        for parts in ((" (low third)", " (middle third)", " (high third)"), ("",) * 6):
            edges = np.quantile(a, np.linspace(0.0, 1.0, len(parts) + 1))
            for j, part in enumerate(parts):
                m = (a >= edges[j]) & (a <= edges[j + 1])
                span = _span(k * edges[j], k * edges[j + 1], unit)
                for d, (dwords, dm) in enumerate((("rises", v > v_eps), ("falls", v < -v_eps))):
                    lo_v, hi_v = (v_eps, float(v.max())) if d == 0 else (float(v.min()), -v_eps)
                    out.append(
                        (
                            var,
                            f"the load {dwords} at {words} {span}{part}",
                            m & dm,
                            {var: [float(edges[j]), float(edges[j + 1])], "v": [lo_v, hi_v]},
                        )
                    )
    au = np.abs(states["u"])
    small = au < np.quantile(au, 0.2)
    out.append(
        ("u", "the voltage is small (|u| in the lowest fifth)", small, {"|u|": [0.0, float(np.quantile(au, 0.2))]})
    )
    return out


def _span(lo: float, hi: float, unit: str) -> str:
    """'lo to hi unit', three digits; an end within a thousandth of the larger
    one's size of zero is written 0 (a load position of -0.00323 mm is the
    rest position read through the encoder's noise)."""
    tiny = 1e-3 * max(abs(lo), abs(hi))
    lo, hi = (0.0 if abs(v) < tiny else v for v in (lo, hi))
    return f"{lo:.3g} to {hi:.3g} {unit}"


def correlation_time(e: np.ndarray, max_lag: int = 50) -> float:
    """Integrated autocorrelation time of a residual series, in samples."""
    e = e - e.mean()
    d = float(e @ e)
    if d == 0:
        return 1.0
    tau = 1.0
    for k in range(1, min(max_lag, e.size - 1)):
        rho = float(e[k:] @ e[:-k]) / d
        if rho <= 0:
            break
        tau += 2.0 * rho
    return tau


def noise_correlation_time(e: np.ndarray, block: int = 200, max_lag: int = 50) -> float:
    """The noise's correlation time in a residual series, in samples: the median
    of `correlation_time` over blocks of `block` samples. Over the whole series a
    mismatch confined to part of it is read as correlated noise and hides
    itself: on a sticky stretch that blind run 17's training span crossed for
    100 samples (0.33 N against noise of 0.041 N), the force's time came out at
    30 samples (3.1 over blocks) and no pattern passed |z| 4. The median holds
    while the mismatch touches fewer than half the blocks. On noise the two
    agree, up to times of about 5 samples (AR(1) noise of time 19 reads 14)."""
    parts = np.array_split(np.asarray(e, float), max(1, e.size // block))
    return float(np.median([correlation_time(p, max_lag) for p in parts]))


DWELL = 20  # samples: a run of equal readings this long is a dwell (0.2 s at 100 Hz)


def beyond_quantum(e: np.ndarray, reading: np.ndarray, quantum: float, min_len: int = DWELL) -> np.ndarray:
    """The residual `e` of a quantised channel with, over each dwell (a run of
    at least `min_len` equal `reading`s), only what exceeds half a quantum
    kept: sign(e) max(|e| - q/2, 0). There the quantisation error is one fixed
    draw within +-q/2, not noise that averages away, and of a model that is
    right nothing is left there. (The rest dwell of an effect-free log whose linear
    encoder's grid lay 0.42 quanta off the rest read as a load position 2.1 um
    high where the voltage is small, z 5.2.) Elsewhere `e` is unchanged."""
    e = np.asarray(e, float)
    if quantum <= 0 or e.size == 0:
        return e
    r = np.asarray(reading)
    change = np.flatnonzero(np.diff(r) != 0) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [r.size]]))
    dwell = np.repeat(lengths >= min_len, lengths)
    out = e.copy()
    out[dwell] = np.sign(e[dwell]) * np.maximum(np.abs(e[dwell]) - quantum / 2, 0.0)
    return out


def patterns(residuals: dict, states: dict, sigma: dict, noise_tau: dict | None = None) -> list[Pattern]:
    """Every (channel, region) pattern, strongest first (by |z|)."""
    found = []
    for c, e in residuals.items():
        tau = (noise_tau or {}).get(c, 1.0)
        energy = float(np.sum(e * e))
        for var, words, mask, region in _regions(states):
            n = int(mask.sum())
            if n < 20 or n > 0.98 * mask.size:
                continue
            m = float(e[mask].mean())
            z = m * np.sqrt(n / tau) / sigma[c]
            share = n * m * m / energy if energy > 0 else 0.0
            found.append(Pattern(c, var, words, region, m, float(z), float(share), mask))
    found.sort(key=lambda p: -abs(p.z))
    return found


def intervals(
    e: np.ndarray,
    t: np.ndarray,
    sigma: float,
    tau: float,
    window_s: float,
    dt: float,
    threshold: float = 4.0,
    min_s: float = 0.2,
    merge_s: float = 0.5,
) -> list[list[float]]:
    """Time intervals where the moving mean of e over `window_s` departs from zero
    by more than `threshold` standard errors of noise."""
    n = max(3, int(round(window_s / dt)))
    mean = np.convolve(e, np.ones(n) / n, mode="same")
    z = mean * np.sqrt(n / tau) / sigma
    hot = np.abs(z) > threshold
    spans, k = [], 0
    while k < hot.size:
        if hot[k]:
            j = k
            while j + 1 < hot.size and hot[j + 1]:
                j += 1
            spans.append([float(t[k]), float(t[j])])
            k = j + 1
        else:
            k += 1
    merged = []
    for s in spans:
        if merged and s[0] - merged[-1][1] <= merge_s:
            merged[-1][1] = s[1]
        else:
            merged.append(s)
    return [s for s in merged if s[1] - s[0] >= min_s]


def shown_in(channel: str) -> tuple[float, str]:
    """The factor and unit a channel's values are shown in: the load position
    in mm, the rest in their SI units."""
    return (1e3, "mm") if channel == "x" else (1.0, UNITS[channel])


def describe_pattern(p: Pattern) -> str:
    k, unit = shown_in(p.channel)
    verb = "higher" if p.mean > 0 else "lower"
    return (
        f"the measured {NAMES[p.channel]} is {abs(p.mean) * k:.3g} {unit} {verb} than the model predicts "
        f"when {p.where} (z = {p.z:.1f}, {100 * p.share:.0f} % of the residual)"
    )
