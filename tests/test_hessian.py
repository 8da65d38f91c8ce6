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


def test_gauss_newton_plus_the_second_order_term_is_the_hessian(shooting_point):
    prob, _, (z, nu) = shooting_point
    W, N = nu.shape
    F = z.shape[0]
    P = F + W * N
    T = second_order_term(prob, (z, nu))
    jz, jnu = jacobian((z, nu), prob)
    A = np.concatenate([np.asarray(jz), np.asarray(jnu).reshape(jz.shape[0], -1)], axis=1)
    H = A.T @ A + T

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
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(H, ref, atol=1e-5 * scale)
    # the term matters at this start: Gauss-Newton alone misses the Hessian by
    # far more than J^T J + T does, and the term has window blocks of its own
    assert np.max(np.abs(A.T @ A - ref)) > 20 * np.max(np.abs(H - ref))
    blocks = T[F:, F:].reshape(W, N, W, N)
    assert all(np.any(blocks[w, :, w] != 0) for w in range(W))
    assert not any(np.any(blocks[w, :, k]) for w in range(W) for k in range(W) if k != w)


def test_the_hessian_method_gives_errors_where_the_sandwich_does(shooting_point):
    """On a (short, unconverged) fit both methods give every identifiable
    parameter a finite error; an unknown method is refused."""
    import dataclasses

    import identification as I
    from tsa_jax import RigConfig
    from tsa_jax.synth import SynthConfig, generate

    log, _ = generate(SynthConfig(rig=RigConfig(spring_k_n_per_m=700.0, spring_free_x_m=-0.01), duration_s=6.0, seed=5))
    res = I.fit_logs([log], options=dataclasses.replace(I.FitOptions(), progress=False, max_steps=5))
    cluster, exact = I.uncertainty(res), I.uncertainty(res, method="hessian")
    for n, se in cluster.stderr.items():
        assert (se is None) == (exact.stderr[n] is None)
        if se is not None:
            assert np.isfinite(exact.stderr[n]) and exact.stderr[n] > 0
    with pytest.raises(ValueError, match="unknown method"):
        I.uncertainty(res, method="newton")
