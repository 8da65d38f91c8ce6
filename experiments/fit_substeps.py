"""The string's stiffness against the fit's integration substeps, on the same logs.

    python experiments/fit_substeps.py [--rig-seed 8001] [--noise-seeds 1000,1007]
        [--x-phase 0.23] [--substeps 5,10,20,40] [-o PATH]

One effect-free random rig of the blind benchmark's kind (experiments/scenarios.py),
logged with each noise seed and the linear encoder's grid at `--x-phase`
quanta; each log fitted at every `--substeps` count from the same start (30 %
off the truth, as `fit_calibration.py`'s noise seeds). The synthetic logs are
integrated at 20 substeps (`tsa_jax.synth`); the fit command takes 10 and the
diagnosis 5. Per fit: J, r, k_s and c_s against the truth, their standard
errors (the fit command's method), and whether c_s was identifiable. Where k_s
moves between substep counts by more than its error, the discretisation, or an
optimum the finer model falls into, is part of what the error does not
describe. Synthetic rigs (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

SHOWN = ("J", "r", "k_s", "c_s")


def _ints(arg: str) -> list[int]:
    try:
        out = [int(s) for s in arg.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated integers, got {arg!r}") from None
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig-seed", type=int, default=8001)
    p.add_argument("--noise-seeds", type=_ints, default=[1000, 1007])
    p.add_argument("--x-phase", type=scenarios.x_phase_option, default="0.23", help="quanta, or 'random' per log")
    p.add_argument("--substeps", type=_ints, default=[5, 10, 20, 40])
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_substeps.json")
    args = p.parse_args(argv)
    if min(args.substeps) < 1:
        p.error("--substeps: positive counts")
    t0, logs, method = time.perf_counter(), [], None
    for seed in args.noise_seeds:
        phase = scenarios.x_phase(args.x_phase, seed)
        cfg = dataclasses.replace(scenarios.effect_free(args.rig_seed, args.duration), noise_seed=seed, x_phase=phase)
        log, doc = generate(cfg)
        truth = doc["truth"]["values"]
        rng = np.random.default_rng(5)
        start = {n: truth[n] * (1 + 0.3 * rng.choice([-1.0, 1.0])) for n in I.BASELINE_FREE}
        fits = []
        for sub in args.substeps:
            res = I.fit_logs([log], start=start, options=I.FitOptions(substeps=sub, progress=False))
            unc, method = res.uncertainty, res.stderr_method
            row = {
                "substeps": sub,
                "steps": res.steps,
                "wall_s": res.wall_s,
                "rel_error": {n: res.values[n] / truth[n] - 1 for n in SHOWN},
                "rel_stderr": {n: (unc.stderr[n] / truth[n] if unc.stderr.get(n) else None) for n in SHOWN},
                "not_identifiable": [n for n in SHOWN if not unc.identifiable.get(n, True)],
            }
            fits.append(row)
            said = " ".join(
                f"{n} {100 * row['rel_error'][n]:+.2f}%"
                + (f" (se {100 * row['rel_stderr'][n]:.2f}%)" if row["rel_stderr"][n] else " (n/i)")
                for n in SHOWN
            )
            print(f"noise {seed} substeps {sub:2d}: {said} [{res.wall_s:.0f} s]", flush=True)
        logs.append({"noise_seed": seed, "x_phase": phase, "fits": fits})
    result = {
        "rig_seed": args.rig_seed,
        "duration_s": args.duration,
        "substeps": args.substeps,
        "stderr_method": method,
        "logs": logs,
        "wall_s": time.perf_counter() - t0,
        "note": "effect-free synthetic rig (tsa_jax.synth, generated at 20 substeps); start 30 % off the truth",
    }
    write_json(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
