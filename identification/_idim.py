"""Equation-error (inverse-model, IDIM-LS) starting values for the TSA rig.

Where the model is linear in its parameters, least squares on filtered
derivatives gives estimates that do not depend on a starting point (an
output-error fit started far off falls into local minima):

    electrical     u(t_k^-) = R i + K_b omega                 (L di/dt ~ 0 at 100 Hz)
    string statics x = p0 - p(theta, f; r, k_s)                (Gauss-Newton, 3 unknowns)
    shaft          K_t i - J omega' - b omega = f theta r^2 / p
    load           f - m g - k_ext (x - x_ext) - m v' = f_c tanh(v / v_eps) + c_v v

Derivatives are Savitzky-Golay (0.2 s, cubic). NumPy only, no compilation.
"""

from __future__ import annotations

import math

import numpy as np

from tsa_jax._effects import V_EPS

from ._data import LogData
from ._filters import savgol


def _p_static(theta, f, r, k_s, n, l0, iterations=8):
    """Axial length at rest under pull f: n k_s (l - l0) p / l = f, l^2 = p^2 + (theta r)^2."""
    q2 = (theta * r) ** 2
    l = np.full_like(theta, l0)
    for _ in range(iterations):
        p = np.sqrt(np.maximum(l * l - q2, 1e-12))
        l = l0 + f * l / (n * p * k_s)
    return np.sqrt(np.maximum(l * l - q2, 1e-12))


def _lstsq(columns, rhs):
    A = np.stack(columns, axis=1)
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    coef, *_ = np.linalg.lstsq(A / scale, rhs, rcond=None)
    return coef / scale


def equation_error_estimates(data: LogData, rig: dict, values: dict) -> dict[str, float]:
    """Estimates of R, K_b, r, k_s, K_t, J, b, f_c, c_v from one log; parameters
    whose estimate is not physical (non-positive, non-finite) are left out."""
    dt = data.dt
    w = max(7, int(round(0.2 / dt)) | 1)
    if len(data) < 3 * w:
        return {}
    theta, i, x, f = (data.y[:, c] for c in range(4))
    th = savgol(theta, w, 3)
    om = savgol(theta, w, 3, deriv=1, dt=dt)
    al = savgol(theta, w, 3, deriv=2, dt=dt)
    i_s = savgol(i, w, 3)
    # i(t_k) is the current driven by the voltage held *before* t_k; the torque
    # around t_k (what a centred derivative of omega sees) is driven by the mean
    # of the currents before and after it.
    i_mid = savgol(0.5 * (i + np.concatenate([i[1:], i[-1:]])), w, 3)
    x_s = savgol(x, w, 3)
    v = savgol(x, w, 3, deriv=1, dt=dt)
    a = savgol(x, w, 3, deriv=2, dt=dt)
    f_s = savgol(f, w, 3)
    # the current at t_k was driven by the voltage held over [t_{k-1}, t_k)
    u_prev = savgol(np.concatenate([data.u[:1], data.u[:-1]]), w, 3)
    core = slice(w, len(data) - w)  # away from the filter's edge estimates
    out: dict[str, float] = {}

    R, K_b = _lstsq([i_s[core], om[core]], u_prev[core])
    out.update(R=R, K_b=K_b)

    n, l0 = rig["n"], rig["l0"]
    z = np.array([math.log(values.get("r", 8e-4)), math.log(values.get("k_s", 4e4))])

    def resid(z):
        r, k_s = np.exp(z)
        p = _p_static(th[core], f_s[core], r, k_s, n, l0)
        model = -p
        # p0 enters linearly: eliminate it (mean offset)
        d = x_s[core] - model
        return d - d.mean(), p

    for _ in range(30):  # Gauss-Newton with a numerical Jacobian (2 unknowns + p0 eliminated)
        r0, _ = resid(z)
        J = np.stack([(resid(z + h)[0] - r0) / 1e-6 for h in np.eye(2) * 1e-6], axis=1)
        step, *_ = np.linalg.lstsq(J, -r0, rcond=None)
        z = z + np.clip(step, -1.0, 1.0)
        if np.max(np.abs(step)) < 1e-9:
            break
    r_est, k_s_est = np.exp(z)
    out.update(r=r_est, k_s=k_s_est)
    p = _p_static(th, f_s, r_est, k_s_est, n, l0)

    tau_s = f_s * th * r_est**2 / p
    K_t, J_, b = _lstsq([i_mid[core], -al[core], -om[core]], tau_s[core])
    out.update(K_t=K_t, J=J_, b=b)

    lhs = f_s - rig["m"] * rig["g"] - rig["k_ext"] * (x_s - rig["x_ext"]) - rig["m"] * a
    f_c, c_v = _lstsq([np.tanh(v[core] / V_EPS), v[core]], lhs[core])
    out.update(f_c=f_c, c_v=c_v)
    return {k: float(v) for k, v in out.items() if np.isfinite(v) and v > 0}
