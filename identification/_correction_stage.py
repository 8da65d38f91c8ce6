"""The learned correction as a stage of the diagnosis: its problems (the plant
with the feature library), the group fits, and the chosen group's full refit
(the library and its description are `_correction.py`).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax._effects import EFFECTS

from ._correction import FOLDS, GROUPS, FeatureLibrary, describe, fit_groups, library_specs, recentred, weight_names
from ._fit import (
    Problem,
    _to_coord,
    initial_point,
    reweight,
    values_of,
)
from ._fitlogs import models_for
from ._stage import (
    Stage,
    _full_refit,
    _gain,
    _mask,
    _most_active,
    _problems,
    _validation,
)


@dataclasses.dataclass
class CorrectionProblems:
    lib: FeatureLibrary
    x_range: tuple
    theta_range: tuple
    weights: tuple
    train: Problem
    starts_t: np.ndarray
    val: Problem
    starts_v: np.ndarray
    mask: np.ndarray
    z0: object
    quanta: np.ndarray  # (1, C) the sensors' quantisation steps


def _with_extra(models, extra, specs) -> list:
    """The fit models with `extra` as their plant's term outside the catalogue
    (`TSAPlant.extra`), its weights named by `specs` (`Params.extra`'s order)."""
    return [
        dataclasses.replace(m, plant=T.TSAPlant(m.plant.rig, terms=m.plant.terms, extra=extra), extra_specs=specs)
        for m in models
    ]


def correction_problems(log, free, values, accepted, opts, n_train, n, sigma) -> CorrectionProblems:
    """The plant with the feature library (its weights zero) from `values`, as
    training and validation problems; the ridge prior is on the weights."""
    lib = FeatureLibrary()
    xr = (float(np.quantile(log.x[:n_train], 0.01)), float(np.quantile(log.x[:n_train], 0.99)))
    tr = (float(np.quantile(log.theta[:n_train], 0.01)), float(np.quantile(log.theta[:n_train], 0.99)))
    specs, held = library_specs(lib, xr, tr)
    models, datas = models_for([log], tuple(EFFECTS))
    models = _with_extra(models, lib, specs)
    wn = weight_names(lib)
    free_c = tuple(free) + wn
    values = {**values, **held, **{w: 0.0 for w in wn}}
    mask = np.concatenate([_mask(free, accepted), np.ones(len(wn))])
    group = max(lib.size(g) for g in GROUPS)
    train, st_t, val, st_v = _problems(
        models, datas, free_c, values, opts, n_train, n, mask, sigma, _most_active(free, group)
    )
    # the model's own priors (the rest offset's) stay on the first `free`
    prior = np.concatenate([np.asarray(train.prior)[: len(free)], np.full(len(wn), 0.5)])
    train = eqx.tree_at(lambda q: q.prior, train, jnp.asarray(prior, train.prior.dtype))
    z0 = initial_point(train, values)[0]
    quanta = np.stack([d.quanta for d in datas])
    return CorrectionProblems(lib, xr, tr, wn, train, st_t, val, st_v, mask, z0, quanta)


def group_masks(cp: CorrectionProblems, n_free: int, groups=GROUPS) -> np.ndarray:
    """One mask per group of `groups` over `cp`'s parameters: the catalogue
    model's active ones (the first `n_free`) and that group's weights."""
    group_of = [w.rstrip("0123456789") for w in cp.weights]
    return np.stack(
        [np.concatenate([cp.mask[:n_free], [1.0 if g == grp else 0.0 for g in group_of]]) for grp in groups]
    )


def _fit_correction(
    log, accepted, final: Stage, free, opts, n_train, n, sigma, say, groups=GROUPS, before_refit=lambda: None
):
    """The learned correction on top of `final` (the model with `accepted`): each
    of `groups` fitted, the best refitted in full (`before_refit()` first: the
    wait for its compilation)."""
    cp = correction_problems(log, free, final.values, accepted, opts, n_train, n, sigma)
    report = lambda g, it, q: say(f"correction {groups[g]}: step {it}, sum of squares {q:.6g}")  # noqa: E731
    # One candidate per feature group (load or shaft; static or friction-like);
    # the group that predicts the validation span best is the description
    # (which balance, which variables).
    masks = group_masks(cp, len(free), groups)
    nu0 = final.y[1]
    zs, ssqs = fit_groups(cp.train, masks, cp.z0, nu0, report=report)
    vals_g = [_validation(cp.val, zs[k], masks[k]) for k in range(len(groups))]
    gains = [_gain(final.val, v_) for v_ in vals_g]
    # The groups were fitted with the windows' initial states held where the
    # catalogue model left them, and those had absorbed part of the mismatch
    # (a cable's pull became extra stretch at each window's start: in blind run
    # 5 the held fit recovered half a cable's force and 4 % of the loss, and on
    # another log it predicted the validation span worse than no correction).
    # So the two groups that fit the training span best (the friction groups
    # have four weights more, against sums of squares some 10^4), and the one
    # that predicts the validation span best where that is a third, are
    # refitted in full (`refit_starts`), window states free too; the lowest
    # training sum of squares is kept. Either ranking can put the right group
    # second: on blind run 9's second cable at -O1, shaft_static fitted best
    # held (12196 against 12341; refitted 11955), and load_static, the cable,
    # predicted best (1.4 %; refitted from its held fit, 4552); on the cable
    # of tests/test_diagnose.py, in float32 (JAX's default; the command line
    # fits in float64, and in the tests' float64 it predicts best),
    # load_static fits best held (4462 against 5683) and predicts worst (-99 %).
    # The best from the held fit's solution and from zero weights (on a cable
    # of blind run 10 the held fit's shape, 0.03 N/mm above 13.9 mm where 0.29
    # N/mm above 12.3 mm was true, trapped the refit at a 7 % gain, and from
    # zero it found the cable, 95 %); the others from their held fits.
    tries = [(k, tag, cp.z0 if tag else zs[k]) for k, tag in refit_starts(ssqs, gains)]
    refits = []
    before_refit()
    for g, tag, z in tries:
        what = f"the correction ({groups[g]}{tag})"
        refits.append((g, *_full_refit(cp.train, masks[g], (z, nu0), opts, f"correction refit{tag}", what)))
    k, pk, y, _ = min(refits, key=lambda r: r[3])
    # The problems are weighted by the catalogue model's noise levels, which
    # its misfit inflated (a cable's pull: the force's 10-fold), so the refit
    # barely weighed the channel the mechanism lives in. As the baseline fit's
    # second pass: noise levels from the corrected model's residuals, then
    # refitted once more (on run 9's second cable, 62 % became 86 %).
    train, _ = reweight(pk, y, np.zeros(pk.weight.shape[0], int), np.asarray(sigma), cp.quanta)
    train = eqx.tree_at(lambda q: q.mask, train, cp.train.mask)
    what = f"the correction ({groups[k]}, reweighted)"
    # Revived (`fit`'s revival): the catalogue model's c_v, taken to near zero
    # by the missing mechanism, stayed there under the correction (blind run
    # 34's cables and a sticky stretch: 0 N s/m, true 1.31, 0.81, 0.77);
    # revived, 2.54, 0.12 and 0.89 at lower sums of squares.
    _, y, _ = _full_refit(train, masks[k], y, opts, "correction reweighted", what, revive=True)
    cp = dataclasses.replace(cp, train=train)
    full = _validation(cp.val, y[0], masks[k])
    gain_full = _gain(final.val, full)
    refitted = gain_full > gains[k]
    if refitted:
        vals_g[k], gains[k] = full, gain_full
    best = int(np.argmax(gains))
    group = groups[best]
    p2 = eqx.tree_at(lambda q: q.mask, cp.train, jnp.asarray(masks[best]))
    z_best, nu_best = y if refitted and best == k else (zs[best], nu0)
    moved = recentre(p2, z_best, group, cp.lib, cp.x_range, cp.theta_range)
    if moved is not z_best:  # the recentred model's own figures
        z_best = moved
        vals_g[best] = _validation(cp.val, z_best, masks[best])
        gains[best] = _gain(final.val, vals_g[best])
    vals2 = {k: float(v_) for k, v_ in values_of(p2, z_best).items()}
    return {
        "val": vals_g[best],
        "gain": gains[best],
        "groups": {group: describe(cp.lib, vals2, cp.x_range, cp.theta_range)[group]},
        "values": vals2,
        "x_range": cp.x_range,
        "theta_range": cp.theta_range,
        "accepted": False,
        "mask": masks[best],
        "train": cp.train,
        "val_problem": cp.val,
        "z": z_best,
        "nu": nu_best,
        "group_gains": dict(zip(groups, gains, strict=True)),
        "effects": tuple(accepted),
        "starts": (cp.starts_t, cp.starts_v),
        "z0": cp.z0,
    }


def refit_starts(ssqs, gains) -> list[tuple[int, str]]:
    """The held group fits refitted in full, as (group, tag): the best fit
    (lowest sum of squares `ssqs`) from its held weights and from zero weights
    (tag " from zero"), the second best fit, and the best on the validation
    span (highest `gains`) where that is a third, from their held weights."""
    order = [int(k) for k in np.argsort(ssqs)]
    out = [(order[0], ""), (order[0], " from zero")]
    return out + [(k, "") for k in dict.fromkeys(order[1:2] + [int(np.argmax(gains))]) if k != order[0]]


def recentre(problem: Problem, z, group: str, lib: FeatureLibrary, x_range, theta_range):
    """`z` (a point of `problem`, the correction's) with `group`'s profile
    recentred on its median and the median moved into the constant friction
    beside it (`recentred`), where that parameter is fitted (in `problem.mask`);
    the model's predictions stay as they were, to the bumps' ripple. Returns
    `z` itself where nothing is moved."""
    name = FOLDS.get(group)
    if name not in problem.free or problem.mask[problem.free.index(name)] == 0:
        return z
    values = {k: float(v) for k, v in values_of(problem, z).items()}
    new = recentred(lib, values, group, x_range, theta_range, T.SPECS[name].lower)
    out = np.array(z)
    for n in (name, *(f"{group}{k}" for k in range(lib.size(group)))):
        j = problem.free.index(n)
        out[j] = _to_coord(new[n], problem.coords[j])
    return jnp.asarray(out, jnp.asarray(z).dtype)
