"""Standard errors of the effects a diagnosis accepted, in their public units.

At the final catalogue model's solution on the training span, the
Gauss-Newton covariance of the fitted coordinates, s^2 tau (A^T A)^-1
(`uncertainty_at`'s "gn": the residuals' noise scale, their autocorrelation
time), is carried to each effect's public
parameters p = g(z) by the delta method, Cov_p = G Cov_z G^T with
G = dp/dz by forward-mode autodiff (asymmetric friction's f_up = f_c + f_asym
takes f_c's variance and the covariance too). The Jacobian is the score
test's compiled program (`score_problem`: every column), so nothing new is
compiled.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from tsa_jax._effects import EFFECTS, effect_to_public

from ._candidates import score_problem
from ._fit import Problem, values_of
from ._stage import Stage, _mask
from ._uncertainty import uncertainty_at

# Not the fit command's cluster sandwich: over the training span's 21 windows it
# was noisy and low. On 16 runs of one benchmark rig (excitation and noise
# varied, experiments/diagnose_stderr.py) the spread of guide friction's
# estimates was 1.37 and 1.32 times its median sandwich error (13/16 within
# +-2), and 0.94 and 0.95 times the Gauss-Newton one (16/16); the current
# offset's 1.06 and 0.79 (14/16, 16/16).
METHOD = "gn"


def effect_stderr(stage: Stage, train: Problem) -> dict[str, dict[str, float | None]]:
    """{effect: {public parameter: standard error, or None where a parameter it
    depends on is not identifiable}} for the effects of `stage`, a solution
    of the training problem `train`."""
    if not stage.effects:
        return {}
    mask = jnp.asarray(_mask(train.free, stage.effects), train.mask.dtype)
    p = score_problem(eqx.tree_at(lambda q: q.mask, train, mask))
    unc = uncertainty_at(p, stage.y, stage.values, int(np.count_nonzero(np.asarray(p.weight))), method=METHOD)
    z = jnp.asarray(stage.y[0], p.mask.dtype)
    cols = [train.free.index(n) for n in unc.names]
    out = {}
    for e in stage.effects:
        names = list(effect_to_public(e, stage.values))
        if any(n not in unc.names or not unc.identifiable[n] for n in EFFECTS[e].internal):
            out[e] = dict.fromkeys(names)
            continue
        dp = jax.jacfwd(lambda zz, e=e: effect_to_public(e, values_of(p, zz)))(z)
        G = np.stack([np.asarray(dp[n])[cols] for n in names])
        var = np.einsum("ij,jk,ik->i", G, unc.cov_z, G)
        # a parameter it depends on that is not identifiable: no number
        blind = [
            any(G[i, j] != 0 and not unc.identifiable[unc.names[j]] for j in range(len(cols)))
            for i in range(len(names))
        ]
        out[e] = {n: (None if blind[i] else float(math.sqrt(max(var[i], 0.0)))) for i, n in enumerate(names)}
    return out


__all__ = ["effect_stderr"]
