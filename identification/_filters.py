"""Savitzky-Golay smoothing and differentiation (NumPy), and noise estimates.

A local polynomial of degree `order` fitted by least squares over `window`
samples; its value or derivative at the centre is a fixed linear filter. At the
edges the polynomial fitted to the first/last window is evaluated off-centre,
so every sample gets an estimate and nothing is dropped.
"""

from __future__ import annotations

import math

import numpy as np


def _design(window: int, order: int) -> np.ndarray:
    half = window // 2
    k = np.arange(-half, half + 1, dtype=float)
    return k[:, None] ** np.arange(order + 1)[None, :]


def savgol(y: np.ndarray, window: int, order: int, deriv: int = 0, dt: float = 1.0) -> np.ndarray:
    """Smoothed `y` (deriv = 0) or its `deriv`-th derivative per unit time."""
    y = np.asarray(y, float)
    if window % 2 == 0 or window <= order:
        raise ValueError(f"window must be odd and larger than order, got {window}, {order}")
    n = y.size
    if n < window:
        raise ValueError(f"need at least {window} samples, got {n}")
    A = _design(window, order)
    pinv = np.linalg.pinv(A)  # (order+1, window): polynomial coefficients from samples
    scale = math.factorial(deriv) / dt**deriv
    centre = pinv[deriv] * scale
    out = np.convolve(y, centre[::-1], mode="same")
    half = window // 2
    # edges: evaluate the first/last window's polynomial at the edge samples
    k = np.arange(-half, half + 1, dtype=float)
    powers = np.arange(order + 1)
    basis = np.zeros((window, order + 1))
    for j in powers[deriv:]:
        basis[:, j] = math.factorial(j) / math.factorial(j - deriv) * k ** (j - deriv)
    basis /= dt**deriv
    head = basis @ (pinv @ y[:window])
    tail = basis @ (pinv @ y[-window:])
    out[:half] = head[:half]
    out[-half:] = tail[-half:]
    return out


_LAGS = (-1, 0, 1, 2)  # input lags [samples]; the held input acts on the next sample


def noise_std(
    y: np.ndarray, quantum: float = 0.0, window: int = 11, order: int = 3, u: np.ndarray | None = None
) -> float:
    """Standard deviation of the white part of a channel: the residual of a
    Savitzky-Golay smoothing, corrected for the filter (var(y - Sy) = s^2 (1 - c0)
    for white noise of variance s^2), floored at the quantisation noise q/sqrt(12).

    With the input `u` given, the part of that residual explained by the input's
    own (y - Sy) at lags -1..2 is taken out first: a channel that follows the
    input within a sample (the current, i ~ u / R with L / R << dt) would
    otherwise count a voltage dither or a step as noise (twice the true level
    on the synthetic rig)."""
    y = np.asarray(y, float)
    c0 = np.linalg.pinv(_design(window, order))[0, window // 2]
    half = window // 2
    resid = (y - savgol(y, window, order))[half:-half]
    dof = resid.size
    if u is not None and resid.size >= 100:  # fewer: the regression takes noise too (13 % at 20)
        ru = np.asarray(u, float)
        ru = (ru - savgol(ru, window, order))[half:-half]
        m = resid.size
        # sample k against the input's residual at k - lag
        X = np.column_stack([ru[2 - lag : m - 1 - lag] for lag in _LAGS])
        resid = resid[2 : m - 1]
        coef, _, rank, _ = np.linalg.lstsq(X, resid, rcond=None)
        resid, dof = resid - X @ coef, resid.size - rank
    s2 = float(np.sum(resid**2)) / dof / (1.0 - c0)
    return max(math.sqrt(s2), quantum / math.sqrt(12.0))
