"""Blind benchmark of `diagnose`: logs drawn at run time, the truth kept from it.

    python experiments/blind_benchmark.py [--per-effect 4] [--controls 6] [--hidden 2] [--duration 60]
        [--x-phase random] [-o PATH]
    python experiments/blind_benchmark.py --summarise RUN.json   # recompute a finished run's summary
    python experiments/blind_benchmark.py --rerun RUN.json --kinds cable -o NEW.json  # those cases, this code

Seeds come from fresh OS entropy (recorded in the JSON so a run can be
repeated), so no log here was seen during development. Each case is a random
rig (experiments/scenarios.py) with one catalogue effect at a size spread from
barely detectable to large (stratified on a log scale), an effect-free control,
or one of two mechanisms outside the catalogue (a sticky stretch of the guide, a
cable that pulls the load down above some height). `diagnose` sees only the
log. Reported: the confusion matrix, top-1 accuracy per effect at moderate sizes
(upper two thirds of the log range), false acceptance on controls, the median
validation-loss reduction when an effect is present, the detection limit per
effect (smallest size from which every larger one was named), how often a
first effect was named with a rival it does not beat by the acceptance margin, and for the
off-catalogue cases whether the mismatch was located (channel, region; how
far the correction's region sets in from a cable's knee, and its overlap with a
sticky stretch) and improved >= 30 % by the learned correction, beside what
the mechanism's own term is worth on the validation span (the true model
against itself without it: not detectable under the correction's margin).
`--x-phase random` draws each log's linear-encoder grid against the rest (in
quanta, uniform in [-0.5, 0.5), `SynthConfig.x_phase`), as a real rig's lies;
the default, 0, puts a grid point on the rest, as every run before 37.
`--rerun`
diagnoses chosen cases of a finished run again, with the present code, on the
same logs. Synthetic rigs, not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import time
from pathlib import Path

from identification._runtime import configure_jax

# as the CLI runs (-O1, float64); no persistent cache, so that each run's
# timings include compiling
configure_jax(cache=False)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402

import tsa_jax as T  # noqa: E402
from identification._diagnose import diagnose_log, validation_loss  # noqa: E402
from identification._fit import DEFAULT_OPTIONS  # noqa: E402
from identification._thresholds import ACCEPT_REL, CORRECTION_REL  # noqa: E402
from tsa_jax._effects import EFFECT_NAMES  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

LABELS = list(EFFECT_NAMES) + ["none"]  # what diagnose can name (top-1)
TRUTHS = list(EFFECT_NAMES) + ["control"]  # what a case can hold (rows of the confusion matrix)
OFF_CATALOGUE = ("sticky", "cable")  # mechanisms outside the catalogue (scenarios.hidden_mechanism)


def draw_case(kind, rng, fraction=None, duration=60.0, x_phase="0"):
    """The synthetic rig's configuration of one case and what is true of it;
    `x_phase` as the option (with `random`, the case's last draw, so that the
    rest of the case is drawn as without it)."""
    rig, values = scenarios.random_rig(rng)
    seed = int(rng.integers(1 << 31))
    truth = {"kind": kind}
    hidden = None
    if kind in EFFECT_NAMES:
        size = scenarios.effect_size(rng, kind, fraction)
        values.update(scenarios.effect_values(kind, size, values, rng))
        truth.update(size=size, fraction=fraction)
    elif kind in OFF_CATALOGUE:
        hidden = scenarios.hidden_mechanism(kind, rng)
        truth.update(hidden[2])
    cfg = dataclasses.replace(
        scenarios.config(rig, values, seed, duration=duration, hidden=hidden), noise_seed=int(rng.integers(1 << 31))
    )
    phase = scenarios.x_phase(x_phase, rng)
    if phase:
        cfg = dataclasses.replace(cfg, x_phase=phase)
        truth["x_phase"] = phase
    return cfg, truth


def run_case(kind, rng, fraction=None, duration=60.0, x_phase="0"):
    cfg, truth = draw_case(kind, rng, fraction, duration, x_phase)
    log, truth_doc = generate(cfg)
    t0 = time.perf_counter()
    rep = diagnose_log(log, f"{kind}.csv", progress=False)
    wall = time.perf_counter() - t0
    floor = noise_floor(log, generate(dataclasses.replace(cfg, noise_scale=0.0))[0], rep["split"]["validation"])
    base, final = rep["baseline"]["val_loss"], rep["final"]["val_loss"]
    accepted = rep["final"]["effects"]
    out = {
        "truth": truth,
        "accepted": accepted,
        "top1": accepted[0] if accepted else "none",
        "baseline_val_loss": base,
        "final_val_loss": final,
        "reduction": 1 - final / base,
        "noise_floor_val_loss": floor,
        "reduction_above_noise": 1 - (final - floor) / (base - floor) if base > floor else None,
        **oracle(log, truth_doc, kind, base, cfg),
        "mismatch": rep["mismatch"][:2],
        "wall_s": wall,
        "timing_s": rep["timing_s"],
        "summary": rep["summary"],
        "warnings": rep["warnings"],
        "baseline_start": rep["statistics"]["baseline_start"],
        "baseline_second_path": rep["statistics"]["baseline_second_path"],
        # the first effect named against the best other refitted leader not named (None: no such rival)
        "rival": next(
            (f["rival"] for f in rep["findings"] if f["accepted"] and not f["second"] and "rival" in f), None
        ),
        # a second effect against the best other pair beside the first
        "rival_second": next((f["rival"] for f in rep["findings"] if f["second"] and "rival" in f), None),
    }
    # the final model's parameters beside the truth's (None: the truth has no
    # such parameter, an effect named that is not there)
    true = {**truth_doc["params"], **{k: v for e in truth_doc["effects"].values() for k, v in e.items()}}
    # ... and whether the diagnosis said it is not identifiable (absent: not
    # judged, the final model a learned correction's)
    blind = rep["final"].get("not_identifiable")
    out["params"] = {
        k: {"true": true.get(k), "final": v, **({"not_identifiable": k in blind} if blind is not None else {})}
        for k, v in rep["final"]["params"].items()
    }
    if "correction" in rep:
        c = rep["correction"]
        out["correction"] = {
            "accepted": c["accepted"],
            "improvement": c["improvement"],
            "groups": {g: d["region"] for g, d in c["groups"].items()},
            "mechanism": c["mechanism"],
        }
    return out


def oracle(log, truth_doc, kind, base, cfg) -> dict:
    """The validation loss of the true model (true values, true effect or
    mechanism), predicted as diagnose predicts: what a perfect diagnosis
    reaches. The effect is detectable only where that beats the baseline by
    the acceptance margin (the learned correction's, off the catalogue); below
    it no method can find it from this log."""
    effects = (kind,) if kind in EFFECT_NAMES else ()
    hidden = (cfg.hidden, cfg.hidden_weights) if kind in OFF_CATALOGUE else None
    # The true model need not integrate at the diagnosis's substeps (its fits
    # are kept where the string's axial mode is resolved; blind run 29's
    # 3.9e3 1/m stiffening overflowed there): then at twice as many, up to 40.
    opts = DEFAULT_OPTIONS
    # the true rest offset: the load rests at x = 0, read x_phase quanta off
    values = {**truth_doc["truth"]["values"], "x_zero": cfg.x_phase * log.meta.sensors["x_m"]["quantum"]}
    loss = validation_loss(log, values, effects, options=opts, hidden=hidden)["val_loss"]
    while not np.isfinite(loss) and opts.substeps < 40:
        opts = dataclasses.replace(opts, substeps=2 * opts.substeps)
        loss = validation_loss(log, values, effects, options=opts, hidden=hidden)["val_loss"]
    gain = 1 - loss / base
    margin = CORRECTION_REL if kind in OFF_CATALOGUE else ACCEPT_REL
    out = {"oracle_val_loss": loss, "oracle_reduction": gain, "detectable": bool(gain > margin)}
    out["oracle_substeps"] = opts.substeps
    if hidden is not None:
        # The mechanism's own worth on the validation span: the true model
        # against itself without the mechanism. The true model's reduction from
        # the fitted baseline also holds the catalogue parameters the
        # mechanism pulled off in the baseline fit; where the validation span
        # does not reach the mechanism (blind run 22's case 8: a cable's knee
        # above every validation position) that is all of it, and no learned
        # correction can be confirmed there.
        without = validation_loss(log, values, effects, options=opts)["val_loss"]
        out["mechanism_gain"] = 1 - loss / without
        out["detectable"] = bool(gain > margin and out["mechanism_gain"] > margin)
    return out


def _switched(start) -> bool:
    """The baseline kept the other start's optimum (`statistics.baseline_start`;
    None: a run from before it was recorded)."""
    return start is not None and start["kept"] != start["scored_better"]


def noise_floor(log, clean, span) -> float:
    """The validation loss the sensors' noise alone gives: the mean over channels
    of (RMS of measured - noise-free) / std(measured), squared, over the
    validation span (same definition as the report's val_loss)."""
    sel = (log.t >= span[0]) & (log.t <= span[1])
    meas, ref = log.outputs[sel], clean.outputs[sel]
    return float(np.mean(np.mean((meas - ref) ** 2, axis=0) / np.var(meas, axis=0)))


def _accepted_any(case) -> bool:
    """An effect or the learned correction was accepted."""
    return bool(case["accepted"]) or bool(case.get("correction", {}).get("accepted"))


def located_off_catalogue(case) -> bool:
    """The correction acts on the load, where the hidden mechanism is."""
    t, c = case["truth"], case.get("correction")
    if not c or not c["accepted"]:
        return False
    want = "load_friction" if t["kind"] == "sticky" else "load_static"
    if want not in c["groups"]:
        return False
    lo, hi = c["groups"][want]["x"]
    if t["kind"] == "sticky":
        return lo < t["hi"] and hi > t["lo"]
    return hi > t["x_h"]


def region_error(case) -> dict:
    """How closely the correction's region matches the mechanism's: for a cable,
    where it sets in against the knee (m); for a sticky stretch, the Jaccard
    overlap of the two x intervals. None where no correction was accepted."""
    t, c = case["truth"], case.get("correction")
    want = "load_friction" if t["kind"] == "sticky" else "load_static"
    if not c or not c["accepted"] or want not in c["groups"]:
        return {}
    lo, hi = c["groups"][want]["x"]
    if t["kind"] == "cable":
        return {"knee_error_m": lo - t["x_h"]}
    inter = max(0.0, min(hi, t["hi"]) - max(lo, t["lo"]))
    return {"region_jaccard": inter / (max(hi, t["hi"]) - min(lo, t["lo"]))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--per-effect", type=int, default=4)
    p.add_argument("--controls", type=int, default=6)
    p.add_argument("--hidden", type=int, default=2, help="cases per off-catalogue mechanism")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per log (100 Hz)")
    p.add_argument("--entropy", type=int, help="repeat a run (default: fresh OS entropy)")
    p.add_argument(
        "--x-phase",
        default="0",
        type=scenarios.x_phase_option,
        help="the x encoder's grid against the rest, in quanta, or 'random' (per log)",
    )
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "blind_benchmark.json")
    p.add_argument("--summarise", type=Path, help="recompute the summary of a finished run's JSON (its cases)")
    p.add_argument(
        "--add-oracle", action="store_true", help="with --summarise: regenerate the run's logs, add the oracle first"
    )
    p.add_argument("--rerun", type=Path, help="diagnose again, with this code, cases of a finished run (its logs)")
    p.add_argument("--kinds", help="with --rerun: only the cases of these kinds (comma-separated)")
    p.add_argument("--cases", help="with --rerun: only these cases (comma-separated indices in the run's order)")
    args = p.parse_args(argv)
    if args.add_oracle and not args.summarise:
        p.error("--add-oracle needs --summarise RUN.json")
    if (args.kinds or args.cases) and not args.rerun:
        p.error("--kinds and --cases need --rerun RUN.json")
    if args.rerun:
        return rerun(args)
    if args.summarise:
        old = add_oracle(args.summarise, args) if args.add_oracle else json.loads(args.summarise.read_text())
        _as_planned(old, args)
        results = summarise(old["cases"], np.random.SeedSequence(old["entropy"]), args, old["wall_s"], old["complete"])
        args.summarise.write_text(json.dumps(results, indent=2, default=float) + "\n")
        report(results)
        return 0
    ss = np.random.SeedSequence(args.entropy)
    print(f"entropy {ss.entropy} (repeat with --entropy)", flush=True)
    cases = []
    t0 = time.perf_counter()
    planned = list(_plan(ss, args))
    for j, (kind, frac, rng_case) in enumerate(planned):
        case = run_case(kind, rng_case, frac, args.duration, args.x_phase)
        cases.append(case)
        tag = f"{case['truth'].get('size', ''):.3g}" if "size" in case["truth"] else ""
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(
            f"[{j + 1}/{len(planned)}] {kind} {tag} -> {case['top1']} "
            f"(val loss -{100 * case['reduction']:.0f} %, {case['wall_s']:.0f} s, peak memory {rss:.1f} GiB)",
            flush=True,
        )
        # every case is kept as it ends (a long run that dies loses nothing);
        # the compiled functions serve every rig of the same log length
        results = summarise(cases, ss, args, time.perf_counter() - t0, complete=j + 1 == len(planned))
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(results, indent=2, default=float) + "\n")
    report(results)
    print(f"wrote {args.output}")
    return 0


