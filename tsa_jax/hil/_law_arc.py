"""Corrected adaptive robust controller (ARC) with force feedback.

The seed's backstepping structure (Jiang 2020, section 5: sliding variable
`Z = de + k1 e`, virtual current `I_d`, voltage `u`, gains `k1, K, K1`) with the
corrections of the seed's review (shared/seed/NOTES.md, points 1-9):

Control model. The motor equation with the measured string tension `F`,
`K_t I = J w' + b w + tau_s (1 + mu sgn) + tau_c sgn + d`, and the string's
torque `tau_s = h F` with `h = theta r^2 / p` (exact for the helix; `p = p0 - x`
with `p0` from the rest state at reset). The load moves as `x' = c_k h w`
(kinematics; `c_k` folds the string's compliance), so `w' = x''/(c_k h) - (h'/h) w`
and, with `x'' = x_r'' + k1 e' - Z'`,

    p(x) Z' = W^T theta - I,   p = theta_1 / g,   g = theta r_hat^2 / p
    W = [ (x_r'' + k1 e')/g - g' Z / (2 g^2),  -(g'/g) w,  w,  g F,  g F sgn_r,  sgn_r,  1 ]
    theta = [ J/(c_k K_t), J/K_t, b/K_t, c_tau/K_t, mu c_tau/K_t, tau_c/K_t, d/K_t ]

linear in the unknowns: the motor inertia (reflected `J/h^2`, which dominates
the load mass; point 9), the transmission's scale `c_tau = r^2/r_hat^2`, strand
and Coulomb friction (`sgn_r = tanh(w_r / w_eps)` on the desired shaft speed
`w_r = x_r'/g`, Yao's desired compensation), and a constant torque. The term
`p' Z / 2` of the Lyapunov derivative contains the unknown `theta_1`: it is part
of the first regressor (point 1).

Step 1: `I_d = W^T theta_hat + K Z + h^2 Z / (4 eps)`, `h = sum |W_k| (hi_k - lo_k)
+ delta` (point 5: both ARC conditions hold), `theta_hat' = Proj(Gamma W Z)` with
Yao's projection and a diagonal gain scaled to each parameter's range (point 4;
bounds from the identified parameters and their uncertainty, point 7).

Step 2: at a digital rate the current settles in L_a/R ~ 30 us, so the voltage
sets it algebraically (point 8): `u = R_hat I_d + Kb_hat w + La_hat dI_d + lam Z
- K1 e2 - g2 e2` with `e2 = i - I_d` the driver's current error measured one
sample later. `lam Z` is the coupling term of the weighted Lyapunov function
(point 2); R, K_b, L_a all adapt with `e2` (point 3); the computable part of
dI_d/dt is the sampled difference, the rest is bounded by `delta1` in the
robust gain `g2 = h1^2/(4 eps1)` (point 6), which is capped at `gcap`: the
sampled current loop `e2 <- -(K1 + g2) e2 / R` is stable only for K1 + g2 < R.
"""

from __future__ import annotations

from typing import NamedTuple

from ._law_common import kinematic_estimate, output_stage, project, robust_bound, robust_term, static_length

PARAMS = ("J_ck/K_t", "J/K_t", "b/K_t", "c_tau/K_t", "mu_c_tau/K_t", "tau_c/K_t", "d/K_t")
PARAMS2 = ("R", "K_b", "L_a")
GAINS = ("k1", "K", "K1", "eps", "delta", "lam", "eps1", "delta1", "gamma", "gamma1", "w_x", "w_theta")


class ArcState(NamedTuple):
    theta: float  # filtered twist [rad]
    omega: float  # twist rate [rad/s]
    x: float  # filtered position [m]
    vb: float  # correction of the kinematic load velocity [m/s]
    v: float  # load velocity [m/s]
    p0: float  # axial length at x = 0 [m], from the rest state at reset
    a: tuple  # step-1 estimates (PARAMS)
    a2: tuple  # step-2 estimates (PARAMS2)
    I_d: float  # current demanded at the last step [A]
    omega_d: float  # speed used with it [rad/s]
    dI_d: float  # its sampled rate [A/s]
    Z: float  # sliding variable [m/s] (for logs and plots)


def init(o, c, m) -> ArcState:
    """State at the first measurement `m` (rig at rest): `p0` from statics."""
    p = static_length(o, m["theta"], m["f"], c["r"], c["k_s"], c["n"], c["l0"])
    zero = 0.0 * m["theta"]
    return ArcState(
        theta=m["theta"],
        omega=zero,
        x=m["x"],
        vb=zero,
        v=zero,
        p0=m["x"] + p,
        a=tuple(c["a0"]),
        a2=tuple(c["a2_0"]),
        I_d=m["i"],
        omega_d=zero,
        dI_d=zero,
        Z=zero,
    )


def regressor(o, c, g, p, f, omega, v, ref, de, Z):
    """Step-1 regressor `W` at transmission `g` [m] and axial length `p` [m]."""
    gdot = (c["r2"] * omega + g * v) / p
    sgn = o.tanh(ref["dx"] / (g * c["w_eps"]))
    gF = g * f
    W = (
        (ref["ddx"] + c["k1"] * de) / g - 0.5 * gdot * Z / (g * g),
        -gdot * omega / g,
        omega,
        gF,
        gF * sgn,
        sgn,
        1.0 + 0.0 * g,
    )
    return W


def step(o, c, s: ArcState, m, ref):
    dt = c["dt"]
    theta, omega, x, vb, v, g, p = kinematic_estimate(o, c, s.theta, s.omega, s.x, s.vb, s.p0, m)
    e = ref["x"] - m["x"]
    de = ref["dx"] - v
    Z = de + c["k1"] * e
    W = regressor(o, c, g, p, m["f"], omega, v, ref, de, Z)

    # step 1: virtual current
    I_a = 0.0
    for w_k, a_k in zip(W, s.a, strict=True):
        I_a = I_a + w_k * a_k
    h = robust_bound(o, W, c["a_range"], c["delta"])
    I_d = o.clip(I_a + c["K"] * Z + robust_term(h, Z, c["eps"]), -c["i_max"], c["i_max"])
    a = project(o, s.a, [g_k * w_k * Z for g_k, w_k in zip(c["a_gamma"], W, strict=True)], c["a_lo"], c["a_hi"], dt)

    # step 2: voltage; e2 is the error of the current the last voltage produced
    e2 = m["i"] - s.I_d
    W2_prev = (s.I_d, s.omega_d, s.dI_d)
    a2 = project(
        o,
        s.a2,
        [-g_k * w_k * e2 for g_k, w_k in zip(c["a2_gamma"], W2_prev, strict=True)],
        c["a2_lo"],
        c["a2_hi"],
        dt,
    )
    dI_d = (I_d - s.I_d) / dt
    W2 = (I_d, omega, dI_d)
    h2 = robust_bound(o, W2, c["a2_range"], c["delta1"])
    gain2 = o.minimum(h2 * h2 / (4.0 * c["eps1"]), c["gcap"])
    u = a2[0] * I_d + a2[1] * omega + a2[2] * dI_d + c["lam"] * Z - (c["K1"] + gain2) * e2
    u = output_stage(o, u, m["theta"], c)
    return ArcState(theta, omega, x, vb, v, s.p0, a, a2, I_d, omega, dI_d, Z), u
