"""The catalogue model under the learned correction: the correction judged
against the catalogue model refitted the same way (`_against_refit`), and
backward elimination of catalogue effects it makes redundant (`_withdraw`).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from tsa_jax._effects import effect_to_public

from ._correction import FeatureLibrary, describe
from ._correction_stage import recentre
from ._fit import (
    Problem,
    values_of,
)
from ._stage import (
    Stage,
    _full_refit,
    _gain,
    _mask,
    _own,
    _physical,
    _stage,
    _validation,
)
from ._thresholds import (
    SECOND_REL,
)

# Catalogue effects whose term a correction group can itself represent: there the
# correction refitted without the effect takes its part over, so a backward
# test cannot tell them apart, and the named mechanism is kept as the better
# explanation of the same thing (motor Coulomb friction is a shaft_friction
# profile that does not depend on twist; in blind run 7 the test withdrew a true
# 4.2 mN m of it). The load's friction profile b(x) tanh(v) is odd in v, so it
# cannot take over guide friction's asymmetry (f_asym |tanh v|), which is
# tested: beside a 0.7 N sticky stretch a true 0.2 N of it adds 89 % on top of
# the correction and stays; on blind run 28's second sticky stretch 0.01 N of
# it (0.45 N up, 0.43 down) adds 0.04 % and is withdrawn.
REPRESENTS = {
    "shaft_friction": ("motor_coulomb", "strand_friction", "deadzone"),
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
    group = next(iter(corr["groups"]))
    y = (recentre(p, y[0], group, FeatureLibrary(), corr["x_range"], corr["theta_range"]), y[1])
    values = {k: float(v) for k, v in values_of(p, y[0]).items()}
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
    problem from the catalogue solution: window states free, CORRECTION_STEPS
    steps, a log parameter left near zero revived as the correction's is."""
    mask = np.concatenate([_mask(train.free, effects), np.zeros(len(corr["mask"]) - len(train.free))])
    y0 = (jnp.asarray(corr["z0"]), final.y[1])
    p, y, _ = _full_refit(corr["train"], mask, y0, opts, "catalogue refit", "the catalogue model", revive=True)
    refit = _stage(effects, train, val, _mask(train.free, effects), _catalogue_coords(p, y[0], train), y[1])
    say(f"{'+'.join(effects) or 'baseline'} refitted the same way: {100 * _gain(final.val, refit.val):+.1f} %")
    return refit
