"""Reference trajectories for the load position: `sine`, `trapezoid`, `csv`.

A trajectory is anchored at the position the load is at when the run starts
(`start(x0)`), holds it for `hold` seconds (rest samples at the start of the
log, which identification uses to fix the string's length), then moves. Calling
it at time `t` [s] since the start gives `(x, dx, ddx)` [m, m/s, m/s^2].

Spec strings (the `--trajectory` argument):

    sine:amp=A,period=T[,offset=O][,phase=P][,hold=H]
        x0 + O + A sin(2 pi tau / T + P), tau = t - H; by default O = A and
        P = -pi/2, i.e. x0 + A (1 - cos(2 pi tau / T)): it starts at rest at x0
        and rises to x0 + 2A.
    trapezoid:amp=A,period=T[,ramp=R][,blend=B][,hold=H]
        each period: rise from x0 to x0 + A in R, dwell, fall back in R, dwell
        (R defaults to T/4, so each dwell is T/4 as well); the speed changes
        along raised cosines of B seconds at the corners (default R/4; 0 gives
        sharp corners), so the acceleration stays finite.
    csv:PATH[,relative=1][,hold=H]
        columns t_s and x_ref_m (optional dx_ref_m_s, ddx_ref_m_s2, else finite
        differences), interpolated linearly and held at the ends; absolute
        positions in the log's coordinate, or offsets from x0 with relative=1.

`hold` defaults to 1 s (0 for csv).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

TWO_PI = 2.0 * math.pi


class TrajectoryError(ValueError):
    """A trajectory spec or reference file that cannot be used."""


class Trajectory:
    """Base: `start(x0)` then `self(t) -> (x, dx, ddx)`."""

    hold: float = 0.0
    x0: float = 0.0

    def start(self, x0: float) -> None:
        self.x0 = float(x0)

    def __call__(self, t: float) -> tuple[float, float, float]:
        tau = t - self.hold
        if tau < 0:
            return self._at(0.0)[0], 0.0, 0.0
        return self._at(tau)

    def _at(self, tau: float) -> tuple[float, float, float]:
        raise NotImplementedError

    def span(self, duration: float, n: int = 2001) -> tuple[float, float]:
        """(min, max) of x over [0, duration] (sampled), for checks before a run."""
        xs = [self(t)[0] for t in np.linspace(0.0, duration, n)]
        return min(xs), max(xs)


class Sine(Trajectory):
    def __init__(self, amp: float, period: float, offset: float | None = None, phase=None, hold=1.0):
        if period <= 0:
            raise TrajectoryError("sine: period must be positive")
        self.amp, self.period, self.hold = float(amp), float(period), float(hold)
        self.offset = self.amp if offset is None else float(offset)
        self.phase = -math.pi / 2 if phase is None else float(phase)

    def _at(self, tau):
        w = TWO_PI / self.period
        a = w * tau + self.phase
        return (
            self.x0 + self.offset + self.amp * math.sin(a),
            self.amp * w * math.cos(a),
            -self.amp * w * w * math.sin(a),
        )


class Trapezoid(Trajectory):
    def __init__(self, amp: float, period: float, ramp: float | None = None, blend=None, hold=1.0):
        if period <= 0:
            raise TrajectoryError("trapezoid: period must be positive")
        self.amp, self.period, self.hold = float(amp), float(period), float(hold)
        self.ramp = period / 4 if ramp is None else float(ramp)
        if not 0 < self.ramp <= period / 2:
            raise TrajectoryError("trapezoid: ramp must be in (0, period/2]")
        self.blend = self.ramp / 4 if blend is None else float(blend)
        if not 0 <= self.blend <= self.ramp / 2:
            raise TrajectoryError("trapezoid: blend must be in [0, ramp/2]")
        R, b, D = self.ramp, self.blend, period / 2 - self.ramp
        v = self.amp / (R - b)
        # (duration, v_start, v_end): raised-cosine changes of speed at the corners
        segs = [
            (b, 0, v),
            (R - 2 * b, v, v),
            (b, v, 0),
            (D, 0, 0),
            (b, 0, -v),
            (R - 2 * b, -v, -v),
            (b, -v, 0),
            (D, 0, 0),
        ]
        self._segs, x, t = [], 0.0, 0.0
        for d, a, c in segs:
            if d > 0:
                self._segs.append((t, d, a, c, x))
                x += (a + c) * d / 2
                t += d

    def _at(self, tau):
        s = tau % self.period
        t0, d, a, c, x0 = next(seg for seg in reversed(self._segs) if s >= seg[0])
        u = min(s - t0, d)
        ph = math.pi * u / d
        x = x0 + a * u + (c - a) * (u - d / math.pi * math.sin(ph)) / 2
        dx = a + (c - a) * (1 - math.cos(ph)) / 2
        ddx = (c - a) * math.pi / (2 * d) * math.sin(ph)
        return self.x0 + x, dx, ddx


class CsvReference(Trajectory):
    def __init__(self, path, relative: bool = False, hold: float = 0.0):
        self.path, self.relative, self.hold = Path(path), bool(relative), float(hold)
        try:
            with open(self.path, newline="") as fh:
                rows = list(csv.reader(fh))
        except OSError as e:
            raise TrajectoryError(f"{self.path}: {e.strerror}") from None
        if not rows:
            raise TrajectoryError(f"{self.path}: empty file")
        header = [h.strip() for h in rows[0]]
        for col in ("t_s", "x_ref_m"):
            if col not in header:
                raise TrajectoryError(f"{self.path}: needs columns t_s and x_ref_m (header: {', '.join(header)})")
        try:
            data = np.array([[float(c) for c in r] for r in rows[1:] if r], float)
        except ValueError as e:
            raise TrajectoryError(f"{self.path}: not a number ({e})") from None
        if data.ndim != 2 or data.shape[0] < 2 or data.shape[1] != len(header):
            raise TrajectoryError(f"{self.path}: needs at least two complete rows")
        if not np.all(np.isfinite(data)):
            raise TrajectoryError(f"{self.path}: contains NaN or infinite values")
        col = {h: data[:, k] for k, h in enumerate(header)}
        self.t = col["t_s"] - col["t_s"][0]
        if np.any(np.diff(self.t) <= 0):
            raise TrajectoryError(f"{self.path}: t_s must increase strictly")
        self.xr = col["x_ref_m"]
        self.dx = col["dx_ref_m_s"] if "dx_ref_m_s" in col else np.gradient(self.xr, self.t)
        self.ddx = col["ddx_ref_m_s2"] if "ddx_ref_m_s2" in col else np.gradient(self.dx, self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1]) + self.hold

    def _at(self, tau):
        base = self.x0 - self.xr[0] if self.relative else 0.0
        if tau >= self.t[-1]:
            return base + float(self.xr[-1]), 0.0, 0.0
        k = int(np.searchsorted(self.t, tau, side="right")) - 1
        w = (tau - self.t[k]) / (self.t[k + 1] - self.t[k])
        lerp = lambda a: float(a[k] + w * (a[k + 1] - a[k]))  # noqa: E731
        return base + lerp(self.xr), lerp(self.dx), lerp(self.ddx)

    def __call__(self, t):
        if t - self.hold < 0:
            base = self.x0 - self.xr[0] if self.relative else 0.0
            return base + float(self.xr[0]), 0.0, 0.0
        return self._at(t - self.hold)


_KINDS = {"sine": (Sine, ("amp", "period"), ("offset", "phase", "hold")),
          "trapezoid": (Trapezoid, ("amp", "period"), ("ramp", "blend", "hold"))}  # fmt: skip


def parse_trajectory(spec: str) -> Trajectory:
    """A `Trajectory` from its spec string (module docstring); `TrajectoryError`
    with a one-line reason otherwise."""
    kind, _, rest = spec.partition(":")
    items = [s.strip() for s in rest.split(",") if s.strip()] if rest else []
    if kind == "csv":
        path, kw = None, {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or key == "path":
                path = value if sep else item
            elif key in ("relative", "hold"):
                kw[key] = _number(spec, key, value)
            else:
                raise TrajectoryError(f"csv trajectory takes a path, relative and hold, not {key!r}")
        if not path:
            raise TrajectoryError("csv trajectory needs a path: csv:PATH")
        return CsvReference(path, relative=bool(kw.get("relative", 0)), hold=kw.get("hold", 0.0))
    if kind not in _KINDS:
        raise TrajectoryError(f"unknown trajectory {kind!r}: sine:amp=A,period=T | trapezoid:... | csv:PATH")
    cls, required, optional = _KINDS[kind]
    kw = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise TrajectoryError(f"{kind}: expected key=value, got {item!r}")
        if key not in required + optional:
            raise TrajectoryError(f"{kind} takes {', '.join(required + optional)}, not {key!r}")
        kw[key] = _number(spec, key, value)
    missing = [k for k in required if k not in kw]
    if missing:
        raise TrajectoryError(f"{kind} needs {', '.join(missing)} (e.g. {kind}:amp=0.01,period=12)")
    return cls(**kw)


def _number(spec, key, value) -> float:
    try:
        v = float(value)
    except ValueError:
        raise TrajectoryError(f"{spec}: {key} is not a number: {value!r}") from None
    if not math.isfinite(v):
        raise TrajectoryError(f"{spec}: {key} must be finite")
    return v
