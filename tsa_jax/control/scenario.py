"""Closed-loop scenarios: a true plant at rest, a reference and the sensors.

`seed_rig()` is the geometry chosen for the seed's section-5 simulation (which
the paper does not state): see `SEED_GEOMETRY_NOTE`. `example_rig()` is the
rig of `examples/example.csv`.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .._params import Params
from .._plant import TSAPlant
from .._rigconfig import RigConfig
from ..sensors import SensorModel

TWO_PI = 2.0 * math.pi
PLANT_RATE_HZ = 1000.0  # the plant is integrated in 1 ms substeps between control instants

# Section 5 of the seed: m = 0.5 kg, external spring 4000 N/m, R = 9.7, L = 0.3 mH,
# K_t = 0.1186, K_b = 0.0611 (every other parameter at the core's nominal value).
SEED_GEOMETRY_NOTE = (
    "String geometry (the seed does not give it): 2 strands of the seed's tactical cable (2.032 mm, "
    "Technora, rated 200 N), no neutral strand, helix radius 1.016 mm, 1.0 m long, at rest at a "
    "10-turn pretwist with the spring free there; the other parameters at the core's nominal values. "
    "Twist limit 63 rev (seed Table 2, 2S0N tactical cable, low-hysteresis), packing limit 132 rev. "
    "The sinusoid's 60 mm is read as peak to peak (amplitude 30 mm): at 60 mm amplitude the spring "
    "alone asks for F v up to 9.9 W at the load, more than this motor's maximum mechanical output "
    "K_t u^2/(4 R K_b) = 7.2 W at 12 V, whatever the string. The seed's 5-turn pretwist is doubled: "
    "on a 1 m string the first millimetres of stroke then cost ~20 rad of twist each, and the "
    "sinusoid would ask for 10.7 V, the trapezoid 12.8 V (quasi-static feedforward)."
)
SEED_VALUES = {"R": 9.7, "L_a": 3e-4, "K_t": 0.1186, "K_b": 0.0611, "r": 1.016e-3}
SEED_PRETWIST_REV = 10.0
SEED_MAX_REV = 63.0
ERROR_PARAMS = ("R", "K_t", "K_b", "J", "b", "r", "k_s")  # what the +-30 % cases get wrong
# case -> (true-plant overrides, model factors, relative sigma the model declares)
SEED_CASES = {
    "nominal": ({}, {}, 0.10),
    "params_plus_30": ({}, {k: 1.3 for k in ERROR_PARAMS}, 0.12),
    "params_minus_30": ({}, {k: 0.7 for k in ERROR_PARAMS}, 0.12),
    "params_mixed_30": ({}, {k: (1.3 if j % 2 == 0 else 0.7) for j, k in enumerate(ERROR_PARAMS)}, 0.12),
    "concealed_effects": ({"f_c": 0.33, "f_asym": 0.19, "mu_s": 0.15}, {}, 0.10),
}


def seed_rig() -> RigConfig:
    return RigConfig(
        n_strands=2,
        neutral_strand=False,
        strand_radius_m=1.016e-3,
        string_length_m=1.0,
        load_mass_kg=0.5,
        spring_k_n_per_m=4000.0,
        spring_free_x_m=0.0,
    )


def example_rig() -> RigConfig:
    """The rig block of `examples/example.json`."""
    return RigConfig(spring_k_n_per_m=300.0, spring_free_x_m=-0.03)


def seed_reference(shape: str, rate_hz: float, periods: int = 2) -> np.ndarray:
    """The seed's references (Figs. 18-21) at the control rate: a sinusoid of
    60 mm peak to peak with a 12 s period, or a 60 mm trapezoid with the same
    period (5 s ramps with 2 s blends, 1 s holds)."""
    from . import references

    t = np.arange(int(round(12.0 * periods * rate_hz))) / rate_hz
    if shape == "sine":
        return references.sine(t, 0.03, 12.0)
    if shape == "trapezoid":
        return references.trapezoid(t, 0.06, rise=5.0, hold=1.0, blend=2.0)
    raise ValueError(f"unknown reference shape {shape!r} (sine, trapezoid)")


def seed_case(
    case: str, shape: str = "sine", rate_hz: float = 100.0, periods: int = 2, noise_seed=0, dtype=jnp.float64
):
    """The seed scenario under `case` (`SEED_CASES`): the true scenario, the
    model values a controller is designed from (wrong by the case's factors,
    `p0` re-derived from the rest state as an identification would), and the
    relative sigma the model declares."""
    from .design import rest_length, twist_range

    overrides, factors, sigma = SEED_CASES[case]
    rig = seed_rig()
    ref = seed_reference(shape, rate_hz, periods)
    theta0 = SEED_PRETWIST_REV * TWO_PI
    sc = make(rig, {**SEED_VALUES, **overrides}, ref, rate_hz, theta0, limits=(), noise_seed=noise_seed, dtype=dtype)
    truth = sc.values
    theta_rest = float(sc.y0[0])
    lo, hi = twist_range(rig, truth["r"], theta_rest, SEED_MAX_REV)
    sc = dataclasses.replace(sc, limits=(rig.supply_v, lo, hi, 1.5))
    model = {
        k: truth[k] * factors.get(k, 1.0) for k in ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v")
    }
    model["p0"] = rest_length(model, rig, theta_rest)
    return sc, model, sigma


def max_mechanical_power(values: dict, supply_v: float) -> float:
    """Largest shaft power [W] of the motor model at `supply_v`: with
    `tau = K_t (u - K_b w)/R`, `tau w` peaks at `w = u/(2 K_b)`."""
    return values["K_t"] * supply_v**2 / (4.0 * values["R"] * values["K_b"])


def feedforward(values: dict, rig: RigConfig, ref: np.ndarray, dt: float) -> dict:
    """What tracking `ref` (N, 3) asks of the motor in the quasi-static model:
    twist `theta(t)` from the string's static map under the load `m g + k_ext (x
    - x_ext) + m x'' + f_c sgn(x')`, then `tau = J w' + b w + h F`, `i = tau/K_t`,
    `u = R i + K_b w` and the load power `F x'`. Peaks of each, for feasibility."""
    from .design import static_map

    x, dx, ddx = (np.asarray(ref)[:, k] for k in range(3))
    grid = np.linspace(x.min(), max(x.max(), x.min() + 1e-4), 400)
    sm = static_map(values, rig, grid)
    theta = np.interp(x, grid, sm["theta"])
    h = np.interp(x, grid, sm["h"])
    F = np.interp(x, grid, sm["F"]) + rig.load_mass_kg * ddx + values.get("f_c", 0.0) * np.tanh(dx / 1e-3)
    w = np.gradient(theta, dt)
    tau = values["J"] * np.gradient(w, dt) + values["b"] * w + h * F
    i = tau / values["K_t"]
    u = values["R"] * i + values["K_b"] * w
    return {
        "peak_voltage_V": float(np.abs(u).max()),
        "peak_current_A": float(np.abs(i).max()),
        "peak_speed_rad_s": float(np.abs(w).max()),
        "peak_force_N": float(F.max()),
        "peak_load_power_W": float((F * dx).max()),
        "twist_range_rad": [float(theta.min()), float(theta.max())],
        "max_mechanical_power_W": max_mechanical_power(values, rig.supply_v),
    }


@dataclasses.dataclass(frozen=True)
class Scenario:
    """What a closed-loop run needs besides the controller: the true `plant`,
    `params` and rest state `y0`, the reference `ref` (N, 3) at control period
    `dt` with `substeps` plant steps per period, the sensor `quanta` (theta,
    i, x, f) and `noise` (N, 4), and the rig's `limits` (supply [V], twist
    range [rad], current [A])."""

    plant: TSAPlant
    params: Params
    y0: tuple
    ref: np.ndarray
    dt: float
    substeps: int
    quanta: np.ndarray
    noise: np.ndarray
    limits: tuple
    rig: RigConfig
    values: dict

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.ref.shape[0]) * self.dt


