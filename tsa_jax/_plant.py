"""The TSA rig: motor electrics, compliant string, guided load (DESIGN.md section 3).

State `y = (theta, omega, i, x, v)`, input `u` [V], outputs
`(theta_rad, i_A, x_m, f_N)`. Every catalogue effect of section 3.1 is a term
that vanishes exactly when its parameter is zero, so one compiled function serves
the baseline and all effects.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ._effects import EFFECT_NAMES, OMEGA_EPS, V_EPS
from ._params import PARAM_SPECS, Params, Rig
from ._plantbase import AbstractPlant

THETA, OMEGA, CURRENT, X, V = range(5)
_TWO_PI = 2.0 * math.pi


class StringForces(eqx.Module):
    """Helix quantities at one state: length `l` [m], stretch `delta` [m],
    tension `T` [N] per strand, axial pull `F_z` [N], shaft torque `tau_s` [N m],
    and `taut` (delta > 0 and T > 0)."""

    p: Array
    l: Array
    delta: Array
    T: Array
    F_z: Array
    tau_s: Array
    taut: Array


class TSAPlant(AbstractPlant):
    """Twisted-string actuator with DC motor and guided load.

    `terms` names the catalogue effects whose terms are compiled in (all by
    default). It exists so that tests can check, bit for bit, that an effect at
    zero equals the model without its term, and so that a fit of fewer effects
    compiles a smaller graph; effects are selected through parameter values.
    `extra` adds a force/torque term outside the catalogue (a synthetic hidden
    mechanism, or the learned correction of `identification`).
    """

    rig: Rig
    terms: frozenset = eqx.field(static=True, default=frozenset(EFFECT_NAMES))
    # An extra mechanism outside the catalogue: a hashable callable
    # `extra(theta, omega, x, v, weights) -> (force on the load [N], torque on the
    # shaft [N m])`, weights from `params.extra`. None: no such term.
    extra: object = eqx.field(static=True, default=None)

    state_names: ClassVar[tuple[str, ...]] = ("theta", "omega", "i", "x", "v")
    output_names: ClassVar[tuple[str, ...]] = ("theta", "i", "x", "f")

    def param_specs(self):
        return PARAM_SPECS

    def _has(self, effect: str) -> bool:
        return effect in self.terms

    # --- physics ---------------------------------------------------------------

    def voltage(self, u, params: Params):
        """Voltage the motor sees: `sign(u) max(|u| - u_dz, 0)` (dead band)."""
        if self._has("deadzone"):
            return jnp.sign(u) * jnp.maximum(jnp.abs(u) - params.u_dz, 0.0)
        return u

    def string(self, theta, omega, x, v, params: Params) -> StringForces:
        """Helix of n strands, radius r(theta), unloaded length l0:

        l = sqrt(p^2 + q^2), q = theta r(theta), p = p0 - x, delta = l - l0
        T = max(k_s delta (1 + kappa delta) + c_s d(delta)/dt, 0) if delta > 0
        F_z = n T p / l,  tau_s = n T q (dq/dtheta) / l
        """
        rig = self.rig
        p = params.p0 - x
        if self._has("radius_growth"):
            r_eff = params.r * (1.0 + params.rho * theta / _TWO_PI)
            q = theta * r_eff
            dq = r_eff + theta * params.r * params.rho / _TWO_PI
        else:
            q = theta * params.r
            dq = params.r
        l = jnp.sqrt(p * p + q * q)
        delta = l - rig.l0
        ddelta = (q * dq * omega - p * v) / l
        spring = params.k_s * delta
        if self._has("nonlinear_stiffness"):
            spring = spring * (1.0 + params.kappa * delta)
        T_el = spring + params.c_s * ddelta
        taut = (delta > 0) & (T_el > 0)
        T = jnp.where(taut, T_el, 0.0)
        nT_over_l = rig.n * T / l
        return StringForces(p=p, l=l, delta=delta, T=T, F_z=nT_over_l * p, tau_s=nT_over_l * q * dq, taut=taut)

    def _accelerations(self, y, i, params: Params):
        """Shaft and load accelerations with current `i`, and their stiff diagonal
        Jacobian entries d(omega')/d(omega), d(v')/d(v) (friction smoothing and
        damping; used by the linearly implicit velocity update)."""
        rig = self.rig
        theta, omega, x, v = y[THETA], y[OMEGA], y[X], y[V]
        s = self.string(theta, omega, x, v, params)

        t_w = jnp.tanh(omega / OMEGA_EPS)
        tau_string = s.tau_s
        if self._has("strand_friction"):
            tau_string = tau_string * (1.0 + params.mu_s * t_w)
        torque = params.K_t * i - tau_string - params.b * omega
        d_torque = params.b
        if self._has("motor_coulomb"):
            torque = torque - params.tau_c * t_w
            d_torque = d_torque + params.tau_c * (1.0 - t_w * t_w) / OMEGA_EPS
        a_w = torque / params.J

        t_v = jnp.tanh(v / V_EPS)
        friction = params.f_c * t_v
        # Friction's stiffness for the implicit step. With asymmetry the exact
        # slope jumps at v = 0 (|tanh| has a kink), which would make the discrete
        # map discontinuous; the larger of the two slopes is continuous and stable.
        f_slope = params.f_c
        if self._has("asymmetric_friction"):
            friction = friction + params.f_asym * jnp.abs(t_v)
            f_slope = f_slope + jnp.abs(params.f_asym)
        d_friction = f_slope * (1.0 - t_v * t_v) / V_EPS
        force = (s.F_z - rig.m * rig.g - rig.k_ext * (x - rig.x_ext)) - friction - params.c_v * v
        pl = s.p / s.l
        d_force = params.c_v + d_friction + jnp.where(s.taut, rig.n * params.c_s * pl * pl, 0.0)
        if self.extra is not None:
            w = params.extra
            f_x, df_dv = jax.jvp(lambda vv: self.extra(theta, omega, x, vv, w)[0], (v,), (jnp.ones_like(v),))
            t_x, dt_dw = jax.jvp(lambda ww: self.extra(theta, ww, x, v, w)[1], (omega,), (jnp.ones_like(omega),))
            force = force + f_x
            # only damping-like slopes enter the implicit factor (smoothly: a
            # kink here would make the discrete map discontinuous)
            d_force = d_force + _smooth_positive(-df_dv, 1.0)
            a_w = a_w + t_x / params.J
            d_torque = d_torque + _smooth_positive(-dt_dw, 1e-6)
        a_v = force / rig.m
        return a_w, a_v, d_torque, d_force, s

    def rates(self, y, u, params: Params):
        """dy/dt as a tuple, for `y` a state vector or a tuple of (equally shaped)
        component arrays: (omega, omega', i', v, v') with

            L_a di/dt   = u - R i - K_b omega
            J domega/dt = K_t i - tau_s (1 + mu_s tanh(omega/omega_eps)) - b omega
                          - tau_c tanh(omega/omega_eps)
            m dv/dt     = F_z - m g - k_ext (x - x_ext) - friction(v) - c_v v
        """
        u_m = self.voltage(u, params)
        a_w, a_v, *_ = self._accelerations(y, y[CURRENT], params)
        di = (u_m - params.R * y[CURRENT] - params.K_b * y[OMEGA]) / params.L_a
        return (y[OMEGA], a_w, di, y[V], a_v)

    def vector_field(self, y, u, params: Params):
        return jnp.stack(self.rates(y, u, params))

    # --- integration -----------------------------------------------------------

    def prepare(self, params: Params, h):
        """Per-simulation constants of a substep `h`: the current's decay
        `E = exp(-h R / L_a)`, the weight `phi = (1 - E) L_a / (R h)` of the
        initial deviation in the substep's mean current, and the back-EMF damping
        `K_t K_b (1 - phi) / R` that the mean current implies."""
        E = jnp.exp(-h * params.R / params.L_a)
        phi = (1.0 - E) * params.L_a / (params.R * h)
        return (E, phi, params.K_t * params.K_b * (1.0 - phi) / params.R)

    def to_internal(self, y, h):
        """Physical state -> the integrator's: positions staggered half a substep
        ahead, `theta + h/2 omega`, `x + h/2 v` (see `substep`)."""
        return (y[THETA] + 0.5 * h * y[OMEGA], y[OMEGA], y[CURRENT], y[X] + 0.5 * h * y[V], y[V])

    def to_physical(self, y, h):
        """The integrator's state -> positions at the velocities' time."""
        return (y[THETA] - 0.5 * h * y[OMEGA], y[OMEGA], y[CURRENT], y[X] - 0.5 * h * y[V], y[V])

    def substep(self, y, u, params: Params, consts, h):
        """One substep of length `h` with `u` held, on the internal state.

        The current is integrated exactly (for a steady current `i_ss = (u - K_b
        omega)/R` that ramps with the speed), so L_a/R ~ 30 us needs no small
        steps, and the torque uses its mean over the substep. The velocities take a linearly implicit step,
        trapezoidal on their stiff diagonal (friction smoothing v_eps = 1 mm/s,
        damping, back-EMF): `w <- w + h a / (1 - (h/2) da/dw)`, A-stable; the
        positions a step with the new velocities. With the positions read half a
        substep ahead (`to_internal`), that is the leapfrog scheme: second order,
        symplectic for the stiff string oscillation, one force evaluation a step.
        """
        E, phi, emf_damping = consts
        u_m = self.voltage(u, params)
        i_ss = (u_m - params.K_b * y[OMEGA]) / params.R
        # the torque acts with the substep's mean current (exact for the frozen
        # speed): after a voltage step, the L_a/R lag costs an impulse, kept here
        i_mean = i_ss + (y[CURRENT] - i_ss) * phi
        a_w, a_v, d_torque, d_force, _ = self._accelerations(y, i_mean, params)
        omega = y[OMEGA] + h * a_w / (1.0 + 0.5 * h * (d_torque + emf_damping) / params.J)
        v = y[V] + h * a_v / (1.0 + 0.5 * h * d_force / self.rig.m)
        # The current at the end of the substep, exact for a steady current that
        # ramps linearly with the speed: i_ss(t) = i_ss0 + b t, lag b L_a / R.
        i_ss1 = (u_m - params.K_b * omega) / params.R
        lag = (i_ss1 - i_ss) / h * (params.L_a / params.R)
        i_end = i_ss1 - lag + (y[CURRENT] - i_ss + lag) * E
        return (y[THETA] + h * omega, omega, i_end, y[X] + h * v, v)

    # --- outputs ---------------------------------------------------------------

    def force(self, y, params: Params):
        """Axial tension at the load [N] (what the force gauge reads)."""
        return self.string(y[THETA], y[OMEGA], y[X], y[V], params).F_z

    def output(self, y, params: Params):
        """(theta, i + i_off, x, F_z) without the sensor delay, stacked on axis 0."""
        return jnp.stack(self._outputs(y, params))

    def _outputs(self, y, params: Params):
        i = y[CURRENT]
        if self._has("current_offset"):
            i = i + params.i_off
        return (y[THETA], i, y[X], self.force(y, params))

    def sample(self, y, u, params: Params):
        """What the sensors see at a sample time, taken inside the simulation loop:
        `(theta, i + i_off, x, f, dx/dt, df/dt)`; the rates serve the delay."""
        theta, i, x, f = self._outputs(y, params)
        if not self._has("sensor_delay"):
            return (theta, i, x, f)
        dy = self.rates(y, u, params)
        f_dot = jax.jvp(lambda z: self.force(z, params), (tuple(y),), (dy,))[1]
        return (theta, i, x, f, y[V], f_dot)

    def observe(self, samples, params: Params, dt):
        """Outputs `(N, 4)` from the sequences that `sample` produced; `x` and `f`
        delayed by `d` [s].

        The delayed value is a cubic Hermite interpolant of the sampled channel and
        its exact time derivative (dx/dt = v; df/dt by a Jacobian-vector product
        along the vector field), so it is C1 in `d` and exact at `d = 0`. Before
        the log starts the rig is taken to be at rest.
        """
        theta, i, x, f = samples[:4]
        if self._has("sensor_delay"):
            s = params.d / dt
            x = hermite_delay(x, samples[4], s, dt)
            f = hermite_delay(f, samples[5], s, dt)
        return jnp.stack([theta, i, x, f], axis=-1)

    # --- statics ---------------------------------------------------------------

    def equilibrium_length(self, theta, tension_force, params: Params, iterations: int = 8):
        """Axial length p [m] at which the string pulls `tension_force` [N] at twist
        `theta`, at rest: solves n T p / l = F with T = k_s delta (1 + kappa delta).

        Fixed-point iteration on the stretch (contraction factor ~ delta / l,
        about 1e-4), in a `lax` loop so it compiles small and differentiates.
        """
        rig = self.rig
        if self._has("radius_growth"):
            q = theta * params.r * (1.0 + params.rho * theta / _TWO_PI)
        else:
            q = theta * params.r
        kappa = params.kappa if self._has("nonlinear_stiffness") else 0.0

        def body(_, l):
            p = jnp.sqrt(jnp.maximum(l * l - q * q, 1e-12))
            T = tension_force * l / (rig.n * p)
            # k_s delta (1 + kappa delta) = T  ->  delta = 2T / (k_s (1 + sqrt(1 + 4 kappa T / k_s)))
            delta = 2.0 * T / (params.k_s * (1.0 + jnp.sqrt(1.0 + 4.0 * kappa * T / params.k_s)))
            return rig.l0 + delta

        l = jax.lax.fori_loop(0, iterations, body, rig.l0 + jnp.zeros_like(q))
        return jnp.sqrt(jnp.maximum(l * l - q * q, 1e-12))


def _smooth_positive(x, c):
    """max(x, 0), smoothed over a width c: (x + sqrt(x^2 + c^2)) / 2."""
    return 0.5 * (x + jnp.sqrt(x * x + c * c))


def hermite_delay(y, ydot, s, dt):
    """`y(t_k - s dt)` on a uniform grid from samples `y` and derivatives `ydot`
    (shape `(N,)`), by cubic Hermite interpolation; `y[0]` at rest before the
    first sample. `-1 <= s < N` (a negative s reads ahead, up to a sample)."""
    n = y.shape[0]
    m = jnp.floor(s)
    tau = 1.0 - (s - m)  # position inside [t_a, t_b], 1 at t_b
    # Shifting by m samples is a dynamic slice of the channel padded with its
    # initial value (a contiguous copy; a gather is several times slower).
    yd = ydot * dt
    # padded with the rest state before the log and the last sample after it,
    # so that a small negative s (a lead, as a fit may try) stays continuous
    y_pad = jnp.concatenate([jnp.full((n + 1,), y[0], y.dtype), y, jnp.full((2,), y[-1], y.dtype)])
    d_pad = jnp.concatenate([jnp.zeros((n + 1,), yd.dtype), yd, jnp.zeros((2,), yd.dtype)])
    start = n + 1 - m.astype(jnp.int32)
    b = jax.lax.dynamic_slice_in_dim(y_pad, start, n)
    bd = jax.lax.dynamic_slice_in_dim(d_pad, start, n)
    a = jax.lax.dynamic_slice_in_dim(y_pad, start - 1, n)
    ad = jax.lax.dynamic_slice_in_dim(d_pad, start - 1, n)
    t2 = tau * tau
    t3 = t2 * tau
    h00 = 2.0 * t3 - 3.0 * t2 + 1.0
    h10 = t3 - 2.0 * t2 + tau
    h01 = 3.0 * t2 - 2.0 * t3
    h11 = t3 - t2
    return h00 * a + h10 * ad + h01 * b + h11 * bd