def _plan(ss, args):
    """`(kind, size fraction, its generator)` per case, in the run's order."""
    rng = np.random.default_rng(ss)
    plan = [(e, (k + 0.5) / args.per_effect) for e in EFFECT_NAMES for k in range(args.per_effect)]
    plan += [("control", None)] * args.controls + [(h, None) for h in OFF_CATALOGUE for _ in range(args.hidden)]
    for idx in rng.permutation(len(plan)):
        yield (*plan[idx], np.random.default_rng(rng.integers(1 << 63)))


def add_oracle(path: Path, args) -> dict:
    """Regenerate a finished run's logs from its entropy and add each case's
    oracle (the true model's validation loss) without diagnosing again."""
    old, _, recorded = _recorded(path, args)
    for case, kind, frac, rng_case in recorded:
        cfg, truth = draw_case(kind, rng_case, frac, old["duration_s"], args.x_phase)
        if truth != case["truth"]:
            raise ValueError(f"{path}: case {truth} does not regenerate as recorded ({case['truth']}); wrong plan?")
        log, truth_doc = generate(cfg)
        case.update(oracle(log, truth_doc, kind, case["baseline_val_loss"], cfg))
        print(f"{kind}: oracle reduction {case['oracle_reduction']}, named {case['top1']}", flush=True)
    return old


