"""python -m tsa_jax.hil run | info: drive a rig (or its emulator) over a serial port.

Exit status: 0 completed; 2 bad input (arguments, controller, trajectory, log
path); 3 stopped by a limit, a device fault or the controller; 4 serial link
failure (cannot open, disconnect, no telemetry, handshake refused);
128 + signal number after SIGINT / SIGTERM (the stop is the same safe stop).
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path

from .._cli import Parser, output_file
from .._rigconfig import RigConfig
from ..logs import LogMeta
from .link import LinkError, SerialLink
from .logger import RunLog
from .runtime import RunConfig, StopFlag, run, try_realtime
from .safety import HostLimits
from .session import DeviceSession
from .trajectory import TrajectoryError, parse_trajectory

EXIT = {"completed": 0, "safety": 3, "link": 4}
TWO_PI = 2.0 * math.pi


class InputError(ValueError):
    """A user's mistake: one line, exit 2."""


def parser() -> Parser:
    p = Parser(prog="python -m tsa_jax.hil", description="Drive a TSA rig (or its emulator) over a serial port.")
    sub = p.add_subparsers(dest="command", required=True, metavar="{run,info}", parser_class=Parser)
    r = sub.add_parser(
        "run",
        help="run a controller on the rig and log every sample",
        description="Handshake, arm, run the NumPy controller at a fixed rate tracking a reference, log "
        "every sample as tsa-log/1 (plus loop timing), and stop safely (zero command, disarm) however "
        "the run ends. Exit status: 0 completed, 2 bad input, 3 limit/fault, 4 link failure, "
        "128+N on signal N.",
    )
    r.add_argument("--port", required=True, help="serial port (e.g. /dev/ttyACM0, or the emulator's pty)")
    r.add_argument("--controller", required=True, help="controller.json (schema tsa-controller/1)")
    r.add_argument(
        "--trajectory",
        required=True,
        help="sine:amp=A,period=T[,offset,phase,hold] | trapezoid:amp=A,period=T[,ramp,hold] | "
        "csv:PATH[,relative=1,hold=H] (metres, seconds; starts from the present position)",
    )
    r.add_argument("--duration", type=float, required=True, help="seconds")
    r.add_argument("--log", required=True, type=Path, help="log CSV to write (sidecar JSON beside it)")
    r.add_argument("--rate", type=float, help="loop rate in Hz (default: the controller's, else 100; <= 1000)")
    r.add_argument("--baud", type=int, default=1_000_000, help="serial baud rate (default 1000000)")
    r.add_argument("--rig", type=Path, help="JSON with a 'rig' block for the log's sidecar "
                   "(default: the controller's model.rig)")  # fmt: skip
    g = r.add_argument_group("host safety (defaults: the controller's limits)")
    g.add_argument("--theta-min-rev", type=float, help="lowest twist allowed, revolutions")
    g.add_argument("--theta-max-rev", type=float, help="highest twist allowed, revolutions")
    g.add_argument("--f-max", type=float, help="highest force allowed, N")
    g.add_argument("--i-max", type=float, help="highest |current| allowed, A")
    g.add_argument(
        "--max-missing",
        type=int,
        help="stop after this many ticks in a row without telemetry (default: those of 50 ms, at least 5)",
    )
    t = r.add_argument_group("timing")
    t.add_argument("--telemetry-timeout-ms", type=float, help="wait for telemetry per tick (default 80%% of a period)")
    t.add_argument(
        "--spin-us",
        type=float,
        default=200.0,
        help="busy-wait this long before each tick and at the end of each wait for telemetry (default 200)",
    )
    t.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO priority and locked memory")
    t.add_argument(
        "--home-twist-rev",
        type=float,
        help="declare the present twist (revolutions; the linear encoder reads 0 there) before arming",
    )
    r.add_argument("--summary", type=Path, help="write the run's result (timing, tracking) as JSON")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    i = sub.add_parser("info", help="handshake and print what the device reports")
    i.add_argument("--port", required=True)
    i.add_argument("--baud", type=int, default=1_000_000)
    return p


