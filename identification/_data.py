"""Measured data in the form the fitting engine uses: whole logs and the
windows of multiple shooting."""

from __future__ import annotations

import dataclasses

import numpy as np

from ._filters import noise_std


@dataclasses.dataclass(frozen=True)
class LogData:
    """One log as arrays: input `u` (N,), measured outputs `y` (N, n_out) in the
    plant's output order, sample period `dt` [s], quantisation step per output,
    and the noise standard deviation per output (quantisation included)."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    dt: float
    quanta: np.ndarray
    sigma: np.ndarray
    names: tuple[str, ...]
    source: object = None  # what it was built from (a tsa_jax.logs.Log, say)

    @classmethod
    def from_arrays(cls, t, u, y, dt, quanta=None, names=None, source=None, sigma=None) -> LogData:
        y = np.asarray(y, float)
        quanta = np.zeros(y.shape[1]) if quanta is None else np.asarray(quanta, float)
        if sigma is None:
            sigma = np.array([noise_std(y[:, c], quanta[c], u=u) for c in range(y.shape[1])])
        names = tuple(names or (f"y{c}" for c in range(y.shape[1])))
        return cls(
            np.asarray(t, float),
            np.asarray(u, float),
            y,
            float(dt),
            quanta,
            np.asarray(sigma, float),
            names,
            source,
        )

    def __len__(self):
        return len(self.t)

    def span(self, start: int, stop: int) -> LogData:
        """Samples `start:stop`, keeping the noise levels of the whole log."""
        return dataclasses.replace(self, t=self.t[start:stop], u=self.u[start:stop], y=self.y[start:stop])


@dataclasses.dataclass(frozen=True)
class Windows:
    """Multiple-shooting windows over one or more logs, all `length` samples long.

    `u` (W, L) inputs, `y` (W, L, n_out) measurements, `weight` (W, L, n_out):
    1 / sigma where scored, 0 in the unscored burn-in and past a log's end;
    `log` (W,) which log each window is cut from, `start` (W,) its first sample.
    """

    u: np.ndarray
    y: np.ndarray
    weight: np.ndarray
    log: np.ndarray
    start: np.ndarray
    length: int
    burn_in: int

    @property
    def count(self) -> int:
        return self.u.shape[0]

    @property
    def scored(self) -> int:
        """Number of scored residuals."""
        return int(np.count_nonzero(self.weight))


def cut_windows(logs: list[LogData], length: int, burn_in: int, spans=None) -> Windows:
    """Cut each log (or its `spans[k] = (start, stop)`) into consecutive windows of
    `length` samples; the last, shorter one is padded and its padding unscored."""
    if length <= burn_in + 1:
        raise ValueError(f"window of {length} samples leaves nothing after a burn-in of {burn_in}")
    us, ys, ws, idx, starts = [], [], [], [], []
    for k, data in enumerate(logs):
        a, b = (0, len(data)) if spans is None else spans[k]
        for s in range(a, b - burn_in - 1, length):
            e = min(s + length, b)
            n = e - s
            u = np.full(length, data.u[e - 1])
            u[:n] = data.u[s:e]
            y = np.zeros((length, data.y.shape[1]))
            y[:n] = data.y[s:e]
            w = np.zeros_like(y)
            w[burn_in:n] = 1.0 / data.sigma
            us.append(u)
            ys.append(y)
            ws.append(w)
            idx.append(k)
            starts.append(s)
    if not us:
        raise ValueError("no window fits in the data")
    return Windows(np.stack(us), np.stack(ys), np.stack(ws), np.array(idx), np.array(starts), length, burn_in)
