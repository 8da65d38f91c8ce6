"""Standard errors of the effects a diagnosis accepted, in their public units,
and which of the final catalogue model's own (baseline) parameters are not
identifiable.

At the final catalogue model's solution on the training span, the covariance
of the fitted coordinates (`uncertainty_at`'s "gn", s^2 tau (A^T A)^-1: the
residuals' noise scale, their autocorrelation time, under the training
problem's weights; or its "channels" sandwich (A^T A)^-1 (sum_c s_c^2 tau_c
A_c^T A_c) (A^T A)^-1 under the weights the solution is the optimum of,
`Stage.sigma`, plus d d^T for the Gauss-Newton step d left) is carried to
each effect's public parameters p = g(z) by the delta method,
Cov_p = G Cov_z G^T with G = dp/dz by forward-mode autodiff (asymmetric
friction's f_up = f_c + f_asym takes f_c's variance and the covariance too).
The Jacobian is the score test's compiled program (`score_problem`: every
column), so nothing new is compiled.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax._effects import EFFECTS, effect_to_public

from ._candidates import score_problem
from ._fit import Problem, values_of
from ._stage import Stage, _mask
from ._uncertainty import uncertainty_at

# Calibrated choice (experiments/diagnose_stderr.py --vary excitation, 16 runs
# of one benchmark rig per effect; spread of the estimates over the median
# error): the pooled s^2 tau (A^T A)^-1 under the training problem's weights
# gave guide friction 0.94/0.95, the current offset 0.79 (16/16 within +-2),
# and for the dead band and motor Coulomb a bound (0.02, 0.14). "channels",
# the consistent linearisation (each channel its own noise scale, under the
# weights the refit solved, plus the step left), came out narrower than the
# spread: guide friction 1.17/1.19 (16/16), the dead band 2.2 (11/16), motor
# Coulomb 3.5 over 8 runs (4/8): it trusts the twist encoder's quantisation as
# white noise, and to these estimates it is not.
METHOD = "gn"


def effect_stderr(stage: Stage, train: Problem, method: str = METHOD) -> dict[str, dict[str, float | None]]:
    """{effect: {public parameter: standard error, or None where a parameter it
    depends on is not identifiable}} for the effects of `stage`, a solution
    of the training problem `train` (or of its weighting by `stage.sigma`);
    `method`: "gn" or "channels" (see the module's docstring)."""
    return stage_stderr(stage, train, method)[0] if stage.effects else {}


def stage_stderr(stage: Stage, train: Problem, method: str = METHOD):
    """`effect_stderr`'s {effect: {public parameter: se}}, and {name: why} for
    the baseline's parameters that `stage` fits and that are not identifiable
    (their numbers are not given: noise alone, they covered the truth too
    rarely, BLIND_RUNS.md session 30)."""
    mask = jnp.asarray(_mask(train.free, stage.effects), train.mask.dtype)
    p = score_problem(eqx.tree_at(lambda q: q.mask, train, mask))
    own = method == "channels"
    if own and stage.sigma is not None:  # the weights `stage.y` is the optimum of
        w = jnp.where(p.weight > 0, 1.0 / jnp.asarray(stage.sigma[0], p.weight.dtype), 0.0)
        p = eqx.tree_at(lambda q: q.weight, p, w)
    unc = uncertainty_at(p, stage.y, stage.values, int(np.count_nonzero(np.asarray(p.weight))), method=method)
    # at that optimum, the mean square error about the estimate when the fit
    # stopped d short of it (the Gauss-Newton step)
    cov = unc.cov_z + np.outer(unc.step_z, unc.step_z) if own else unc.cov_z
    z = jnp.asarray(stage.y[0], p.mask.dtype)
    out = {}
    for e in stage.effects:
        names = list(effect_to_public(e, stage.values))
        if any(n not in unc.names or not unc.identifiable[n] for n in EFFECTS[e].internal):
            out[e] = dict.fromkeys(names)
            continue
        G, var = _public_variance(e, names, p, z, unc, cov)
        # a parameter it depends on that is not identifiable: no number
        blind = [
            any(G[i, j] != 0 and not unc.identifiable[unc.names[j]] for j in range(len(unc.names)))
            for i in range(len(names))
        ]
        out[e] = {n: (None if blind[i] else float(math.sqrt(max(var[i], 0.0)))) for i, n in enumerate(names)}
    return out, {n: unc.reasons[n] for n in T.BASELINE_NAMES if n in unc.identifiable and not unc.identifiable[n]}


def _public_variance(e, names, p: Problem, z, unc, cov):
    """G = d(public)/dz over `unc.names`' coordinates, and diag(G cov G^T)."""
    cols = [p.free.index(n) for n in unc.names]
    dp = jax.jacfwd(lambda zz: effect_to_public(e, values_of(p, zz)))(z)
    G = np.stack([np.asarray(dp[n])[cols] for n in names])
    return G, np.einsum("ij,jk,ik->i", G, cov, G)


__all__ = ["effect_stderr", "stage_stderr"]
