"""The TSA plant and its fast integrator in plain NumPy (no JAX).

A line-for-line twin of `tsa_jax._plant.TSAPlant.substep` and `output`, for the
rig emulator (real time, one trajectory) and as the vectorised-NumPy baseline of
the simulator benchmark. Parameters are a mapping of `Params` names to floats or
to arrays that broadcast against the state (a batch).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ._effects import OMEGA_EPS, V_EPS

_TWO_PI = 2.0 * math.pi
NOMINAL = {
    "R": 9.7, "L_a": 3e-4, "K_t": 0.1186, "K_b": 0.0611, "J": 3.6e-4, "b": 2e-4, "r": 8e-4,
    "k_s": 4e4, "c_s": 5.0, "f_c": 0.3, "c_v": 1.0, "p0": 0.49, "f_asym": 0.0, "mu_s": 0.0,
    "tau_c": 0.0, "u_dz": 0.0, "d": 0.0, "i_off": 0.0, "rho": 0.0, "kappa": 0.0,
}  # fmt: skip


class NumpyTSA:
    """Plant with rig constants `n, l0, m, k_ext, x_ext, g` and parameters `p`.

    State components are passed separately, `(theta, omega, i, x, v)`, each a
    float or an array (one entry per trajectory).
    """

    def __init__(self, params: Mapping, n=2.0, l0=0.5, m=0.5, k_ext=0.0, x_ext=0.0, g=9.81):
        unknown = set(params) - set(NOMINAL)
        if unknown:
            raise KeyError(f"unknown parameter(s): {sorted(unknown)}")
        self.p = {**NOMINAL, **{k: np.asarray(v, float) for k, v in params.items()}}
        self.n, self.l0, self.m, self.k_ext, self.x_ext, self.g = n, l0, m, k_ext, x_ext, g

    @classmethod
    def from_rig(cls, params: Mapping, rig) -> NumpyTSA:
        """From a `RigConfig` (the sidecar's rig block)."""
        return cls(
            params,
            n=float(rig.n_strands),
            l0=rig.string_length_m,
            m=rig.load_mass_kg,
            k_ext=rig.spring_k_n_per_m,
            x_ext=rig.spring_free_x_m,
            g=rig.g_m_per_s2,
        )

    def voltage(self, u):
        return np.sign(u) * np.maximum(np.abs(u) - self.p["u_dz"], 0.0)

    def string(self, theta, omega, x, v):
        """(p, l, taut, F_z, tau_s), as `TSAPlant.string`."""
        P = self.p
        p = P["p0"] - x
        r_eff = P["r"] * (1.0 + P["rho"] * theta / _TWO_PI)
        q = theta * r_eff
        dq = r_eff + theta * P["r"] * P["rho"] / _TWO_PI
        l = np.sqrt(p * p + q * q)
        delta = l - self.l0
        ddelta = (q * dq * omega - p * v) / l
        spring = P["k_s"] * delta * (1.0 + P["kappa"] * delta)
        T_el = spring + P["c_s"] * ddelta
        taut = (delta > 0) & (T_el > 0)
        T = np.where(taut, T_el, 0.0)
        nT_over_l = self.n * T / l
        return p, l, taut, nT_over_l * p, nT_over_l * q * dq

    def force(self, theta, omega, x, v):
        return self.string(theta, omega, x, v)[3]

    def prepare(self, h):
        P = self.p
        E = np.exp(-h * P["R"] / P["L_a"])
        phi = (1.0 - E) * P["L_a"] / (P["R"] * h)
        return E, phi, P["K_t"] * P["K_b"] * (1.0 - phi) / P["R"]

    def substep(self, y, u, h, consts):
        """One substep on the internal (staggered) state, as `TSAPlant.substep`."""
        P = self.p
        theta, omega, i, x, v = y
        E, phi, emf_damping = consts
        u_m = self.voltage(u)
        i_ss = (u_m - P["K_b"] * omega) / P["R"]
        i_mean = i_ss + (i - i_ss) * phi
        p, l, taut, F_z, tau_s = self.string(theta, omega, x, v)
        t_w = np.tanh(omega / OMEGA_EPS)
        torque = P["K_t"] * i_mean - tau_s * (1.0 + P["mu_s"] * t_w) - P["b"] * omega - P["tau_c"] * t_w
        d_torque = P["b"] + P["tau_c"] * (1.0 - t_w * t_w) / OMEGA_EPS
        t_v = np.tanh(v / V_EPS)
        sech2_v = 1.0 - t_v * t_v
        friction = P["f_c"] * t_v + P["f_asym"] * np.abs(t_v)
        d_friction = (P["f_c"] + np.abs(P["f_asym"])) * sech2_v / V_EPS  # continuous slope
        force = (F_z - self.m * self.g - self.k_ext * (x - self.x_ext)) - friction - P["c_v"] * v
        pl = p / l
        d_force = P["c_v"] + d_friction + np.where(taut, self.n * P["c_s"] * pl * pl, 0.0)
        omega_n = omega + h * (torque / P["J"]) / (1.0 + 0.5 * h * (d_torque + emf_damping) / P["J"])
        v_n = v + h * (force / self.m) / (1.0 + 0.5 * h * d_force / self.m)
        i_ss1 = (u_m - P["K_b"] * omega_n) / P["R"]
        lag = (i_ss1 - i_ss) / h * (P["L_a"] / P["R"])
        return (theta + h * omega_n, omega_n, i_ss1 - lag + (i - i_ss + lag) * E, x + h * v_n, v_n)

    @staticmethod
    def to_internal(y, h):
        """Physical state -> the integrator's (positions half a substep ahead)."""
        theta, omega, i, x, v = y
        return (theta + 0.5 * h * omega, omega, i, x + 0.5 * h * v, v)

    @staticmethod
    def to_physical(z, h):
        theta, omega, i, x, v = z
        return (theta - 0.5 * h * omega, omega, i, x - 0.5 * h * v, v)

    def advance(self, y, u, dt, substeps: int, consts=None):
        """Physical state after one sample interval (as `tsa_jax.advance`)."""
        h = dt / substeps
        consts = self.prepare(h) if consts is None else consts
        z = self.to_internal(y, h)
        for _ in range(substeps):
            z = self.substep(z, u, h, consts)
        return self.to_physical(z, h)

    def output(self, y):
        """(theta, i + i_off, x, F_z), no sensor delay."""
        theta, omega, i, x, v = y
        return theta, i + self.p["i_off"], x, self.force(theta, omega, x, v)

    def equilibrium_length(self, theta, tension_force, iterations: int = 8):
        """Axial length p [m] at which the string pulls `tension_force` [N] at
        twist `theta`, at rest (the fixed point of `TSAPlant.equilibrium_length`)."""
        P = self.p
        q = theta * P["r"] * (1.0 + P["rho"] * theta / _TWO_PI)
        l = self.l0 + np.zeros_like(np.asarray(q, float))
        for _ in range(iterations):
            p = np.sqrt(np.maximum(l * l - q * q, 1e-12))
            T = tension_force * l / (self.n * p)
            delta = 2.0 * T / (P["k_s"] * (1.0 + np.sqrt(1.0 + 4.0 * P["kappa"] * T / P["k_s"])))
            l = self.l0 + delta
        return np.sqrt(np.maximum(l * l - q * q, 1e-12))

    def simulate(self, u: np.ndarray, y0, dt: float, substeps: int = 10) -> np.ndarray:
        """Outputs `(..., N, 4)` (no sensor delay) for inputs `u` of shape `(..., N)`."""
        u = np.asarray(u, float)
        n = u.shape[-1]
        y = tuple(np.broadcast_to(np.asarray(c, float), u.shape[:-1]).copy() for c in y0)
        consts = self.prepare(dt / substeps)
        out = np.empty(u.shape + (4,))
        for k in range(n):
            out[..., k, :] = np.stack(self.output(y), axis=-1)
            y = self.advance(y, u[..., k], dt, substeps, consts)
        return out