def said_not_identifiable(cases) -> dict:
    """Per baseline parameter, over the cases whose final model is the true
    one and was judged: {"cases", "not_identifiable"}, and the median
    relative error where it was said and where it was not."""
    out = {}
    for c in cases:
        truth = c["truth"]["kind"]
        if c["top1"] != (truth if truth != "control" else "none"):  # off the catalogue too: not the true model
            continue
        for k in T.BASELINE_NAMES:
            p = c.get("params", {}).get(k)
            if not p or "not_identifiable" not in p or not p["true"]:
                continue
            d = out.setdefault(k, {"cases": 0, "not_identifiable": 0, "_said": [], "_not": []})
            d["cases"] += 1
            d["not_identifiable"] += p["not_identifiable"]
            d["_said" if p["not_identifiable"] else "_not"].append(abs(p["final"] / p["true"] - 1))
    for d in out.values():
        for key, name in (("_said", "median_rel_error_said"), ("_not", "median_rel_error_not_said")):
            errs = d.pop(key)
            d[name] = float(np.median(errs)) if errs else None
    return out


def _as_planned(old: dict, args) -> None:
    """`args` set as the finished run `old` was planned: its cases per kind,
    duration and x grid (runs before the plan was recorded: the defaults)."""
    plan = old.get("plan", {})
    for key in ("per_effect", "controls", "hidden"):
        setattr(args, key, plan.get(key, getattr(args, key)))
    args.duration = old["duration_s"]
    args.x_phase = plan.get("x_phase", "0")


