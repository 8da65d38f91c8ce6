"""Diagnose: locate the mismatch, name the missing physics, model it, show the
fit improve (report schema `tsa-diagnosis/1`, DESIGN.md section 5).

1. Fit the baseline on the training span (first 70 %), predict the rest.
2. Locate: per channel, the time intervals and state regions where the residual
   exceeds what sensor noise explains.
3. Name: rank the catalogue by a score test, fit every effect at once (vmapped
   over effect masks, warm-started from the baseline), keep the one whose
   validation improvement beats a threshold calibrated on effect-free logs;
   then a second one by forward selection.
4. Off-catalogue: if a structured residual remains, fit a learned correction
   inside the physics and describe it.
5. Report, in numbers and in words.

The functions of stages 2-4 are compiled in a background thread while the
baseline is fitted (`_ahead.py`).
"""

from __future__ import annotations

import dataclasses
import math
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax._effects import EFFECTS, effect_to_public

from . import _locate as L
from ._ahead import Ahead, schedule
from ._candidates import SCREEN_CHUNK, SCREEN_RTOL, fit_masks, score_test
from ._correction import GROUPS, FeatureLibrary, describe, fit_groups, library_specs, weight_names
from ._fit import (
    DEFAULT_OPTIONS,
    FitOptions,
    Problem,
    _minimise,
    build_problem,
    fit,
    initial_point,
    predict,
    reweight,
    simulate_windows,
    values_of,
)
from ._fitlogs import BASELINE_FREE, models_for, start_values
from ._progress import Progress
from ._tsa import TSAFitModel, stiffness_warning

SCHEMA = "tsa-diagnosis/1"
EFFECT_PARAMS = tuple(n for e in EFFECTS.values() for n in e.internal)
# Acceptance thresholds, calibrated on effect-free synthetic logs by
# experiments/calibrate_diagnose.py (its JSONs in experiments/results/): on 12
# random rigs (60 s, the correction forced) the best candidate improved the
# validation loss by at most 0.046 %, the learned correction by at most 0.063 %,
# and the strongest residual pattern left had |z| = 2.8; on 40 more
# (--catalogue-only, seeds 6000..6039) the best candidate by at most 0.092 %
# (90th percentile 0.043 %), and the strongest pattern had |z| = 4.22 since
# position and twist are binned in sixths by direction too (2.98 in thirds
# alone; calibrate_diagnose_catalogue_sixths.json). The first catalogue effect
# must improve the validation loss (relative) by ACCEPT_REL, five times the
# largest of those 52; a second effect, and an effect kept beside the learned
# correction, by SECOND_REL (each model there is already a fit of a mismatch,
# whose leftovers a wrong effect can absorb, and no calibration covers that);
# the correction (many more parameters) by CORRECTION_REL. Each sits well above
# what noise gave, for margin over the rigs the calibration did not draw.
# (ACCEPT_REL was 1 % through blind run 8, which missed 0.052 N of asymmetric
# friction at a gain of 0.96 %.) The correction is tried when a pattern with
# |z| > STRUCTURE_Z remains: that decides only whether it is fitted, not whether
# it is accepted, so it sits where real mismatches are and noise sometimes
# passes it (one of those 40 logs, at 4.22: the correction gained 0.023 %);
# at 5 a 0.54 N sticky stretch of blind run 16 (30 % to gain) went unfitted.
ACCEPT_REL = 0.005
SECOND_REL = 0.01
CORRECTION_REL = 0.05
STRUCTURE_Z = 4.0
REFIT_TOP = 2  # screening leaders refitted in full before one is chosen
# ... if their screening gain (window states held) passes REFIT_REL: screening
# understates the gain (blind run 10: a 716 1/m stiffening screened at 0.4 %,
# 0.8 % refitted; blind run 16: another screened at 0.2 %, under the bar then,
# half of ACCEPT_REL, refitted 0.71 %), and on the 52 effect-free logs it
# never passed 0.092 %.
REFIT_REL = 0.0015
CORRECTION_STEPS = 40  # Levenberg-Marquardt steps of the chosen correction's full refit
REPORT_Z = 5.0
# A channel predicted with an RMS error above half its spread: the baseline
# itself is suspect (seen once in a blind run: a stuck-load optimum, k_s and f_c
# an order of magnitude off, that fit the training span to the noise).
POOR_NRMSE = 0.5


@dataclasses.dataclass
class Stage:
    """One fitted model: which effects, its solution, validation figures."""

    effects: tuple[str, ...]
    y: tuple
    values: dict
    val: dict


def _own(effects) -> set[str]:
    """The internal parameter names of `effects`."""
    return {name for e in effects for name in EFFECTS[e].internal}


def _mask(free, effects=()) -> np.ndarray:
    """1 for the baseline's parameters and those of `effects`, among the names `free`."""
    own = _own(effects)
    return np.array([1.0 if n in BASELINE_FREE or n in own else 0.0 for n in free])


def _validation(problem_val: Problem, z, mask) -> dict:
    """nrmse per channel (RMS error / std of the measured channel over the span),
    their mean square (val_loss) and the noise-normalised sum of squares."""
    p = eqx.tree_at(lambda q: q.mask, problem_val, jnp.asarray(mask))
    out = np.asarray(predict(p, z))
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
    return sum(n in BASELINE_FREE for n in free) + sum(most) + extra


def catalogue_models(log):
    """The fit models of `log` with every catalogue effect, their data, the
    start values, and the diagnosis's free parameters: the baseline's that the
    log resolves (`unresolved` holds the rest), then every effect's."""
    models, datas = models_for([log], tuple(EFFECTS))
    values = start_values([log])
    held = models[0].unresolved(values, log.dt)
    return models, datas, values, tuple(n for n in BASELINE_FREE if n not in held) + EFFECT_PARAMS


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


