"""Candidate effects: a cheap score test first, then augmented fits of every
candidate at once (one compiled, vmapped Levenberg-Marquardt over effect masks).

Score test: at the baseline optimum, the sensitivity s_e of the residuals to an
effect's parameter (its column of one forward-mode Jacobian in which every
effect is free: at their held values the model is the baseline's), with what
the baseline's own parameters and nuisances could absorb projected out,
s~ = (I - P_A) s_e. The statistic z_e = s~^T r / sqrt(sum_w (s~_w^T r_w)^2)
is the cluster-robust score over windows: large |z_e| says the residual leans
the way the effect would move it. Effects bounded below by zero count only
when the score points up.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._fit import Problem, check_columns, chunk_settled, jacobian, lm_init, lm_steps, residuals, values_of


def score_test(problem: Problem, y, effect_index: dict[str, int], one_sided: dict[str, bool]) -> dict[str, float]:
    """Robust score z per effect (name -> z), at the baseline solution `y`,
    where every effect's parameter is at its held value."""
    z, nu = y
    n_data = int(np.prod(problem.weight.shape))
    W = problem.weight.shape[0]
    r = np.asarray(residuals(y, problem))[:n_data]
    names = list(effect_index)
    cols = [effect_index[n] for n in names]
    # One Jacobian with every effect's column free: at y each effect sits at
    # its held value, so the model is the baseline's and column e is the
    # sensitivity to effect e alone (one compiled program, not two).
    every = np.asarray(problem.mask).copy()
    every[cols] = 1.0
    p_all = score_problem(eqx.tree_at(lambda q: q.mask, problem, jnp.asarray(every, problem.mask.dtype)))
    at = values_of(p_all, z)
    moved = [
        n for n, k in zip(names, cols, strict=True) if float(at[problem.free[k]]) != problem.fixed[problem.free[k]]
    ]
    if moved:
        raise ValueError(f"score test away from the held values of {moved}")
    jac = jacobian(y, p_all)
    Jz = np.asarray(jac[0])[:n_data]
    active = np.asarray(problem.mask) > 0
    A = np.concatenate([Jz[:, active], np.asarray(jac[1])[:n_data].reshape(n_data, -1)], 1)
    scale = np.linalg.norm(A, axis=0)
    keep = scale > 1e-12 * max(scale.max(), 1e-300)
    Q, R_, _ = _qr_basis(A[:, keep] / scale[keep])
    out = {}
    for n, k in zip(names, cols, strict=True):
        s = Jz[:, k]
        st = s - Q @ (Q.T @ s)
        g = st * r
        denom = np.sqrt(np.sum(g.reshape(W, -1).sum(axis=1) ** 2))
        zk = float(np.sum(g) / denom) if denom > 0 else 0.0
        # moving the parameter up lowers the loss when the gradient s~.r < 0
        if one_sided[n]:
            zk = max(-zk, 0.0)
        else:
            zk = abs(zk)
        out[n] = zk
    return out


def score_problem(problem: Problem) -> Problem:
    """The problem whose `jacobian` the score test takes (every column)."""
    return dataclasses.replace(problem, columns=None)


def _qr_basis(A):
    Q, R_ = np.linalg.qr(A)
    d = np.abs(np.diag(R_))
    good = d > 1e-10 * max(d.max(), 1e-300)
    return Q[:, good], R_, good


@eqx.filter_jit
def _init_masks(problem: Problem, masks, y0s, rtol: float):
    def one(mask, y0):
        return lm_init(eqx.tree_at(lambda q: q.mask, problem, mask), y0, rtol, rtol)

    return jax.vmap(one, in_axes=(0, (0, None)))(masks, y0s)


@eqx.filter_jit
def _step_masks(problem: Problem, masks, ys, states, rtol: float, n_steps: int):
    """`n_steps` Levenberg-Marquardt steps per mask, vmapped: one compilation for all."""

    def one(mask, y, state):
        p = eqx.tree_at(lambda q: q.mask, problem, mask)
        y, state, ssq, _ = lm_steps(p, y, state, rtol, rtol, n_steps)
        return y, state, ssq

    return jax.vmap(one, in_axes=(0, (0, None), 0))(masks, ys, states)


SCREEN_RTOL = 1e-4
SCREEN_CHUNK = 5  # steps per compiled call


def fit_masks(
    problem: Problem,
    masks: np.ndarray,
    z0s,
    nu,
    max_steps: int = 30,
    chunk: int = SCREEN_CHUNK,
    rtol: float = SCREEN_RTOL,
    report=None,
):
    """Fit the global parameters of every mask from its start `z0s` (one row per
    mask), the window nuisances held at `nu` (those of the model the candidates
    extend: seven times fewer columns in each Jacobian), in chunks that carry the
    solver's state, until no candidate's sum of squares improves by more than
    `rtol` over a chunk."""
    check_columns(problem, masks)
    masks = jnp.asarray(masks)
    problem = eqx.tree_at(lambda q: q.nu_fixed, problem, nu)
    y = (z0s, None)  # nuisances held: problem.nu_fixed
    states = _init_masks(problem, masks, y, rtol)
    before, steps = None, 0
    stalled = np.zeros(masks.shape[0], int)
    while steps < max_steps:
        y, states, ssq = _step_masks(problem, masks, y, states, rtol, chunk)
        ssq = np.asarray(ssq)
        steps += chunk
        if report:
            report(steps, ssq)
        if before is not None:
            settled, stalled = chunk_settled(before, ssq, stalled, rtol)
            if np.all(settled):
                break
        before = ssq
    return y[0], ssq
