"""Calibration of the diagnosis's standard errors of an accepted effect.

    python experiments/diagnose_stderr.py [--seeds 8] [--duration 60]
        [--vary noise|excitation] [--method gn|channels] [--effects ...] [-o PATH]

One random rig of the blind benchmark's kind (experiments/scenarios.py, seed
7000) per effect, with the effect at a moderate size; the same rig for every
run, and the same excitation with only the sensor noise differing
(`--vary noise`, `noise_seed`) or the excitation too (`--vary excitation`:
the encoders' quantisation errors, fixed by the trajectory, move then). Each log is
diagnosed blind; for each public parameter of the effect named: the spread of
the estimates across noise seeds against the median standard error reported
(`findings[].params_stderr`, identification/_stderr.py), and how often the truth lies within +-2
reported standard errors. Synthetic rigs (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from pathlib import Path

from identification._runtime import configure_jax

configure_jax(cache=False)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402

import identification._diagnose as D  # noqa: E402
from identification._diagnose import diagnose_log  # noqa: E402
from identification._stderr import METHOD, stage_stderr  # noqa: E402
from tsa_jax._effects import effect_to_public  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

EFFECTS = ("asymmetric_friction", "deadzone", "motor_coulomb", "current_offset")
FRACTION = 0.5  # of the benchmark's log size range


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--effects", default=",".join(EFFECTS))
    p.add_argument(
        "--vary",
        choices=("noise", "excitation"),
        default="noise",
        help="what differs between a rig's runs: the sensor noise alone, or the excitation too (which moves "
        "the encoders' quantisation errors, the same for every noise seed of one excitation)",
    )
    p.add_argument(
        "--method",
        choices=("gn", "channels"),
        default=METHOD,
        help=f"stage_stderr's method (default {METHOD}, the diagnosis's)",
    )
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "diagnose_stderr.json")
    args = p.parse_args(argv)
    D.stage_stderr = functools.partial(stage_stderr, method=args.method)
    out, t0 = {}, time.perf_counter()
    for effect in args.effects.split(","):
        k = EFFECTS.index(effect)  # each effect its own rig, whichever are run
        rng = np.random.default_rng(7000 + k)
        rig, values = scenarios.random_rig(rng)
        size = scenarios.log_between(*scenarios.SIZES[effect][1:3], FRACTION)
        values.update(scenarios.effect_values(effect, size, values, rng))
        cfg = scenarios.config(rig, values, seed=7100 + k, duration=args.duration)
        truth, runs = None, []
        for s in range(args.seeds):
            change = {"noise_seed": 7200 + s} if args.vary == "noise" else {"seed": 7300 + s, "noise_seed": 7200 + s}
            log, doc = generate(dataclasses.replace(cfg, **change))
            truth = effect_to_public(effect, doc["truth"]["values"])
            rep = diagnose_log(log, f"{effect}-{s}.csv", progress=False)
            f = next((f for f in rep["findings"] if f["accepted"] and f["effect"] == effect), None)
            runs.append(
                {"named": rep["final"]["effects"], "params": f and f["params"], "stderr": f and f.get("params_stderr")}
            )
            print(
                f"{effect} seed {s}: named {runs[-1]['named']}, {runs[-1]['params']} +- {runs[-1]['stderr']}",
                flush=True,
            )
        got = [r for r in runs if r["stderr"] and all(v is not None for v in r["stderr"].values())]
        summary = {}
        for name in truth:
            est = np.array([r["params"][name] for r in got])
            se = np.array([r["stderr"][name] for r in got])
            summary[name] = {
                "truth": truth[name],
                "mean": float(est.mean()) if est.size else None,
                "spread": float(est.std(ddof=1)) if est.size > 1 else None,
                "median_stderr": float(np.median(se)) if se.size else None,
                "spread_over_stderr": float(est.std(ddof=1) / np.median(se)) if est.size > 1 else None,
                "within_2se": float(np.mean(np.abs(est - truth[name]) <= 2 * se)) if est.size else None,
            }
            print(f"  {name}: {summary[name]}", flush=True)
        out[effect] = {
            "size": size,
            "named": sum(r["named"] == [effect] for r in runs),
            "runs": runs,
            "summary": summary,
        }
    doc = {
        "effects": out,
        "seeds": args.seeds,
        "vary": args.vary,
        "method": args.method,
        "duration_s": args.duration,
        "wall_s": time.perf_counter() - t0,
        "note": "synthetic rigs (tsa_jax.synth); "
        + ("only the sensor noise differs" if args.vary == "noise" else "the excitation and the sensor noise differ")
        + " between a rig's runs",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
