"""Another start's optimum that the log cannot tell from the kept one.

The fit descends from two starts. Where they end at different optima that
the log does not tell apart, the curvature at the kept one says nothing of
the other, and the errors must reach it. Measured (experiments/fit_rival.py,
synthetic rigs): on 24 random rigs the other optimum was told apart wherever
it lay far off (k_s 15-34 % from the truth, z 2.5-3.9, the kept one within
1.2 errors of the truth), and one rig was widened; on six sensor draws of rig 8004
the nominal start's optimum lay 25-31 % low in k_s every time, told apart
in five.

The test is Vuong's for two fitted models, with the windows as clusters
(their residuals are correlated inside a window, as `uncertainty` assumes):
with d_w the difference of the two optima's negative log-likelihoods over
window w (each with its channels' noise at its maximum-likelihood level),

    z = sum_w d_w / sqrt(W / (W - 1) sum_w (d_w - mean d)^2)

is about standard normal where the two explain the log equally well. Where
|z| < RIVAL_Z, every parameter the two optima put more than two errors apart
gets the error |v_other - v_kept| / 2, so that two errors reach the other
optimum; its relative error past `uncertainty`'s threshold makes it not
identifiable.
"""

from __future__ import annotations

import math

import numpy as np

from ._fit import FitResult, residuals, reweight, values_of
from ._uncertainty import REL_THRESHOLD, too_uncertain

# |z| under which the log does not tell two optima apart (two-sided 5 %)
RIVAL_Z = 2.0


def window_nll(problem, y, window_log: np.ndarray, sigma: np.ndarray, quanta: np.ndarray) -> np.ndarray:
    """(W,) negative log-likelihood of each window's scored residuals at `y`,
    each log's channels at their maximum-likelihood noise level (`reweight`'s,
    not below the quantisation's): sum of r^2 / 2 + log sigma."""
    weighted, best = reweight(problem, y, window_log, sigma, quanta)
    shape = problem.weight.shape  # (W, L, C)
    r = np.asarray(residuals(y, weighted))[: int(np.prod(shape))].reshape(shape)
    scored = np.asarray(problem.weight) > 0
    log_sigma = np.log(best[window_log])[:, None, :]
    with np.errstate(over="ignore", invalid="ignore"):
        per = np.where(scored, 0.5 * r * r + log_sigma, 0.0)
    return per.sum(axis=(1, 2))


def vuong_z(kept: np.ndarray, other: np.ndarray) -> float:
    """Vuong's statistic over clusters: positive where `other` (W,) is the less
    likely (its negative log-likelihoods the larger); inf where every window
    prefers the same one by the same amount, NaN where one is not finite."""
    d = np.asarray(other, float) - np.asarray(kept, float)
    if not np.all(np.isfinite(d)):
        return math.nan
    W = d.size
    spread = math.sqrt(W / max(W - 1, 1) * float(np.sum((d - d.mean()) ** 2)))
    total = float(d.sum())
    if spread == 0.0:
        return 0.0 if total == 0.0 else math.copysign(math.inf, total)
    return total / spread


def rival_optimum(result: FitResult, quanta: np.ndarray) -> dict | None:
    """The other start's optimum nearest in likelihood to `result`'s (|z| the
    least), weighed: {"start", "z", "nll_per_sample" (the other's excess),
    "values" (its free parameters)}; None where only one start descended.
    `quanta` (logs, C) as `reweight`'s."""
    if not result.others:
        return None
    win = result.windows
    kept = window_nll(result.problem, result.solution, win.log, result.sigma, quanta)
    best = None
    for name, problem, y, sigma in result.others:
        other = window_nll(problem, y, win.log, sigma, quanta)
        z = vuong_z(kept, other)
        if best is None or not (abs(best["z"]) <= abs(z)):  # NaN: replaced by a finite one
            scored = int(np.count_nonzero(np.asarray(problem.weight) > 0))
            values = values_of(problem, y[0])
            best = {
                "start": name,
                "z": z,
                "nll_per_sample": float(np.sum(other) - np.sum(kept)) / max(scored, 1),
                "values": {n: float(values[n]) for n in result.free},
            }
    return best


def widen(unc, values: dict, rival: dict | None, relative=(), rel_threshold: float = REL_THRESHOLD) -> list[str]:
    """Widen `unc`'s errors (`Uncertainty`, in place) for a `rival` optimum the
    log does not tell apart (|z| < RIVAL_Z): each identifiable parameter of
    `values` the rival puts more than two errors away gets half the distance;
    of those fitted in log coordinates (`relative`), one whose relative error
    then passes `rel_threshold` is not identifiable (as in `uncertainty`).
    Returns the names widened."""
    if rival is None or not abs(rival["z"]) < RIVAL_Z:
        return []
    names = []
    for n, se in list(unc.stderr.items()):
        if se is None or n not in rival["values"] or n not in values:
            continue
        gap = abs(rival["values"][n] - values[n])
        if gap <= 2.0 * se:
            continue
        names.append(n)
        why = (
            f"the fit from the {rival['start']} start ended at {rival['values'][n]:.6g} (this one at {values[n]:.6g}), "
            f"and the log does not tell the two optima apart (Vuong z {rival['z']:.2f} over the windows); the error "
            "is half the distance"
        )
        rel = gap / 2.0 / abs(values[n]) if values[n] != 0 else math.inf
        unc.rel_stderr[n] = rel
        if n in relative and rel > rel_threshold:
            unc.stderr[n], unc.identifiable[n] = None, False
            unc.reasons[n] = f"{too_uncertain(rel, rel_threshold)}: {why}"
        else:
            unc.stderr[n] = gap / 2.0
        unc.widened[n] = why
    return names


__all__ = ["RIVAL_Z", "rival_optimum", "vuong_z", "widen", "window_nll"]
