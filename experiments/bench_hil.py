"""Benchmark of the host's real-time loop against the rig emulator (no hardware).

    python experiments/bench_hil.py [--duration 60] [--rates 100 500 1000] [--controller C.json] [--realtime]

For each rate: a fresh `python -m hil.emulator` (1 Mbaud, the example rig at a
12-revolution pretwist), then `tsa_jax.hil.runtime.run` for `--duration`
seconds tracking a slow sine, and the loop's timing: jitter (|tick start -
schedule|: p50, p99, max), period error, missed deadlines (ticks whose work
overran into the next), skipped ticks, ticks without telemetry, SAMPLE ->
TELEMETRY round trip, the controller's step time, and the gaps between the
commands the device received (how often a 50 ms watchdog would have tripped:
the emulator runs with a 1 s one here, so that a trip does not cut the run). The controller is
`--controller` (through tsa_jax.hil.controllers) or, without one, a PD loop on
twist defined here (to exercise the loop, not to control well).

Targets on this machine: at 500 Hz, p99 jitter <= 200 us and no missed
deadline, in every 500 Hz run (`--rates 500 500 500` repeats one). The
machine is a shared 2-vCPU VM: the load and the CPU time stolen by the
hypervisor during each run are recorded next to the figures. With
--realtime the host loop (SCHED_FIFO 50) and the emulator (40) run at real-time
priority, as a rig's host would and as a device on its own CPU does. Writes
experiments/results/bench_hil.json (bench_hil_realtime.json with --realtime).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsa_jax.hil.link import SerialLink  # noqa: E402
from tsa_jax.hil.logger import RunLog  # noqa: E402
from tsa_jax.hil.runtime import RunConfig, run, try_realtime  # noqa: E402
from tsa_jax.hil.safety import HostLimits  # noqa: E402
from tsa_jax.hil.trajectory import Sine  # noqa: E402
from tsa_jax.logs import LogMeta, read_log  # noqa: E402

TWO_PI = 2 * math.pi
TARGET_RATE, TARGET_P99_US = 500, 200.0


class BenchPD:
    """PD on twist towards the twist that the rigid kinematics give for x_ref,
    with back-EMF feedforward (nominal values). Only here to exercise the loop."""

    kind = "bench-pd"

    def __init__(self, rate_hz, r=8e-4, l0=0.5, K_b=0.0611, kp=3.0, kd=0.05):
        self.rate_hz, self.r, self.l0, self.K_b, self.kp, self.kd = rate_hz, r, l0, K_b, kp, kd
        self.limits = {"supply_v": 8.0, "theta_min_rad": 2 * TWO_PI, "theta_max_rad": 38 * TWO_PI,
                       "f_max_N": 60.0, "i_max_A": 2.0}  # fmt: skip

    def reset(self, meas):
        self._prev, self._t, self._w = meas["theta"], meas["t"], 0.0

    def step(self, meas, ref):
        theta, dt = meas["theta"], meas["t"] - self._t
        if dt > 0:
            self._w = 0.7 * self._w + 0.3 * (theta - self._prev) / dt
        self._prev, self._t = theta, meas["t"]
        q = theta * self.r
        J = max(theta * self.r * self.r / math.sqrt(max(self.l0**2 - q * q, 1e-6)), 1e-6)
        w_ref = ref["dx"] / J
        u = self.K_b * w_ref + self.kp * (ref["x"] - meas["x"]) / J + self.kd * (w_ref - self._w)
        return max(-8.0, min(8.0, u))


def steal_fraction() -> tuple[int, int]:
    """(steal, total) jiffies over all CPUs since boot (/proc/stat)."""
    with open("/proc/stat") as fh:
        fields = [int(v) for v in fh.readline().split()[1:]]
    return fields[7], sum(fields[:8])


def start_emulator(baud: int, realtime: bool, events: Path):
    # A 1 s watchdog: a trip would end the run early; the gaps between commands
    # that a 50 ms watchdog would not have tolerated are counted instead.
    cmd = [sys.executable, "-m", "hil.emulator", "--pretwist-rev", "12", "--baud", str(baud),
           "--duration", "900", "--watchdog-ms", "1000", "--events", str(events)]  # fmt: skip
    proc = subprocess.Popen(
        cmd + (["--realtime"] if realtime else []),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    port = proc.stdout.readline().strip()
    if not port.startswith("/dev/"):
        raise RuntimeError(f"the emulator did not start: {proc.stderr.read()}")
    return proc, port


def longest_run(flags: np.ndarray) -> int:
    """The most consecutive True entries of `flags`."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(np.int8), [0]])))
    return int(np.max(edges[1::2] - edges[::2])) if edges.size else 0


