"""Pieces shared by the control laws (written against an ops namespace `o`,
see `_law_ops`): velocity estimation, Yao's projection, the ARC robust gain,
the string's static length, and the output stage.

Units are SI; `theta` is the output-shaft twist [rad], `x` the load position
in the log coordinate [m, positive up], `f` the string tension [N].
"""

from __future__ import annotations

import math


def alpha_beta_gains(bandwidth: float, dt: float) -> tuple[float, float]:
    """Gains `(a, b)` of a critically damped alpha-beta filter whose two poles
    sit at `exp(-bandwidth dt)` [bandwidth in rad/s]: a = 1 - s^2, b = (1 - s)^2."""
    s = math.exp(-bandwidth * dt)
    return 1.0 - s * s, (1.0 - s) ** 2


def alpha_beta(pos, vel, meas, a, b, dt):
    """One alpha-beta update: predict `pos + dt vel`, correct by the residual.
    Returns the filtered position and the velocity estimate."""
    pred = pos + dt * vel
    res = meas - pred
    return pred + a * res, vel + (b / dt) * res


def transmission(o, c, p0, theta, x):
    """Model transmission ratio `g = theta r^2 / p` [m] (torque over axial pull,
    eq. 4) with `p = p0 - x`, guarded away from zero twist and length."""
    p = o.maximum(p0 - x, c["p_floor"])
    return o.maximum(theta, c["theta_floor"]) * c["r2"] / p, p


def kinematic_estimate(o, c, theta_f, omega, x_f, bias, p0, m):
    """Twist rate and load velocity from both encoders.

    The twist rate is an alpha-beta filter on the motor encoder (1.5 um of load
    travel per count). The load velocity is the kinematic one, `c_k g w`, plus a
    slowly varying correction `bias` that an alpha-beta loop on the linear
    encoder's residual estimates: the fast part comes from the fine encoder
    without the lag of differencing a 40 um quantiser, and the linear encoder
    removes the model's scale error. Returns the filtered twist, its rate, the
    filtered position, the correction, the velocity, `g` and `p`.
    """
    dt = c["dt"]
    theta, x = m["theta"], m["x"]
    pred = theta_f + dt * omega  # alpha_beta on the twist, written out (a hot path on floats)
    res = theta - pred
    theta_f = pred + c["ab_theta_a"] * res
    omega = omega + (c["ab_theta_b"] / dt) * res
    g, p = transmission(o, c, p0, theta, x)
    v_kin = c["c_k"] * g * omega
    pred = x_f + dt * (v_kin + bias)
    res = x - pred
    x_f = pred + c["ab_x_a"] * res
    bias = bias + (c["ab_x_b"] / dt) * res
    return theta_f, omega, x_f, bias, v_kin + bias, g, p


def project(o, est, rate, lo, hi, dt):
    """Yao's discontinuous projection for box bounds, then one Euler step:

        Proj(rate)_k = 0  if est_k >= hi_k and rate_k > 0, or est_k <= lo_k and rate_k < 0
        est_k <- clip(est_k + dt Proj(rate)_k, lo_k, hi_k)

    The clip is the discrete-time half of the projection: a step that would
    cross a bound stops on it, so every estimate stays in [lo, hi]. (The
    backend `o` evaluates it: `project_generic` in JAX, a branchy loop on floats.)
    """
    return o.project(est, rate, lo, hi, dt)


def project_generic(o, est, rate, lo, hi, dt):
    """`project` with the backend's elementwise operations."""
    out = []
    for e, r, a, b in zip(est, rate, lo, hi, strict=True):
        r = o.where(e >= b, o.minimum(r, 0.0), r)
        r = o.where(e <= a, o.maximum(r, 0.0), r)
        out.append(o.clip(e + dt * r, a, b))
    return tuple(out)


def robust_bound(o, regressor, ranges, delta):
    """`h = sum_k |W_k| (hi_k - lo_k) + delta` (`ranges` = hi - lo): a bound on
    `|W theta_tilde + Delta|` for every estimate in the box and every disturbance
    `|Delta| <= delta`."""
    h = delta
    for w, d in zip(regressor, ranges, strict=True):
        h = h + abs(w) * d  # the builtin: floats and JAX arrays alike, no call through `o`
    return h


def robust_term(h, z, eps):
    """ARC robust feedback `h^2 z / (4 eps)`. It satisfies both ARC conditions:
    z * term >= 0, and z (d - term) <= eps for every |d| <= h, since
    max_z (h |z| - h^2 z^2 / (4 eps)) = eps."""
    return h * h * z / (4.0 * eps)


def static_length(o, theta, force, r, k_s, n, l0, iterations: int = 8):
    """Axial length p [m] of a string of `n` strands (helix radius `r`, unloaded
    length `l0`, stiffness `k_s` per strand) pulling `force` [N] at twist `theta`
    at rest: n k_s (l - l0) p / l = F, l = sqrt(p^2 + (theta r)^2). Fixed point on
    the strand length (as `TSAPlant.equilibrium_length`, linear stiffness)."""
    q = theta * r
    l = l0 + 0.0 * q
    for _ in range(iterations):
        p = o.sqrt(o.maximum(l * l - q * q, 1e-12))
        l = l0 + force * l / (n * p * k_s)
    return o.sqrt(o.maximum(l * l - q * q, 1e-12))


def output_stage(o, u, theta, c):
    """Supply clip and twist guard: never drive the twist further out of
    [theta_min, theta_max] once it has left it."""
    u = o.where(theta >= c["theta_max"], o.minimum(u, 0.0), u)
    u = o.where(theta <= c["theta_min"], o.maximum(u, 0.0), u)
    return o.clip(u, -c["supply_v"], c["supply_v"])
