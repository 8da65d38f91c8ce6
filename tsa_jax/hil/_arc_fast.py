"""The corrected ARC's step on Python floats, written out for speed: the NumPy
runtime's hot path (about 7 us a step against 12 us for `_law_arc.step` on
`FloatOps`, on the development machine).

The equations and their order of evaluation are those of `_law_arc.step` (and
its helpers in `_law_common`), which the JAX controllers run; the voltages agree
to the last bit in practice, and `tests/test_hil_controllers.py` holds them to
1e-9 V over whole closed loops.
"""

from __future__ import annotations

import math

from ._law_arc import ArcState


def pack(c: dict) -> tuple:
    """The constants of a full (float) ARC configuration, in the order `step`
    unpacks them."""
    return (
        c["dt"], c["ab_theta_a"], c["ab_theta_b"], c["ab_x_a"], c["ab_x_b"], c["c_k"], c["r2"], c["p_floor"],
        c["theta_floor"], c["k1"], c["w_eps"], c["K"], 4.0 * c["eps"], c["delta"], c["i_max"],
        tuple(c["a_gamma"]), tuple(c["a_lo"]), tuple(c["a_hi"]), tuple(c["a_range"]),
        tuple(c["a2_gamma"]), tuple(c["a2_lo"]), tuple(c["a2_hi"]), tuple(c["a2_range"]),
        c["delta1"], 4.0 * c["eps1"], c["gcap"], c["lam"], c["K1"],
        c["theta_max"], c["theta_min"], c["supply_v"],
    )  # fmt: skip


def _project(est, rates, lo, hi, dt):
    out = []
    for e, r, a, b in zip(est, rates, lo, hi, strict=True):
        if not ((r > 0.0 and e >= b) or (r < 0.0 and e <= a)):
            e = e + dt * r
        out.append(a if e < a else (b if e > b else e))
    return tuple(out)


def step(k: tuple, s: ArcState, m, ref, _tanh=math.tanh):
    (dt, a_th, b_th, a_x, b_x, c_k, r2, p_floor, th_floor, k1, w_eps, K, eps4, delta, i_max,
     a_gamma, a_lo, a_hi, a_rng, a2_gamma, a2_lo, a2_hi, a2_rng, delta1, eps1_4, gcap, lam, K1,
     th_max, th_min, supply) = k  # fmt: skip
    theta, xm = m["theta"], m["x"]
    # kinematic_estimate
    pred = s.theta + dt * s.omega
    res = theta - pred
    theta_f = pred + a_th * res
    omega = s.omega + (b_th / dt) * res
    p = s.p0 - xm
    if p < p_floor:
        p = p_floor
    g = (theta if theta > th_floor else th_floor) * r2 / p
    v_kin = c_k * g * omega
    pred = s.x + dt * (v_kin + s.vb)
    res = xm - pred
    x_f = pred + a_x * res
    vb = s.vb + (b_x / dt) * res
    v = v_kin + vb
    # step 1
    e = ref["x"] - xm
    de = ref["dx"] - v
    Z = de + k1 * e
    gdot = (r2 * omega + g * v) / p
    sgn = _tanh(ref["dx"] / (g * w_eps))
    gF = g * m["f"]
    W = (
        (ref["ddx"] + k1 * de) / g - 0.5 * gdot * Z / (g * g),
        -gdot * omega / g,
        omega,
        gF,
        gF * sgn,
        sgn,
        1.0,
    )
    I_a = 0.0
    h = delta
    for w_k, a_k, d_k in zip(W, s.a, a_rng, strict=True):
        I_a = I_a + w_k * a_k
        h = h + abs(w_k) * d_k
    I_d = I_a + K * Z + h * h * Z / eps4
    I_d = -i_max if I_d < -i_max else (i_max if I_d > i_max else I_d)
    a = _project(s.a, [g_k * w_k * Z for g_k, w_k in zip(a_gamma, W, strict=True)], a_lo, a_hi, dt)
    # step 2
    e2 = m["i"] - s.I_d
    rates2 = [-g_k * w_k * e2 for g_k, w_k in zip(a2_gamma, (s.I_d, s.omega_d, s.dI_d), strict=True)]
    a2 = _project(s.a2, rates2, a2_lo, a2_hi, dt)
    dI_d = (I_d - s.I_d) / dt
    h2 = delta1 + abs(I_d) * a2_rng[0] + abs(omega) * a2_rng[1] + abs(dI_d) * a2_rng[2]
    gain2 = h2 * h2 / eps1_4
    if gain2 > gcap:
        gain2 = gcap
    u = a2[0] * I_d + a2[1] * omega + a2[2] * dI_d + lam * Z - (K1 + gain2) * e2
    # output_stage
    if theta >= th_max and u > 0.0:
        u = 0.0
    if theta <= th_min and u < 0.0:
        u = 0.0
    u = -supply if u < -supply else (supply if u > supply else u)
    return ArcState(theta_f, omega, x_f, vb, v, s.p0, a, a2, I_d, omega, dI_d, Z), u
