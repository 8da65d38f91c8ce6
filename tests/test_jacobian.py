"""The optimiser's structured Jacobian: the same matrix as forward-mode AD of the
plain residuals and as central differences (float64), from F + N tangents."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification._fit import check_columns, jacobian, residuals
from identification._fit import structured_residuals as structured

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def point(shooting_point):
    prob, _, y = shooting_point
    return prob, y


def test_structured_jacobian_equals_forward_mode_of_the_plain_residuals(point):
    prob, y = point
    dense_z, dense_nu = jax.jacfwd(residuals)(y, prob)
    got_z, got_nu = jacobian(y, prob)
    W, N = y[1].shape
    assert W >= 2 and dense_nu.shape[1:] == (W, N)
    np.testing.assert_allclose(got_z, dense_z, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(dense_z))))
    np.testing.assert_allclose(got_nu, dense_nu, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(dense_nu))))
    # what the structure rests on: a window's nuisances move its own rows only
    rows = prob.weight.shape[1] * prob.weight.shape[2]
    blocks = np.asarray(dense_nu[: W * rows]).reshape(W, rows, W, N)
    for w in range(W):
        assert np.any(blocks[w, :, w] != 0)
        assert not np.any(np.delete(blocks[w], w, axis=1)), f"window {w} moved by another window's nuisances"


def test_held_nuisances_and_reverse_mode(point):
    prob, (z, nu) = point
    held = eqx.tree_at(lambda q: q.nu_fixed, prob, nu)
    np.testing.assert_allclose(jacobian((z, None), held)[0], jax.jacfwd(residuals)((z, None), held)[0], rtol=1e-10)
    # reverse mode transposes the assembled product: d |r|^2 / dz = 2 J^T r
    r = residuals((z, nu), prob)
    grad = jax.grad(lambda zz: jnp.sum(structured((zz, nu), prob) ** 2))(z)
    np.testing.assert_allclose(grad, 2 * jax.jacfwd(residuals)((z, nu), prob)[0].T @ r, rtol=1e-9)


@pytest.mark.parametrize("column", ["R", "k_s", "nu"])
def test_columns_match_central_differences(point, column):
    prob, (z, nu) = point
    Jz, Jnu = jacobian((z, nu), prob)
    if column == "nu":  # the last window's first nuisance (twist)
        W = nu.shape[0]
        e = jnp.zeros_like(nu).at[W - 1, 0].set(1.0)
        f = lambda h: residuals((z, nu + h * e), prob)  # noqa: E731
        col = Jnu[:, W - 1, 0]
        h = 1e-3  # a nuisance unit is 2 mrad of a ~50 rad twist: smaller steps drown in roundoff
    else:
        k = prob.free.index(column)
        e = jnp.zeros_like(z).at[k].set(1.0)
        f = lambda h: residuals((z + h * e, nu), prob)  # noqa: E731
        col = Jz[:, k]
        # a coordinate unit is e-fold of the value; at 1e-5 the residuals'
        # roundoff (jax 0.10.2 here: 1e-4 of the column) beats the truncation
        h = 1e-3
    fd = (4 * (f(h / 2) - f(-h / 2)) / h - (f(h) - f(-h)) / (2 * h)) / 3
    scale = float(jnp.max(jnp.abs(col)))
    assert scale > 0
    np.testing.assert_allclose(col, fd, atol=2e-5 * scale)


def test_derivative_in_the_data_is_refused(point):
    prob, y = point
    with pytest.raises(NotImplementedError, match="differentiable in y only"):
        jax.jvp(lambda u: structured(y, eqx.tree_at(lambda q: q.u, prob, u)), (prob.u,), (jnp.ones_like(prob.u),))


def _masked(prob, off, columns):
    mask = np.ones(len(prob.free))
    mask[[prob.free.index(n) for n in off]] = 0.0
    return dataclasses.replace(prob, mask=jnp.asarray(mask), columns=columns)


@pytest.mark.parametrize("held_nu", [False, True])
def test_only_the_active_columns_are_taken_and_the_matrix_is_unchanged(point, held_nu):
    prob, (z, nu) = point
    if held_nu:
        prob, nu = eqx.tree_at(lambda q: q.nu_fixed, prob, nu), None
    off = ("J", "c_v")
    full = _masked(prob, off, None)
    F = len(prob.free)
    want_z, want_nu = jax.jacfwd(residuals)((z, nu), full)
    # masked columns are zero by construction (values_of holds them)
    assert not np.any(want_z[:, [prob.free.index(n) for n in off]])
    for columns in (F - 2, F - 1):  # exactly the active ones, and one padding tangent
        got_z, got_nu = jacobian((z, nu), _masked(prob, off, columns))
        np.testing.assert_allclose(got_z, want_z, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(want_z))))
        if not held_nu:
            np.testing.assert_allclose(got_nu, want_nu, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(want_nu))))


def test_more_active_parameters_than_columns_is_refused(point):
    prob, y = point
    F = len(prob.free)
    over = _masked(prob, ("J",), F - 2)
    with pytest.raises(ValueError, match=f"{F - 1} parameters active in a mask, more than Problem.columns = {F - 2}"):
        check_columns(over)
    check_columns(over, np.ones((3, F)) * (np.arange(F) < F - 2))  # masks within the bound pass
    # traced (no host check), the Jacobian is NaN, not a matrix missing a column
    assert np.all(np.isnan(jacobian(y, over)[0]))
