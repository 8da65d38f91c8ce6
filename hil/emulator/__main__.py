"""python -m hil.emulator: a simulated rig on a pseudo-terminal.

The first line of standard output is the terminal's path, alone; point
`python -m tsa_jax.hil run --port PATH` at it. Everything else goes to
standard error (or, as JSON lines, to --events).
"""

from __future__ import annotations

import dataclasses
import signal
import sys
from pathlib import Path

import numpy as np

from tsa_jax._cli import Parser, effect_arg, kv_arg
from tsa_jax._effects import EFFECTS, effects_from_public
from tsa_jax._rigconfig import RigConfig
from tsa_jax.hil import protocol as P
from tsa_jax.paramsfile import BASELINE, ParamsFileError, read_params

from .device import Device, DeviceSpec
from .loop import Emulator
from .port import Faults, PtyPort
from .rig import RigModel

# The synthetic rig's default (tsa_jax.synth.SynthConfig().rig): the example rig.
DEFAULT_RIG = RigConfig(spring_k_n_per_m=300.0, spring_free_x_m=-0.03)


def parser() -> Parser:
    p = Parser(
        prog="python -m hil.emulator",
        description="Emulate the TSA rig and its firmware on a pseudo-terminal (no hardware): the plant "
        "of tsa_jax in real time with the seed rig's sensors, the firmware's protocol, watchdog and "
        "limits, UART pacing and injected faults. Prints the terminal's path as the first line of "
        "standard output.",
    )
    g = p.add_argument_group("the simulated rig")
    g.add_argument("--params", type=Path, help="tsa-params/1 file of the true parameters (and its rig block)")
    g.add_argument(
        "--effect",
        type=effect_arg,
        action="append",
        default=[],
        metavar="NAME[:k=v,...]",
        help=f"add a catalogue effect (repeatable): {', '.join(EFFECTS)}; values default to moderate sizes",
    )
    g.add_argument(
        "--param",
        type=kv_arg,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"true baseline parameter (SI; repeatable): {', '.join(BASELINE)}",
    )
    g.add_argument(
        "--rig",
        type=kv_arg,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="rig entry (repeatable), e.g. spring_k_n_per_m=300",
    )
    g.add_argument("--pretwist-rev", type=float, default=5.0, help="twist at power-on, revolutions (default 5)")
    g.add_argument("--noise-scale", type=float, default=1.0, help="multiply every sensor noise (default 1)")
    g.add_argument("--seed", type=int, default=0, help="random seed (sensor noise, injected faults)")
    g.add_argument("--substep-us", type=float, default=500.0, help="integration substep (default 500 us)")
    d = p.add_argument_group("the device and the cable")
    d.add_argument("--baud", type=int, default=1_000_000, help="UART rate the bytes are paced at (default 1e6)")
    d.add_argument(
        "--protocol-version",
        type=int,
        default=P.VERSION,
        help=f"protocol version the device speaks (default {P.VERSION}; others are refused)",
    )
    d.add_argument(
        "--watchdog-ms",
        type=float,
        default=50.0,
        help="watchdog timeout (default 50, the firmware's; longer only to run on a noisy machine)",
    )
    d.add_argument("--corrupt-rate", type=float, default=0.0, help="probability that a byte is corrupted")
    d.add_argument("--drop-rate", type=float, default=0.0, help="probability that a frame is lost")
    d.add_argument("--latency-ms", type=float, default=0.0, help="latency added to every frame, each way")
    d.add_argument(
        "--disconnect-at",
        type=float,
        metavar="S",
        help="pull the cable S seconds after the first handshake, then exit",
    )
    o = p.add_argument_group("running")
    o.add_argument("--events", type=Path, help="write device events (commands, faults...) as JSON lines")
    o.add_argument("--duration", type=float, help="exit after this many seconds")
    o.add_argument("--verbose", action="store_true", help="report every device event on stderr")
    o.add_argument(
        "--realtime",
        action="store_true",
        help="ask for SCHED_FIFO priority (a real device has a CPU of its own)",
    )
    return p


