"""One fitted model of the diagnosis (`Stage`): its problems over the training
and validation spans, how it is fitted and refitted, how it is judged
(validation nrmse, relative gain, physical values).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax._effects import EFFECTS, effect_to_public

from ._fit import (
    Problem,
    _minimise,
    at_scale,
    build_problem,
    came_back,
    fit,
    left_collapsed,
    predict,
    profile_nll,
    simulate_windows,
    values_of,
)
from ._fitlogs import BASELINE_FREE, models_for, start_values
from ._progress import Progress
from ._thresholds import (
    CORRECTION_STEPS,
)
from ._tsa import REST_OFFSET
from ._unhidden import scores

EFFECT_PARAMS = tuple(n for e in EFFECTS.values() for n in e.internal)
# what a diagnosis (one log) fits in every model: the baseline and the rest offset
DIAGNOSED = BASELINE_FREE + (REST_OFFSET,)


@dataclasses.dataclass
class Stage:
    """One fitted model: which effects, its solution, validation figures."""

    effects: tuple[str, ...]
    y: tuple
    values: dict
    val: dict
    # (logs, C) the noise levels whose inverse weighs the channels in the
    # objective `y` solves; None: the training problem's (the baseline's)
    sigma: np.ndarray | None = None
    # a full refit's training loss (its likelihood with the noise levels
    # profiled out, `profile_nll`): refits of the same effects from different
    # starts compare on it; None: not refitted
    train_loss: float | None = None


def _own(effects) -> set[str]:
    """The internal parameter names of `effects`."""
    return {name for e in effects for name in EFFECTS[e].internal}


def _mask(free, effects=()) -> np.ndarray:
    """1 for the baseline's parameters (`DIAGNOSED`) and those of `effects`, among the names `free`."""
    own = _own(effects)
    return np.array([1.0 if n in DIAGNOSED or n in own else 0.0 for n in free])


def _validation(problem_val: Problem, z, mask) -> dict:
    """nrmse per channel (RMS error / std of the measured channel over the span),
    their mean square (val_loss) and the noise-normalised sum of squares."""
    p = eqx.tree_at(lambda q: q.mask, problem_val, jnp.asarray(mask))
    return scores(p, np.asarray(predict(p, z)))


def _series(train: Problem, starts_t, y, val: Problem, starts_v, z_val, n: int):
    """Residual time series (measured - predicted) over the whole log, per channel:
    the training windows with their fitted nuisances, the validation windows
    predicted from the data's states; NaN where nothing is scored."""
    e = np.full((n, 4), np.nan)
    for prob, starts, out in (
        (train, starts_t, simulate_windows(train, y[0], y[1])[0]),
        (val, starts_v, predict(val, z_val)),
    ):
        out, yy, w = np.asarray(out), np.asarray(prob.y), np.asarray(prob.weight)
        for k in range(out.shape[0]):
            ok = w[k, :, 0] > 0
            idx = starts[k] + np.flatnonzero(ok)
            keep = idx < n
            e[idx[keep]] = (yy[k] - out[k])[ok][keep]
    return e


def _most_active(free, extra: int = 0) -> int:
    """The most parameters a diagnosis makes active among `free` at once (the
    Jacobian's columns, `Problem.columns`): the baseline's, the two effects with
    the most (forward selection stops at two), and `extra` (a correction group)."""
    most = sorted(len(EFFECTS[e].internal) for e in EFFECTS)[-2:]
    return sum(n in DIAGNOSED for n in free) + sum(most) + extra


def catalogue_models(log):
    """The fit models of `log` with every catalogue effect, their data, the
    start values, and the diagnosis's free parameters: the baseline's that the
    log resolves (`unresolved` holds the rest), then every effect's."""
    models, datas = models_for([log], tuple(EFFECTS))
    values = start_values([log])
    held = models[0].unresolved(values, log.dt)
    return models, datas, values, tuple(n for n in DIAGNOSED if n not in held) + EFFECT_PARAMS


def _problems(models, datas, free, values, options, n_train, n, mask, sigma, columns=None):
    """Training and validation problems (and their window starts); the validation
    span is predicted from the data's states (no nuisances) and weighted with the
    training fit's noise levels (the training span too)."""
    train, win_t = build_problem(models, datas, free, values, options, [(0, n_train)], mask, columns=columns)
    val, win_v = build_problem(
        models,
        datas,
        free,
        values,
        dataclasses.replace(options, nuisances=False),
        [(n_train, n)],
        mask,
        columns=columns,
    )
    weigh = lambda q: eqx.tree_at(  # noqa: E731
        lambda p: p.weight, q, jnp.where(q.weight > 0, 1.0 / jnp.asarray(sigma[0], q.weight.dtype), 0.0)
    )
    return weigh(train), win_t.start, weigh(val), win_v.start