def bench_one(rate: float, duration: float, baud: int, controller_path, realtime: bool, out_dir: Path) -> dict:
    if controller_path:
        from tsa_jax.hil.controllers import load_controller

        ctrl = load_controller(controller_path)
        name = f"{ctrl.kind} ({controller_path})"
    else:
        ctrl, name = BenchPD(rate), "bench PD (tsa_jax.hil.controllers not used)"
    log_path = out_dir / f"bench_hil_{int(rate)}hz_{baud}.csv"
    events = log_path.with_suffix(".events.jsonl")
    proc, port = start_emulator(baud, realtime, events)
    try:
        limits = HostLimits.from_controller(ctrl.limits, max_missing=10**9)  # count misses, never stop on them
        config = RunConfig(rate_hz=rate, duration_s=duration, progress_s=0.0, realtime=realtime)
        s0, load0, t0 = steal_fraction(), os.getloadavg(), time.time()
        result = run(
            SerialLink(port, baud),
            ctrl,
            Sine(0.003, 6.0),
            limits,
            config,
            lambda info: RunLog(
                log_path,
                LogMeta(sample_rate_hz=rate, sensors=info.sensors(), notes="bench_hil: emulated rig (no hardware)"),
            ),  # fmt: skip
        )
        s1, load1 = steal_fraction(), os.getloadavg()
    finally:
        proc.terminate()
        proc.wait(10)
    cmd_t = np.array([e["t"] for e in map(json.loads, events.read_text().splitlines()) if e["event"] == "command"])
    gaps = np.diff(cmd_t) * 1e3 if cmd_t.size > 1 else np.zeros(1)
    log = read_log(log_path)
    ok = log.extra["tlm_ok"] == 1
    rtt = log.extra["rtt_us"][ok]
    ctrl_us = log.extra["ctrl_us"][ok]
    tm = result.timing
    row = {
        "rate_hz": rate,
        "baud": baud,
        "duration_s": duration,
        "ended": result.reason,
        "message": result.message,
        "ticks": tm.get("ticks"),
        "missed_deadlines": tm.get("overruns"),
        "skipped_ticks": tm.get("skipped"),
        "ticks_without_telemetry": int((~ok).sum()),
        # `hil run` stops after --max-missing of these in a row (by default 50 ms of ticks)
        "longest_run_without_telemetry": longest_run(~ok),
        "jitter_us": {k: tm.get(f"jitter_{k}_us") for k in ("p50", "p99", "max")},
        "period_error_us": {k: tm.get(f"period_err_{k}_us") for k in ("p50", "p99", "max")},
        "command_gaps_ms": {"max": float(gaps.max()), "over_50ms": int((gaps > 50).sum())},
        "rtt_us": {"p50": float(np.percentile(rtt, 50)), "p99": float(np.percentile(rtt, 99))} if rtt.size else {},
        "controller": name,
        "controller_step_us": {
            "p50": float(np.percentile(ctrl_us, 50)),
            "p99": float(np.percentile(ctrl_us, 99)),
        }
        if ctrl_us.size
        else {},
        "tracking": result.tracking,
        "machine": {
            "loadavg_before": load0,
            "loadavg_after": load1,
            "steal_fraction": (s1[0] - s0[0]) / max(1, s1[1] - s0[1]),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(t0)),
        },
    }
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per rate (default 60)")
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0, 1000.0])
    p.add_argument("--baud", type=int, default=1_000_000, help="emulated UART rate (default 1e6)")
    p.add_argument("--extra-1khz-baud", type=int, default=2_000_000,
                   help="also run 1 kHz at this baud (ATmega328P maximum 2e6; 0: no)")  # fmt: skip
    p.add_argument("--controller", help="controller.json to time (needs tsa_jax.hil.controllers)")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO for the host loop and the emulator")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        help="JSON to write (default experiments/results/bench_hil.json; bench_hil_realtime.json with --realtime)",
    )
    p.add_argument("--keep-logs", type=Path, help="keep the runs' logs in this folder (default: a temporary one)")
    args = p.parse_args(argv)
    if args.output is None:
        name = "bench_hil_realtime.json" if args.realtime else "bench_hil.json"
        args.output = ROOT / "experiments" / "results" / name
    args.output.parent.mkdir(parents=True, exist_ok=True)
    runs_dir = args.keep_logs or Path(tempfile.mkdtemp(prefix="bench_hil_"))
    runs_dir.mkdir(parents=True, exist_ok=True)
    rt = try_realtime() if args.realtime else "not requested"
    plan = [(r, args.baud) for r in args.rates]
    if args.extra_1khz_baud and 1000.0 in args.rates:
        plan.append((1000.0, args.extra_1khz_baud))
    rows = []
    for rate, baud in plan:
        print(f"bench_hil: {rate:g} Hz at {baud} baud for {args.duration:g} s ...", flush=True)
        rows.append(bench_one(rate, args.duration, baud, args.controller, args.realtime, runs_dir))
    # every run at the target rate (`--rates 500 500 500` repeats it) is judged
    judged = [
        r["jitter_us"]["p99"] <= TARGET_P99_US and r["missed_deadlines"] == 0
        for r in rows
        if r["rate_hz"] == TARGET_RATE and r["baud"] == args.baud and r["jitter_us"]["p99"] is not None
    ]
    met = all(judged) if judged else None
    doc = {
        "what": "host loop timing against the rig emulator (python -m hil.emulator): an emulated rig, no hardware",
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "realtime": rt,
        "target": {
            "rate_hz": TARGET_RATE,
            "jitter_p99_us_max": TARGET_P99_US,
            "missed_deadlines": 0,
            "met": met,
            "runs_met": f"{sum(judged)} of {len(judged)}",
        },
        "runs": rows,
    }
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    print(
        "\nrate    baud     ended      jitter p50/p99/max [us]   missed  skipped  no-tlm (run)  rtt p50/p99 [us]"
        "  ctrl p50 [us]  gaps>50ms  steal"
    )
    for r in rows:
        j, rt_ = r["jitter_us"], r["rtt_us"]
        print(
            f"{r['rate_hz']:5.0f}  {r['baud']:8d}  {r['ended']:9s}"
            f"  {j['p50']:6.1f} / {j['p99']:7.1f} / {j['max']:8.1f}"
            f"   {r['missed_deadlines']:6d}  {r['skipped_ticks']:7d}  {r['ticks_without_telemetry']:6d}"
            f" ({r['longest_run_without_telemetry']:3d})"
            f"   {rt_.get('p50', float('nan')):6.0f} / {rt_.get('p99', float('nan')):6.0f}"
            f"    {r['controller_step_us'].get('p50', float('nan')):7.1f}"
            f"   {r['command_gaps_ms']['over_50ms']:8d}"
            f"   {100 * r['machine']['steal_fraction']:4.1f} %"
        )
    verdict = {True: "met", False: "NOT met", None: "not measured"}[met]
    if len(judged) > 1:
        verdict += f" (in {sum(judged)} of {len(judged)} runs)"
    print(f"\ntarget at {TARGET_RATE} Hz (p99 jitter <= {TARGET_P99_US:g} us, no missed deadline): {verdict}")
    print(f"(emulated rig, no hardware; wrote {args.output})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
