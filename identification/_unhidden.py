"""A fit checked against an optimum its windows' state corrections hide: the
fitted span predicted from the data's states alone (nuisances zero), and where
a channel is far off, the fit made again along a second path."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from . import _locate as L
from ._fit import FitResult, Problem, fit, simulate_windows
from ._thresholds import HIDDEN_NRMSE


def scores(p: Problem, out: np.ndarray) -> dict:
    """nrmse per channel of the outputs `out` (W, L, C) against `p`'s data
    (RMS error / std of the measured channel over the scored samples), their
    mean square (`val_loss`) and the noise-normalised sum of squares (`ssr`)."""
    y, w = np.asarray(p.y), np.asarray(p.weight)
    scored = w > 0
    nrmse, ssr = {}, 0.0
    for c, name in enumerate(L.CHANNELS):
        sel = scored[..., c]
        e = (out - y)[..., c][sel]
        meas = y[..., c][sel]
        nrmse[name] = float(np.sqrt(np.mean(e**2)) / max(np.std(meas), 1e-300))
        ssr += float(np.sum((e * w[..., c][sel]) ** 2))
    if not np.isfinite(ssr):
        ssr = math.inf
    return {"val_nrmse": nrmse, "val_loss": float(np.mean([v**2 for v in nrmse.values()])), "ssr": ssr}


def from_states(problem: Problem, z) -> dict:
    """`scores` of a problem with window nuisances (a fitted span) predicted
    from the data's states alone: its nuisances zero, through the
    `simulate_windows` the fit compiled for it."""
    nu = jnp.zeros((problem.u.shape[0], len(problem.nuis_idx)), z.dtype)
    return scores(problem, np.asarray(simulate_windows(problem, z, nu)[0]))


def unhidden(result: FitResult, models, datas, free, start, options, spans, say, label="fit", **fit_kw):
    """`result` (a `fit` of `free` from `start`), checked: predicted from the
    data's states, a channel of the fitted span off by more than HIDDEN_NRMSE of
    its spread, it is fitted again with the string and guide held until the
    noise levels are reweighted (`FitOptions.hold_until_reweighted`), and the
    fit that predicts the span better from the data's states is kept (the
    motor-Coulomb test log: f_c 5.08 N, true 0.3, the load held in place, its
    training loss 0.870 against the true optimum's 0.871, force nrmse 0.42).
    Returns the fit kept and what was done (None where nothing was)."""
    first = from_states(result.problem, result.solution[0])
    off = {c: v if np.isfinite(v) else math.inf for c, v in first["val_nrmse"].items()}  # NaN: a prediction lost
    worst = max(off, key=off.get)
    if off[worst] <= HIDDEN_NRMSE:
        return result, None
    miss = f"by {100 * off[worst]:.0f} % of its spread" if math.isfinite(off[worst]) else "(not finite)"
    say(
        f"{label}: predicted from the data's states, the fit misses the {L.NAMES[worst]} {miss}: fitting it "
        "again, the string and guide held until the noise levels are reweighted"
    )
    held = dataclasses.replace(options, hold_until_reweighted=True)
    other = fit(models, datas, free, start, held, spans, label=f"{label}, second path", **fit_kw)
    second = from_states(other.problem, other.solution[0])
    # a first prediction that is not finite (NaN compares false) gives way to a finite second
    kept = bool(np.isfinite(second["val_loss"]) and not second["val_loss"] >= first["val_loss"])
    done = {
        "channel": worst,
        "train_nrmse": _finite(first["val_nrmse"]),
        "train_nrmse_second_path": _finite(second["val_nrmse"]),
        "kept": "second path" if kept else "first",
    }
    return (other if kept else result), done


def _finite(nrmse: dict) -> dict:
    """JSON's numbers: a value that is not finite as None."""
    return {c: v if math.isfinite(v) else None for c, v in nrmse.items()}
