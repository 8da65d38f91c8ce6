"""The exact Hessian's second-order term (`_hessian`): J^T J + T against central
differences of the gradient J^T r of the plain residuals (float64), and the
"hessian" standard errors built on it."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification._fit import jacobian, residuals
from identification._hessian import second_order_term

jax.config.update("jax_enable_x64", True)


@eqx.filter_jit
def _gradient(y, prob):
    """d |r|^2 / 2 / d(z, nu) from forward-mode AD of the plain residuals (not the
    structured columns `second_order_term` differences)."""
    r = residuals(y, prob)
    jz, jnu = jax.jacfwd(residuals)(y, prob)
    return jz.T @ r, jnp.einsum("iwn,i->wn", jnu, r)


@pytest.fixture(scope="module")
def reference(shooting_point):
    """The Hessian of |r|^2 / 2 over (z, nu.ravel()) by central differences of
    `_gradient` (Richardson-extrapolated)."""
    prob, _, (z, nu) = shooting_point
    W, N = nu.shape
    F = z.shape[0]
    P = F + W * N

    def grad(v):
        gz, gn = _gradient((v[:F], v[F:].reshape(W, N)), prob)
        return np.concatenate([np.asarray(gz), np.asarray(gn).ravel()])

    v0 = np.concatenate([np.asarray(z), np.asarray(nu).ravel()])
    h = 1e-3  # as test_jacobian's columns: smaller steps drown in the residuals' roundoff
    ref = np.zeros((P, P))
    for a in range(P):
        e = np.zeros(P)
        e[a] = 1.0
        f = lambda s, e=e: grad(v0 + s * e)  # noqa: E731
        ref[:, a] = (4 * (f(h / 2) - f(-h / 2)) / h - (f(h) - f(-h)) / (2 * h)) / 3
    return 0.5 * (ref + ref.T)


def _gauss_newton(prob, y):
    jz, jnu = jacobian(y, prob)
    A = np.concatenate([np.asarray(jz), np.asarray(jnu).reshape(jz.shape[0], -1)], axis=1)
    return A.T @ A


def test_gauss_newton_plus_the_second_order_term_is_the_hessian(shooting_point, reference):
    prob, _, (z, nu) = shooting_point
    W, N = nu.shape
    F = z.shape[0]
    ref = reference
    T = second_order_term(prob, (z, nu))
    GN = _gauss_newton(prob, (z, nu))
    H = GN + T
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(H, ref, atol=1e-5 * scale)
    # the term matters at this start: Gauss-Newton alone misses the Hessian by
    # far more than J^T J + T does, and the term has window blocks of its own
    assert np.max(np.abs(GN - ref)) > 20 * np.max(np.abs(H - ref))
    blocks = T[F:, F:].reshape(W, N, W, N)
    assert all(np.any(blocks[w, :, w] != 0) for w in range(W))
    assert not any(np.any(blocks[w, :, k]) for w in range(W) for k in range(W) if k != w)


def test_the_hessian_methods_bread_is_the_inverse_over_the_active_columns(shooting_point, reference):
    """With a parameter held by the mask, the bread of `method="hessian"` is the
    inverse (eigenvalues by magnitude) of the reference Hessian over the active
    parameters and every nuisance."""
    import equinox as eqx

    from identification._uncertainty import _exact_bread

    prob, _, (z, nu) = shooting_point
    F = z.shape[0]
    held = prob.free.index("K_t")
    mask = np.ones(F)
    mask[held] = 0.0
    prob = eqx.tree_at(lambda q: q.mask, prob, jnp.asarray(mask, prob.mask.dtype))
    idx = np.concatenate([np.delete(np.arange(F), held), np.arange(F, reference.shape[0])])
    GN = _gauss_newton(prob, (z, nu))[np.ix_(idx, idx)]
    active = mask > 0
    r = np.asarray(residuals((z, nu), prob))
    bread = _exact_bread(prob, (z, nu), r, GN, active, np.zeros(F - 1, bool))
    ev, V = np.linalg.eigh(reference[np.ix_(idx, idx)])
    want = (V / np.abs(ev)) @ V.T
    np.testing.assert_allclose(bread, want, rtol=1e-3, atol=1e-3 * np.max(np.abs(want)))


def test_an_unknown_method_is_refused(shooting_point):
    from identification._uncertainty import uncertainty_at

    prob, values, y = shooting_point
    with pytest.raises(ValueError, match="unknown method 'newton'"):
        uncertainty_at(prob, y, values, int(np.count_nonzero(prob.weight)), method="newton")