def _recorded(path: Path, args):
    """`(recorded case, kind, fraction, generator)` of a finished run, in its order."""
    old = json.loads(path.read_text())
    _as_planned(old, args)
    ss = np.random.SeedSequence(old["entropy"])
    return old, ss, [(case, *rest) for case, rest in zip(old["cases"], _plan(ss, args), strict=False)]


def rerun(args) -> int:
    """Diagnose again, with the present code, the cases of a finished run (their
    logs regenerated from its entropy; each truth checked against the record),
    to measure a change on the cases it targets. The new JSON keeps each case's
    recorded outcome under `recorded`."""
    old, ss, recorded = _recorded(args.rerun, args)
    kinds = set(args.kinds.split(",")) if args.kinds else None
    unknown = kinds - {*TRUTHS, *OFF_CATALOGUE} if kinds else set()
    if unknown:
        raise SystemExit(f"--kinds: unknown {sorted(unknown)}; known: {', '.join([*TRUTHS, *OFF_CATALOGUE])}")
    index = {int(k) for k in args.cases.split(",")} if args.cases else None
    chosen = [r for j, r in enumerate(recorded) if (kinds is None or r[1] in kinds) and (index is None or j in index)]
    if not chosen:
        raise SystemExit(f"{args.rerun}: no case of the run matches --kinds/--cases")
    cases, t0 = [], time.perf_counter()
    for j, (was, kind, frac, rng_case) in enumerate(chosen):
        case = run_case(kind, rng_case, frac, args.duration, args.x_phase)
        if case["truth"] != was["truth"]:
            raise ValueError(f"{args.rerun}: case {case['truth']} does not regenerate as recorded ({was['truth']})")
        case["recorded"] = {k: was.get(k) for k in ("accepted", "reduction", "correction")}
        cases.append(case)
        print(
            f"[{j + 1}/{len(chosen)}] {kind}: {was['accepted']} -> {case['accepted']}, val loss "
            f"-{100 * was['reduction']:.0f} % -> -{100 * case['reduction']:.0f} % ({case['wall_s']:.0f} s)",
            flush=True,
        )
        results = summarise(cases, ss, args, time.perf_counter() - t0, complete=j + 1 == len(chosen))
        results.update(rerun_of=str(args.rerun), kinds=sorted(kinds) if kinds else None, indices=args.cases)
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(results, indent=2, default=float) + "\n")
    report(results)
    print(f"wrote {args.output}")
    return 0