def build(args) -> tuple[RigModel, DeviceSpec, Faults]:
    """The rig, device and faults that the arguments describe (ValueError if bad)."""
    values, rig = {}, DEFAULT_RIG.to_dict()
    if args.params is not None:
        doc = read_params(args.params)
        values.update(doc["values"])
        rig.update({k: v for k, v in (doc.get("rig") or {}).items() if v is not None})
    for k, v in args.param:
        if k not in BASELINE:
            raise ValueError(f"--param {k}: not a baseline parameter ({', '.join(BASELINE)})")
        values[k] = v
    values.update(effects_from_public(dict(args.effect)))
    known = {f.name for f in dataclasses.fields(RigConfig)}
    for k, v in args.rig:
        if k not in known:
            raise ValueError(f"--rig {k}: unknown rig key ({', '.join(sorted(known))})")
        rig[k] = v
    rig = RigConfig.from_dict(rig)
    for name in ("corrupt_rate", "drop_rate"):
        if not 0.0 <= getattr(args, name) < 1.0:
            raise ValueError(f"--{name.replace('_', '-')} must be in [0, 1)")
    if not 1.0 <= args.watchdog_ms <= 65535:
        raise ValueError("--watchdog-ms must be in [1, 65535]")
    if args.baud <= 0 or args.substep_us <= 0 or args.latency_ms < 0 or args.noise_scale < 0:
        raise ValueError("--baud and --substep-us must be positive, --latency-ms and --noise-scale >= 0")
    if not 0 <= args.protocol_version <= 255:
        raise ValueError("--protocol-version must be in 0..255")
    model = RigModel(
        values,
        rig,
        pretwist_rev=args.pretwist_rev,
        substep_s=args.substep_us * 1e-6,
        noise_scale=args.noise_scale,
        seed=args.seed,
    )
    theta0, _, x0, f0 = model.outputs()
    if not all(np.isfinite([theta0, x0, f0])):
        raise ValueError("the rig's rest state is not finite; check the parameters")
    spec = DeviceSpec(
        counts_per_rev=model.counts_per_rev,
        linear_nm_per_count=model.linear_nm_per_count,
        current_lsb_uA=int(round(model.sensors.i.quantum * 1e6)),
        force_lsb_mN=int(round(model.sensors.f.quantum * 1e3)),
        supply_mV=int(round(rig.supply_v * 1000)),
        version=args.protocol_version,
        watchdog_s=args.watchdog_ms * 1e-3,
    )
    faults = Faults(args.corrupt_rate, args.drop_rate, args.latency_ms * 1e-3, args.disconnect_at)
    return model, spec, faults


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        model, spec, faults = build(args)
    except (ValueError, KeyError, ParamsFileError) as e:
        print(f"hil.emulator: {e.args[0] if e.args else e}", file=sys.stderr)
        return 2
    try:
        events = open(args.events, "w") if args.events else None
    except OSError as e:
        print(f"hil.emulator: cannot write {args.events}: {e.strerror}", file=sys.stderr)
        return 2
    if args.realtime:
        from tsa_jax.hil.runtime import try_realtime

        # below the host's 50: on a shared CPU the host's loop comes first
        print(f"hil.emulator: realtime: {try_realtime(40)}", file=sys.stderr, flush=True)
    port = PtyPort(args.baud, faults, np.random.default_rng(args.seed + 1))
    emu = Emulator(model, Device(spec), port, events=events, verbose=args.verbose)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: emu.stop())
    print(port.path, flush=True)
    theta0, _, x0, f0 = model.outputs()
    effects = ", ".join(n for n, _ in args.effect) or "none"
    print(
        f"hil.emulator: simulated rig (no hardware) on {port.path}: twist {theta0 / 6.283185307:.2f} rev, "
        f"tension {f0:.2f} N, effects: {effects}; {args.baud} baud, protocol {spec.version}",
        file=sys.stderr,
        flush=True,
    )
    try:
        why = emu.run(args.duration)
    finally:
        emu.close()
        if events is not None:
            events.close()
    print(
        f"hil.emulator: exit ({why}); its own stalls: {emu.stalls} ({emu.stalled_s * 1e3:.0f} ms, "
        "device time paused over them)",
        file=sys.stderr,
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
