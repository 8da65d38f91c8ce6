"""The TSA rig as a `FitModel`: p0 from the statics, window states from the
measured force, equation-error starting values.

Two pitfalls of DESIGN.md section 6 shape this module: `p0` is not fitted but
derived from the rest state at the start of the log, `p0 = x_rest + x_zero +
p(theta_rest, f_rest)`, a differentiable function of `r, k_s, kappa, rho`; and each window's
load position comes from inverting `F_z(theta, x) = f_measured`, not from the
coarse linear encoder, so the window starts with the tension it was measured at.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

import tsa_jax as T
from tsa_jax._plant import OMEGA, THETA, V, X
from tsa_jax.logs import Log

from ._data import LogData
from ._filters import savgol
from ._idim import equation_error_estimates
from ._model import FitModel

REST_OFFSET = "x_zero"

OUTPUT_COLUMNS = ("theta_rad", "i_A", "x_m", "f_N")
STRING_OMEGA_H = 1.2  # largest omega_s h a fit may reach (see `penalties`)
PENALTY_WEIGHT = 1e9  # residual 1e5 at 1 % past the limit: its square outweighs a fit's data term (1e8-1e9 at a start)


def string_mode_ratio(k_s, n, m, h):
    """`omega_s h / STRING_OMEGA_H`, `omega_s = sqrt(n k_s / m)` [rad/s]: the string's
    axial mode against the substep `h` [s]; 1 is as far as a fit may go."""
    return h * jnp.sqrt(n * k_s / m) / STRING_OMEGA_H


def stiffness_warning(values: dict, rig, h: float) -> str | None:
    """A sentence when the fitted k_s sits at the limit `penalties` sets (the data
    pushed it there: either they say little about it, the string being near rigid
    beside a soft spring, or they want a stiffer string than substeps of `h` [s]
    resolve), else None."""
    ratio = float(string_mode_ratio(values["k_s"], rig.n_strands, rig.load_mass_kg, h))
    if ratio < 0.98:
        return None
    return (
        f"the fitted string stiffness k_s = {values['k_s']:.3g} N/m sits at the largest that "
        f"{1e3 * h:.2g} ms integration substeps resolve on a {rig.load_mass_kg:.2g} kg load: the log "
        "may not determine it, or it wants a stiffer string (more --substeps raise the limit)"
    )


def rest_state(theta: np.ndarray, x: np.ndarray, f: np.ndarray, dt: float, min_s: float = 0.3):
    """(theta, f, x) averaged over the first span of at least `min_s` seconds in
    which the twist does not move by more than one count; else over the quietest
    such span of the log."""
    n = max(3, int(round(min_s / dt)))
    if len(theta) < n:
        raise ValueError(f"log too short to find a rest span ({len(theta)} samples)")
    steps = np.abs(np.diff(theta))
    q = np.min(steps[steps > 0]) if np.any(steps > 0) else 0.0
    moving = np.concatenate([[0.0], steps]) > 1.5 * q
    csum = np.concatenate([[0], np.cumsum(moving)])
    quiet = csum[n:] - csum[:-n]  # moving samples in each span of n
    still = np.flatnonzero(quiet == 0)
    k = int(still[0]) if still.size else int(np.argmin(np.convolve(np.abs(np.gradient(theta)), np.ones(n), "valid")))
    sl = slice(k, k + n)
    return np.array([np.mean(theta[sl]), np.mean(f[sl]), np.mean(x[sl])]), (k, k + n)


def rest_offset_names(logs: int) -> tuple[str, ...]:
    """The rest offsets' parameter names: `x_zero` for the first log, `x_zero_k`
    for the k-th (from 1)."""
    return tuple(REST_OFFSET if k == 0 else f"{REST_OFFSET}_{k}" for k in range(logs))


def log_data(log: Log) -> LogData:
    """A `tsa-log/1` log as `LogData` in the plant's output order; quantisation from
    the sidecar's `sensors` where given (the encoder's from its CPR and gear)."""
    sensors = log.meta.sensors or {}
    quanta = []
    for col in OUTPUT_COLUMNS:
        q = (sensors.get(col) or {}).get("quantum")
        if q is None and col == "theta_rad":
            q = log.meta.rig.encoder_rad_per_count
        quanta.append(float(q or 0.0))
    return LogData.from_arrays(log.t, log.u, log.outputs, log.dt, quanta, ("theta", "i", "x", "f"), source=log)


class TSAFitModel(FitModel):
    """The built-in rig model: `TSAPlant` plus the log's rest state. `extra_specs`
    names the weights of the plant's `extra` term (a learned correction), in the
    order of `Params.extra`."""

    plant: T.TSAPlant
    rest: Array  # theta [rad], f [N], x [m] at rest
    extra_specs: tuple = eqx.field(static=True, default=())
    # The rest offset: the load's true position at rest less its reading there.
    # The linear encoder holds still at rest, so its reading there is off by a
    # fixed amount of up to half a quantum (0.02 mm), and p0 with it. On a rig
    # of 7e4 N/m that is 1.4 N of tension, and fitting round it moved k_s by
    # -75 % to +316 % (rig 8001, the encoder's grid shifted by 1/6-5/6 of a
    # quantum). Fitted per log (`slot` of those fitted together), confined to
    # +-q/2 under a prior of about the quantisation's spread, q / sqrt 12:
    # sub-quantum, so p0 cannot wander.
    slot: Array = 0  # this log's index among the logs fitted together
    # the linear encoder's quantum [m] of each of those logs (0: unknown)
    x_quanta: tuple[float, ...] = eqx.field(static=True, default=(0.0,))

    @classmethod
    def from_log(cls, log: Log, dtype=jnp.float64) -> tuple[TSAFitModel, LogData]:
        data = log_data(log)
        rest, _ = rest_state(log.theta, log.x, log.f, log.dt)
        plant = T.TSAPlant(log.meta.rig.rig(dtype))
        q = (float(data.quanta[OUTPUT_COLUMNS.index("x_m")]),)
        return cls(plant=plant, rest=jnp.asarray(rest, dtype), slot=jnp.asarray(0), x_quanta=q), data

    def specs(self):
        return T.PARAM_SPECS + tuple(self.extra_specs) + self._offset_specs()

    def _offset_specs(self):
        # Confined to +-q/2 (a logit coordinate): a rest reading is off by at
        # most half a quantum. Unbounded, a soft-string basin used it (blind run
        # 31's case 9, k_s a tenth of the truth: x_zero -60 um against q = 40).
        # The prior, weight 1 in z, is then about q / sqrt 12 wide in x_zero
        # (dx_zero/dz = q/4 at 0). Where the quantum is not known, +-3 um.
        doc = "rest offset: the load's true position at rest less the linear encoder's reading there"
        out = []
        for name, q in zip(rest_offset_names(len(self.x_quanta)), self.x_quanta, strict=True):
            half = 0.5 * q if q > 0 else 3e-6
            out.append(T.ParamSpec(name, "m", 0.0, -half, half, "logit", half, None, doc))
        return tuple(out)

    def priors(self):
        return dict.fromkeys(rest_offset_names(len(self.x_quanta)), 1.0)

    def params(self, values) -> T.Params:
        dtype = self.rest.dtype
        full = {s.name: jnp.asarray(values.get(s.name, s.nominal), dtype) for s in T.PARAM_SPECS}
        if self.extra_specs:
            full["extra"] = jnp.stack([jnp.asarray(values.get(s.name, s.nominal), dtype) for s in self.extra_specs])
        p = T.Params(**full)
        theta, f, x = self.rest[0], self.rest[1], self.rest[2]
        names = rest_offset_names(len(self.x_quanta))
        offsets = jnp.stack([jnp.asarray(values.get(n, 0.0), dtype) for n in names])
        return p.replace(p0=x + offsets[self.slot] + self.plant.equilibrium_length(theta, f, p))

    def start_features(self, data: LogData, starts: np.ndarray) -> dict[str, np.ndarray]:
        dt = data.dt
        theta, i, x, f = (data.y[:, c] for c in range(4))
        w = _odd(max(5, int(round(0.1 / dt))))
        wv = _odd(max(7, int(round(0.2 / dt))))
        feats = {
            "theta": savgol(theta, w, 3),
            "omega": savgol(theta, w, 3, deriv=1, dt=dt),
            "i": savgol(i, w, 3),
            "f": savgol(f, w, 3),
            "v": savgol(x, wv, 3, deriv=1, dt=dt),
        }
        return {k: v[starts] for k, v in feats.items()}

    def initial_states(self, params: T.Params, features) -> Array:
        theta, f = features["theta"], features["f"]
        x = params.p0 - self.plant.equilibrium_length(theta, f, params)
        i = features["i"] - params.i_off
        return jnp.stack([theta, features["omega"], i, x, features["v"]], axis=-1)

    def nuisance_scales(self):
        return {THETA: 2e-3, OMEGA: 0.05, X: 2e-5, V: 1e-4}

    def unresolved(self, values, dt):
        """L_a is seen only through the electrical time constant L_a/R. When that
        is under a tenth of the sample period (31 us against 10 ms at 100 Hz),
        its one trace in the samples is a sub-sample torque lag after each voltage
        step, which a driver latency or PWM delay (not in the model) would explain
        just as well: the log cannot determine it."""
        tau = values["L_a"] / values["R"]
        if tau < 0.1 * dt:
            return {
                "L_a": f"electrical time constant L_a/R = {tau * 1e6:.0f} us is below a tenth of the "
                f"{dt * 1e3:g} ms sample period: only a sub-sample torque lag remains, which an "
                "unmodelled driver latency would explain equally"
            }
        return {}

    def hold_first(self):
        """The string and the guide: until the motor's constants fit, a huge
        friction on a soft string (the load held in place) explains the data
        better than the nominal values do (seen in blind runs: f_c 8-26 N)."""
        return ("k_s", "c_s", "f_c", "c_v")

    def penalties(self, params: T.Params, h) -> Array:
        """Keeps the string's axial mode resolved: `omega_s h <= STRING_OMEGA_H`,
        `omega_s^2 = n k_s / m`. Leapfrog (`TSAPlant.substep`) goes unstable at
        `omega_s h = 2`, and short of that a taut-slack chatter at rest makes the
        sensitivities explode (a blind case: k_s 3.4e5 N/m on a 0.77 kg load at h
        = 2 ms, omega_s h = 1.9, derivatives 1e47): a fit that wanders there can
        neither leave nor be extended. With the limit at 1.5 a dead-band fit still
        stalled at the edge (u_dz 0.23 V for 0.8); at 1.2 it finds 0.78 V (at 1.0
        0.80 V, but then a stiffening string's slope, kappa 5000 1/m on the test
        rig, no longer fits under it). A barrier, not a prior: zero below."""
        ratio = string_mode_ratio(params.k_s, self.plant.rig.n, self.plant.rig.m, h)
        # quadratic past the limit: its Jacobian is continuous there, so the LM's
        # linear model of it stays right across the boundary
        return jnp.atleast_1d(PENALTY_WEIGHT * jnp.maximum(ratio - 1.0, 0.0) ** 2)

    def initial_guess(self, data: LogData, values):
        rig = self.plant.rig
        return equation_error_estimates(
            data, {k: float(getattr(rig, k)) for k in ("n", "l0", "m", "k_ext", "x_ext", "g")}, values
        )


def _odd(n: int) -> int:
    return n if n % 2 else n + 1