def summarise(cases, ss, args, wall, complete):
    confusion = {t: {lab: 0 for lab in LABELS} for t in TRUTHS}
    for c in cases:
        k = c["truth"]["kind"]
        if k in confusion:
            confusion[k][c["top1"] if c["top1"] in LABELS else "none"] += 1
    per_effect = {}
    for e in EFFECT_NAMES:
        mine = sorted((c for c in cases if c["truth"]["kind"] == e), key=lambda c: c["truth"]["size"])
        moderate = [c for c in mine if c["truth"]["fraction"] >= 1 / 3]
        found = [c["top1"] == e for c in mine]
        limit = scenarios.smallest_from([c["truth"]["size"] for c in mine], found)
        visible = [c for c in mine if c.get("detectable")]
        per_effect[e] = {
            "cases": len(mine),
            # among the cases where the true model beats the baseline by the
            # acceptance margin (the rest no method could name from the log)
            "detectable": len(visible) if any("detectable" in c for c in mine) else None,
            "top1_detectable": float(np.mean([c["top1"] == e for c in visible])) if visible else None,
            "top1_all": float(np.mean(found)) if mine else None,
            "top1_moderate": float(np.mean([c["top1"] == e for c in moderate])) if moderate else None,
            "detection_limit": limit,
            "unit": scenarios.SIZES[e][3],
            "param": scenarios.SIZES[e][0],
            "sizes": [c["truth"]["size"] for c in mine],
            "named": [c["top1"] for c in mine],
        }
    controls = [c for c in cases if c["truth"]["kind"] == "control"]
    with_effect = [c for c in cases if c["truth"]["kind"] in EFFECT_NAMES]
    hidden = [c for c in cases if c["truth"]["kind"] in OFF_CATALOGUE]
    results = {
        "entropy": ss.entropy,
        "cases": cases,
        "confusion": confusion,
        "per_effect": per_effect,
        "false_acceptance_controls": float(np.mean([_accepted_any(c) for c in controls])) if controls else None,
        # logs whose baseline kept the optimum of the start that explained the data worse
        "baseline_start_switched": sum(_switched(c.get("baseline_start")) for c in cases),
        # logs whose baseline was fitted again (its training span off from the data's states), and kept
        "baseline_second_path": sum(c.get("baseline_second_path") is not None for c in cases),
        "baseline_second_path_kept": sum(
            (c.get("baseline_second_path") or {}).get("kept") == "second path" for c in cases
        ),
        # a first effect named, its rival within the acceptance margin of it: the
        # report says the log cannot tell them apart; how often the truth is
        # the one named, and how often the rival
        "rivals_not_told_apart": _rivals(cases),
        # a second effect named (on these one-mismatch logs, one the truth did not hold,
        # or beside a cable or sticky stretch), against the best other pair beside the first
        "second_rivals": {
            "told_apart": sum(bool(c.get("rival_second") and c["rival_second"]["told_apart"]) for c in cases),
            "not_told_apart": sum(bool(c.get("rival_second") and not c["rival_second"]["told_apart"]) for c in cases),
        },
        "said_not_identifiable": said_not_identifiable(cases),
        "median_val_loss_reduction_with_effect": _median(with_effect, "reduction"),
        "median_val_loss_reduction_moderate": _median(
            [c for c in with_effect if c["truth"]["fraction"] >= 1 / 3], "reduction"
        ),
        "median_val_loss_reduction_when_named": _median(
            [c for c in with_effect if c["top1"] == c["truth"]["kind"]], "reduction"
        ),
        # the share of the loss that any model could remove: above the sensors' noise
        "median_reduction_above_noise_with_effect": _median(with_effect, "reduction_above_noise"),
        # what the true model itself removes (the ceiling for any diagnosis), and
        # the reductions over the detectable cases only
        "median_oracle_reduction_with_effect": _median(with_effect, "oracle_reduction"),
        "median_val_loss_reduction_detectable": _median([c for c in with_effect if c.get("detectable")], "reduction"),
        "median_oracle_reduction_detectable": _median(
            [c for c in with_effect if c.get("detectable")], "oracle_reduction"
        ),
        # diagnose's reduction as a share of the true model's, case by case
        "median_share_of_oracle_detectable": _median(
            [{"share": c["reduction"] / c["oracle_reduction"]} for c in with_effect if c.get("detectable")], "share"
        ),
        "off_catalogue": [
            {
                "kind": c["truth"]["kind"],
                "located": located_off_catalogue(c),
                **region_error(c),
                "improvement": c.get("correction", {}).get("improvement"),
                "improved_30": (c.get("correction", {}).get("improvement") or 0) >= 0.3,
                # the learned correction's gain is over the catalogue stage; from
                # the baseline, and the share above the sensors' noise floor:
                "improvement_from_baseline": c["reduction"],
                "reduction_above_noise": c["reduction_above_noise"],
                # what the true model (the mechanism itself) removes from the
                # baseline: the ceiling of the improvement from the baseline
                "oracle_reduction": c.get("oracle_reduction"),
                "attainable_30": c["oracle_reduction"] >= 0.3 if c.get("oracle_reduction") is not None else None,
                # ... of which the mechanism's own term, and whether that can be
                # seen on the validation span at all (beats CORRECTION_REL)
                "mechanism_gain": c.get("mechanism_gain"),
                "detectable": c.get("detectable"),
                "truth": c["truth"],
                "correction": c.get("correction"),
                # beside a load-friction correction, the guide's own friction
                "f_c": c.get("params", {}).get("f_c"),
            }
            for c in hidden
        ],
        "wall_s": wall,
        "complete": complete,
        "plan": {
            "per_effect": args.per_effect,
            "controls": args.controls,
            "hidden": args.hidden,
            "x_phase": args.x_phase,
        },
        "duration_s": args.duration,
        "wall_per_case_s": {
            "median": float(np.median([c["wall_s"] for c in cases])),
            "max": float(np.max([c["wall_s"] for c in cases])),
        },
        "where_the_time_goes": _timing(cases),
        "note": "synthetic rigs and logs (tsa_jax.synth); seeds from fresh entropy",
    }
    return results