def _full_refit(problem: Problem, mask, y0, opts, label: str, what: str, revive: bool = False):
    """CORRECTION_STEPS Levenberg-Marquardt steps of `problem` under `mask` from
    `y0`, window states free: the problem (masked), its solution `(z, nu)` and
    the sum of squares there. With `revive`, a free log parameter that `y0` had
    under COLLAPSED of its scale and the refit still has is refitted once more
    from its scale, as `fit` does; that refit is kept where its sum of squares
    is the lower and one of them came back."""
    p = eqx.tree_at(lambda q: q.mask, problem, jnp.asarray(mask))
    y, ssq = _steps(p, y0, opts, label, what)
    low = left_collapsed(p, values_of(p, y0[0]), y[0]) if revive else []
    if low:
        again, ssq2 = _steps(p, (at_scale(p, y[0], low), y[1]), opts, f"{label} ({', '.join(low)} from scale)", what)
        if came_back(p, values_of(p, again[0]), low) and float(ssq2) < float(ssq):
            y, ssq = again, ssq2
    return p, y, ssq


def _steps(p: Problem, y0, opts, label: str, what: str):
    progress = Progress(label, CORRECTION_STEPS, opts.progress)
    y, ssq, steps, _ = _minimise(p, y0, dataclasses.replace(opts, max_steps=CORRECTION_STEPS), progress)
    progress.close(f"{what} refitted with window states free: sum of squares {ssq:.6g} after {steps} steps")
    return y, ssq


def _stage(effects, train: Problem, val: Problem, mask, z, nu) -> Stage:
    p = eqx.tree_at(lambda q: q.mask, train, jnp.asarray(mask))
    vals = {k: float(v) for k, v in values_of(p, z).items()}
    return Stage(tuple(effects), (z, nu), vals, _validation(val, z, mask))


def _refit(models, datas, free, values: dict, effects, train: Problem, val: Problem, opts, n_train, tag="") -> Stage:
    """The model with `effects` fitted in full afresh from `values` (a stage's,
    or a start put together from several), with new window states
    (warm-up first). Warm-started from its solution instead, the fit got stuck
    where the screening's held window states had absorbed part of the effect:
    in blind run 9 a 0.81 V dead band came out at 0.25 V and 9.8 mN m of motor
    friction at 7.2 mN m, where the fresh fit finds 0.807 V and 9.80 mN m; on
    the dead-band test log the warm fit ended at a training loss of 7.5e3
    against the fresh one's 0.75. Where warm did better (strand friction's
    test log), it was by 0.03 %. `tag` ends its progress label."""
    mask = _mask(train.free, effects)
    res = fit(
        models,
        datas,
        free,
        values,
        dataclasses.replace(opts, reweight=True),
        [(0, n_train)],
        label=f"refit {'+'.join(effects)}{tag}",
        mask=mask,
        columns=train.columns,
    )
    # the log's noise estimates, then the refit's own residuals (maximum
    # likelihood); starts compare on the likelihood with the noise profiled out
    st = _stage(effects, train, val, mask, res.solution[0], res.solution[1])
    nll = profile_nll(res.problem, res.solution, res.windows.log, res.sigma, np.stack([d.quanta for d in datas]))
    return dataclasses.replace(st, sigma=res.sigma, train_loss=nll)


def _gain(before: dict, after: dict) -> float:
    """Relative improvement of the validation loss (mean square of the channels'
    nrmse, DESIGN.md section 5)."""
    if not np.isfinite(after["val_loss"]) or before["val_loss"] <= 0:
        return -math.inf
    return 1.0 - after["val_loss"] / before["val_loss"]


def _inside(values: dict, effect: str) -> bool:
    """The fitted effect is physical: inside its parameter's bounds (a dead
    band, a delay, Coulomb friction... are not negative), and guide friction
    does not push the load along either way."""
    for n in EFFECTS[effect].internal:
        s = T.SPECS[n]
        if not s.lower <= values[n] <= s.upper:
            return False
    # in blind run 8 a cable's pull was taken for f_down = -0.89 N
    return not (effect == "asymmetric_friction" and min(effect_to_public(effect, values).values()) < 0)


def _moved(values: dict, effect: str) -> bool:
    """The fitted effect is physical (`_inside`) and not negligible: at least a
    hundredth of its typical scale (`ParamSpec.scale`)."""
    return _inside(values, effect) and any(abs(values[n]) > 0.01 * T.SPECS[n].scale for n in EFFECTS[effect].internal)


def _physical(values: dict, effects) -> bool:
    """Every one of `effects` physical and not negligible at `values` (`_moved`)."""
    return all(_moved(values, e) for e in effects)