# --- inputs ----------------------------------------------------------------------


def default_load_controller(path):
    try:
        from .controllers import load_controller
    except ImportError as e:
        raise InputError(
            f"cannot load controllers: tsa_jax.hil.controllers is not available ({e}); "
            "it comes with the controllers package (python -m tsa_jax.tune)"
        ) from None
    return load_controller(path)


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: must be a JSON object")
    return doc


def _rig_block(args, controller_doc: dict) -> tuple[RigConfig, str]:
    if args.rig is not None:
        doc = _read_json(args.rig)
        block = doc.get("rig") or (doc.get("model") or {}).get("rig")
        if not isinstance(block, dict):
            raise InputError(f"{args.rig}: no 'rig' block")
        return RigConfig.from_dict(block), str(args.rig)
    block = (controller_doc.get("model") or {}).get("rig")
    if isinstance(block, dict) and block:
        return RigConfig.from_dict(block), "the controller's model"
    return RigConfig(), "defaults (the controller has no model.rig; pass --rig)"


def missing_ticks(rate_hz: float) -> int:
    """The default `--max-missing`: the ticks of 50 ms (the device's watchdog),
    at least 5. On the development VM, against the emulator at 500 Hz, each of
    six 60 s runs had a stretch of 5-9 ticks in a row without telemetry
    (`bench_hil.py`), and the former default, 5 ticks at any rate (10 ms
    there), would have stopped each of them as a link failure."""
    return max(5, math.ceil(0.05 * rate_hz - 1e-9))


def _limits(args, ctrl, rate_hz: float) -> HostLimits:
    rev = lambda v: None if v is None else v * TWO_PI  # noqa: E731
    return HostLimits.from_controller(
        getattr(ctrl, "limits", None),
        theta_min=rev(args.theta_min_rev),
        theta_max=rev(args.theta_max_rev),
        f_max=args.f_max,
        i_max=args.i_max,
        max_missing=missing_ticks(rate_hz) if args.max_missing is None else args.max_missing,
    )


# --- commands --------------------------------------------------------------------