SPEED_TARGET_S = 120.0  # issue 4: a 60 s log diagnosed within this, compile included


def _timing(cases) -> dict:
    """Per group of cases (a learned correction fitted or not): how many, how
    many within SPEED_TARGET_S, and the median seconds of each stage of the
    diagnosis (its `timing_s`; a stage a case skipped counts 0)."""
    out = {}
    for label, fitted in (("correction_fitted", True), ("no_correction", False)):
        mine = [c for c in cases if "timing_s" in c and ("correction" in c) == fitted]
        if not mine:
            continue
        stages = list(dict.fromkeys(k for c in mine for k in c["timing_s"]))  # in the order they ran
        out[label] = {
            "cases": len(mine),
            "within_target": sum(c["wall_s"] <= SPEED_TARGET_S for c in mine),
            "target_s": SPEED_TARGET_S,
            "median_wall_s": float(np.median([c["wall_s"] for c in mine])),
            "max_wall_s": float(np.max([c["wall_s"] for c in mine])),
            "median_stage_s": {k: float(np.median([c["timing_s"].get(k, 0.0) for c in mine])) for k in stages},
        }
    return out


def _rivals(cases) -> dict:
    close = [c for c in cases if c.get("rival") and not c["rival"]["told_apart"]]
    return {
        "cases": len(close),
        "truth_named": sum(c["top1"] == c["truth"]["kind"] for c in close),
        "truth_the_rival": sum(c["rival"]["effect"] == c["truth"]["kind"] for c in close),
        "told_apart": sum(bool(c.get("rival") and c["rival"]["told_apart"]) for c in cases),
    }


