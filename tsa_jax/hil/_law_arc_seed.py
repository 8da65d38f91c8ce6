"""Seed-faithful ARC: the structure of Jiang 2020, eqs. (17)-(83), with only the
changes needed to run it on a sampled rig.

As printed (kept): `e = x_d - x`, `Z = e' + k1 e` (17); the load model
`p(x) Z' = W theta - I` with `K_tau(x) = alpha + beta exp(-gamma x)` (11, 23),
which has the load mass as the only inertia;

    W = [ A,  A E,  1/K_t,  E/K_t ],  A = (m (x_d'' + k1 e' + g) + F_L) / K_t,  E = exp(-gamma x)
    theta = [ alpha, beta, alpha (f - Delta), beta (f - Delta) ]

`I_d = W theta_hat + p' Z / 2 + K Z + Z (W theta_m)^2 / eps` (29, 41),
`theta_hat' = W^T Z` (32); `u = W1 theta1_hat - K1 e2 - e2 (W1 theta1_m)^2 / eps1`
with `W1 = [I, w, I_d']`, `theta1 = [R, K_b, L]`, `e2 = I - I_d` (57-70) and the
adaptation of eq. (64), including its third law `L_hat' = -I_d' Z` (the error
the review flags, point 3, is kept).

Changes, each needed to run (shared/seed/NOTES.md numbers in brackets):
1. `p'` is computed with the estimate, `p' = -(m/K_t) beta_hat gamma E v` [1].
2. The external force `F_L` is the one the force gauge measures (the seed's
   "ARC with force feedback"; eq. 12 says it "can be measured by the force
   sensor"): `F_L = F_meas - m g`, which the string carries beyond the weight.
3. Adaptation gains: the identity gain of eq. (32) moves `alpha` (~1e-4 m) by
   ~1 m/s; a diagonal gain `gamma * range_k / scale_k` is used, and estimates are
   clipped to their bounds (no projection otherwise) [4].
4. Bounds: Table 3's belong to the seed's rig (and imply kN loads); they are
   derived from the identified parameters instead [7].
5. Digital rate: `I_d'` is the sampled difference; the robust voltage gain
   `g = (W1 theta1_m)^2 / eps1` is capped at `gcap = 0.9 (2 R_min) - K1`: with
   the current settling within a sample, `i <- ((R_hat - K1 - g) i + ...) / R`,
   stable only for `K1 + g < R_hat + R`. Without the cap, the small `eps1` the
   seed allows ("arbitrarily small") makes the loop chatter between the supply
   rails (seed rig, eps1 = 0.1: 37 mm error instead of 9 mm) [8].
6. `e'` needs the load velocity: an alpha-beta filter on the linear encoder.
"""

from __future__ import annotations

from typing import NamedTuple

from ._law_common import alpha_beta, output_stage

PARAMS = ("alpha", "beta", "alpha_fd", "beta_fd")
PARAMS2 = ("R", "K_b", "L_a")
GAINS = ("k1", "K", "K1", "eps", "eps1", "gamma", "gamma1", "w_x", "w_theta")


class ArcSeedState(NamedTuple):
    theta: float
    omega: float
    x: float
    v: float
    a: tuple  # theta_hat (PARAMS)
    a2: tuple  # theta1_hat (PARAMS2)
    I_d: float
    Z: float


def init(o, c, m) -> ArcSeedState:
    zero = 0.0 * m["theta"]
    return ArcSeedState(
        theta=m["theta"],
        omega=zero,
        x=m["x"],
        v=zero,
        a=tuple(c["a0"]),
        a2=tuple(c["a2_0"]),
        I_d=m["i"],
        Z=zero,
    )


def _clip_all(o, est, lo, hi):
    return tuple(o.clip(e, a, b) for e, a, b in zip(est, lo, hi, strict=True))


def step(o, c, s: ArcSeedState, m, ref):
    dt = c["dt"]
    theta, omega = alpha_beta(s.theta, s.omega, m["theta"], c["ab_theta_a"], c["ab_theta_b"], dt)
    x, v = alpha_beta(s.x, s.v, m["x"], c["ab_x_a"], c["ab_x_b"], dt)
    k1, Kt, mass = c["k1"], c["K_t"], c["m"]
    e = ref["x"] - m["x"]
    de = ref["dx"] - v
    Z = de + k1 * e
    E = o.exp(-c["gamma_tau"] * m["x"])
    F_L = m["f"] - mass * c["g"]
    A = (mass * (ref["ddx"] + k1 * de + c["g"]) + F_L) / Kt
    W = (A, A * E, 1.0 / Kt + 0.0 * A, E / Kt)
    W_theta_hat = sum(w * a for w, a in zip(W, s.a, strict=True))
    W_theta_m = sum(w * t for w, t in zip(W, c["a_range"], strict=True))  # signed, as printed
    p_dot = -(mass / Kt) * s.a[1] * c["gamma_tau"] * E * v
    I_d = W_theta_hat + 0.5 * p_dot * Z + c["K"] * Z + Z * W_theta_m * W_theta_m / c["eps"]
    I_d = o.clip(I_d, -c["i_max"], c["i_max"])
    a = _clip_all(
        o,
        tuple(a + dt * g * w * Z for a, g, w in zip(s.a, c["a_gamma"], W, strict=True)),
        c["a_lo"],
        c["a_hi"],
    )

    # step 2 (eqs. 57-70), e2 = I - I_d at this sample
    i = m["i"]
    e2 = i - I_d
    dI_d = (I_d - s.I_d) / dt
    W1 = (i, omega, dI_d)
    W1_theta1_m = sum(w * t for w, t in zip(W1, c["a2_range"], strict=True))
    gain = o.minimum(W1_theta1_m * W1_theta1_m / c["eps1"], c["gcap"])
    u = W1[0] * s.a2[0] + W1[1] * s.a2[1] + W1[2] * s.a2[2] - (c["K1"] + gain) * e2
    errs = (e2, e2, Z)  # eq. (64) as printed: the third law adapts with Z
    a2 = _clip_all(
        o,
        tuple(a - dt * g * w * er for a, g, w, er in zip(s.a2, c["a2_gamma"], W1, errs, strict=True)),
        c["a2_lo"],
        c["a2_hi"],
    )
    u = output_stage(o, u, m["theta"], c)
    return ArcSeedState(theta, omega, x, v, a, a2, I_d, Z), u
