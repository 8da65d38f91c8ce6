"""LQR with force feedback (the seed's baseline).

The measured string tension cancels the load torque and the measured speed
the back-EMF, so that about the operating point the load obeys
`e'' = B0 u_fb`, `B0 = h_op K_t / (J R)` (linearised control model, `h` the
transmission ratio at the operating point). The state feedback on
`(integral of e, e, e')`, `e = x - x_r`, is the discrete LQR of that model
(`tsa_jax.control.lqr.design`):

    u = Kb w + (R/K_t) (g F + b w + J x_r'' / g) - k_i z - k_p e - k_d e'

with `g = theta r^2 / (p0 - x)` and `p0` from the rest state at reset. The
integral stops while the output saturates (anti-windup).
"""

from __future__ import annotations

from typing import NamedTuple

from ._law_common import kinematic_estimate, output_stage, static_length

GAINS = ("k_i", "k_p", "k_d", "w_x", "w_theta")


class LqrState(NamedTuple):
    theta: float
    omega: float
    x: float
    vb: float
    v: float
    p0: float
    z: float  # integral of the tracking error [m s]


def init(o, c, m) -> LqrState:
    p = static_length(o, m["theta"], m["f"], c["r"], c["k_s"], c["n"], c["l0"])
    zero = 0.0 * m["theta"]
    return LqrState(theta=m["theta"], omega=zero, x=m["x"], vb=zero, v=zero, p0=m["x"] + p, z=zero)


def step(o, c, s: LqrState, m, ref):
    dt = c["dt"]
    theta, omega, x, vb, v, g, _ = kinematic_estimate(o, c, s.theta, s.omega, s.x, s.vb, s.p0, m)
    e = m["x"] - ref["x"]
    de = v - ref["dx"]
    z = s.z + dt * e
    ff = c["K_b"] * omega + (c["R"] / c["K_t"]) * (g * m["f"] + c["b"] * omega + c["J"] * ref["ddx"] / g)
    u_raw = ff - c["k_i"] * z - c["k_p"] * e - c["k_d"] * de
    z = o.where(o.abs(u_raw) < c["supply_v"], z, s.z)
    u = output_stage(o, u_raw, m["theta"], c)
    return LqrState(theta, omega, x, vb, v, s.p0, z), u