def rest_state(plant: TSAPlant, params: Params, theta0: float, x0: float = 0.0):
    """Parameters with `p0` from the static equilibrium at twist `theta0` and
    load position `x0`, and the rest state (holding current) there."""
    rig = plant.rig
    F0 = rig.m * rig.g + rig.k_ext * (x0 - rig.x_ext)
    dtype = jnp.result_type(params.R)
    p0 = x0 + plant.equilibrium_length(jnp.asarray(theta0, dtype), F0, params)
    params = params.replace(p0=p0)
    tau = plant.string(theta0, 0.0, x0, 0.0, params).tau_s
    y0 = (theta0, 0.0, tau / params.K_t, x0, 0.0)
    return params, tuple(jnp.asarray(c, dtype) for c in y0)


def make(
    rig: RigConfig,
    values: dict,
    ref: np.ndarray,
    rate_hz: float,
    theta0: float,
    limits: tuple,
    sensors: bool = True,
    noise_seed: int | None = 0,
    dtype=jnp.float64,
) -> Scenario:
    """A scenario on `rig` with true parameter `values` (flat `Params` names;
    `p0` is derived from rest at `theta0`), starting at rest at x = 0.

    `sensors`: quantise as the seed's rig does; `noise_seed`: add its sensor
    noise (None for none)."""
    plant = TSAPlant(rig.rig(dtype))
    params = Params.nominal(dtype, **{k: v for k, v in values.items() if k != "p0"})
    theta0 = round(theta0 / rig.encoder_rad_per_count) * rig.encoder_rad_per_count
    params, y0 = rest_state(plant, params, theta0)
    dt = 1.0 / rate_hz
    substeps = max(1, int(round(PLANT_RATE_HZ * dt)))
    model = SensorModel.seed_rig(rig)
    chans = (model.theta, model.i, model.x, model.f)
    quanta = np.array([c.quantum for c in chans]) if sensors else np.zeros(4)
    n = np.asarray(ref).shape[0]
    if noise_seed is None:
        noise = np.zeros((n, 4))
    else:
        std = np.array([c.noise_std for c in chans])
        noise = np.random.default_rng(noise_seed).standard_normal((n, 4)) * std
    return Scenario(
        plant=plant,
        params=params,
        y0=y0,
        ref=np.asarray(ref, float),
        dt=dt,
        substeps=substeps,
        quanta=quanta,
        noise=noise,
        limits=limits,
        rig=rig,
        values={**params.to_dict()},
    )
