"""The TSA rig as a `FitModel`: p0 from the statics, window states from the
measured force, equation-error starting values.

Two pitfalls of DESIGN.md section 6 shape this module: `p0` is not fitted but
derived from the rest state at the start of the log, `p0 = x_rest + p(theta_rest,
f_rest)`, a differentiable function of `r, k_s, kappa, rho`; and each window's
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

OUTPUT_COLUMNS = ("theta_rad", "i_A", "x_m", "f_N")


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

    @classmethod
    def from_log(cls, log: Log, dtype=jnp.float64) -> tuple[TSAFitModel, LogData]:
        data = log_data(log)
        rest, _ = rest_state(log.theta, log.x, log.f, log.dt)
        return cls(plant=T.TSAPlant(log.meta.rig.rig(dtype)), rest=jnp.asarray(rest, dtype)), data

    def specs(self):
        return T.PARAM_SPECS + tuple(self.extra_specs)

    def params(self, values) -> T.Params:
        dtype = self.rest.dtype
        full = {s.name: jnp.asarray(values.get(s.name, s.nominal), dtype) for s in T.PARAM_SPECS}
        if self.extra_specs:
            full["extra"] = jnp.stack([jnp.asarray(values.get(s.name, s.nominal), dtype) for s in self.extra_specs])
        p = T.Params(**full)
        theta, f, x = self.rest[0], self.rest[1], self.rest[2]
        return p.replace(p0=x + self.plant.equilibrium_length(theta, f, p))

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

    def initial_guess(self, data: LogData, values):
        rig = self.plant.rig
        return equation_error_estimates(
            data, {k: float(getattr(rig, k)) for k in ("n", "l0", "m", "k_ext", "x_ext", "g")}, values
        )


def _odd(n: int) -> int:
    return n if n % 2 else n + 1
