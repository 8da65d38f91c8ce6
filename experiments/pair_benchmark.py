"""Forward selection on logs that hold two catalogue effects.

    python experiments/pair_benchmark.py [--cases 12] [--duration 60] [--entropy N] [-o PATH]

Each case is a random rig (experiments/scenarios.py) with two distinct
catalogue effects at moderate sizes (0.375, 0.625 or 0.875 of the blind
benchmark's log range, its moderate sizes); not the string's stiffening, which
these rigs do not show (experiments/stiffening_bound.py). `diagnose` sees only
the log. Reported per case: what was named, the sizes found against the
truth, and the true model's worth: the pair against each effect alone
(`second_gain`: the pair's validation loss against the better single; the
second effect is detectable only where that beats SECOND_REL), and each named
effect's rival where the report holds one. Summarised: both named, a wrong
effect named, where the second was detectable, rivals not told apart. Seeds
come from fresh OS entropy (recorded). Synthetic rigs, not real ones.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from identification._runtime import configure_jax

configure_jax(cache=False)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402

from identification._diagnose import diagnose_log, validation_loss  # noqa: E402
from identification._thresholds import SECOND_REL  # noqa: E402
from tsa_jax._effects import EFFECT_NAMES, effect_to_public  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

KINDS = tuple(e for e in EFFECT_NAMES if e != "nonlinear_stiffness")
FRACTIONS = (0.375, 0.625, 0.875)


def run_case(rng, duration):
    pair = tuple(str(e) for e in rng.choice(KINDS, 2, replace=False))
    rig, values = scenarios.random_rig(rng)
    sizes = {}
    for e in pair:
        sizes[e] = scenarios.effect_size(rng, e, float(rng.choice(FRACTIONS)))
        values.update(scenarios.effect_values(e, sizes[e], values, rng))
    cfg = scenarios.config(rig, values, int(rng.integers(1 << 31)), duration=duration)
    log, doc = generate(cfg)
    truth = doc["truth"]["values"]
    loss = {k: validation_loss(log, truth, k)["val_loss"] for k in ((pair[0],), (pair[1],), pair)}
    t0 = time.perf_counter()
    rep = diagnose_log(log, "pair.csv", progress=False)
    named = rep["final"]["effects"]
    found = {}
    for e in pair:
        true_pub = effect_to_public(e, truth)
        found[e] = {
            k: {"truth": v, "found": rep["final"]["params"].get(k) if e in named else None} for k, v in true_pub.items()
        }
    return {
        "effects": list(pair),
        "sizes": sizes,
        "named": named,
        "both_named": sorted(named) == sorted(pair),
        "wrong": [e for e in named if e not in pair],
        "params": found,
        "second_gain": 1 - loss[pair] / min(loss[(pair[0],)], loss[(pair[1],)]),
        # each effect named against its rival, where the report holds one (None: no such rival)
        "rivals": {f["effect"]: f["rival"] for f in rep["findings"] if f["accepted"] and "rival" in f} or None,
        "summary": rep["summary"],
        "wall_s": time.perf_counter() - t0,
    }


def _rivals(cases) -> dict:
    rs = [(c, r) for c in cases for r in (c["rivals"] or {}).values()]
    close = [(c, r) for c, r in rs if not r["told_apart"]]
    return {
        "told_apart": len(rs) - len(close),
        "not_told_apart": len(close),
        "not_told_apart_the_truth_the_rival": sum(r["effect"] in c["effects"] for c, r in close),
    }


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=12)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--entropy", type=int, help="repeat a run (default: fresh OS entropy)")
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "pair_benchmark.json")
    args = p.parse_args(argv)
    ss = np.random.SeedSequence(args.entropy)
    print(f"entropy {ss.entropy} (repeat with --entropy)", flush=True)
    t0, cases = time.perf_counter(), []
    for k, child in enumerate(ss.spawn(args.cases)):
        c = run_case(np.random.default_rng(child), args.duration)
        cases.append(c)
        sizes = ", ".join(
            f"{n} {v['truth']:.4g} -> {_fmt(v['found'])}" for e in c["effects"] for n, v in c["params"][e].items()
        )
        print(
            f"[{k + 1}/{args.cases}] {'+'.join(c['effects'])} -> {c['named']} ({sizes}; the pair's true model "
            f"{100 * c['second_gain']:+.1f} % over the better single, {c['wall_s']:.0f} s)",
            flush=True,
        )
    detectable = [c for c in cases if c["second_gain"] > SECOND_REL]
    errors = [
        abs(v["found"] / v["truth"] - 1)
        for c in cases
        for e in c["effects"]
        for v in c["params"][e].values()
        if v["found"] is not None and v["truth"]
    ]
    summary = {
        "cases": len(cases),
        "both_named": sum(c["both_named"] for c in cases),
        "second_detectable": len(detectable),
        "both_named_where_detectable": sum(c["both_named"] for c in detectable),
        "a_wrong_effect_named": sum(bool(c["wrong"]) for c in cases),
        "median_relative_size_error": float(np.median(errors)) if errors else None,
        "max_relative_size_error": float(np.max(errors)) if errors else None,
        # over every effect named with a rival (the first's: the best other
        # leader not named; the second's: the best other pair beside the first)
        "rivals": _rivals(cases),
    }
    print(json.dumps(summary, indent=1))
    doc = {
        "entropy": ss.entropy,
        "summary": summary,
        "cases": cases,
        "duration_s": args.duration,
        "wall_s": time.perf_counter() - t0,
        "note": "synthetic rigs and logs (tsa_jax.synth); two catalogue effects per log at moderate sizes",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
