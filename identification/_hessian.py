"""The second-order term of the sum of squares' Hessian, which Gauss-Newton drops.

For S(y) = |r(y)|^2 / 2 the Hessian is `J^T J + T`, `T = sum_i r_i d^2 r_i / dy^2`.
Gauss-Newton (the optimiser's model and the default standard errors) keeps
`J^T J`. Where the outputs bend within the errors that implies, `T` is not
small: at a converged fit of rig 8001 the string's stiffness held one
Gauss-Newton error away raised S by 0.09 instead of 1 (and `J^T J + T` gave a
variance 9.4 times Gauss-Newton's, the held fits 10.7;
experiments/results/BLIND_RUNS.md, session 33).

`T` by central differences of the structured Jacobian (`_fit._columns`): one
column per global coordinate and one per nuisance coordinate taken in every
window at once. A window's rows depend only on its own nuisances, so summing
`r_i dJ_i` window by window separates the per-window blocks: 2 (F + N)
Jacobians, not 2 (F + W N).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._fit import Problem, _columns

_jitted_columns = eqx.filter_jit(_columns)
STEP = 1e-4  # in the fit's coordinates (log for most parameters, scaled nuisances)


def second_order_term(problem: Problem, y, residual=None, step: float = STEP) -> np.ndarray:
    """T (P, P), P = F + W N, over `y = (z, nu)` in the order of
    `concatenate([z, nu.ravel()])` (the nuisances window by window);
    `residual`: `residuals(y, problem)` where the caller has it (every row)."""
    z, nu = y
    F = z.shape[0]
    W, N = nu.shape
    r = np.asarray(_jitted_columns(y, problem)[0] if residual is None else residual)
    n_data = int(problem.weight.size)
    rw = r[:n_data].reshape(W, -1)  # window w's data rows

    def per_window(cols):  # (K, rows) -> (K, W): sum over window w's data rows of r_i col_i
        return np.einsum("kwl,wl->kw", cols[:, :n_data].reshape(cols.shape[0], W, -1), rw)

    T = np.zeros((F + W * N, F + W * N))
    nuis = F + np.arange(W)[:, None] * N + np.arange(N)[None, :]  # (W, N): index of nu[w, n]
    for a in range(F + N):
        dz = np.zeros(F)
        dnu = np.zeros((W, N))
        if a < F:
            dz[a] = step
        else:
            dnu[:, a - F] = step
        dz, dnu = jnp.asarray(dz, z.dtype), jnp.asarray(dnu, nu.dtype)
        _, jz_p, jn_p = _jitted_columns((z + dz, nu + dnu), problem)
        _, jz_m, jn_m = _jitted_columns((z - dz, nu - dnu), problem)
        d_jz = (np.asarray(jz_p) - np.asarray(jz_m)).T / (2 * step)  # (F, rows)
        d_jn = (np.asarray(jn_p) - np.asarray(jn_m)) / (2 * step)  # (N, rows)
        on_nu = per_window(d_jn).T  # (W, N): d/d(direction) of sum_i r_i dr_i/dnu[w, m]
        if a < F:
            T[:F, a] = d_jz @ r  # every row: the ridge and barrier rows too
            T[nuis.ravel(), a] = on_nu.ravel()
        else:
            cols = nuis[:, a - F]  # nu[w, n] for every w: window w's own block
            T[:F, cols] = per_window(d_jz)
            T[nuis, cols[:, None]] = on_nu
    return 0.5 * (T + T.T)