def _median(cases, key):
    vals = [c[key] for c in cases if c.get(key) is not None]
    return float(np.median(vals)) if vals else None


def report(results):
    confusion, per_effect = results["confusion"], results["per_effect"]
    print("\nconfusion (rows: truth, columns: top-1 named):")
    print(f"{'':22s}" + "".join(f"{lab[:6]:>7s}" for lab in LABELS))
    for t in TRUTHS:
        print(f"{t:22s}" + "".join(f"{confusion[t][lab]:7d}" for lab in LABELS))
    print("\nper effect: top-1 (moderate sizes), detection limit, top-1 where detectable (cases)")
    for e, d in per_effect.items():
        lim = "-" if d["detection_limit"] is None else f"{d['detection_limit']:.3g} {d['unit']}"
        vis = f"{d.get('top1_detectable')!s:>5s} ({d.get('detectable')})"
        print(f"  {e:22s} {d['top1_moderate']!s:>5s}  limit {lim:14s}  {vis}")
    print(f"false acceptance on controls: {results['false_acceptance_controls']}")
    for k in (
        "median_val_loss_reduction_with_effect",
        "median_val_loss_reduction_moderate",
        "median_val_loss_reduction_when_named",
        "median_reduction_above_noise_with_effect",
        "median_oracle_reduction_with_effect",
        "median_val_loss_reduction_detectable",
        "median_oracle_reduction_detectable",
        "median_share_of_oracle_detectable",
    ):
        print(f"{k.replace('_', ' ')}: {results[k]}")
    print(
        f"baselines that kept the other start's optimum: {results.get('baseline_start_switched')}; "
        f"fitted again on a second path: {results.get('baseline_second_path')} "
        f"(kept {results.get('baseline_second_path_kept')})"
    )
    r = results.get("rivals_not_told_apart")
    if r:
        print(
            f"a first effect named with a rival it beats by more than the acceptance margin: {r['told_apart']}; "
            f"by less (the report says the log cannot tell them apart): {r['cases']}, of which the truth "
            f"named {r['truth_named']}, the truth the rival {r['truth_the_rival']}"
        )
    r2 = results.get("second_rivals")
    if r2:
        print(
            f"a second effect named with a rival beside the first it beats by more than its margin: "
            f"{r2['told_apart']}; by less: {r2['not_told_apart']}"
        )
    said = results.get("said_not_identifiable")
    if said:
        print(
            "final models' baseline parameters said not identifiable (the true model named, or none there): "
            + ", ".join(f"{k} {d['not_identifiable']}/{d['cases']}" for k, d in said.items() if d["not_identifiable"])
            + "; median relative error where said / not: "
            + ", ".join(
                f"{k} {d['median_rel_error_said']:.3g} / {d['median_rel_error_not_said']:.3g}"
                for k, d in said.items()
                if d["median_rel_error_said"] is not None and d["median_rel_error_not_said"] is not None
            )
        )
    for label, t in results.get("where_the_time_goes", {}).items():
        stages = ", ".join(f"{k.removesuffix('_s')} {v:.0f}" for k, v in t["median_stage_s"].items())
        print(
            f"time, {label.replace('_', ' ')}: {t['cases']} cases, {t['within_target']} within {t['target_s']:.0f} s, "
            f"median {t['median_wall_s']:.0f} s, max {t['max_wall_s']:.0f} s; median s per stage: {stages}"
        )
    for o in results["off_catalogue"]:
        print(
            f"off-catalogue {o['kind']}: located {o['located']} "
            f"{', '.join(f'{k} {v:.3g}' for k, v in o.items() if k in ('knee_error_m', 'region_jaccard'))}, "
            f"improvement {o['improvement']} "
            f"(from the baseline {o.get('improvement_from_baseline')}, above noise {o.get('reduction_above_noise')}, "
            f"true model {o.get('oracle_reduction')}, the mechanism's own term {o.get('mechanism_gain')})"
            + (f"; f_c {o['f_c']['final']:.4g} N (true {o['f_c']['true']:.4g})" if o.get("f_c") else "")
        )


if __name__ == "__main__":
    sys.exit(main())
