"""The tuning problem: a controller design, plants sampled from the identified
parameters' uncertainty, a reference, and the objective.

Objective of one closed loop (errors in mm, the true load position):

    J = w_max max|e| + w_rms rms(e) + w_u (rms(u) / supply)^2
        + 1e3 twist_excess + 10 supply_excess + 1e3 current_excess

(`tsa_jax.control.Metrics`: mean squared excess over the twist range, over 95 %
of the supply voltage and over the current limit). Over the sampled plants a
gain set scores `(mean J + max J) / 2`, so that it is good on average and not
bad on any. For the gradient refinement `max|e|` is replaced by its L8 norm
and the max over plants by the L4 mean (both smooth).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._batch import sharded_vmap
from .._params import Params
from .._plant import TSAPlant
from .._rigconfig import RigConfig
from ..control import design as _design
from ..control import references as _refs
from ..control._law import base_config, gain_names, make
from ..control.closed_loop import evaluate
from ..control.scenario import PLANT_RATE_HZ, feedforward, rest_state
from ..sensors import SensorModel

SAMPLED = ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v")
WEIGHTS = {"max": 1.0, "rms": 1.0, "u": 0.1}

# Search ranges [lo, hi] (log-uniform); K1 and the LQR gains are set per problem.
SPACES = {
    "arc": {
        "k1": (2.0, 50.0),
        "K": (0.3, 30.0),
        "K1": None,
        "eps": (1e-3, 1.0),
        "delta": (5e-3, 0.2),
        "lam": (1.0, 300.0),
        "eps1": (0.1, 10.0),
        "delta1": (0.01, 1.0),
        "gamma": (0.02, 5.0),
        "gamma1": (0.01, 2.0),
        "w_x": (1.0, 50.0),
        "w_theta": (30.0, 1000.0),
    },
    "arc_seed": {
        "k1": (2.0, 50.0),
        "K": (0.3, 30.0),
        "K1": None,
        "eps": (1e-3, 10.0),
        "eps1": (0.1, 100.0),
        "gamma": (0.02, 5.0),
        "gamma1": (0.01, 2.0),
        "w_x": (1.0, 50.0),
        "w_theta": (30.0, 1000.0),
    },
    "lqr": {"k_i": None, "k_p": None, "k_d": None, "w_x": (1.0, 50.0), "w_theta": (30.0, 1000.0)},
}


def default_reference(
    values: dict,
    rig: RigConfig,
    theta_rest: float,
    theta_max: float,
    rate_hz: float,
    shape: str = "sine",
    period_s: float = 12.0,
    duration_s: float | None = None,
    amplitude_m: float | None = None,
    fraction: float = 0.6,
):
    """Reference over `duration_s` (default: one period) at the control rate:
    a sinusoid (or trapezoid) from rest spanning `fraction` of the stroke
    between the rest twist and the twist limit, unless `amplitude_m` is given."""
    stroke = available_stroke(values, rig, theta_max)
    if amplitude_m is None:
        amplitude_m = fraction * stroke / 2.0
    n = int(round((duration_s or period_s) * rate_hz))
    t = np.arange(n) / rate_hz
    if shape == "sine":
        ref = _refs.sine(t, amplitude_m, period_s)
    elif shape == "trapezoid":
        rise = period_s / 2.0 - period_s / 12.0
        ref = _refs.trapezoid(t, 2.0 * amplitude_m, rise=rise, hold=period_s / 12.0, blend=0.4 * rise)
    else:
        raise ValueError(f"unknown reference shape {shape!r} (sine, trapezoid)")
    return ref, {
        "shape": shape,
        "amplitude_m": amplitude_m,
        "period_s": period_s,
        "duration_s": n / rate_hz,
        "stroke_available_m": stroke,
    }


def available_stroke(values: dict, rig: RigConfig, theta_max: float) -> float:
    """Largest load position [m] above the rest position (x = 0) that the
    static map reaches without twisting beyond `theta_max`."""
    grid = np.linspace(0.0, 0.3 * rig.string_length_m, 3000)
    sm = _design.static_map(values, rig, grid)
    ok = np.isfinite(sm["theta"]) & (sm["theta"] <= theta_max) & (sm["theta"] > 0)
    return float(grid[ok].max()) if ok.any() else 0.0


def sample_values(values: dict, stderr: dict | None, n: int, seed: int, default_sigma: float, clip: float = 2.5):
    """`n` parameter sets: the identified one first, then log-normal draws with
    each parameter's relative standard error (or `default_sigma`), truncated at
    `clip` sigma. Returns the list and the relative sigmas used."""
    rng = np.random.default_rng(seed)
    sig = {k: _design.rel_sigma(k, values, stderr, default_sigma) for k in SAMPLED if k in values}
    out = [dict(values)]
    for _ in range(n - 1):
        v = dict(values)
        for k, s in sig.items():
            v[k] = values[k] * math.exp(float(np.clip(rng.standard_normal(), -clip, clip)) * s)
        out.append(v)
    return out, sig


@dataclasses.dataclass
class Problem:
    kind: str
    doc: dict  # the design with default gains
    base: dict
    plant: TSAPlant
    params: Params  # leading axis: plants
    y0: tuple  # each (plants,)
    ref: jnp.ndarray
    noise: jnp.ndarray
    quanta: jnp.ndarray
    dt: float
    substeps: int
    limits: tuple
    space: dict
    weights: dict
    info: dict
    dtype: object
    unroll: bool = False

    @property
    def n_plants(self) -> int:
        return int(self.params.R.shape[0])

    @property
    def names(self) -> tuple[str, ...]:
        return gain_names(self.kind)

    def one(self, gains, params, y0):
        """Metrics of one closed loop (gains, plant)."""
        ctrl = make(self.kind, self.base, gains)
        return evaluate(
            ctrl,
            self.plant,
            params,
            y0,
            self.ref,
            self.dt,
            self.substeps,
            self.quanta,
            self.noise,
            self.unroll,
            self.limits,
        )

    def objective(self, m, smooth: bool = False):
        w = self.weights
        err = m.lp_err if smooth else m.max_err
        J = (
            w["max"] * err / 1e-3
            + w["rms"] * m.rms_err / 1e-3
            + w["u"] * (m.rms_u / self.limits[0]) ** 2
            + 1e3 * m.twist_excess
            + 10.0 * m.supply_excess
            + 1e3 * m.current_excess
        )
        return jnp.where(jnp.isfinite(J), J, jnp.inf if not smooth else 1e6)


def build(
    kind: str,
    values: dict,
    rig: RigConfig,
    rate_hz: float = 100.0,
    stderr: dict | None = None,
    effects: dict | None = None,
    n_plants: int = 8,
    seed: int = 0,
    default_sigma: float = _design.DEFAULT_SIGMA,
    max_rev: float = _design.MAX_REV,
    ref: np.ndarray | None = None,
    ref_info: dict | None = None,
    reference: dict | None = None,
    noise: bool = True,
    dtype=jnp.float32,
    weights: dict | None = None,
    notes: str = "",
) -> Problem:
    """The tuning problem for the identified `values` (flat `Params` names, with
    `p0`) on `rig`. The rig rests at x = 0 with the twist the static map gives."""
    theta_rest = float(_design.static_map(values, rig, np.array([0.0]))["theta"][0])
    q = rig.encoder_rad_per_count
    theta_rest = round(theta_rest / q) * q
    th_lo, th_hi = _design.twist_range(rig, values["r"], theta_rest, max_rev)
    if ref is None:
        ref, ref_info = default_reference(values, rig, theta_rest, th_hi, rate_hz, **(reference or {}))
    stroke = available_stroke(values, rig, th_hi)
    if not (np.all(np.isfinite(ref)) and ref[:, 0].max() <= stroke and ref[:, 0].min() >= -1e-9):
        raise ValueError(
            f"the reference spans {1e3 * ref[:, 0].min():.1f} to {1e3 * ref[:, 0].max():.1f} mm, but the "
            f"safe twist range allows 0 to {1e3 * stroke:.1f} mm above the rest position"
        )
    doc = _design.design(
        kind,
        values,
        rig,
        ref,
        rate_hz,
        stderr=stderr,
        theta_rest=theta_rest,
        max_rev=max_rev,
        effects=effects,
        default_sigma=default_sigma,
        notes=notes,
    )
    draws, sig = sample_values(values, stderr, n_plants, seed, default_sigma)
    plant = TSAPlant(rig.rig(dtype))
    ps, ys = [], []
    for v in draws:
        p = Params.nominal(dtype, **{k: val for k, val in v.items() if k != "p0"})
        p, y0 = rest_state(plant, p, theta_rest)
        ps.append(p)
        ys.append(y0)
    params = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ps)
    y0 = tuple(jnp.asarray([y[k] for y in ys], dtype) for k in range(5))
    model = SensorModel.seed_rig(rig)
    chans = (model.theta, model.i, model.x, model.f)
    n = ref.shape[0]
    std = np.array([c.noise_std for c in chans]) if noise else np.zeros(4)
    noise_arr = np.random.default_rng(seed + 1).standard_normal((n, 4)) * std
    space = {k: v for k, v in SPACES[kind].items()}
    if "K1" in space:
        space["K1"] = (0.1, 0.8 * doc["bounds"]["R"][0])
    if kind == "lqr":
        for k in ("k_i", "k_p", "k_d"):
            space[k] = (0.1 * doc["gains"][k], 10.0 * doc["gains"][k])
    dt = 1.0 / rate_hz
    substeps = max(1, int(round(PLANT_RATE_HZ * dt)))
    lim = doc["limits"]
    info = {
        "reference": ref_info or {},
        "plants": n_plants,
        "plant_relative_sigma": sig,
        "sensor_noise": bool(noise),
        "feedforward": feedforward(values, rig, ref, dt),
        "theta_rest_rad": theta_rest,
    }
    return Problem(
        kind=kind,
        doc=doc,
        base=base_config(doc, dtype),
        plant=plant,
        params=params,
        y0=y0,
        ref=jnp.asarray(ref, dtype),
        noise=jnp.asarray(noise_arr, dtype),
        quanta=jnp.asarray([c.quantum for c in chans], dtype),
        dt=dt,
        substeps=substeps,
        limits=(lim["supply_v"], lim["theta_min_rad"], lim["theta_max_rad"], lim["i_max_A"]),
        space=space,
        weights={**WEIGHTS, **(weights or {})},
        info=info,
        dtype=dtype,
        unroll=substeps > 1,  # unrolled substeps vectorise better in wide batches
    )


def batched_evaluator(problem: Problem):
    """jit(sharded vmap) of `problem.one` over (gains, params, y0), batch first."""
    return jax.jit(sharded_vmap(problem.one, in_axes=(0, 0, 0)))