def diagnose_log(
    log,
    log_name,
    train_fraction: float = 0.7,
    plots=None,
    progress: bool = True,
    options: FitOptions = DEFAULT_OPTIONS,
    allow_correction: bool = True,
    force_correction: bool = False,
) -> dict:
    """The `tsa-diagnosis/1` report of one log (a dict). `force_correction` fits
    the learned correction even without structure left (threshold calibration)."""
    ahead = Ahead()
    try:
        return _diagnose(
            ahead, log, log_name, train_fraction, plots, progress, options, allow_correction, force_correction
        )
    finally:
        ahead.close()


def validation_loss(
    log,
    values: dict,
    effects=(),
    train_fraction: float = 0.7,
    options: FitOptions = DEFAULT_OPTIONS,
    hidden=None,
):
    """`val_loss` (and `val_nrmse`) of the model with `effects` at the physical
    `values` over the validation span, predicted exactly as `diagnose` predicts
    it (windows from the data's states); effects not named are off. With a
    synthetic log's true values and effects, this is the loss a perfect
    diagnosis would reach: the effect is detectable at all only where it beats
    the baseline by the acceptance margin. `hidden = (mechanism, weights)` adds
    a mechanism outside the catalogue as the plant's `extra` term (one of
    `tsa_jax.synth._hidden`, as the log was generated with)."""
    unknown = [e for e in effects if e not in EFFECTS]
    if unknown:
        raise ValueError(f"unknown effects {unknown}: the catalogue has {', '.join(EFFECTS)}")
    n = len(log)
    n_train = int(round(train_fraction * n))
    models, datas = models_for([log], tuple(EFFECTS))
    start = start_values([log])
    if hidden is not None:
        mechanism, weights = hidden
        specs = tuple(
            T.ParamSpec(f"hidden{k}", "", 0.0, -1e9, 1e9, "linear", 1.0, "hidden", "off-catalogue weight")
            for k in range(len(weights))
        )
        models = _with_extra(models, mechanism, specs)
        named = {s.name: float(w) for s, w in zip(specs, weights, strict=True)}
        start, values = {**start, **named}, {**values, **named}
    own = _own(effects)
    # the other effects are off, whatever `values` holds for them
    vals = {**start, **{k: float(v) for k, v in values.items() if k in start and (k not in EFFECT_PARAMS or k in own)}}
    free = BASELINE_FREE + EFFECT_PARAMS
    mask = _mask(free, effects)
    sigma = np.stack([d.sigma for d in datas])
    _, _, val, _ = _problems(models, datas, free, vals, options, n_train, n, mask, sigma)
    return _validation(val, initial_point(val, vals)[0], mask)


