"""python -m tsa_jax.synth: write a synthetic `tsa-log/1` log and its truth."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from .._cli import Parser, output_file
from .._cli import effect_arg as _effect
from .._cli import kv_arg as _kv
from .._effects import DEFAULT_EFFECTS, EFFECTS, effects_from_public  # noqa: F401 (DEFAULT_EFFECTS re-exported)
from .._params import BASELINE_NAMES
from .._rigconfig import RigConfig
from ..logs import sidecar_path, write_log
from ._generate import SynthConfig, generate
from ._hidden import parse_hidden


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="python -m tsa_jax.synth",
        description="Generate a synthetic tsa-log/1 log (CSV + JSON sidecar) from the TSA plant "
        "under a data-collection controller, with the seed rig's sensors; the true "
        "parameters go to a separate file.",
    )
    p.add_argument("-o", "--output", required=True, type=Path, help="log CSV to write")
    p.add_argument("--truth", type=Path, help="truth file (default: LOG.truth.json beside the log)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    p.add_argument("--rate", type=float, default=100.0, help="sample rate in Hz (default 100)")
    p.add_argument("--seed", type=int, default=0, help="random seed (excitation and noise)")
    p.add_argument(
        "--effect",
        type=_effect,
        action="append",
        default=[],
        metavar="NAME[:k=v,...]",
        help=f"add a catalogue effect (repeatable): {', '.join(EFFECTS)}; values default to "
        "moderate sizes, e.g. asymmetric_friction:f_up=0.5,f_down=0.1",
    )
    p.add_argument(
        "--param",
        type=_kv,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"true baseline parameter (SI; repeatable): {', '.join(BASELINE_NAMES)}",
    )
    p.add_argument(
        "--rig",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="sidecar rig entry (repeatable), e.g. spring_k_n_per_m=300",
    )
    p.add_argument(
        "--excitation",
        choices=("multisine", "steps"),
        default="multisine",
        help="closed-loop multisine in twist, or open-loop voltage steps",
    )
    p.add_argument("--substeps", type=int, default=20, help="integration substeps per sample")
    p.add_argument("--pretwist-rev", type=float, default=5.0, help="starting twist in revolutions")
    p.add_argument("--max-rev", type=float, default=35.0, help="upper end of the safe twist range")
    p.add_argument("--rest", type=float, default=1.0, help="seconds at rest at the start (default 1)")
    p.add_argument("--step-v", type=float, default=3.0, help="voltage-step amplitude (steps)")
    p.add_argument("--step-s", type=float, default=0.05, help="voltage-step hold time (steps)")
    p.add_argument(
        "--hidden",
        metavar="KIND:k=v,...",
        help="a mechanism outside the catalogue, for blind tests: sticky:lo=M,hi=M,f=N "
        "(extra guide friction on lo<x<hi) or cable:x_h=M,k=N/m (a cable pulling down above x_h)",
    )
    p.add_argument("--noise-scale", type=float, default=1.0, help="multiply every sensor noise")
    p.add_argument(
        "--x-phase",
        type=float,
        default=0.0,
        help="the linear encoder's grid against the true rest position, in quanta, in [-0.5, 0.5] (0: a grid "
        "point on it; a real rig's rest reading is off by up to half a quantum)",
    )
    p.add_argument("--notes", default="", help="free text for the sidecar")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        values = {}
        for k, v in args.param:
            if k not in BASELINE_NAMES:
                raise ValueError(f"--param {k}: not a baseline parameter ({', '.join(BASELINE_NAMES)})")
            values[k] = v
        values.update(effects_from_public(dict(args.effect)))
        rig = SynthConfig().rig.to_dict()
        known = {f.name for f in dataclasses.fields(RigConfig)}
        for k, v in args.rig:
            if k not in known:
                raise ValueError(f"--rig {k}: unknown rig key ({', '.join(sorted(known))})")
            rig[k] = v
        hidden = parse_hidden(args.hidden) if args.hidden else (None, (), None)
        cfg = SynthConfig(
            hidden=hidden[0],
            hidden_weights=hidden[1],
            hidden_info=hidden[2],
            rig=RigConfig.from_dict(rig),
            values=values,
            duration_s=args.duration,
            rate_hz=args.rate,
            substeps=args.substeps,
            seed=args.seed,
            excitation=args.excitation,
            pretwist_rev=args.pretwist_rev,
            max_rev=args.max_rev,
            step_v=args.step_v,
            step_s=args.step_s,
            noise_scale=args.noise_scale,
            x_phase=args.x_phase,
            notes=args.notes,
        )
        if args.duration <= 0 or args.rate <= 0 or args.substeps < 1 or args.rest < 0:
            raise ValueError("--duration, --rate and --substeps must be positive, --rest not negative")
        if not -0.5 <= args.x_phase <= 0.5:
            raise ValueError(f"--x-phase must lie in [-0.5, 0.5] quanta, got {args.x_phase}")
        output_file(args.output, log=True)
        truth_path = args.truth or args.output.with_suffix(".truth.json")
        output_file(truth_path, keep=[args.output, sidecar_path(args.output)], kept="the log or its sidecar")
        log, truth = generate(cfg)
    except (ValueError, KeyError, RuntimeError, FloatingPointError) as e:
        print(f"synth: {e.args[0] if e.args else e}", file=sys.stderr)
        return 2
    write_log(args.output, log)
    truth_path.write_text(json.dumps(truth, indent=2) + "\n")
    effects = ", ".join(truth["effects"]) or "none"
    print(f"wrote {args.output} ({len(log)} samples at {args.rate:g} Hz; effects: {effects}); truth in {truth_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
