"""The damped Gauss-Newton step by QR, with the window nuisances eliminated window
by window and the held parameters left out.

Levenberg-Marquardt's step solves min ||[J; sqrt(lam) I] d - b|| over d = (dz,
dnu): z (F,) the global parameters, nu (W, N) each window's own start-state
corrections. Window w's nuisances move only window w's rows (its R = n_data / W
data rows and its N damping rows), so J's nuisance columns are block diagonal:

    [A_w  B_w]  (window w, w = 1..W)        B_w: (R + N, N)
    [C    0  ]  (ridge, barrier, z damping)

Householder QR of each B_w = Q_w T_w first (what a dense QR does to these
columns when they come first), then dz from the QR of the stacked projections
[(I - Q_w Q_w^T) A_w; C], then dnu_w = T_w^-1 Q_w^T (b_w - A_w dz). A held
parameter's column of J is zero (`_fit.values_of`), so its step is its damping
row's alone, d_i = b_i / sqrt(lam), and only the K active columns (`basis`, as
`_fit._columns` takes them) enter the QR. The same least-squares solution as
`lineax.QR` on the dense matrix, from W QRs of (R + N) x N and one of
(W (R + N) + rows of C) x K instead of one of (W R + ...) x (F + W N)
(`experiments/bench_jacobian.py`, `linear_solver`).

The columns are materialised by K + N products instead of F + W N: the
nuisance n of every window at once (window blocks share no rows), as
`_fit._columns` does for the Jacobian itself.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import lineax as lx
from jax import Array


def _dense(nu) -> bool:
    return nu is None or nu.size == 0


def _solve_r(r, v):
    return jsl.solve_triangular(r, v, lower=False)


class WindowQR(lx.AbstractLinearSolver):
    """QR least squares for an operator y = (z, nu) -> (residual, (z', nu')),
    nu (W, N), whose residual's first `n_data` rows are window-major and depend
    on nu[w] only in window w's rows, whose columns of z outside `basis` (K, F)
    (one-hot rows, zero rows for padding) are zero, and whose (z', nu') rows are
    sqrt(lam) y (optimistix's damped Levenberg-Marquardt operator). An operator
    without nuisances (nu None or empty) is solved by `lineax.QR`. Full rank is
    assumed (the damping makes it so)."""

    n_data: int = eqx.field(static=True)
    basis: Array

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        z, nu = operator.in_structure()
        if _dense(nu):
            return lx.QR().init(operator, options)
        (W, N), E = nu.shape, self.basis.astype(z.dtype)
        K = E.shape[0]
        if self.n_data % W:
            raise ValueError(f"n_data = {self.n_data} rows do not split into {W} windows")
        every = jnp.broadcast_to(jnp.eye(N, dtype=nu.dtype)[:, None, :], (N, W, N))
        rz, _ = jax.vmap(operator.mv)((E, jnp.zeros((K, W, N), nu.dtype)))
        rn, (_, dn) = jax.vmap(operator.mv)((jnp.zeros((N, z.shape[0]), z.dtype), every))
        sqrt_lam = dn[0, 0, 0]
        R = self.n_data // W
        A = rz[:, : self.n_data].T.reshape(W, R, K)  # window w's rows of the active columns
        B = jnp.concatenate([rn[:, : self.n_data].reshape(N, W, R).transpose(1, 2, 0), dn.transpose(1, 2, 0)], 1)
        Q, T = jnp.linalg.qr(B)  # (W, R + N, N), (W, N, N)
        A = jnp.concatenate([A, jnp.zeros((W, N, K), A.dtype)], 1)
        QtA = jnp.einsum("wkn,wkf->wnf", Q, A)
        # a padding row of the basis: a unit damping row, so its coordinate is 0
        damp = jnp.diag(jnp.where(jnp.sum(E, 1) > 0, sqrt_lam, 1.0))
        C = jnp.concatenate([(A - Q @ QtA).reshape(-1, K), rz[:, self.n_data :].T, damp])
        q, r = jnp.linalg.qr(C)
        return Q, T, QtA, q, r, sqrt_lam

    def compute(self, state, vector, options: dict[str, Any]):
        res, (bz, bn) = vector
        if _dense(bn):
            return lx.QR().compute(state, vector, options)
        Q, T, QtA, q, r, sqrt_lam = state
        E = self.basis.astype(bz.dtype)
        W = bn.shape[0]
        b = jnp.concatenate([res[: self.n_data].reshape(W, -1), bn], 1)  # (W, R + N)
        Qtb = jnp.einsum("wkn,wk->wn", Q, b)
        c = jnp.concatenate([(b - jnp.einsum("wkn,wn->wk", Q, Qtb)).ravel(), res[self.n_data :], E @ bz])
        x = _solve_r(r, q.T @ c)  # the active columns' step
        dnu = jax.vmap(_solve_r)(T, Qtb - QtA @ x)
        held = 1.0 - jnp.sum(E, 0)  # 1 where the column is held
        dz = E.T @ x + held * bz / sqrt_lam
        return (dz, dnu), lx.RESULTS.successful, {}

    def transpose(self, state, options: dict[str, Any]):
        raise NotImplementedError("WindowQR solves Levenberg-Marquardt steps; it does not transpose")

    def conj(self, state, options: dict[str, Any]):
        raise NotImplementedError("WindowQR solves Levenberg-Marquardt steps; it does not conjugate")

    def assume_full_rank(self) -> bool:
        return True