def cmd_run(args, load_controller) -> int:
    err = lambda text: print(f"hil run: {text}", file=sys.stderr, flush=True)  # noqa: E731
    try:
        if args.duration <= 0:
            raise InputError("--duration must be positive")
        try:
            ctrl = load_controller(args.controller)
        except InputError:
            raise
        except FileNotFoundError:
            raise InputError(f"{args.controller}: file not found") from None
        except (ValueError, KeyError, TypeError) as e:
            raise InputError(f"{args.controller}: {e.args[0] if e.args else e}") from None
        controller_doc = {}
        try:
            controller_doc = json.loads(Path(args.controller).read_text())
        except (OSError, ValueError):
            pass
        rig, rig_source = _rig_block(args, controller_doc if isinstance(controller_doc, dict) else {})
        trajectory = parse_trajectory(args.trajectory)
        ctrl_rate = getattr(ctrl, "rate_hz", None)
        rate = args.rate or ctrl_rate or 100.0
        config = RunConfig(
            rate_hz=rate,
            duration_s=args.duration,
            telemetry_timeout_s=None if args.telemetry_timeout_ms is None else args.telemetry_timeout_ms * 1e-3,
            spin_s=args.spin_us * 1e-6,
            home=None if args.home_twist_rev is None else (args.home_twist_rev * TWO_PI, 0.0),
            realtime=args.realtime,
            progress_s=0.0 if args.quiet else 5.0,
        )
        limits = _limits(args, ctrl, rate)
        if ctrl_rate and abs(rate - ctrl_rate) > 1e-9:
            err(f"warning: the controller was designed for {ctrl_rate:g} Hz; running it at {rate:g} Hz")
        output_file(args.log, keep=[args.controller, getattr(trajectory, "path", None)], log=True)
        with open(args.log, "a"):
            pass  # writable? (fails here, as bad input, rather than after the handshake)
    except (InputError, TrajectoryError, ValueError) as e:
        err(str(e))
        return 2
    except OSError as e:
        err(f"cannot write {args.log}: {e.strerror}")
        return 2

    nominal = {}
    params = (controller_doc.get("model") or {}).get("params") if isinstance(controller_doc, dict) else None
    if isinstance(params, dict):
        nominal = {k: params[k] for k in ("R", "L_a", "K_t", "K_b") if isinstance(params.get(k), (int, float))}
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    def open_log(info):
        simulated = "emulator" in info.firmware_id.lower() or "simavr" in info.firmware_id.lower()
        notes = (
            f"recorded by python -m tsa_jax.hil run from {info.firmware_id} on {args.port}"
            + (" (an emulated rig: no hardware)" if simulated else "")
            + f"; controller {getattr(ctrl, 'kind', type(ctrl).__name__)}; trajectory {args.trajectory}; "
            f"rig from {rig_source}"
        )
        meta = LogMeta(
            sample_rate_hz=rate,
            rig=rig,
            nominal=nominal,
            notes=notes,
            sensors=info.sensors(),
            extra={
                "hil": {
                    "firmware_id": info.firmware_id,
                    "simulated": simulated,
                    "protocol_version": info.version,
                    "port": args.port,
                    "controller": str(args.controller),
                    "controller_kind": getattr(ctrl, "kind", None),
                    "trajectory": args.trajectory,
                    "rate_hz": rate,
                    "started": started,
                    "limits": {
                        "theta_min_rad": limits.theta_min,
                        "theta_max_rad": limits.theta_max,
                        "f_max_N": limits.f_max,
                        "i_max_A": limits.i_max,
                    },
                }
            },
        )
        return RunLog(args.log, meta)

    stop = StopFlag()
    previous = {s: signal.signal(s, lambda signum, _f: stop.set(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if config.realtime:
            err(f"realtime: {try_realtime()}")
        try:
            link = SerialLink(args.port, args.baud)
        except LinkError as e:
            err(str(e))
            return 4
        result = run(link, ctrl, trajectory, limits, config, open_log, stop, None if args.quiet else lambda s: err(s))
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if args.summary is not None:
        args.summary.write_text(json.dumps(result.to_json(), indent=2) + "\n")
    tm = result.timing
    track = result.tracking
    line = (
        f"{result.message}: {result.samples} samples at {rate:g} Hz"
        + (f", tracking RMS {track['rms_mm']:.2f} mm, max {track['max_mm']:.2f} mm" if track else "")
        + (f"; jitter p99 {tm['jitter_p99_us']:.0f} us, overruns {tm['overruns']}" if "jitter_p99_us" in tm else "")
        + f"; log {args.log}"
    )
    if result.reason == "completed":
        print(f"hil run: {line}")
        return 0
    err(f"stopped: {line}")
    if result.reason == "interrupted":
        return 128 + (stop.signal or signal.SIGINT)
    return EXIT[result.reason]


def cmd_info(args) -> int:
    try:
        link = SerialLink(args.port, args.baud)
    except LinkError as e:
        print(f"hil info: {e}", file=sys.stderr)
        return 4
    try:
        info = DeviceSession(link).handshake()
    except LinkError as e:
        print(f"hil info: {e}", file=sys.stderr)
        return 4
    finally:
        link.close()
    print(json.dumps(info.__dict__, indent=2))
    return 0


def main(argv=None, load_controller=None) -> int:
    """`load_controller(path) -> controller` replaces `tsa_jax.hil.controllers`'s
    (tests drive the CLI with a test double this way)."""
    args = parser().parse_args(argv)
    if args.command == "info":
        return cmd_info(args)
    return cmd_run(args, load_controller or default_load_controller)


if __name__ == "__main__":
    sys.exit(main())
