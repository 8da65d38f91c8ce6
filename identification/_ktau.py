"""The seed's control-oriented transmission model, K_tau(x) = alpha + beta exp(-gamma x).

K_tau is torque over force [m] (the seed's eq. 11, F = K_t I / K_tau). It is
fitted to the identified string's own quasi-static ratio along the logged
trajectory, K_tau = tau_s / F_z = theta r^2 / p (free of sensor noise), by
Gauss-Newton on the three unknowns (NumPy). The fit quality is stated twice:
against that model curve, and against the data, the quasi-static relation
(K_t i - J omega' - b omega) / f per sample (Savitzky-Golay derivatives),
averaged in bins of x because a single sample is dominated by current noise.
"""

from __future__ import annotations

import math

import numpy as np

from ._data import LogData
from ._filters import savgol


def _curve(c, x):
    return c[0] + c[1] * np.exp(-c[2] * x)


def _gauss_newton(x, y, w, c):
    for _ in range(50):
        e = np.exp(-c[2] * x)
        r = (_curve(c, x) - y) * w
        J = np.stack([np.ones_like(x), e, -c[1] * x * e], axis=1) * w[:, None]
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        c = c + step
        if np.max(np.abs(step) / (np.abs(c) + 1e-12)) < 1e-10:
            break
    return c


def fit_k_tau(data: LogData, values: dict, p0: float) -> dict:
    """alpha [m], beta [m], gamma [1/m] and fit quality (R^2 and RMS on the data
    points, RMS relative deviation from the model's theta r^2 / p)."""
    dt = data.dt
    w = max(7, int(round(0.2 / dt)) | 1)
    theta, i, x, f = (data.y[:, c] for c in range(4))
    if len(theta) < 3 * w:
        raise ValueError("log too short for the K_tau fit")
    i_mid = savgol(0.5 * (i + np.concatenate([i[1:], i[-1:]])), w, 3)
    om = savgol(theta, w, 3, deriv=1, dt=dt)
    al = savgol(theta, w, 3, deriv=2, dt=dt)
    xs, fs, th = savgol(x, w, 3), savgol(f, w, 3), savgol(theta, w, 3)
    core = slice(w, len(theta) - w)
    torque = values["K_t"] * (i_mid - values.get("i_off", 0.0)) - values["J"] * al - values["b"] * om
    ok = np.zeros(len(theta), bool)
    ok[core] = fs[core] > max(0.5, 0.05 * np.median(fs[core]))  # a taut, loaded string
    xd, kd = xs[ok], torque[ok] / fs[ok]
    model = th[ok] * values["r"] ** 2 / (p0 - xd)  # theta r^2 / p
    span = max(float(np.ptp(xd)), 1e-6)
    c = np.array([float(model.max()) * 1.5, -float(model.max()) * 0.5, 2.0 / span])
    c = _gauss_newton(xd, model, np.ones_like(xd), c)
    curve = _curve(c, xd)
    edges = np.quantile(xd, np.linspace(0, 1, 11))
    which = np.clip(np.searchsorted(edges, xd, side="right") - 1, 0, 9)
    binned = np.array([[xd[which == b].mean(), kd[which == b].mean()] for b in range(10) if np.any(which == b)])
    b_curve = _curve(c, binned[:, 0])
    ss_tot = float(np.sum((binned[:, 1] - binned[:, 1].mean()) ** 2))
    return {
        "alpha": float(c[0]),
        "beta": float(c[1]),
        "gamma": float(c[2]),
        "quality": {
            "model_rel_rms": float(np.sqrt(np.mean(((curve - model) / model) ** 2))),
            "data_binned_rel_rms": float(np.sqrt(np.mean(((b_curve - binned[:, 1]) / b_curve) ** 2))),
            "data_binned_r2": 1.0 - float(np.sum((b_curve - binned[:, 1]) ** 2)) / ss_tot if ss_tot > 0 else math.nan,
            "points": int(xd.size),
            "x_range_m": [float(xd.min()), float(xd.max())],
        },
    }
