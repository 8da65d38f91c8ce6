"""LQR with force feedback (the seed's baseline): JAX step functions and the
discrete LQR design on the linearised control model.

The law (`tsa_jax.hil._law_lqr`) cancels the load torque with the measured
tension and the back-EMF with the measured speed, which leaves, about the
operating point, `e'' = B0 u_fb` with `B0 = h_op K_t / (J R)` [m/s^2/V]. With the
integral of the error as a third state, `s = (z, e, e')`, the model is
discretised exactly (zero-order hold) at the control period and the gains
`u_fb = -(k_i z + k_p e + k_d e')` solve the discrete algebraic Riccati
equation for `Q = diag(1/z_max^2, 1/e_max^2, 1/de_max^2)`, `R = 1/u_max^2`
(Bryson's rule).
"""

from __future__ import annotations

import numpy as np

from ..hil import _law_lqr
from ._law import JAX_OPS

GAINS = _law_lqr.GAINS


def init(cfg, meas):
    return _law_lqr.init(JAX_OPS, cfg, meas)


def step(cfg, state, meas, ref):
    """`(state, measurement, reference) -> (state, voltage)` in JAX."""
    return _law_lqr.step(JAX_OPS, cfg, state, meas, ref)


def discrete_model(b0, dt):
    """Exact ZOH discretisation of `z' = e, e'' = b0 u` at period `dt`
    (arrays broadcast over leading axes of `b0`)."""
    b0 = np.asarray(b0, float)
    A = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([dt**3 / 6.0, dt * dt / 2.0, dt])
    A = np.broadcast_to(A, b0.shape + (3, 3)).copy()
    B = (b0[..., None] * B)[..., None]
    return A, B


def dare(A, B, Q, R, iterations: int = 60):
    """Stabilising solution of the discrete algebraic Riccati equation by the
    structured doubling algorithm (quadratic convergence; batched over leading
    axes). `R` is (..., 1, 1)."""
    eye = np.eye(A.shape[-1])
    Ak, Hk = A.copy(), np.broadcast_to(Q, A.shape).copy()
    Gk = B @ np.linalg.solve(R, np.swapaxes(B, -1, -2))
    for _ in range(iterations):
        M = np.linalg.inv(eye + Gk @ Hk)
        A_next = Ak @ M @ Ak
        G_next = Gk + Ak @ M @ Gk @ np.swapaxes(Ak, -1, -2)
        H_next = Hk + np.swapaxes(Ak, -1, -2) @ Hk @ M @ Ak
        done = np.max(np.abs(H_next - Hk)) <= 1e-12 * max(1.0, np.max(np.abs(H_next)))
        Ak, Gk, Hk = A_next, G_next, H_next
        if done:
            break
    return Hk


def gains(A, B, Q, R):
    """LQR gain `K` (..., 1, 3) of `u = -K s` and the Riccati solution."""
    P = dare(A, B, Q, R)
    Bt = np.swapaxes(B, -1, -2)
    K = np.linalg.solve(R + Bt @ P @ B, Bt @ P @ A)
    return K, P


def design(h_op, K_t, J, R_a, dt, e_max=1e-3, de_max=0.01, z_max=1e-3, u_max=1.0):
    """`(k_i, k_p, k_d)` of the discrete LQR at transmission `h_op` [m] (arrays
    of weights broadcast to a batch)."""
    b0 = np.asarray(h_op * K_t / (J * R_a), float)
    A, B = discrete_model(b0, dt)
    e_max, de_max, z_max, u_max = np.broadcast_arrays(*(np.asarray(a, float) for a in (e_max, de_max, z_max, u_max)))
    shape = np.broadcast_shapes(b0.shape, e_max.shape)
    A, B = np.broadcast_to(A, shape + (3, 3)), np.broadcast_to(B, shape + (3, 1))
    Q = np.zeros(shape + (3, 3))
    Q[..., 0, 0] = 1.0 / np.broadcast_to(z_max, shape) ** 2
    Q[..., 1, 1] = 1.0 / np.broadcast_to(e_max, shape) ** 2
    Q[..., 2, 2] = 1.0 / np.broadcast_to(de_max, shape) ** 2
    R = (1.0 / np.broadcast_to(u_max, shape) ** 2)[..., None, None]
    K, _ = gains(A, B, Q, R)
    k = K[..., 0, :]
    if k.ndim == 1:
        return float(k[0]), float(k[1]), float(k[2])
    return k[..., 0], k[..., 1], k[..., 2]
