"""python -m tsa_jax.tune --params params.json -o controller.json [options]

Tunes a controller for the rig of `params.json` (tsa-params/1; its `rig` block
is required) in simulation: many gain sets at once against plants sampled from
the parameters' uncertainty (`stderr`; where null, --sigma), then a gradient
refinement of the best through the closed loop. Writes `controller.json`
(tsa-controller/1) for `python -m tsa_jax.hil run`. Every figure comes from the
simulator.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from .._cli import Parser, output_file, run

KINDS = ("arc", "arc_seed", "lqr")


def parser() -> Parser:
    p = Parser(prog="python -m tsa_jax.tune", description=__doc__.split("\n\n", 1)[1])
    p.add_argument("--params", required=True, type=Path, help="identified parameters (tsa-params/1 with a rig block)")
    p.add_argument("-o", "--output", required=True, type=Path, help="controller file to write (tsa-controller/1)")
    p.add_argument("--kind", default="arc", choices=KINDS, help="controller (default arc: the corrected ARC)")
    p.add_argument("--rate", type=float, default=100.0, help="control rate in Hz, 1 to 1000 (default 100)")
    p.add_argument("--shape", default="sine", choices=("sine", "trapezoid"), help="reference shape (default sine)")
    p.add_argument("--amplitude-mm", type=float, help="reference amplitude (default: 30 %% of the safe stroke)")
    p.add_argument("--period", type=float, default=12.0, help="reference period in s (default 12)")
    p.add_argument("--duration", type=float, help="closed-loop duration in s (default: one period)")
    p.add_argument("--candidates", type=int, default=512, help="gain sets in the batched search (default 512)")
    p.add_argument("--plants", type=int, default=8, help="plants sampled from the uncertainty (default 8)")
    p.add_argument("--steps", type=int, default=40, help="gradient steps per refined gain set (default 40; 0: none)")
    p.add_argument("--top-k", type=int, default=3, help="gain sets refined by gradient (default 3)")
    p.add_argument("--sigma", type=float, default=0.1, help="relative spread where stderr is null (default 0.1)")
    p.add_argument("--max-rev", type=float, default=35.0, help="upper end of the safe twist in rev (default 35)")
    p.add_argument("--seed", type=int, default=0, help="random seed (candidates, plants, sensor noise)")
    p.add_argument("--devices", type=int, default=0, help="CPU devices to shard over (default: JAX's own)")
    p.add_argument("--no-noise", action="store_true", help="quantised sensors without noise")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _check(args, p):
    if not 1.0 <= args.rate <= 1000.0:
        p.error(f"--rate must lie in [1, 1000] Hz, got {args.rate:g}")
    for name in ("candidates", "plants", "top_k"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.steps < 0:
        p.error("--steps must be >= 0")
    for name in ("period", "sigma", "max_rev"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            p.error(f"--{name.replace('_', '-')} must be positive")
    if args.amplitude_mm is not None and not (math.isfinite(args.amplitude_mm) and args.amplitude_mm > 0):
        p.error("--amplitude-mm must be positive")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        p.error("--duration must be positive")


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    _check(args, p)
    if args.devices > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
        )
    from .._rigconfig import RigConfig
    from ..paramsfile import ParamsFileError, read_params

    try:
        doc = read_params(args.params)
    except ParamsFileError as e:
        p.error(str(e))
    rig_block = doc.get("rig") or {}
    if not rig_block:
        p.error(f"{args.params}: needs a 'rig' block (the log sidecar's rig) to design a controller")
    values = doc["values"]
    missing = [
        k for k in ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v", "p0") if k not in values
    ]
    if missing:
        p.error(f"{args.params}: 'params' lacks {', '.join(missing)}")
    rig = RigConfig.from_dict(rig_block)
    try:
        output_file(args.output, keep=[args.params])
    except ValueError as e:
        p.error(str(e))

    import jax

    from . import _problem, _search

    reference = {"shape": args.shape, "period_s": args.period, "duration_s": args.duration}
    if args.amplitude_mm is not None:
        reference["amplitude_m"] = args.amplitude_mm * 1e-3
    effects = {k: values[k] for k in ("mu_s", "tau_c") if values.get(k)}
    source = f"tuned from {args.params}"
    if "truth" in doc:
        source += " (a synthetic rig's truth file, used as if it were fitted parameters)"
    t0 = time.perf_counter()
    try:
        problem = _problem.build(
            args.kind,
            values,
            rig,
            rate_hz=args.rate,
            stderr=doc.get("stderr"),
            effects=effects,
            n_plants=args.plants,
            seed=args.seed,
            default_sigma=args.sigma,
            max_rev=args.max_rev,
            reference=reference,
            noise=not args.no_noise,
            notes=source,
        )
    except ValueError as e:
        p.error(str(e))
    ff = problem.info["feedforward"]
    if not args.quiet:
        ri = problem.info["reference"]
        print(
            f"{args.kind} at {args.rate:g} Hz on {len(jax.devices())} {jax.devices()[0].platform} device(s): "
            f"{ri['shape']} of {ri['amplitude_m'] * 1e3:.1f} mm amplitude, {ri['period_s']:g} s period, "
            f"{ri['duration_s']:g} s; {args.plants} plants, {args.candidates} gain sets",
            file=sys.stderr,
        )
        th_hi = problem.doc["limits"]["theta_max_rad"]
        if not ff["twist_range_rad"][1] <= th_hi:
            print(
                f"warning: the reference needs {ff['twist_range_rad'][1]:.0f} rad of twist, beyond the safe "
                f"{th_hi:.0f} rad; choose a smaller --amplitude-mm",
                file=sys.stderr,
            )
        if ff["peak_voltage_V"] > 0.9 * rig.supply_v:
            print(
                f"warning: the reference asks for {ff['peak_voltage_V']:.1f} V of a {rig.supply_v:g} V "
                "supply (quasi-static); choose a smaller --amplitude-mm or a longer --period",
                file=sys.stderr,
            )
    res = _search.tune(
        problem,
        n_candidates=args.candidates,
        top_k=args.top_k,
        steps=args.steps,
        seed=args.seed,
        progress=not args.quiet,
    )
    out = dict(problem.doc)
    out["gains"] = {k: float(v) for k, v in res.gains.items()}
    out["tuning"] = {
        "objective": "0.5 (mean + max over plants) of w_max max|e|[mm] + w_rms rms(e)[mm] "
        "+ w_u (rms u/supply)^2 + penalties (twist, supply, current)",
        "weights": problem.weights,
        "score": res.score,
        "default_score": res.default_score,
        "source": res.source,
        "max_err_mm": [1e3 * x for x in res.per_plant["max_err"]],
        "default_max_err_mm": [1e3 * x for x in res.default_per_plant["max_err"]],
        "rms_err_mm": [1e3 * x for x in res.per_plant["rms_err"]],
        "rms_u_V": res.per_plant["rms_u"],
        "candidates": res.n_candidates,
        "closed_loops": res.n_closed_loops,
        "refined": res.refined,
        "search_s": res.search_s,
        "refine_s": res.refine_s,
        "wall_s": time.perf_counter() - t0,
        "devices": len(jax.devices()),
        "seed": args.seed,
        "simulated": "all figures come from the simulator (tsa_jax), not from a rig",
        **problem.info,
    }
    args.output.write_text(json.dumps(out, indent=2) + "\n")
    if not args.quiet:
        tu = out["tuning"]
        print(
            f"score {res.default_score:.4g} (default gains) -> {res.score:.4g} ({res.source}); max error on "
            f"the identified plant {tu['default_max_err_mm'][0]:.3f} -> {tu['max_err_mm'][0]:.3f} mm, worst "
            f"plant {max(tu['max_err_mm']):.3f} mm; wrote {args.output} ({tu['wall_s']:.0f} s)",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
