"""The `tsa-diagnosis/1` report (DESIGN.md section 5): findings, the learned
correction's description, warnings, and the plain-language summary.
"""

from __future__ import annotations

import math

import numpy as np

import tsa_jax as T
from tsa_jax._effects import effect_to_public

from . import _locate as L
from ._stage import (
    Stage,
    _moved,
)
from ._thresholds import ACCEPT_REL, CORRECTION_REL
from ._tsa import REST_OFFSET, stiffness_warning
from ._warnings import (
    STILL_CHANNELS,
    coverage_warnings,
    poor_fit_warnings,
    still_channels,
    still_warnings,
)

SCHEMA = "tsa-diagnosis/1"


def _finding(effect, stage, gain, score, accepted, before, second=False, refitted=True) -> dict:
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
        # refitted in full; else the screening's fit, its window states held
        "refitted": refitted,
        # inside its bounds and not negligible (`_moved`): a gain at values
        # that are not is no evidence of the effect
        "physical": _moved(stage.values, effect),
        "evidence": evidence,
    }


def _evidence(effect, pub, gain, score, before, stage) -> str:
    chans = max(L.CHANNELS, key=lambda c: before.val["val_nrmse"][c] - stage.val["val_nrmse"][c])
    drop = 1 - stage.val["val_nrmse"][chans] / max(before.val["val_nrmse"][chans], 1e-300)
    params = _params_words(pub)
    return (
        f"{effect} with {params}: validation loss {100 * gain:+.1f} %, score test z = {score:.1f}; "
        f"the {L.NAMES[chans]} error drops by {100 * drop:.0f} %"
    )


# (factor, unit) of each effect parameter in the summary's words: the units
# its sentences use, so a delay reads 2.37 ms, not 0.00237 s
_SHOWN = {
    "f_up": (1.0, "N"),
    "f_down": (1.0, "N"),
    "mu_s": (1.0, ""),
    "tau_c": (1e3, "mN m"),
    "u_dz": (1.0, "V"),
    "d": (1e3, "ms"),
    "i_off": (1e3, "mA"),
    "rho": (1.0, "/rev"),
    "kappa": (1.0, "1/m"),
}


def _fmt(name, v):
    k, unit = _SHOWN.get(name, (1.0, ""))
    return f"{k * v:.3g} {unit}".strip()


def _params_words(params: dict) -> str:
    """'f_up = 0.52 N, f_down = 0.14 N'."""
    return ", ".join(f"{k} = {_fmt(k, v)}" for k, v in params.items())


def untold_rival(finding: dict) -> str | None:
    """The rival an accepted finding is not told apart from (`rival`, set by
    the diagnosis for a first effect chosen alone and for a second chosen
    beside it), or None."""
    r = finding.get("rival")
    return r["effect"] if finding["accepted"] and r and not r["told_apart"] else None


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
        # A friction profile enters as +b tanh(speed / eps) beside -f_c tanh(...):
        # negative where it adds friction, positive where the motion is freer.
        if g == "load_friction" and d["sign"] > 0:
            parts.append(f"less friction on the load, by up to {size}, for {region} than elsewhere")
            mech.append(f"a guide smoother for {region} than over the rest of the stroke")
        elif g == "load_friction":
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
        elif g == "shaft_friction" and d["sign"] > 0:
            parts.append(f"less friction torque in the drive, by up to {size}, for {region} than elsewhere")
            mech.append(f"the drive running freer for {region} than over the rest of the twist")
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
    noise,
    unresolved=None,
) -> dict:
    """The `tsa-diagnosis/1` report; `unresolved`: {parameter: why} of the
    final catalogue model's own parameters that are not identifiable (None:
    the final model is the learned correction's)."""
    t = log.t
    split = {"train": [float(t[0]), float(t[n_train - 1])], "validation": [float(t[n_train]), float(t[n - 1])]}
    fin_values = final_corr["values"] if final_corr else final.values
    baseline = {
        "params": _public_params(base.values, ()),
        # the fitted rest offset x_zero [m] (the load's true rest less its reading):
        # with `params`, what `validation_loss` needs to reproduce `val_loss`
        "rest_offset_m": float(base.values.get(REST_OFFSET, 0.0)),
        "val_nrmse": base.val["val_nrmse"],
        "val_loss": base.val["val_loss"],
    }
    fin_vals = final_corr["val"] if final_corr else final.val
    final_block = {
        "effects": list(accepted),
        # the model the final figures are of: with a correction, its own fit
        "params": _public_params(fin_values, accepted),
        "rest_offset_m": float(fin_values.get(REST_OFFSET, 0.0)),
        "val_nrmse": fin_vals["val_nrmse"],
        "val_loss": fin_vals["val_loss"],
    }
    if unresolved is not None:
        final_block["not_identifiable"] = unresolved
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
    still = still_channels({c: getattr(log, c)[n_train:] for c in STILL_CHANNELS}, noise)
    report["warnings"] = still_warnings(still) + poor_fit_warnings(base.val["val_nrmse"], still)
    stiff = stiffness_warning(final.values, log.meta.rig, h)
    if stiff:
        report["warnings"].append(stiff)
    covered = {"x": log.x, "theta": log.theta}
    report["warnings"] += coverage_warnings(covered, n_train)
    reach = {c: (float(np.min(a[n_train:])), float(np.max(a[n_train:]))) for c, a in covered.items()}
    report["summary"] = _summary(report, located, accepted, findings, correction, final_corr, reach)
    return report


