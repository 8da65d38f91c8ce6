"""Gradients of a simulation loss against central finite differences (float64),
for every baseline and effect parameter."""

import jax
import jax.numpy as jnp
import pytest
from conftest import rest_state

import tsa_jax as T

DT = 0.01
# An interior point of every effect (away from kinks: u_dz below |u|, d between
# samples). Asymmetric friction is kinked in v by definition (f_up and f_down
# meet at v = 0): where v changes sign the loss is only piecewise smooth, so it
# is checked on a lifting run, where v > 0 throughout.
POINT = dict(mu_s=0.1, tau_c=0.002, u_dz=0.3, d=0.0137, i_off=0.02, rho=0.002, kappa=1500.0)
# Finite-difference step relative to the parameter's scale: 1e-3 keeps the
# roundoff of a 30-80 rad twist out of the quotient; p0 acts through a stretch
# of ~0.2 mm in 0.5 m, so its loss bends on a 1e-4 relative scale.
# r and k_s act on the stretch too (1e-5, 1e-4); c_s barely bends the loss (string damping
# in slow motion) and takes a large step, where the quotient is out of roundoff.
FD_STEP = {"p0": 1e-6, "r": 1e-5, "k_s": 1e-4, "c_s": 1e-1}
SIGMA = jnp.array([5e-3, 1e-2, 4e-5, 0.1])  # per-channel noise scales


def _problem(plant, u, point):
    params, y0 = rest_state(plant, T.Params.nominal(jnp.float64, **point))
    # Start in motion: from rest, |tanh(v / v_eps)| and tanh(omega / omega_eps)
    # would sit on their kinks at v = 0, where a derivative is one-sided.
    y0 = y0.at[1].set(4.0).at[4].set(3e-4)
    u = jnp.asarray(u)
    target = T.simulate(plant, params.replace(k_s=4.1e4, R=9.8, f_c=0.31, c_s=8.0), u, y0, DT, 5).outputs

    def loss(p):
        out = T.simulate(plant, p, u, y0, DT, 5).outputs
        return jnp.sum(((out - target) / SIGMA) ** 2)

    return params, jax.jit(loss), jax.jit(jax.grad(loss))


@pytest.fixture(scope="module")
def problem(plant, excitation):
    return _problem(plant, excitation[:150], POINT)


@pytest.fixture(scope="module")
def lifting_problem(plant):
    u = 1.2 + 0.4 * jnp.sin(jnp.arange(150) * 0.08)
    out = _problem(plant, u, dict(POINT, f_asym=0.1))
    params, _, _ = out
    return out


def central_difference(f, x, h):
    """Richardson-extrapolated central difference, error O(h^4)."""
    d = lambda s: (f(x + s) - f(x - s)) / (2 * s)  # noqa: E731
    return (4 * d(h / 2) - d(h)) / 3


def _check(problem, name):
    params, loss, grad = problem
    g = float(getattr(grad(params), name))
    value = float(getattr(params, name))
    scale = max(abs(value), T.SPECS[name].scale)
    h = FD_STEP.get(name, 1e-3) * scale
    fd = central_difference(lambda v: float(loss(params.replace(**{name: v}))), value, h)
    tiny = 1e-7 * float(loss(params)) / scale
    if abs(fd) < tiny:
        # the loss barely depends on it here: the derivative must say so too
        # (judged on the differences, so that a gradient lost to a missing
        # dependence fails rather than skips)
        assert abs(g) < tiny, (g, fd)
        return
    assert g == pytest.approx(fd, rel=1e-5), (g, fd)


@pytest.mark.parametrize("name", [s.name for s in T.PARAM_SPECS if s.name != "f_asym"])
def test_gradient_matches_central_differences(problem, name):
    _check(problem, name)


@pytest.mark.parametrize("name", ["f_asym", "f_c", "c_v", "R", "K_t", "J", "r", "k_s"])
def test_gradient_with_asymmetric_friction(lifting_problem, name):
    _check(lifting_problem, name)


def test_lifting_run_never_reverses(plant, lifting_problem):
    params, _, _ = lifting_problem
    u = 1.2 + 0.4 * jnp.sin(jnp.arange(150) * 0.08)
    _, y0 = rest_state(plant, params)
    states = T.simulate(plant, params, u, y0.at[1].set(4.0).at[4].set(3e-4), DT, 5).states
    assert float(states[:, 4].min()) > 0.0
