"""A user-defined plant for the identification engine: a motor-driven linear stage
with Coulomb friction.

    m dv/dt = k_f u - c v - F_c tanh(v / v_eps),   dx/dt = v,   measured: x

Run it to simulate a stage, add encoder quantisation, and identify k_f, c and
F_c back (with the mass known: from x alone only k_f/m, c/m and F_c/m are
identifiable, and the engine reports that near-null direction if m is freed too):

    python examples/linear_stage.py

A plant needs two things: a `tsa_jax.AbstractPlant` (vector field and output
map; the default RK4 substep is fine for a non-stiff system) and an
`identification.FitModel` (parameter metadata, how named values become the
plant's parameters, and how a window's initial state follows from the data).
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

import identification as I
import tsa_jax as T

V_EPS = 0.01  # m/s, friction smoothing


class LinearStage(T.AbstractPlant):
    state_names: ClassVar[tuple[str, ...]] = ("x", "v")
    output_names: ClassVar[tuple[str, ...]] = ("x",)

    def vector_field(self, y, u, p):
        force = p["k_f"] * u - p["c"] * y[1] - p["F_c"] * jnp.tanh(y[1] / V_EPS)
        return jnp.stack([y[1], force / p["m"]])

    def output(self, y, p):
        return y[:1]


SPECS = (
    T.ParamSpec("k_f", "N/V", 2.0, 1e-3, 1e3, "log", 2.0, None, "force per volt"),
    T.ParamSpec("c", "N s/m", 5.0, 1e-3, 1e4, "log", 5.0, None, "viscous friction"),
    T.ParamSpec("F_c", "N", 1.0, 1e-4, 1e3, "log", 1.0, None, "Coulomb friction"),
    T.ParamSpec("m", "kg", 1.0, 1e-3, 1e3, "log", 1.0, None, "moving mass"),
)


class LinearStageModel(I.FitModel):
    plant: LinearStage

    def specs(self):
        return SPECS

    def params(self, values):
        return {s.name: values[s.name] for s in SPECS}

    def start_features(self, data, starts):
        x = data.y[:, 0]
        return {
            "x": I._filters.savgol(x, 11, 3)[starts],
            "v": I._filters.savgol(x, 11, 3, deriv=1, dt=data.dt)[starts],
        }

    def initial_states(self, params, features):
        return jnp.stack([features["x"], features["v"]], axis=-1)

    def nuisance_scales(self):
        return {1: 1e-3}  # a free correction of each window's starting speed [m/s]


def synthetic_stage(truth: dict, seconds=20.0, dt=0.01, quantum=1e-5, seed=0) -> I.LogData:
    """A stage driven by a random multisine voltage, x on a 10 um encoder."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / dt)) * dt
    u = sum(a * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3)) for a, f in ((3, 0.3), (2, 0.9), (1, 2.1)))
    out = T.simulate(LinearStage(), truth, jnp.asarray(u), jnp.zeros(2), dt, substeps=10).outputs
    x = np.round(np.asarray(out[:, 0]) / quantum) * quantum
    return I.LogData.from_arrays(t, u, x[:, None], dt, quanta=[quantum], names=("x",))


def main():
    jax.config.update("jax_enable_x64", True)
    truth = {"k_f": 2.5, "c": 8.0, "F_c": 0.7, "m": 1.3}
    data = synthetic_stage({k: jnp.asarray(v) for k, v in truth.items()})
    start = {"k_f": 1.5, "c": 5.0, "F_c": 1.0, "m": truth["m"]}
    result = I.fit(
        [LinearStageModel(plant=LinearStage())],
        [data],
        ("k_f", "c", "F_c"),
        start,
        I.FitOptions(window_s=2.0, burn_in_s=0.0, substeps=4, equation_error_start=False),
    )
    unc = I.uncertainty(result)
    for k in result.free:
        print(f"{k:4s} fitted {result.values[k]:.4f} +- {unc.stderr[k]:.2g}   truth {truth[k]}")


if __name__ == "__main__":
    main()
