"""Diagnose: locate the mismatch, name the missing physics, model it, show the
fit improve (report schema `tsa-diagnosis/1`, DESIGN.md section 5).

1. Fit the baseline on the training span (first 70 %), predict the rest.
2. Locate: per channel, the time intervals and state regions where the residual
   exceeds what sensor noise explains.
3. Name: rank the catalogue by a score test, fit every effect at once (vmapped
   over effect masks, warm-started from the baseline), keep the one whose
   validation improvement beats a threshold calibrated on effect-free logs;
   then a second one by forward selection, with a floating step (the first
   replaced beside the second); where none passes alone, the two leaders
   together.
4. Off-catalogue: if a structured residual remains, fit a learned correction
   inside the physics and describe it.
5. Report, in numbers and in words.

The functions of stages 2-4 are compiled in a background thread while the
baseline is fitted (`_ahead.py`). Here: the pipeline and the locate step;
one fitted model and how it is judged is `_stage.py`, the thresholds
`_thresholds.py`, the learned correction's stage `_correction_stage.py`, the
catalogue model under it `_withdraw.py`, a named effect against its rival
`_rival.py`, the report and summary `_report.py`.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax._effects import EFFECTS

from . import _locate as L
from ._ahead import Ahead, schedule
from ._candidates import SCREEN_CHUNK, SCREEN_RTOL, fit_masks, score_test
from ._correction_stage import (
    _fit_correction,
    _with_extra,
    correction_problems,
)
from ._fit import (
    DEFAULT_OPTIONS,
    FitOptions,
    fit,
    initial_point,
)
from ._fitlogs import models_for, start_values
from ._report import _finding, _report
from ._rival import against_rival, named_finding
from ._stage import (
    DIAGNOSED,
    EFFECT_PARAMS,
    Stage,
    _gain,
    _inside,
    _mask,
    _most_active,
    _moved,
    _own,
    _physical,
    _problems,
    _refit,
    _series,
    _stage,
    _validation,
    catalogue_models,
)
from ._stderr import stage_stderr
from ._thresholds import (
    ACCEPT_REL,
    CORRECTION_REL,
    REFIT_LEADERS,
    REFIT_REL,
    REFIT_TOP,
    REPORT_Z,
    SECOND_REL,
    STRUCTURE_Z,
)
from ._tsa import REST_OFFSET
from ._unhidden import unhidden
from ._withdraw import _against_refit, _withdraw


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
    the baseline by the acceptance margin. `values` may hold the rest offset
    (`x_zero`; else 0). `hidden = (mechanism, weights)` adds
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
    vals = {
        **start,
        **{
            k: float(v)
            for k, v in values.items()
            if (k in start and (k not in EFFECT_PARAMS or k in own)) or k == REST_OFFSET
        },
    }
    free = DIAGNOSED + EFFECT_PARAMS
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
    # From both starts: on a log whose load channels lag (27.5 ms), the
    # equation-error estimates, which read the lag as a soft string (k_s 4082
    # N/m, true 44226), led to a basin the delay's fit never left.
    base_opts = dataclasses.replace(opts, every_start=True)
    base = fit(models, datas, free, values0, base_opts, [(0, n_train)], label="baseline", mask=mask0, columns=cols)
    timing["baseline_fit_s"] = time.perf_counter() - t_start
    start_kept = {
        "kept": base.start["chosen"],
        "scored_better": base.start["scored_better"],
        "nll": base.start.get("nll"),
    }
    ahead.wait("outputs")
    t_check = time.perf_counter()
    base, second_path = unhidden(
        base, models, datas, free, values0, base_opts, [(0, n_train)], say, "baseline", mask=mask0, columns=cols
    )
    timing["baseline_check_s"] = time.perf_counter() - t_check
    train, st_t, val, st_v = _problems(models, datas, free, base.values, opts, n_train, n, mask0, base.sigma, cols)

    def loc(y, effects=()):
        m = jnp.asarray(_mask(train.free, effects))
        tr, va = (eqx.tree_at(lambda q: q.mask, p, m) for p in (train, val))
        x_read = (log.x, float(datas[0].quanta[L.CHANNELS.index("x")]))
        return _locate(tr, st_t, y, va, st_v, n, log.t, states, sigma_noise, dt, x_read)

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
    # in full (the baseline's compiled solver) and judge them on that. Their
    # screening value need not be large: in blind run 25 a 0.074 V dead band
    # screened at 0.0046 V (+1.7 %), under `_moved`'s hundredth of its scale,
    # and was named nowhere; refitted, 0.0743 V (+7.9 %).
    ranked = sorted(effects, key=lambda e: -gains[e])
    leaders = [e for e in ranked[:REFIT_LEADERS] if gains[e] > REFIT_REL and _inside(singles[(e,)].values, e)]
    for e in leaders:
        singles[(e,)] = _refit(models, datas, free, singles[(e,)].values, (e,), train, val, opts, n_train)
        gains[e] = _gain(stages[()].val, singles[(e,)].val)
    screened, leaders = leaders, sorted(leaders, key=lambda e: -gains[e])  # by the refits' gains from here on
    good = [e for e in leaders if gains[e] > ACCEPT_REL and _moved(singles[(e,)].values, e)]
    timing["refit_leaders_s"] = time.perf_counter() - t_refit
    if good:
        accepted = (max(good, key=lambda e: gains[e]),)
    named_alone = accepted
    rival2 = named_pair = None
    for e in sorted(effects, key=lambda e: -gains[e]):
        f = _finding(e, singles[(e,)], gains[e], scores[e], (e,) == accepted, stages[()], refitted=e in leaders)
        findings.append(f)
    stages.update(singles)
    if not accepted and len(leaders) >= 2:
        # the two that screened best: a pair that only helps together can
        # screen well alone (window states held) and refit worse than the
        # baseline, where a third, unrelated, refits a little better
        t3 = time.perf_counter()
        pair = _leaders_together(models, datas, free, screened[:2], singles, stages[()], train, val, opts, n_train)
        if pair is not None:
            accepted = pair.effects
            stages[accepted] = pair
            for f in findings:
                if f["effect"] == accepted[0]:
                    f.update(accepted=True, together=True)
            gain = _gain(singles[accepted[:1]].val, pair.val)
            findings.append(_finding(accepted[1], pair, gain, scores[accepted[1]], True, singles[accepted[:1]], True))
        timing["second_effect_s"] = time.perf_counter() - t3
    # forward selection of a second effect
    if len(accepted) == 1:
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
        # The REFIT_TOP best pairs refitted past REFIT_REL as the first's
        # leaders are, at any physical size, and judged on SECOND_REL after:
        # with SECOND_REL on the held screening, a 0.03 V dead band beside
        # asymmetric friction screened at 0.0035 V, +0.34 %, and was missed
        # (refitted, 0.03004 V, +18 %); with the best pair alone refitted,
        # strand friction beside 9.8 mN m of motor Coulomb friction (the pair's
        # true model 28.5 % better than either alone; pair_benchmark.py)
        # screened second and was missed; refitted, mu_s 0.1301 (true 0.1301).
        tried = {}
        for e in sorted(others, key=lambda e: -g2[e])[:REFIT_TOP]:
            if g2[e] > REFIT_REL and _inside(pairs[e].values, e):
                tried[e] = _refit(models, datas, free, pairs[e].values, (accepted[0], e), train, val, opts, n_train)
        # The first's other leaders also from their own refits, the first's
        # parameters added (the better start by training loss). The pairs'
        # screening starts from the first's refit, and that refit can have bent
        # the baseline to stand in for the second: beside strand friction
        # (mu_s 0.13), a 39 mA current offset's refit raised the guide friction
        # to 1.88 N (true 0.33, pair_benchmark.py); from there each pair
        # screened 37-68 % better by moving the guide back, strand friction
        # (at mu_s 0.016) fourth, so it was never refitted, and the learned
        # correction took its place.
        for e in leaders:
            if e in accepted or not _inside(singles[(e,)].values, e):
                continue
            start = {**singles[(e,)].values, **{k: first.values[k] for k in _own(accepted)}}
            st = _refit(models, datas, free, start, (accepted[0], e), train, val, opts, n_train, f" (from {e}'s own)")
            if e not in tried or st.train_loss < tried[e].train_loss:
                tried[e] = st
        for e, st in tried.items():
            g2[e] = _gain(first.val, st.val)
        # Both effects physical after the refit, not only in the screening: on
        # blind run 12's first cable (in a run whose last digits differed) the
        # refit of strand friction with asymmetric friction took f_down to
        # -1.26 N, and that pair was accepted.
        good2 = [e for e, st in tried.items() if g2[e] > SECOND_REL and _physical(st.values, st.effects)]
        if good2:
            e2 = max(good2, key=lambda e: g2[e])
            st2 = tried[e2]
            swap = _replace_first(
                models, datas, free, accepted[0], e2, st2, leaders, singles, train, val, opts, n_train
            )
            if swap is None:
                # the best other pair refitted, physical: what the second is measured against
                rival2 = min(
                    (e for e, st in tried.items() if e != e2 and _physical(st.values, st.effects)),
                    key=lambda e: tried[e].val["val_loss"],
                    default=None,
                )
            else:
                c, st2 = swap
                for f in findings:
                    if f["effect"] == accepted[0]:
                        f["accepted"] = False
                        f["replaced_by"] = {"effect": c, "beside": e2, "improvement": _gain(tried[e2].val, st2.val)}
                    elif f["effect"] == c:
                        f.update(accepted=True, in_place_of=accepted[0], together=True)
                accepted, first = (c,), singles[(c,)]
                g2[e2] = _gain(first.val, st2.val)
            findings.append(_finding(e2, st2, g2[e2], scores[e2], True, first, second=True))
            # Listed by how much of the validation loss each removed: the
            # screening ranks effects one at a time, and the one chosen first
            # can be the lesser of the two.
            lost = stages[()].val["val_loss"] - first.val["val_loss"]
            accepted = (e2, accepted[0]) if first.val["val_loss"] - st2.val["val_loss"] > lost else (accepted[0], e2)
            stages[accepted] = dataclasses.replace(st2, effects=accepted)
            named_pair = accepted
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
            else:  # it had cleared its margin: the summary says where it acts
                correction["dropped"] = True
    timing["correction_s"] = time.perf_counter() - t4
    if final_corr and accepted:
        t5 = time.perf_counter()
        kept, final_corr = _withdraw(accepted, stages, final_corr, findings, train, opts, say)
        correction = final_corr
        if kept != accepted:  # restate the correction's gain over what it now sits on, refitted alike
            accepted = kept
            stages[accepted] = _against_refit(final_corr, stages[accepted], accepted, train, val, findings, opts, say)
            # ... and accepted only if it still clears the margin there: on a
            # cable of blind run 22 the validation span never reached the knee,
            # and the catalogue model at the correction fit's parameters, its
            # weights zeroed, predicted as well as the correction (-0.2 %).
            if final_corr["gain"] <= CORRECTION_REL:
                say(f"over that, the learned correction gains {100 * final_corr['gain']:+.1f} %: not accepted")
                final_corr["accepted"] = False
                final_corr["dropped"] = True  # it had cleared its margin: the summary says where it acts
                final_corr = None
        final = stages[accepted]
        timing["withdraw_s"] = time.perf_counter() - t5

    # The first against the best other refitted leader, physical and not named
    # (a second effect can be the leader that fitted next best alone): not
    # where leaders were named together, or a swap or a withdrawal replaced it.
    if named_alone and named_alone[0] in accepted and accepted in (named_alone, named_pair):
        rival = next((e for e in leaders if e not in accepted and _moved(singles[(e,)].values, e)), None)
        if rival is not None:
            st = singles[(rival,)]
            against_rival(named_finding(findings, named_alone[0]), singles[named_alone], rival, st, gains[rival])
    if rival2 is not None and accepted == named_pair:
        # e2, the second as forward selection chose it; both refitted before any correction
        against_rival(named_finding(findings, e2, True), tried[e2], rival2, tried[rival2], g2[rival2], SECOND_REL)

    unresolved = None
    if not final_corr:
        # the catalogue model is a solution of the training problem: its
        # standard errors (with a correction they live in its problem). Its own
        # parameters' are not reported: noise alone, on blind run 35's true
        # models the truth lay within two of them for k_s and r in 18 of 32
        # (k_s up to 311 % off, and up to 80 of them; BLIND_RUNS.md), but a
        # parameter that is not identifiable even by them is said so.
        t6 = time.perf_counter()
        stderr, unresolved = stage_stderr(final, train)
        timing["stderr_s"] = time.perf_counter() - t6
        for f in findings:
            if f["accepted"] and f["effect"] in stderr:
                f["params_stderr"] = stderr[f["effect"]]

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
        noise=sigma_noise,
        unresolved=unresolved,
    )
    timing["total_s"] = time.perf_counter() - t_start
    timing["waited_for_compile_ahead_s"] = ahead.waited_s
    report["timing_s"] = timing
    report["statistics"] = {
        "structure_z_baseline": max((abs(p.z) for p in patterns), default=0.0),
        "structure_z_final": strongest,
        "strongest_final_pattern": left_patterns[0].where + f" ({left_patterns[0].channel})" if left_patterns else None,
        "best_gain": max(gains.values()),
        "baseline_start": start_kept,
        "baseline_second_path": second_path,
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


def _replace_first(models, datas, free, a, b, pair: Stage, leaders, singles, train, val, opts, n_train):
    """A floating step of the forward selection: the first effect `a` replaced
    by another of its refitted leaders `c`, the second `b` kept. `c + b` is
    refitted from `c`'s own refit with `b`'s parameters from `pair`, and taken
    where both stay physical, it beats `pair` by ACCEPT_REL and `b` alone by
    SECOND_REL. Returns `(c, its stage)` or None.

    The first is chosen alone, and alone a stand-in can predict better than
    the effect it stands in for: radius growth beside motor Coulomb friction
    (pair_benchmark_run2.json, case 6) was named a stiffening first (its
    refit's validation loss 0.000715, the baseline's 0.000765) and the
    friction second; the radius growth's own refit, the friction missing,
    had taken k_s to the integration limit (0.00145). Beside the friction,
    from there, it ends at the noise (0.78 per scored sample, the
    stiffening's pair 4.4e3) and predicts 2.1 % better, at the true sizes."""
    best = None
    for c in leaders:
        if c in (a, b) or not _inside(singles[(c,)].values, c):
            continue
        start = {**singles[(c,)].values, **{k: pair.values[k] for k in _own((b,))}}
        st = _refit(models, datas, free, start, (c, b), train, val, opts, n_train, f" (in place of {a})")
        better = _gain(pair.val, st.val) > ACCEPT_REL and _gain(singles[(b,)].val, st.val) > SECOND_REL
        if (
            better
            and _physical(st.values, st.effects)
            and (best is None or st.val["val_loss"] < best[1].val["val_loss"])
        ):
            best = (c, st)
    return best


def _leaders_together(models, datas, free, leaders, singles, base: Stage, train, val, opts, n_train):
    """The two leaders that screened best as a pair, where neither alone beat
    the baseline by its margin: refitted from each one's own refit with the
    other's parameters off, the start with the lower training loss kept; taken
    where both stay physical, it beats the baseline by ACCEPT_REL + SECOND_REL
    (the first's margin and the second's) and each alone by SECOND_REL.
    Returns its stage (the better leader alone first) or None.

    Greedy selection cannot see a pair whose effects only help together:
    0.097 N of asymmetric guide friction beside 4.2 mN m of motor Coulomb
    friction (pair_benchmark_run3.json, case 7) predicts 69 % better than
    the baseline, each alone worse (the true models' validation losses
    0.00447 and 0.00194, the baseline's 0.00192); the Coulomb friction's
    own refit found 4.16 mN m, and nothing was named."""
    a, b = sorted(leaders, key=lambda e: singles[(e,)].val["val_loss"])
    best = None
    for own, off in ((a, b), (b, a)):
        start = {**singles[(own,)].values, **dict.fromkeys(_own((off,)), 0.0)}
        st = _refit(models, datas, free, start, (a, b), train, val, opts, n_train, f" (from {own}'s own)")
        if best is None or st.train_loss < best.train_loss:
            best = st
    gains = (_gain(base.val, best.val), _gain(singles[(a,)].val, best.val))
    if _physical(best.values, best.effects) and gains[0] > ACCEPT_REL + SECOND_REL and gains[1] > SECOND_REL:
        return best
    return None


def _locate(train, st_t, y, val, st_v, n, t, states, sigma, dt, x_read):
    """Residual patterns of the training span (there each window's initial state
    is estimated with the fit, so a residual is the model's, not the state
    estimate's); the series covers the whole log (validation: predicted).
    `x_read = (readings, quantum)` of the linear encoder: over its dwells only
    the load position's residual beyond half a quantum counts
    (`L.beyond_quantum`)."""
    series = _series(train, st_t, y, val, st_v, y[0], n)
    ok = np.all(np.isfinite(series), axis=1) & (np.arange(n) < st_v[0])
    scored = series.copy()  # `series` is returned as the residual was
    ix = L.CHANNELS.index("x")
    scored[:, ix] = L.beyond_quantum(series[:, ix], x_read[0], x_read[1])
    res = {c: scored[ok, k] for k, c in enumerate(L.CHANNELS)}
    st = {k: v[ok] for k, v in states.items()}
    taus = {c: L.noise_correlation_time(e) for c, e in res.items()}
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


__all__ = ["diagnose_log", "validation_loss"]
