"""Can the load-position encoder see a string's stiffening at all? No fitting.

    python experiments/stiffening_bound.py [--rigs 12] [--duration 60] [--seed N] [-o PATH]

`nonlinear_stiffness` makes the string's tension k_s delta (1 + kappa delta),
so under the tension F the stretch is

    delta(F) = (sqrt(1 + 4 kappa F / k_s) - 1) / (2 kappa)        [m]

and the load position carries -delta(F). A linear string refitted to the same
log absorbs the best affine function of F (its k_s the slope; the offset goes
into the initial string state p0 and the windows' states). What is left is the
largest departure of delta(F) from its least-squares affine fit over the
tensions the log visits, here maximised over kappa (10 to 1e5 1/m: the
departure grows with kappa, then falls once the string is quadratic and its
stretch range shrinks). Below about one step of the x encoder (0.04 mm) no
diagnosis can name the effect from x. For random rigs of the blind benchmark
(experiments/scenarios.py), each with its noise-free synthetic log's tension
range, and the same rigs with a string 4 and 10 times softer. Synthetic rigs
(tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402

from tsa_jax.sensors import SensorModel  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

KAPPAS = np.geomspace(10.0, 1e5, 81)
SOFTER = (1.0, 4.0, 10.0)


def stretch(force, k_s, kappa):
    """delta(F) of k_s delta (1 + kappa delta) = F (m), kappa > 0."""
    return (np.sqrt(1.0 + 4.0 * kappa * force / k_s) - 1.0) / (2.0 * kappa)


def departure(force, k_s, kappa) -> float:
    """Largest |delta - best affine fit in F| over `force` (m)."""
    d = stretch(force, k_s, kappa)
    a = np.stack([np.ones_like(force), force], axis=1)
    coef, *_ = np.linalg.lstsq(a, d, rcond=None)
    return float(np.max(np.abs(d - a @ coef)))


def bound(force, k_s) -> tuple[float, float]:
    """The largest departure over KAPPAS and the kappa that gives it."""
    dep = [departure(force, k_s, k) for k in KAPPAS]
    j = int(np.argmax(dep))
    return dep[j], float(KAPPAS[j])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rigs", type=int, default=12)
    p.add_argument("--duration", type=float, default=60.0, help="seconds per log")
    p.add_argument("--seed", type=int, default=20261214)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "stiffening_bound.json")
    args = p.parse_args(argv)
    if args.rigs < 1 or args.duration <= 0:
        p.error("need at least one rig and a positive duration")
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    rows = []
    for _ in range(args.rigs):
        rig, values = scenarios.random_rig(rng)
        cfg = scenarios.config(rig, values, int(rng.integers(1 << 31)), duration=args.duration)
        log, _ = generate(dataclasses.replace(cfg, noise_scale=0.0))
        quantum = SensorModel.seed_rig(rig).x.quantum
        force = np.linspace(float(np.min(log.f)), float(np.max(log.f)), 400)
        row = {"spring_k": rig.spring_k_n_per_m, "load_kg": rig.load_mass_kg, "k_s": values["k_s"],
               "f_range_N": [float(force[0]), float(force[-1])], "x_quantum_m": quantum}  # fmt: skip
        for soft in SOFTER:
            dep, kap = bound(force, values["k_s"] / soft)
            row[f"softer_{soft:g}"] = {"max_departure_m": dep, "steps": dep / quantum, "at_kappa": kap}
        rows.append(row)
        print(
            f"k_s {values['k_s']:8.3g} N/m, tension {force[0]:5.1f}-{force[-1]:5.1f} N: largest departure "
            + ", ".join(f"{row[f'softer_{s:g}']['steps']:.2f} steps (k_s/{s:g})" for s in SOFTER),
            flush=True,
        )
    summary = {
        f"softer_{s:g}": {
            "median_steps": float(np.median([r[f"softer_{s:g}"]["steps"] for r in rows])),
            "max_steps": float(np.max([r[f"softer_{s:g}"]["steps"] for r in rows])),
        }
        for s in SOFTER
    }
    result = {
        "what": "largest departure of the string's stretch from its best affine fit in tension, over kappa",
        "kappa_range": [float(KAPPAS[0]), float(KAPPAS[-1])],
        "rigs": rows,
        "summary": summary,
        "seed": args.seed,
        "duration_s": args.duration,
        "wall_s": time.perf_counter() - t0,
        "note": "synthetic rigs and noise-free logs (tsa_jax.synth); no fit",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    for s, d in summary.items():
        print(f"{s}: median {d['median_steps']:.2f}, largest {d['max_steps']:.2f} x-encoder steps")
    print(f"wrote {args.output} ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
