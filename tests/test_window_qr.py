"""The Levenberg-Marquardt step with the window nuisances eliminated window by
window: the same least-squares solution as lineax's dense QR and as NumPy's
lstsq on the materialised matrix (float64), and the same fit as optimistix's
default solver."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

from identification._fit import (
    _sum_squares,
    _with_aux,
    active_basis,
    initial_point,
    lm_init,
    lm_steps,
    structured_residuals,
)
from identification._window_qr import WindowQR


def _solver(prob, n_data=None):
    return WindowQR(int(prob.weight.size) if n_data is None else n_data, active_basis(prob, prob.mask.dtype))


def _held(prob):
    """Two parameters held by the mask, and one column more than the active
    ones (a padding row in the basis)."""
    mask = np.ones(len(prob.free))
    mask[[prob.free.index("R"), prob.free.index("k_s")]] = 0.0
    return dataclasses.replace(prob, mask=jnp.asarray(mask), columns=int(mask.sum()) + 1)


def _damped(prob, y, lam):
    """[J; sqrt(lam) I] at y, as optimistix's Levenberg-Marquardt builds it."""
    _, lin = jax.linearize(lambda yy: structured_residuals(yy, prob), y)
    structure = jax.eval_shape(lambda: y)
    fn = lambda d: (lin(d), jax.tree_util.tree_map(lambda a: jnp.sqrt(lam) * a, d))  # noqa: E731
    return lx.FunctionLinearOperator(fn, structure)


def _rhs(op, seed):
    leaves, tree = jax.tree_util.tree_flatten(op.out_structure())
    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_unflatten(tree, [jnp.asarray(rng.standard_normal(s.shape)) for s in leaves])


def _flat(tree):
    return np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(tree)])


@pytest.mark.parametrize("lam, held", [(1e-6, False), (1.0, False), (1e3, False), (1e-6, True), (1.0, True)])
def test_the_step_is_the_dense_least_squares_solution(shooting_point, lam, held):
    prob, _, y = shooting_point
    if held:
        prob = _held(prob)
        assert active_basis(prob, prob.mask.dtype).shape[0] < len(prob.free)
    op = _damped(prob, y, lam)
    b = _rhs(op, 3)
    got = lx.linear_solve(op, b, _solver(prob)).value
    dense = lx.linear_solve(op, b, lx.QR()).value
    ref = np.linalg.lstsq(np.asarray(op.as_matrix()), _flat(b), rcond=None)[0]
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(y)
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(_flat(got), ref, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(_flat(got), _flat(dense), rtol=0, atol=1e-9 * scale)


def test_held_nuisances_are_solved_by_dense_qr(shooting_point):
    prob, _, (z, nu) = shooting_point
    held = eqx.tree_at(lambda q: q.nu_fixed, prob, nu)
    op = _damped(held, (z, None), 0.1)
    b = _rhs(op, 4)
    got = lx.linear_solve(op, b, _solver(prob)).value
    np.testing.assert_allclose(_flat(got), _flat(lx.linear_solve(op, b, lx.QR()).value), rtol=1e-12)


def test_rows_that_do_not_split_into_the_windows_are_refused(shooting_point):
    prob, _, y = shooting_point
    with pytest.raises(ValueError, match="do not split into 3 windows"):
        lx.linear_solve(_damped(prob, y, 1.0), _rhs(_damped(prob, y, 1.0), 5), _solver(prob, prob.weight.size + 1))


@pytest.mark.parametrize("held", [False, True])
def test_the_fit_takes_optimistix_default_steps(shooting_point, held):
    prob, values, _ = shooting_point
    prob = _held(prob) if held else prob
    y = initial_point(prob, values)
    _, _, ssq, _ = lm_steps(prob, y, lm_init(prob, y, 1e-4, 1e-4), 1e-4, 1e-4, 5)
    lm = optx.LevenbergMarquardt(1e-4, 1e-4)  # lineax.QR on the dense matrix
    sol = optx.least_squares(_with_aux, lm, y, args=prob, has_aux=True, max_steps=5, throw=False)
    assert float(ssq) < 0.5 * float(_sum_squares(prob, y))  # the steps did move
    np.testing.assert_allclose(float(ssq), float(_sum_squares(prob, sol.value)), rtol=1e-9)