def _public_params(values: dict, effects) -> dict:
    out = {k: values[k] for k in T.BASELINE_NAMES if k in values}
    for e in effects:
        out.update(effect_to_public(e, values))
    return out


def _asymmetric_words(p: dict) -> str:
    """The larger of the two frictions first, whichever direction it is."""
    if p["f_up"] >= p["f_down"]:
        return (
            f"the load rises against {p['f_up']:.2f} N of guide friction but falls against "
            f"only {p['f_down']:.2f} N: the guide friction is asymmetric"
        )
    return (
        f"the load falls against {p['f_down']:.2f} N of guide friction but rises against "
        f"only {p['f_up']:.2f} N: the guide friction is asymmetric"
    )


def _capital(words: str) -> str:
    return words[0].upper() + words[1:]


_NAMED = {
    "asymmetric_friction": "asymmetric guide friction",
    "strand_friction": "strand friction",
    "motor_coulomb": "motor Coulomb friction",
    "deadzone": "the H-bridge dead band",
    "sensor_delay": "a sensor delay",
    "current_offset": "a current offset",
    "radius_growth": "radius growth",
    "nonlinear_stiffness": "string stiffening",
}

_WORDS = {
    "asymmetric_friction": _asymmetric_words,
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


def _unconfirmed(correction, reach: dict) -> list[str]:
    """A sentence per group of the learned correction (past its margin, then
    dropped when restated over the catalogue model refitted alike, or after a
    withdrawal) whose active range the validation span
    does not reach (`reach`: variable -> the validation span's [min, max]):
    there the validation cannot judge it."""
    out = []
    for g, d in correction["groups"].items():
        var, span = d["variable"], d["active_range"]
        if span is None or var not in reach:
            continue
        lo, hi = reach[var]
        if min(hi, span[1]) - max(lo, span[0]) < 0.1 * (span[1] - span[0]):
            words, (k, unit) = L.NAMES[var], L.shown_in(var)
            described = correction_summary({**correction, "groups": {g: d}})[0]
            out.append(
                f"The training span shows {described}; but the validation span does not go there (its {words} "
                f"stays within {k * lo:.3g} to {k * hi:.3g} {unit}), so it cannot confirm that: a log whose "
                "validation span covers that range can."
            )
    return out


def _summary(report, located, accepted, findings, correction, final_corr, reach=None) -> str:
    base, fin = report["baseline"], report["final"]
    parts = []
    if located:
        m = located[0]
        parts.append(f"Where it differs: {_located_words(m)}.")
    else:
        parts.append(
            "Over the training span the baseline model explains the recording to the sensor noise: "
            "no residual pattern stands out."
        )
    # a first accepted only beside the second (it replaced another, or neither
    # passed alone), both still accepted (a correction can withdraw one)
    second = next((f for f in findings if f["accepted"] and f["second"]), None)
    together = next((f for f in findings if f.get("together") and f["accepted"]), None) if second else None
    for f in findings:
        if f["accepted"]:
            cut, how = _cut(base if not f["second"] else None, f, report), "modelling it"
            if together is not None:
                # alone the first can predict worse than the baseline: the
                # pair's own figure (the second's finding) is stated once, with it
                both = {"val_nrmse": second["val_nrmse"], "improvement": 1 - second["val_loss"] / base["val_loss"]}
                cut = None if f["second"] else _cut(None, both, report)
                how = f"modelling it together with {_NAMED[second['effect']]}"
            # in the final model's values: the first of two was also refitted beside the second
            p = {k: fin["params"].get(k, v) for k, v in f["params"].items()}
            words = _WORDS[f["effect"]](p)
            se = f.get("params_stderr") or {}
            pm = ", ".join(f"{k} {_fmt(k, p[k])} +- {_fmt(k, v)}" for k, v in se.items() if v is not None)
            said = f"{_capital(words)}{f' ({pm}, one standard error)' if pm else ''}"
            parts.append(f"{said}; {how} cuts the validation error by {cut}." if cut else f"{said}.")
    parts += [_rival_words(f, findings) for f in findings if untold_rival(f)]
    if together is not None and not together.get("in_place_of"):
        parts.append("Alone, neither improves the prediction by the margin; together they do.")
    for f in findings:
        if f.get("replaced_by"):
            r = f["replaced_by"]
            parts.append(
                f"{_capital(_NAMED[f['effect']])} was accepted first, then replaced: beside "
                f"{_NAMED[r['beside']]}, {_NAMED[r['effect']]} predicts the validation span "
                f"{100 * r['improvement']:.1f} % better."
            )
        if f.get("withdrawn"):
            parts.append(f"{_capital(_NAMED[f['effect']])} was accepted first and then withdrawn: {f['withdrawn']}.")
    if final_corr:
        words, _ = correction_summary(correction)
        parts.append(
            f"No catalogue effect explains the rest; a learned correction inside the physics does: {words} "
            f"(suggests: {', '.join(correction_summary(correction)[1]['mechanism'])}). It cuts the "
            f"validation loss by {100 * correction['gain']:.0f} %."
        )
    ref = (correction or {}).get("reference", {})
    if ref.get("adopted") and final_corr:
        parts.append(_reconciled(ref, correction, base["params"], fin["params"]))
    if ref.get("adopted") and not final_corr and ref.get("source") == "correction fit, weights zeroed":
        parts.append(
            "The catalogue model at the parameters found beside the learned correction (its weights zeroed) "
            f"predicts {100 * ref['improvement']:.0f} % better in validation loss: that is the final fit, and "
            f"the correction itself adds {100 * correction['gain']:+.1f} % to it."
        )
    elif ref.get("adopted") and not final_corr:
        parts.append(
            "Refitted with the training windows' initial states free (as a learned correction is fitted), "
            f"the catalogue model finds a better optimum, {100 * ref['improvement']:.0f} % lower in validation "
            "loss: that is the final fit, and no learned correction adds to it."
        )
    if correction is not None and correction.get("dropped"):
        parts += _unconfirmed(correction, reach or {})
    if not accepted and not final_corr and not any(f.get("withdrawn") for f in findings):
        best = max(findings, key=lambda f: f["improvement"]) if findings else None
        params = _params_words(best["params"]) if best else ""
        if best is not None and best["improvement"] > ACCEPT_REL and not best["physical"]:
            parts.append(
                f"No catalogue effect is accepted: the best candidate, {best['effect']} "
                f"({100 * best['improvement']:+.1f} %), gains only at values outside its physical range "
                f"or too small to matter ({params})."
            )
        elif best is not None and located:
            parts.append(
                f"No catalogue effect improves the prediction by more than noise would "
                f"(best: {best['effect']} at {params}, {100 * best['improvement']:+.1f} %, under the "
                f"{100 * ACCEPT_REL:g} % margin)."
            )
        elif best is not None:
            parts.append(
                f"No missing physics found (best candidate {best['effect']} at {params}, "
                f"{100 * best['improvement']:+.1f} %, is within what noise gives)."
            )
    if correction is not None and not final_corr and not correction.get("dropped"):
        parts += _hinted(correction)
    parts.append(f"Validation loss {base['val_loss']:.3g} (baseline) -> {fin['val_loss']:.3g} (final).")
    blind = fin.get("not_identifiable", {})  # baseline parameters (`stage_stderr`)
    if blind:
        # a value the log does not pin down (c_s and c_v trade off along the
        # load's damping: relative errors 1.3 and 23 on the test suite's log)
        parts.append(
            "Not identifiable from this log, so not to be relied on: "
            + ", ".join(f"{T.SPECS[k].doc} {k} ({fin['params'][k]:.3g} {T.SPECS[k].unit})" for k in blind)
            + "."
        )
    parts += [f"Warning: {w}." for w in report["warnings"]]
    return " ".join(parts)


def _hinted(correction) -> list[str]:
    """The learned correction fitted to the structure left that gains more
    than a catalogue effect must (ACCEPT_REL) but not its own margin
    (CORRECTION_REL): where it acts and what it suggests, said as a hint. On
    blind run 34's sticky stretch (0.35 N at 5.3-12.0 mm, true model 4.4 %)
    it found extra friction at 5.4-11.9 mm, +4.4 %, and the summary said
    only that no catalogue effect helps."""
    if not ACCEPT_REL < correction["gain"] <= CORRECTION_REL:
        return []
    words, detail = correction_summary(correction)
    return [
        f"A learned correction fitted to the structure left finds {words} (suggests: "
        f"{', '.join(detail['mechanism'])}), but cuts the validation loss by only {100 * correction['gain']:.1f} %, "
        f"under the {100 * CORRECTION_REL:g} % a learned correction must gain: a hint, not accepted."
    ]


def _reconciled(ref, correction, before: dict, after: dict) -> str:
    """Where the model without the correction was refitted to a better optimum
    first (`_against_refit`), the two gains that make up the final one: the
    correction's share, said above, is over that model, not over the baseline
    (blind run 32's sticky stretch: 19 % of 39 %)."""
    share = f"the correction cuts what is left by {100 * correction['gain']:.0f} %"
    if ref["source"] == "catalogue refit":
        return (
            "Refitted with the training windows' initial states free, as the correction is fitted, the model "
            f"without it finds a better optimum, {100 * ref['improvement']:.0f} % lower in validation loss; {share}."
        )
    moved = _moved_words(before, after)
    return (
        f"Fitted beside the correction, the model's own parameters moved{f' ({moved})' if moved else ''}: at "
        f"those values, its weights zeroed, the model predicts {100 * ref['improvement']:.0f} % better than "
        f"fitted without it, and {share}."
    )


def _moved_words(before: dict, after: dict, most: int = 3, rel: float = 0.05) -> str:
    """The parameters that moved most (by more than `rel`, relative; not the
    per-log `p0`), as 'f_c 0.418 -> 0.455 N'."""
    rels = {
        k: abs(after[k] - v) / abs(v)
        for k, v in before.items()
        if k in after and k in T.SPECS and k != "p0" and v != 0 and abs(after[k] - v) > rel * abs(v)
    }
    names = sorted(rels, key=lambda k: -rels[k])[:most]
    # a log-scaled parameter driven towards zero (c_v beside a sticky stretch: 4.4e-108 N s/m) reads 0
    shown = lambda k, v: "0" if abs(v) < 1e-3 * T.SPECS[k].scale else f"{v:.3g}"  # noqa: E731
    return ", ".join(f"{k} {shown(k, before[k])} -> {shown(k, after[k])} {T.SPECS[k].unit}".strip() for k in names)


def _rival_words(f, findings) -> str:
    """The named effect's rival, where this log cannot tell them apart (for a
    second effect: the rival beside the first; for a first where a second is
    named: the two alone)."""
    r = f["rival"]
    rival, over, must = _capital(_NAMED[r["effect"]]), "the baseline", "an effect"
    if f["second"]:
        first = _NAMED[next(g["effect"] for g in findings if g["accepted"] and not g["second"])]
        rival, over, must = f"Beside {first}, {_NAMED[r['effect']]}", f"{first} alone", "a second effect"
    elif any(g["accepted"] and g["second"] for g in findings):
        rival = f"Alone, {_NAMED[r['effect']]}"
    return (
        f"{rival} ({_params_words(r['params'])}) fits the validation span almost as well "
        f"({100 * r['improvement']:.3g} % better than {over}, against {100 * f['improvement']:.3g} %): "
        f"{_NAMED[f['effect']]} beats it by {100 * r['margin']:.2g} %, under the "
        f"{100 * r['threshold']:g} % {must} must gain, so this log cannot tell the two apart."
    )


def _located_words(m) -> str:
    k, unit = L.shown_in(m["channel"])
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
