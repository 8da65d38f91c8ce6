"""Closing the loop on an emulated rig (no hardware): collect, identify, tune, run again.

    python experiments/closed_loop.py [--effect deadzone:u_dz=0.6] [--collect-s 60] [--track-s 24]

1. A rig: `python -m hil.emulator` with one catalogue effect that nothing
   downstream is told about (the concealed effect).
2. A data-collection session through the host (`python -m tsa_jax.hil run`'s
   code path, with a collection controller defined here: PD on the load
   position along a multisine reference, plus a voltage dither), logged as
   tsa-log/1.
3. `python -m identification fit` and `diagnose` on that log, then `fit
   --effects` with the effects diagnose named, as a user would.
4. `python -m tsa_jax.tune` twice: on the datasheet (nominal) parameters, the
   "before", and on the fitted ones (with the named effects), the "after".
5. Both controllers through the host on fresh emulators of the same rig,
   tracking the same sine; tracking error before and after, and whether
   diagnose named the concealed effect.

Steps whose tools are not installed are reported as not run (and the steps that
need them are skipped). Writes experiments/results/closed_loop.json and keeps
the logs, parameters, controllers and reports in experiments/results/closed_loop/.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.emulator import RigModel  # noqa: E402
from hil.emulator.__main__ import DEFAULT_RIG  # noqa: E402
from tsa_jax._cli import effect_arg  # noqa: E402
from tsa_jax._effects import effects_from_public  # noqa: E402
from tsa_jax.hil.__main__ import main as hil_main  # noqa: E402
from tsa_jax.logs import read_log  # noqa: E402
from tsa_jax.numpy_plant import NOMINAL, NumpyTSA  # noqa: E402
from tsa_jax.paramsfile import to_document  # noqa: E402

TWO_PI = 2 * math.pi
PRETWIST_REV = 5.0


class CollectionPD:
    """Data-collection controller: PD on x through the rigid kinematics (nominal
    radius and length), back-EMF feedforward, and a random voltage dither that
    excites the electrical and friction dynamics. Not a tuned controller."""

    kind = "collection-pd"

    def __init__(self, rate_hz=100.0, seed=0, dither_v=0.3, kp=3.0, kd=0.05, r=8e-4, l0=0.5, K_b=0.0611):
        self.rate_hz, self.kp, self.kd, self.r, self.l0, self.K_b = rate_hz, kp, kd, r, l0, K_b
        self.dither_v = dither_v
        self.rng = np.random.default_rng(seed)
        self.limits = {"supply_v": 8.0, "theta_min_rad": 2 * TWO_PI, "theta_max_rad": 36 * TWO_PI,
                       "f_max_N": 60.0, "i_max_A": 2.0}  # fmt: skip

    def reset(self, meas):
        self._prev, self._t, self._w = meas["theta"], meas["t"], 0.0

    def step(self, meas, ref):
        theta, dt = meas["theta"], meas["t"] - self._t
        if dt > 0:
            self._w = 0.7 * self._w + 0.3 * (theta - self._prev) / dt
        self._prev, self._t = theta, meas["t"]
        q = theta * self.r
        J = max(theta * self.r * self.r / math.sqrt(max(self.l0**2 - q * q, 1e-6)), 2e-5)
        w_ref = ref["dx"] / J
        u = self.K_b * w_ref + self.kp * (ref["x"] - meas["x"]) / J + self.kd * (w_ref - self._w)
        if meas["t"] > 2.0:
            u += self.dither_v * self.rng.standard_normal()
        return max(-8.0, min(8.0, u))


def multisine_reference(path: Path, duration: float, seed: int, stroke: float, hold: float = 2.0) -> Path:
    """x_ref(t): a rest of `hold` s, then a random-phase multisine (0.05-0.8 Hz,
    amplitudes falling as 1/f) faded in over 3 s, spanning [0, stroke] above the
    start (relative), slow enough for the rig."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 0.01)
    f = np.geomspace(0.05, 0.8, 7) * rng.uniform(0.9, 1.1, 7)
    a = (1.0 / f) * rng.uniform(0.5, 1.0, 7)
    ph = rng.uniform(0, TWO_PI, 7)
    s = (a[:, None] * np.sin(TWO_PI * f[:, None] * t[None] + ph[:, None])).sum(0)
    s = (s - s.min()) / (s.max() - s.min())
    tau = np.clip((t - hold) / 3.0, 0.0, 1.0)
    env = tau * tau * (3 - 2 * tau)
    x = env * stroke * s
    with open(path, "w") as fh:
        fh.write("t_s,x_ref_m\n")
        for tk, xk in zip(t, x, strict=True):
            fh.write(f"{tk:.4f},{xk:.9f}\n")
    return path


class Emulator:
    def __init__(self, effect_args: list[str], seed: int, events: Path):
        cmd = [sys.executable, "-m", "hil.emulator", "--pretwist-rev", str(PRETWIST_REV), "--seed", str(seed),
               "--events", str(events), "--duration", "3600", "--watchdog-ms", "500"]  # fmt: skip
        for e in effect_args:
            cmd += ["--effect", e]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self.port = self.proc.stdout.readline().strip()
        if not self.port.startswith("/dev/"):
            raise RuntimeError(f"emulator did not start: {self.proc.stderr.read()}")

    def close(self):
        self.proc.terminate()
        self.proc.wait(10)