def _diagnose(ahead, log, log_name, train_fraction, plots, progress, options, allow_correction, force_correction):
    t_start = time.perf_counter()
    timing = {}
    say = (lambda *a: print(*a, flush=True)) if progress else (lambda *a: None)
    n = len(log)
    n_train = int(round(train_fraction * n))
    if n_train < 400 or n - n_train < 200:
        raise ValueError(f"log too short to diagnose ({n} samples): need 400 to train and 200 to validate")
    dt = log.dt
    effects = tuple(EFFECTS)
    models, datas, values0, free = catalogue_models(log)
    opts = dataclasses.replace(options, progress=progress)
    mask0 = _mask(free)
    # The later stages' problems have these shapes already: compile them while
    # the baseline is fitted (see _ahead.py).
    sigma0 = np.stack([d.sigma for d in datas])
    cols = _most_active(free)
    train0, _, val0, _ = _problems(models, datas, free, values0, opts, n_train, n, mask0, sigma0, cols)
    corr0 = correction_problems(log, free, values0, (), opts, n_train, n, sigma0) if allow_correction else None
    y0 = initial_point(train0, values0)
    schedule(ahead, train0, val0, y0, len(effects), SCREEN_RTOL, SCREEN_CHUNK, corr0, (opts.rtol, opts.atol))

    # 1. baseline on the training span
    say(f"diagnose: baseline fit on the first {100 * train_fraction:.0f} % ({n_train * dt:.1f} s)")
    base = fit(models, datas, free, values0, opts, [(0, n_train)], label="baseline", mask=mask0, columns=cols)
    timing["baseline_fit_s"] = time.perf_counter() - t_start
    ahead.wait("outputs")
    train, st_t, val, st_v = _problems(models, datas, free, base.values, opts, n_train, n, mask0, base.sigma, cols)

    def loc(y, effects=()):
        m = jnp.asarray(_mask(train.free, effects))
        tr, va = (eqx.tree_at(lambda q: q.mask, p, m) for p in (train, val))
        return _locate(tr, st_t, y, va, st_v, n, log.t, states, sigma_noise, dt)

    y_base = base.solution
    stages = {(): Stage((), y_base, base.values, _validation(val, y_base[0], mask0))}
    baseline = stages[()]  # the report's baseline, whatever later replaces the model without effects
    t1 = time.perf_counter()

    # 2. locate, on the baseline's residuals over the whole log
    states = L.state_variables(log.t, log.u, log.theta, log.x, dt)
    sigma_noise = {c: float(s) for c, s in zip(L.CHANNELS, datas[0].sigma, strict=True)}
    located, residual_series, patterns = loc(y_base)
    timing["locate_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()

    # 3. name: score test, then every effect fitted at once
    index = {e: free.index(EFFECTS[e].internal[0]) for e in effects}
    one_sided = {e: T.SPECS[EFFECTS[e].internal[0]].lower >= 0.0 for e in effects}
    ahead.wait("score")
    scores = score_test(train, y_base, index, one_sided)
    say("score test: " + ", ".join(f"{e} {scores[e]:.1f}" for e in sorted(scores, key=lambda k: -scores[k])))
    masks = np.stack([_mask(train.free, (e,)) for e in effects])
    z0s = jnp.stack([y_base[0]] * len(effects))
    report = (lambda s, q: say(f"candidates: {s} steps")) if progress else None
    ahead.wait("candidates")
    zs, _ = fit_masks(train, masks, z0s, y_base[1], report=report)
    singles = {}
    for k, e in enumerate(effects):
        singles[(e,)] = _stage((e,), train, val, masks[k], zs[k], y_base[1])
    timing["candidates_s"] = time.perf_counter() - t2
    t_refit = time.perf_counter()
    findings, accepted = [], ()
    gains = {e: _gain(stages[()].val, singles[(e,)].val) for e in effects}
    # The screening fits held the window nuisances: refit the leading candidates
    # in full (the baseline's compiled solver) and judge them on that.
    ranked = sorted(effects, key=lambda e: -gains[e])
    leaders = [e for e in ranked[:REFIT_TOP] if gains[e] > REFIT_REL and _moved(singles[(e,)].values, e)]
    for e in leaders:
        singles[(e,)] = _refit(models, datas, free, singles[(e,)], (e,), train, val, opts, n_train)
        gains[e] = _gain(stages[()].val, singles[(e,)].val)
    good = [e for e in leaders if gains[e] > ACCEPT_REL and _moved(singles[(e,)].values, e)]
    timing["refit_leaders_s"] = time.perf_counter() - t_refit
    if good:
        accepted = (max(good, key=lambda e: gains[e]),)
    for e in sorted(effects, key=lambda e: -gains[e]):
        findings.append(_finding(e, singles[(e,)], gains[e], scores[e], (e,) == accepted, stages[()]))
    stages.update(singles)
    # forward selection of a second effect
    if accepted:
        t3 = time.perf_counter()
        first = stages[accepted]
        others = [e for e in effects if e not in accepted]
        masks2 = np.stack([_mask(train.free, (accepted[0], e)) for e in others] + [_mask(train.free, accepted)])
        report = (lambda s, q: say(f"second effect: {s} steps")) if progress else None
        zs2, _ = fit_masks(train, masks2, jnp.stack([first.y[0]] * len(masks2)), first.y[1], report=report)
        pairs = {e: _stage((accepted[0], e), train, val, masks2[k], zs2[k], first.y[1]) for k, e in enumerate(others)}
        # against the first effect refitted the same way (the batch's last row)
        ref = _stage(accepted, train, val, masks2[-1], zs2[-1], first.y[1])
        g2 = {e: _gain(ref.val, pairs[e].val) for e in others}
        e2 = max(others, key=lambda e: g2[e])
        if g2[e2] > SECOND_REL and _moved(pairs[e2].values, e2):
            st2 = _refit(models, datas, free, pairs[e2], (accepted[0], e2), train, val, opts, n_train)
            g2[e2] = _gain(first.val, st2.val)
            # Both effects physical after the refit, not only in the screening: on
            # blind run 12's first cable (in a run whose last digits differed)
            # the refit of strand friction with asymmetric friction took f_down
            # to -1.26 N, and that pair was accepted.
            if g2[e2] > SECOND_REL and _physical(st2.values, st2.effects):
                findings.append(_finding(e2, st2, g2[e2], scores[e2], True, first, second=True))
                # Listed by how much of the validation loss each removed: the
                # screening ranks effects one at a time, and the one chosen
                # first can be the lesser of the two.
                lost = stages[()].val["val_loss"] - first.val["val_loss"]
                accepted = (
                    (e2, accepted[0]) if first.val["val_loss"] - st2.val["val_loss"] > lost else (accepted[0], e2)
                )
                stages[accepted] = dataclasses.replace(st2, effects=accepted)
        timing["second_effect_s"] = time.perf_counter() - t3
    final = stages[accepted]

    # 4. off-catalogue: structure left in the final model's residuals?
    correction = final_corr = None
    t4 = time.perf_counter()
    _, left_series, left_patterns = loc(final.y, accepted)
    left_of = final  # the model whose residuals left_series holds
    strongest = max((abs(p.z) for p in left_patterns), default=0.0)
    if allow_correction and (strongest > STRUCTURE_Z or force_correction):
        say(f"structured residual remains (z = {strongest:.1f}): fitting a learned correction")
        ahead.wait("correction")
        refit_compiled = lambda: ahead.wait("correction refit")  # noqa: E731
        correction = _fit_correction(
            log, accepted, final, free, opts, n_train, n, base.sigma, say, before_refit=refit_compiled
        )
        if correction["gain"] > CORRECTION_REL:
            # restated over the catalogue model refitted the same way, and
            # accepted only if it still clears the margin there
            final = _against_refit(correction, final, accepted, train, val, findings, opts, say)
            stages[accepted] = final
            if correction["gain"] > CORRECTION_REL:
                correction["accepted"] = True
                final_corr = correction
    timing["correction_s"] = time.perf_counter() - t4
    if final_corr and accepted:
        t5 = time.perf_counter()
        kept, final_corr = _withdraw(accepted, stages, final_corr, findings, train, opts, say)
        if kept != accepted:  # restate the correction's gain over what it now sits on, refitted alike
            accepted = kept
            stages[accepted] = _against_refit(final_corr, stages[accepted], accepted, train, val, findings, opts, say)
        correction, final = final_corr, stages[accepted]
        timing["withdraw_s"] = time.perf_counter() - t5

    report = _report(
        log_name=log_name,
        n_train=n_train,
        n=n,
        log=log,
        base=baseline,
        final=final,
        accepted=accepted,
        located=located,
        findings=findings,
        correction=correction,
        final_corr=final_corr,
        gains=gains,
        scores=scores,
        left_patterns=left_patterns,
        h=log.dt / opts.substeps,
    )
    timing["total_s"] = time.perf_counter() - t_start
    timing["waited_for_compile_ahead_s"] = ahead.waited_s
    report["timing_s"] = timing
    report["statistics"] = {
        "structure_z_baseline": max((abs(p.z) for p in patterns), default=0.0),
        "structure_z_final": strongest,
        "strongest_final_pattern": left_patterns[0].where + f" ({left_patterns[0].channel})" if left_patterns else None,
        "best_gain": max(gains.values()),
        "correction_gain": correction["gain"] if correction is not None else None,
        "thresholds": {
            "accept": ACCEPT_REL,
            "second": SECOND_REL,
            "correction": CORRECTION_REL,
            "structure_z": STRUCTURE_Z,
        },
    }
    if plots:
        from ._plots_diagnose import plot_correction, plot_diagnosis

        after = left_series
        if not final_corr and final is not left_of:  # a refit adopted (_against_refit)
            after = loc(final.y, accepted)[1]
        if final_corr:
            st_t, st_v = final_corr["starts"]
            after = _series(
                final_corr["train"],
                st_t,
                (final_corr["z"], final_corr["nu"]),
                final_corr["val_problem"],
                st_v,
                final_corr["z"],
                n,
            )
        report["plots"] = [
            str(p)
            for p in plot_diagnosis(plots, log, states, residual_series, after, located, findings, ACCEPT_REL, report)
        ]
        if correction is not None:
            report["plots"].append(str(plot_correction(plots, correction)))
    return report


# Catalogue effects whose term a correction group can itself represent: there the
# correction refitted without the effect takes its part over, so a backward
# test cannot tell them apart, and the named mechanism is kept as the better
# explanation of the same thing (motor Coulomb friction is a shaft_friction
# profile that does not depend on twist; in blind run 7 the test withdrew a true
# 4.2 mN m of it).
REPRESENTS = {
    "shaft_friction": ("motor_coulomb", "strand_friction", "deadzone"),
    "load_friction": ("asymmetric_friction",),
}


def _withdraw(accepted, stages, corr, findings, train: Problem, opts, say):
    """Backward elimination once the learned correction is in: a catalogue effect
    that adds less than SECOND_REL to the validation loss on top of it is
    withdrawn (its finding says so), and the correction refitted without it
    (`_without`); effects the correction's group could represent (REPRESENTS) are not tested,
    and a trial whose refit leaves another accepted effect unphysical is not taken.
    Without this, the catalogue stage's take on part of an unlisted mechanism
    stayed in the diagnosis: on each of the four cables of blind runs 6 and 7,
    radius growth, asymmetric friction or the stiffening was named first."""
    group = next(iter(corr["groups"]))
    while True:
        testable = [e for e in accepted if e not in REPRESENTS.get(group, ())]
        if not testable:
            break
        trials = {}
        for e in testable:
            rest = tuple(a for a in accepted if a != e)
            say(f"withdraw {e}? refitting the correction without it")
            trials[e] = _without(corr, e, stages[rest], train, opts)
        adds = {k: _gain(t["val"], corr["val"]) for k, t in trials.items()}
        for f in findings:
            if f["effect"] in adds and f["accepted"]:
                f["gain_over_correction"] = adds[f["effect"]]
        # A trial whose refit leaves another accepted effect unphysical is no
        # model to withdraw to, as a pair's refit is no model to accept (_moved).
        fit = {k: a for k, a in adds.items() if _physical(trials[k]["values"], trials[k]["effects"])}
        for k in (k for k in adds if k not in fit):
            say(f"without {k}, the correction's refit leaves {', '.join(trials[k]['effects'])} unphysical: kept")
        if not fit:
            break
        e = min(fit, key=fit.get)
        say(f"{e} adds {100 * adds[e]:+.2f} % on top of the learned correction")
        if adds[e] > SECOND_REL:
            break
        old, corr = corr, dict(trials[e], accepted=True)
        accepted = corr["effects"]
        for f in findings:
            if f["effect"] == e and f["accepted"]:
                f.update(
                    accepted=False,
                    withdrawn="with the learned correction in, dropping it changes the validation loss by "
                    f"{100 * (trials[e]['val']['val_loss'] / old['val']['val_loss'] - 1):+.2f} %",
                )
    return accepted, corr


def _without(corr: dict, effect: str, rest: Stage, catalogue: Problem, opts) -> dict:
    """The correction `corr` refitted with `effect` switched off (its parameters
    held at their values in `rest`, the catalogue model without it, a point of
    the problem `catalogue`): on the correction's own reweighted problem, from
    its solution, CORRECTION_STEPS steps. Returned as `_fit_correction`
    returns a correction, on `rest`. Blind runs 12-14 refitted it first on
    the catalogue model's noise levels, then reweighted and refitted again, as
    the correction itself is fitted: twice the steps (on blind run 12's first
    cable, 52 s of its 155), for a test that only compares the two on the
    validation span."""
    names = _own((effect,))
    train, val = corr["train"], corr["val_problem"]
    off = {k: jnp.asarray(rest.values[k], train.fixed[k].dtype) for k in names}
    mask = np.array([0.0 if k in names else m for k, m in zip(train.free, corr["mask"], strict=True)])
    train, val = (eqx.tree_at(lambda q: q.fixed, p, {**p.fixed, **off}) for p in (train, val))
    # In coordinates, `rest`'s own, not through the values: a log-scaled
    # parameter driven to 0.0 (c_v once, in blind run 8) has no coordinate to
    # return to.
    F = _extends(train, catalogue)
    z_rest = jnp.asarray(rest.y[0])
    idx = jnp.asarray([train.free.index(k) for k in sorted(names)])
    z = jnp.asarray(corr["z"]).at[idx].set(z_rest[idx])
    p, y, _ = _full_refit(train, mask, (z, corr["nu"]), opts, f"without {effect}", f"the correction without {effect}")
    values = {k: float(v) for k, v in values_of(p, y[0]).items()}
    group = next(iter(corr["groups"]))
    got = _validation(val, y[0], mask)
    gain = _gain(rest.val, got)
    described = describe(FeatureLibrary(), values, corr["x_range"], corr["theta_range"])[group]
    return {
        "val": got,
        "gain": gain,
        "groups": {group: described},
        "values": values,
        "x_range": corr["x_range"],
        "theta_range": corr["theta_range"],
        "accepted": False,
        "mask": mask,
        "train": p,
        "val_problem": val,
        "z": y[0],
        "nu": y[1],
        "group_gains": {group: gain},
        "effects": rest.effects,
        "starts": corr["starts"],
        # the catalogue model without the effect, weights zero (`_refit_without_weights`)
        "z0": jnp.asarray(corr["z0"]).at[:F].set(z_rest),
    }


def _against_refit(corr, final: Stage, accepted, train, val, findings, opts, say) -> Stage:
    """Judge the correction against the catalogue model refitted the way the
    correction was (its problem with the weights held at zero, window states
    free, CORRECTION_STEPS steps from the catalogue solution), so that a better
    optimum of the same model is not taken for a mechanism: on one log of blind
    run 9 (a true 9.8 mN m of motor friction fitted at 7.2 mN m), that refit
    alone gained 44 % of the 54 % the correction claimed. The correction's own
    catalogue parameters with its weights zeroed are a second such model: on a
    dead band of blind run 15, whose baseline sat in a wrong optimum, the refit
    stayed there (0.104) while the correction's fit left it, and 0.013 N of
    guide friction was credited with 99.6 %. Where the better of the two
    predicts better than `final` and keeps every accepted effect physical
    (`_moved`), it becomes the catalogue model (the findings' parameters
    follow) and is returned; the correction's gains are restated over it.
    Without effects too: the better optimum becomes the model without effects
    and the final fit (blind run 18's case 19: 10 % lower, at the noise
    floor), while the report's baseline stays the first fit."""
    refit = _refit_without_weights(corr, final, tuple(accepted), train, val, opts, say)
    zeroed = _weights_zeroed(corr, tuple(accepted), train, val)
    say(f"the correction's fit, its weights zeroed: {100 * _gain(final.val, zeroed.val):+.1f} %")
    physical = [s for s in (refit, zeroed) if _physical(s.values, s.effects)]
    best = min(physical, key=lambda s: s.val["val_loss"]) if physical else refit
    adopted = bool(physical) and best.val["val_loss"] < final.val["val_loss"]
    corr["reference"] = {
        "val_loss": best.val["val_loss"],
        "improvement": _gain(final.val, best.val),
        "physical": bool(physical),
        "adopted": adopted,
        "source": "catalogue refit" if best is refit else "correction fit, weights zeroed",
    }
    if not adopted:
        return final
    scale = final.val["val_loss"] / best.val["val_loss"]
    corr["group_gains"] = {g: 1 - (1 - v) * scale for g, v in corr["group_gains"].items()}
    corr["gain"] = _gain(best.val, corr["val"])
    for f in findings:
        if f["accepted"]:
            f["params_first_fit"] = f["params"]
            f["params"] = effect_to_public(f["effect"], best.values)
    return best


def _weights_zeroed(corr, effects, train, val) -> Stage:
    """The catalogue model with `effects` at the parameters the correction's fit
    left it, its weights zeroed (the correction's window states)."""
    z = _catalogue_coords(corr["train"], corr["z"], train)
    return _stage(effects, train, val, _mask(train.free, effects), z, corr["nu"])


def _extends(p: Problem, train: Problem) -> int:
    """How many parameters the catalogue problem `train` has; ValueError unless
    they are the first of the correction's problem `p`, in the same coordinates."""
    F = len(train.free)
    if p.free[:F] != train.free or p.coords[:F] != train.coords:
        raise ValueError("the correction's problem does not extend the catalogue's")
    return F


def _catalogue_coords(p: Problem, z, train: Problem):
    """The catalogue model's coordinates in `z`, a point of the correction's
    problem `p` (`_extends`). Not through the values: a log-scaled parameter that
    a fit drove to 0.0 has no coordinate to return to (it stopped the rerun
    of blind run 15's first cable)."""
    return jnp.asarray(z)[: _extends(p, train)]


def _refit_without_weights(corr, final: Stage, effects, train, val, opts, say) -> Stage:
    """The model with `effects`, no correction, refitted on the correction's
    problem from the catalogue solution: window states free, CORRECTION_STEPS steps."""
    mask = np.concatenate([_mask(train.free, effects), np.zeros(len(corr["mask"]) - len(train.free))])
    p, y, _ = _full_refit(
        corr["train"], mask, (jnp.asarray(corr["z0"]), final.y[1]), opts, "catalogue refit", "the catalogue model"
    )
    refit = _stage(effects, train, val, _mask(train.free, effects), _catalogue_coords(p, y[0], train), y[1])
    say(f"{'+'.join(effects) or 'baseline'} refitted the same way: {100 * _gain(final.val, refit.val):+.1f} %")
    return refit


def _full_refit(problem: Problem, mask, y0, opts, label: str, what: str):
    """CORRECTION_STEPS Levenberg-Marquardt steps of `problem` under `mask` from
    `y0`, window states free: the problem (masked), its solution `(z, nu)` and
    the sum of squares there."""
    p = eqx.tree_at(lambda q: q.mask, problem, jnp.asarray(mask))
    progress = Progress(label, CORRECTION_STEPS, opts.progress)
    y, ssq, steps, _ = _minimise(p, y0, dataclasses.replace(opts, max_steps=CORRECTION_STEPS), progress)
    progress.close(f"{what} refitted with window states free: sum of squares {ssq:.6g} after {steps} steps")
    return p, y, ssq


def _stage(effects, train: Problem, val: Problem, mask, z, nu) -> Stage:
    p = eqx.tree_at(lambda q: q.mask, train, jnp.asarray(mask))
    vals = {k: float(v) for k, v in values_of(p, z).items()}
    return Stage(tuple(effects), (z, nu), vals, _validation(val, z, mask))


def _refit(models, datas, free, stage: Stage, effects, train: Problem, val: Problem, opts, n_train) -> Stage:
    """`stage` refitted in full afresh: from its values, with new window states
    (warm-up first). Warm-started from its solution instead, the fit got stuck
    where the screening's held window states had absorbed part of the effect:
    in blind run 9 a 0.81 V dead band came out at 0.25 V and 9.8 mN m of motor
    friction at 7.2 mN m, where the fresh fit finds 0.807 V and 9.80 mN m; on
    the dead-band test log the warm fit ended at a training loss of 7.5e3
    against the fresh one's 0.75. Where warm did better (strand friction's
    test log), it was by 0.03 %."""
    mask = _mask(train.free, effects)
    res = fit(
        models,
        datas,
        free,
        stage.values,
        dataclasses.replace(opts, reweight=False),
        [(0, n_train)],
        label=f"refit {'+'.join(effects)}",
        mask=mask,
        columns=train.columns,
    )
    return _stage(effects, train, val, mask, res.solution[0], res.solution[1])


def _gain(before: dict, after: dict) -> float:
    """Relative improvement of the validation loss (mean square of the channels'
    nrmse, DESIGN.md section 5)."""
    if not np.isfinite(after["val_loss"]) or before["val_loss"] <= 0:
        return -math.inf
    return 1.0 - after["val_loss"] / before["val_loss"]


def _moved(values: dict, effect: str) -> bool:
    """The fitted effect is physical and not negligible: inside its parameter's
    bounds (a dead band, a delay, Coulomb friction... are not negative; nor is
    the guide friction either way) and at least a hundredth of its typical scale
    (`ParamSpec.scale`)."""
    for n in EFFECTS[effect].internal:
        s = T.SPECS[n]
        if not s.lower <= values[n] <= s.upper:
            return False
    # Guide friction that pushes the load along is no friction: in blind run 8 a
    # cable's pull was taken for f_down = -0.89 N.
    if effect == "asymmetric_friction" and min(effect_to_public(effect, values).values()) < 0:
        return False
    return any(abs(values[n]) > 0.01 * T.SPECS[n].scale for n in EFFECTS[effect].internal)


def _physical(values: dict, effects) -> bool:
    """Every one of `effects` physical and not negligible at `values` (`_moved`)."""
    return all(_moved(values, e) for e in effects)


def _locate(train, st_t, y, val, st_v, n, t, states, sigma, dt):
    """Residual patterns of the training span (there each window's initial state
    is estimated with the fit, so a residual is the model's, not the state
    estimate's); the series covers the whole log (validation: predicted)."""
    series = _series(train, st_t, y, val, st_v, y[0], n)
    ok = np.all(np.isfinite(series), axis=1) & (np.arange(n) < st_v[0])
    res = {c: series[ok, k] for k, c in enumerate(L.CHANNELS)}
    st = {k: v[ok] for k, v in states.items()}
    taus = {c: L.correlation_time(e) for c, e in res.items()}
    pats = L.patterns(res, st, sigma, taus)
    located = []
    for c in L.CHANNELS:
        top = [p for p in pats if p.channel == c and abs(p.z) > REPORT_Z][:2]
        for p in top:
            spans = L.intervals(np.where(p.mask, res[c], 0.0), t[ok], sigma[c], taus[c], 0.3, dt)
            located.append(
                {
                    "channel": c,
                    "where": p.where,
                    "intervals_s": spans[:20],
                    "state_region": p.region,
                    "share": round(p.share, 4),
                    "mean_residual": p.mean,
                    "z": round(p.z, 2),
                    "words": L.describe_pattern(p),
                }
            )
    located.sort(key=lambda m: -abs(m["z"]))
    return located, series, pats


def _finding(effect, stage, gain, score, accepted, before, second=False) -> dict:
    pub = effect_to_public(effect, stage.values)
    val = stage.val
    evidence = _evidence(effect, pub, gain, score, before, stage)
    return {
        "effect": effect,
        "params": pub,
        "val_loss": val["val_loss"],
        "val_nrmse": val["val_nrmse"],
        "improvement": gain,
        "score": score,
        "accepted": bool(accepted),
        "second": second,
        # inside its bounds and not negligible (`_moved`): a gain at values
        # that are not is no evidence of the effect
        "physical": _moved(stage.values, effect),
        "evidence": evidence,
    }


def _evidence(effect, pub, gain, score, before, stage) -> str:
    chans = max(L.CHANNELS, key=lambda c: before.val["val_nrmse"][c] - stage.val["val_nrmse"][c])
    drop = 1 - stage.val["val_nrmse"][chans] / max(before.val["val_nrmse"][chans], 1e-300)
    params = ", ".join(f"{k} = {_fmt(k, v)}" for k, v in pub.items())
    return (
        f"{effect} with {params}: validation loss {100 * gain:+.1f} %, score test z = {score:.1f}; "
        f"the {L.NAMES[chans]} error drops by {100 * drop:.0f} %"
    )


def _fmt(name, v):
    unit = {
        "f_up": "N",
        "f_down": "N",
        "mu_s": "",
        "tau_c": "N m",
        "u_dz": "V",
        "d": "s",
        "i_off": "A",
        "rho": "/rev",
        "kappa": "1/m",
    }.get(name, "")
    return f"{v:.3g} {unit}".strip()


# --- the learned correction --------------------------------------------------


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
        TSAFitModel(plant=T.TSAPlant(m.plant.rig, terms=m.plant.terms, extra=extra), rest=m.rest, extra_specs=specs)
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
    prior = np.concatenate([np.zeros(len(free)), np.full(len(wn), 0.5)])
    group = max(lib.size(g) for g in GROUPS)
    train, st_t, val, st_v = _problems(
        models, datas, free_c, values, opts, n_train, n, mask, sigma, _most_active(free, group)
    )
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
    _, y, _ = _full_refit(train, masks[k], y, opts, "correction reweighted", what)
    cp = dataclasses.replace(cp, train=train)
    full = _validation(cp.val, y[0], masks[k])
    gain_full = _gain(final.val, full)
    refitted = gain_full > gains[k]
    if refitted:
        vals_g[k], gains[k] = full, gain_full
    best = int(np.argmax(gains))
    p2 = eqx.tree_at(lambda q: q.mask, cp.train, jnp.asarray(masks[best]))
    z_best, nu_best = y if refitted and best == k else (zs[best], nu0)
    vals2 = {k: float(v_) for k, v_ in values_of(p2, z_best).items()}
    group = groups[best]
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


def correction_summary(corr: dict) -> tuple[str, dict]:
    """Words and numbers for the learned correction: variables, region, size,
    and the physical mechanism the pattern suggests."""
    parts, mech = [], []
    out = {}
    for g, d in sorted(corr["groups"].items(), key=lambda kv: -kv[1]["peak"]):
        lo, hi = d["active_range"] or (None, None)
        if g.startswith("load"):
            region = f"x between {1e3 * lo:.1f} and {1e3 * hi:.1f} mm" if lo is not None else "everywhere"
            size = f"{d['peak']:.2g} N"
        else:
            region = (
                f"twist between {lo / (2 * math.pi):.1f} and {hi / (2 * math.pi):.1f} rev"
                if lo is not None
                else "everywhere"
            )
            size = f"{1e3 * d['peak']:.2g} mN m"
        out[g] = {
            "variables": ["x", "v"]
            if g == "load_friction"
            else ["x"]
            if g == "load_static"
            else ["theta", "omega"]
            if g == "shaft_friction"
            else ["theta"],
            "region": {d["variable"]: [lo, hi]},
            "peak": d["peak"],
            "unit": d["unit"],
        }
        if "knee" in d:  # a ramp: where it sets in, which way, and how steeply
            out[g]["ramp"] = {k: d[k] for k in ("knee", "side", "slope", "r2")}
        if g == "load_friction":
            parts.append(f"extra friction on the load of up to {size} for {region}, opposing the motion")
            mech.append(f"a rough or sticky stretch of the guide ({region})")
        elif g == "load_static":
            way = "down" if d["sign"] < 0 else "up"
            if "knee" in d:
                knee, slope = f"x = {1e3 * d['knee']:.1f} mm", f"{1e-3 * abs(d['slope']):.2g} N per mm"
                parts.append(
                    f"an extra force pulling the load {way} that sets in {d['side']} {knee} and grows by {slope} "
                    f"from there (up to {size}), whatever the motion"
                )
                mech.append(
                    f"a cable, hose or second spring that engages {d['side']} {knee}"
                    if way == "down"
                    else f"a support or spring that lifts the load {d['side']} {knee}"
                )
            else:
                parts.append(f"an extra force pulling the load {way}, up to {size}, for {region}, whatever the motion")
                mech.append(
                    "a cable, hose or spring acting on the load"
                    if way == "down"
                    else "a support or magnet lifting the load" + f" ({region})"
                )
        elif g == "shaft_friction":
            parts.append(f"extra friction torque in the drive of up to {size} for {region}")
            mech.append(f"the strands rubbing or a tight spot in the drive ({region})")
        elif "knee" in d:
            knee = f"{d['knee'] / (2 * math.pi):.1f} rev"
            slope = f"{1e3 * abs(d['slope']) * 2 * math.pi:.2g} mN m per rev"
            parts.append(
                f"an extra twist-dependent torque that sets in {d['side']} {knee} and grows by {slope} (up to {size})"
            )
            mech.append(f"the string's torque deviating from the helix model {d['side']} {knee}, e.g. strand crossing")
        else:
            parts.append(f"an extra twist-dependent torque of up to {size} for {region}")
            mech.append(f"the string's torque deviating from the helix model ({region}), e.g. strand crossing")
    return "; ".join(parts), {"groups": out, "mechanism": mech}


# --- the report --------------------------------------------------------------


def _report(
    *,
    log_name,
    n_train,
    n,
    log,
    base: Stage,
    final: Stage,
    accepted,
    located,
    findings,
    correction,
    final_corr,
    gains,
    scores,
    left_patterns,
    h,
) -> dict:
    t = log.t
    split = {"train": [float(t[0]), float(t[n_train - 1])], "validation": [float(t[n_train]), float(t[n - 1])]}
    baseline = {
        "params": _public_params(base.values, ()),
        "val_nrmse": base.val["val_nrmse"],
        "val_loss": base.val["val_loss"],
    }
    fin_vals = final_corr["val"] if final_corr else final.val
    final_block = {
        "effects": list(accepted),
        "params": _public_params(final.values, accepted),
        "val_nrmse": fin_vals["val_nrmse"],
        "val_loss": fin_vals["val_loss"],
    }
    report = {
        "schema": SCHEMA,
        "log": str(log_name),
        "split": split,
        "baseline": baseline,
        "mismatch": [
            {k: m[k] for k in ("channel", "where", "intervals_s", "state_region", "share", "mean_residual", "z")}
            for m in located
        ],
        "findings": findings,
        "final": final_block,
    }
    if correction is not None:
        words, detail = correction_summary(correction)
        report["correction"] = {
            "accepted": bool(final_corr),
            "improvement": correction["gain"],
            "val_loss": correction["val"]["val_loss"],
            "val_nrmse": correction["val"]["val_nrmse"],
            "group_improvements": correction["group_gains"],
            **({"reference": correction["reference"]} if "reference" in correction else {}),
            "description": words,
            **detail,
        }
        if final_corr:
            final_block["correction"] = "learned (see correction)"
    report["warnings"] = [
        f"the baseline predicts the validation {L.NAMES[c]} poorly (RMS error {100 * v:.0f} % of its spread): "
        "its parameters may sit in a wrong optimum that the training windows' state corrections hide; "
        "compare them with what the rig should have before trusting the diagnosis"
        for c, v in base.val["val_nrmse"].items()
        if v > POOR_NRMSE
    ]
    stiff = stiffness_warning(final.values, log.meta.rig, h)
    if stiff:
        report["warnings"].append(stiff)
    report["summary"] = _summary(report, located, accepted, findings, correction, final_corr)
    return report


def _public_params(values: dict, effects) -> dict:
    out = {k: values[k] for k in T.BASELINE_NAMES if k in values}
    for e in effects:
        out.update(effect_to_public(e, values))
    return out


_WORDS = {
    "asymmetric_friction": lambda p: (
        f"the load rises against {p['f_up']:.2f} N of guide friction but falls against "
        f"only {p['f_down']:.2f} N: the guide friction is asymmetric"
    ),
    "strand_friction": lambda p: (
        f"twisting takes {100 * p['mu_s']:.0f} % more string torque than untwisting gives "
        "back: there is friction among the strands"
    ),
    "motor_coulomb": lambda p: f"the motor and gearbox lose {1e3 * p['tau_c']:.2g} mN m to Coulomb friction",
    "deadzone": lambda p: f"the H-bridge passes nothing below {p['u_dz']:.2f} V: it has a dead band",
    "sensor_delay": lambda p: f"the load position and force are recorded {1e3 * p['d']:.0f} ms late",
    "current_offset": lambda p: f"the current sensor reads {1e3 * p['i_off']:+.0f} mA off",
    "radius_growth": lambda p: (
        f"the helix radius grows by {100 * p['rho']:.2f} % per revolution of twist, "
        "so the string shortens faster than the model says at high twist"
    ),
    "nonlinear_stiffness": lambda p: (
        f"the strands stiffen with stretch (kappa = {p['kappa']:.3g} 1/m): the string is not a linear spring"
    ),
}


def _summary(report, located, accepted, findings, correction, final_corr) -> str:
    base, fin = report["baseline"], report["final"]
    parts = []
    if located:
        m = located[0]
        parts.append(f"Where it differs: {_located_words(m)}.")
    else:
        parts.append("The baseline model explains the recording to the sensor noise: no residual pattern stands out.")
    for f in findings:
        if f["accepted"]:
            cut = _cut(base if not f["second"] else None, f, report)
            parts.append(
                f"{_WORDS[f['effect']](f['params'])[0].upper()}{_WORDS[f['effect']](f['params'])[1:]}; "
                f"modelling it cuts the validation error by {cut}."
            )
    for f in findings:
        if f.get("withdrawn"):
            parts.append(
                f"{f['effect'].replace('_', ' ').capitalize()} was accepted first and then withdrawn: {f['withdrawn']}."
            )
    if final_corr:
        words, _ = correction_summary(correction)
        parts.append(
            f"No catalogue effect explains the rest; a learned correction inside the physics does: {words} "
            f"(suggests: {', '.join(correction_summary(correction)[1]['mechanism'])}). It cuts the "
            f"validation loss by {100 * correction['gain']:.0f} %."
        )
    ref = (correction or {}).get("reference", {})
    if ref.get("adopted") and not final_corr:
        parts.append(
            "Refitted with the training windows' initial states free (as a learned correction is fitted), "
            f"the catalogue model finds a better optimum, {100 * ref['improvement']:.0f} % lower in validation "
            "loss: that is the final fit, and no learned correction adds to it."
        )
    if not accepted and not final_corr:
        best = max(findings, key=lambda f: f["improvement"]) if findings else None
        if best is not None and best["improvement"] > ACCEPT_REL and not best["physical"]:
            params = ", ".join(f"{k} = {_fmt(k, v)}" for k, v in best["params"].items())
            parts.append(
                f"No catalogue effect is accepted: the best candidate, {best['effect']} "
                f"({100 * best['improvement']:+.1f} %), gains only at values outside its physical range "
                f"or too small to matter ({params})."
            )
        elif best is not None and located:
            parts.append(
                f"No catalogue effect improves the prediction by more than noise would "
                f"(best: {best['effect']}, {100 * best['improvement']:+.1f} %)."
            )
        elif best is not None:
            parts.append(
                f"No missing physics found (best candidate {best['effect']}, "
                f"{100 * best['improvement']:+.1f} %, is within what noise gives)."
            )
    parts.append(f"Validation loss {base['val_loss']:.3g} (baseline) -> {fin['val_loss']:.3g} (final).")
    parts += [f"Warning: {w}." for w in report["warnings"]]
    return " ".join(parts)


def _located_words(m) -> str:
    k, unit = (1e3, "mm") if m["channel"] == "x" else (1.0, L.UNITS[m["channel"]])
    verb = "higher" if m["mean_residual"] > 0 else "lower"
    return (
        f"the measured {L.NAMES[m['channel']]} runs {abs(m['mean_residual']) * k:.2g} {unit} {verb} than the "
        f"baseline predicts when {m['where']}"
    )


def _cut(_, finding, report) -> str:
    base = report["baseline"]["val_nrmse"]
    fin = finding["val_nrmse"]
    c = max(L.CHANNELS, key=lambda ch: base[ch] - fin[ch])
    drop = 1 - fin[c] / max(base[c], 1e-300)
    return f"{100 * drop:.0f} % on the {L.NAMES[c]} ({100 * finding['improvement']:.0f} % overall)"


__all__ = ["diagnose_log", "initial_point"]
