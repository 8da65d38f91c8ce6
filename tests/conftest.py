"""Tests run in float64 (diffrax's practice), under the command line's XLA
settings (`identification._runtime.xla_flags`: what the diagnosis tests pin is
the CLI's behaviour, and it compiles faster): both set before anything compiles."""

import os

from identification._runtime import xla_flags

os.environ["XLA_FLAGS"] = xla_flags(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import math  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import tsa_jax as T  # noqa: E402

THETA0 = 5 * 2 * math.pi


@pytest.fixture(scope="session")
def rig():
    return T.Rig.make(n=2, l0=0.5, m=0.5, k_ext=300.0, x_ext=-0.03, dtype=jnp.float64)


@pytest.fixture(scope="session")
def plant(rig):
    return T.TSAPlant(rig)


def rest_state(plant, params, theta0=THETA0):
    """Equilibrium at twist theta0 with x = 0: p0 from statics, holding current."""
    rig = plant.rig
    F0 = rig.m * rig.g + rig.k_ext * (0.0 - rig.x_ext)
    params = params.replace(p0=plant.equilibrium_length(jnp.float64(theta0), F0, params))
    tau = plant.string(theta0, 0.0, 0.0, 0.0, params).tau_s
    return params, jnp.array([theta0, 0.0, tau / params.K_t, 0.0, 0.0])


@pytest.fixture(scope="session")
def excitation():
    """A 10 s, 100 Hz voltage that twists and untwists inside the safe range."""
    t = np.arange(1000) * 0.01
    u = 1.6 * np.sin(2 * np.pi * 0.25 * t) + 0.6 * np.sin(2 * np.pi * 1.3 * t + 1.0)
    u += 0.4 * np.sign(np.sin(2 * np.pi * 0.7 * t)) + 0.25
    return u


@pytest.fixture(scope="session")
def shooting_point():
    """A 6 s synthetic log's multiple-shooting problem (the baseline's parameters
    but L_a, 3 windows) at its start values, the nuisances moved away from zero
    so that every window starts somewhere of its own: (problem, values, (z, nu))."""
    import dataclasses

    from identification._fit import DEFAULT_OPTIONS, build_problem, initial_point
    from identification._fitlogs import BASELINE_FREE, models_for, start_values
    from tsa_jax import RigConfig
    from tsa_jax.synth import SynthConfig, generate

    log, _ = generate(SynthConfig(rig=RigConfig(spring_k_n_per_m=700.0, spring_free_x_m=-0.01), duration_s=6.0, seed=5))
    models, datas = models_for([log])
    values = start_values([log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    prob = build_problem(models, datas, free, values, dataclasses.replace(DEFAULT_OPTIONS, progress=False))[0]
    z, nu = initial_point(prob, values)
    nu = nu + 0.5 * jnp.asarray(np.random.default_rng(1).standard_normal(nu.shape))
    return prob, values, (z, nu)