def host_run(emu: Emulator, controller, log: Path, trajectory: str, duration: float, loader=None) -> dict:
    """One session through the host's command line code; returns its summary."""
    summary = log.with_suffix(".summary.json")
    argv = ["run", "--port", emu.port, "--controller", str(controller), "--trajectory", trajectory,
            "--duration", str(duration), "--log", str(log), "--summary", str(summary), "--max-missing", "25",
            "--rig", str(controller if loader is None else log.parent / "nominal.json")]  # fmt: skip
    code = hil_main(argv, load_controller=loader)
    res = json.loads(summary.read_text()) if summary.exists() else {}
    res["exit_status"] = code
    return res


def have(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def tool(argv: list[str], timeout: float) -> tuple[int, str]:
    t0 = time.time()
    p = subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    tail = (p.stderr.strip().splitlines() or [""])[-1]
    print(f"  $ python {' '.join(argv)}  -> exit {p.returncode} in {time.time() - t0:.0f} s {tail}", flush=True)
    return p.returncode, tail


def relative_errors(doc: dict, truth: dict, effect: str, values: dict) -> dict:
    """(fitted - true) / true of a params file's parameters, and of the concealed
    effect's public parameters where the file has that effect."""
    out = {k: (v - truth[k]) / truth[k] for k, v in doc.get("params", {}).items() if truth.get(k)}
    fitted = (doc.get("effects") or {}).get(effect) or {}
    out.update({f"{effect}.{k}": (fitted[k] - v) / v for k, v in values.items() if v and k in fitted})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--effect", default="deadzone:u_dz=0.6", help="the concealed effect (NAME[:k=v,...])")
    ap.add_argument("--collect-s", type=float, default=60.0, help="data-collection session length (default 60)")
    ap.add_argument("--track-s", type=float, default=24.0, help="each tracking run (default 24: two periods)")
    ap.add_argument("--amplitude-mm", type=float, default=5.0,
                    help="tracking sine amplitude A (x0 + A (1 - cos), default 5 mm)")  # fmt: skip
    ap.add_argument("--period", type=float, default=12.0, help="tracking sine period (default 12 s)")
    ap.add_argument("--kind", default="arc", help="controller kind for tune (default arc)")
    ap.add_argument("--tune-extra", default="", help="more arguments for tune, e.g. '--candidates 64 --plants 2'")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--tool-timeout", type=float, default=1800.0, help="seconds allowed per fit/diagnose/tune")
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "experiments" / "results" / "closed_loop.json")
    args = ap.parse_args(argv)
    name, values = effect_arg(args.effect)
    work = args.output.with_suffix("")
    work.mkdir(parents=True, exist_ok=True)
    steps: dict[str, dict] = {}
    out = {
        "what": "closed loop on an emulated rig (python -m hil.emulator): no hardware",
        "concealed_effect": {name: values},
        "steps": steps,
    }
    truth = RigModel(effects_from_public({name: values}), DEFAULT_RIG, pretwist_rev=PRETWIST_REV).values
    truth = {**NOMINAL, **truth}  # the emulator's true values (p0 from its rest state)

    # What the user knows before identification: datasheet values, the rig's geometry.
    rig = DEFAULT_RIG
    plant = NumpyTSA.from_rig({}, rig)
    F0 = rig.load_mass_kg * rig.g_m_per_s2 + rig.spring_k_n_per_m * (0.0 - rig.spring_free_x_m)
    p0 = float(plant.equilibrium_length(PRETWIST_REV * TWO_PI, F0))
    nominal = to_document({**NOMINAL, "p0": p0}, [], rig=rig.to_dict(), notes="datasheet values, before identification")
    (work / "nominal.json").write_text(json.dumps(nominal, indent=2) + "\n")

    # 2. Data collection through the host.
    print(f"closed_loop: emulated rig with a concealed effect; collecting {args.collect_s:g} s ...", flush=True)
    ref = multisine_reference(work / "collect_ref.csv", args.collect_s, args.seed, stroke=0.012)
    emu = Emulator([args.effect], args.seed, work / "collect_events.jsonl")
    try:
        collect_log = work / "collect.csv"
        res = host_run(emu, work / "nominal.json", collect_log, f"csv:{ref},relative=1", args.collect_s,
                       loader=lambda _p: CollectionPD(seed=args.seed))  # fmt: skip
    finally:
        emu.close()
    log = read_log(collect_log)
    steps["collect"] = {
        "status": "ran" if res["exit_status"] == 0 else "failed",
        "exit_status": res["exit_status"],
        "message": res.get("message"),
        "samples": len(log),
        "log": str(collect_log),
        "x_span_mm": 1e3 * float(log.x.max() - log.x.min()),
        "twist_span_rev": [float(log.theta.min() / TWO_PI), float(log.theta.max() / TWO_PI)],
        "ticks_without_telemetry": int((log.extra["tlm_ok"] == 0).sum()),
        "timing": res.get("timing"),
    }
    print(f"  collected {len(log)} samples (exit {res['exit_status']}): {res.get('message')}", flush=True)

    # 3. Identification.
    params_path, report_path = work / "params.json", work / "report.json"
    if have("identification.__main__"):
        code, tail = tool(["-m", "identification", "fit", str(collect_log), "-o", str(params_path)], args.tool_timeout)
        steps["fit"] = {"status": "ran" if code == 0 else "failed", "exit_status": code, "last_line": tail}
        if code == 0:
            steps["fit"]["relative_error"] = relative_errors(json.loads(params_path.read_text()), truth, name, values)
        code, tail = tool(
            ["-m", "identification", "diagnose", str(collect_log), "-o", str(report_path)], args.tool_timeout
        )
        steps["diagnose"] = {
            "status": "ran" if code == 0 else "failed",
            "exit_status": code,
            "last_line": tail,
        }
        if code == 0:
            report = json.loads(report_path.read_text())
            final = (report.get("final") or {}).get("effects") or []
            accepted = [f.get("effect") for f in report.get("findings", []) if f.get("accepted")]
            steps["diagnose"].update(
                final_effects=final,
                accepted=accepted,
                named_the_concealed_effect=name in final or name in accepted,
                summary=report.get("summary"),
            )
            if final:  # as a user would: the rig refitted with what diagnose named, for the tuning
                refit_path = work / "params_effects.json"
                code, tail = tool(
                    ["-m", "identification", "fit", str(collect_log), "--effects", ",".join(final),
                     "-o", str(refit_path)],
                    args.tool_timeout,
                )  # fmt: skip
                steps["fit_effects"] = {
                    "status": "ran" if code == 0 else "failed",
                    "exit_status": code,
                    "effects": final,
                    "last_line": tail,
                }
                if code == 0:
                    refitted = json.loads(refit_path.read_text())
                    steps["fit_effects"]["relative_error"] = relative_errors(refitted, truth, name, values)
                    params_path = refit_path
    else:
        for s in ("fit", "diagnose"):
            steps[s] = {"status": "not run: python -m identification is not installed in this checkout"}

    # 4. Tuning, before (datasheet) and after (fitted, with the effects diagnose named).
    controllers = {}
    tune_args = ["--kind", args.kind, "--shape", "sine", "--amplitude-mm", str(args.amplitude_mm),
                 "--period", str(args.period), "--quiet", *args.tune_extra.split()]  # fmt: skip
    if have("tsa_jax.tune"):
        for label, params in (("before", work / "nominal.json"), ("after", params_path)):
            if not params.exists():
                steps[f"tune_{label}"] = {"status": f"not run: no {params.name} (fit did not run)"}
                continue
            out_path = work / f"controller_{label}.json"
            code, tail = tool(
                ["-m", "tsa_jax.tune", "--params", str(params), "-o", str(out_path), *tune_args],
                args.tool_timeout,
            )
            steps[f"tune_{label}"] = {
                "status": "ran" if code == 0 else "failed",
                "exit_status": code,
                "params": params.name,
                "last_line": tail,
            }
            if code == 0:
                controllers[label] = out_path
    else:
        for label in ("before", "after"):
            steps[f"tune_{label}"] = {"status": "not run: python -m tsa_jax.tune is not installed in this checkout"}

    # 5. Tracking through the host, each controller on a fresh emulator of the same rig.
    traj = f"sine:amp={args.amplitude_mm / 1000:g},period={args.period:g},hold=1"  # as tune's: 2 A peak to peak
    tracking = {}
    for label in ("before", "after"):
        if label not in controllers:
            steps[f"track_{label}"] = {"status": "not run: no controller"}
            continue
        emu = Emulator([args.effect], args.seed + 1, work / f"track_{label}_events.jsonl")
        try:
            res = host_run(emu, controllers[label], work / f"track_{label}.csv", traj, args.track_s)
        finally:
            emu.close()
        steps[f"track_{label}"] = {
            "status": "ran" if res["exit_status"] == 0 else "failed",
            "exit_status": res["exit_status"],
            "message": res.get("message"),
            "tracking": res.get("tracking"),
        }
        tracking[label] = res.get("tracking")
    out["tracking"] = {"trajectory": traj, **tracking}
    out["diagnose_named_the_concealed_effect"] = steps.get("diagnose", {}).get("named_the_concealed_effect")

    args.output.write_text(json.dumps(out, indent=2, default=str) + "\n")
    print("\nclosed_loop (emulated rig, no hardware):")
    for k, v in steps.items():
        print(f"  {k:13s} {v['status']}" + (f": {v['message']}" if v.get("message") else ""))
    for label, tr in tracking.items():
        if tr:
            print(f"  tracking {label:6s} RMS {tr['rms_mm']:.3f} mm, max {tr['max_mm']:.3f} mm")
    named = out["diagnose_named_the_concealed_effect"]
    print(f"  concealed effect {name}: diagnose named it: {'not run' if named is None else named}")
    print(f"  wrote {args.output}")
    return 0 if steps["collect"]["status"] == "ran" else 1


if __name__ == "__main__":
    sys.exit(main())
