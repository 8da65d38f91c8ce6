"""The host runtime's parts: trajectories, safety, the loop clock, the run log,
the command line's input errors, and the no-JAX boundary."""

import importlib.util
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tsa_jax.hil import protocol as P
from tsa_jax.hil.clock import Ticker
from tsa_jax.hil.logger import COLUMNS, RunLog
from tsa_jax.hil.safety import HostLimits, MissingTelemetry, SafetyMonitor, SafetyStop
from tsa_jax.hil.session import Measurement
from tsa_jax.hil.trajectory import (
    CsvReference,
    Sine,
    Trajectory,
    TrajectoryError,
    Trapezoid,
    parse_trajectory,
)
from tsa_jax.logs import LogMeta, read_log

ROOT = Path(__file__).resolve().parents[1]
TWO_PI = 2 * math.pi

# --- trajectories ------------------------------------------------------------------


def numeric_derivative(traj: Trajectory, t, h=1e-5, k=0):
    return (traj(t + h)[k] - traj(t - h)[k]) / (2 * h)


def test_sine_default_starts_at_rest_and_rises():
    s = parse_trajectory("sine:amp=0.01,period=4")
    assert isinstance(s, Sine) and s.hold == 1.0
    s.start(0.002)
    assert s(0.0) == (0.002, 0.0, 0.0)
    assert s(1.0)[0] == pytest.approx(0.002) and s(1.0)[1] == pytest.approx(0.0, abs=1e-12)
    assert s(3.0)[0] == pytest.approx(0.022)  # half a period after the hold: x0 + 2A
    for t in (1.3, 2.1, 3.7):
        assert s(t)[1] == pytest.approx(numeric_derivative(s, t), rel=1e-6)
        assert s(t)[2] == pytest.approx(numeric_derivative(s, t, k=1), rel=1e-5)


def test_sine_offset_phase_hold():
    s = parse_trajectory("sine:amp=0.02,period=10,offset=0,phase=0,hold=0")
    s.start(0.0)
    assert s(2.5)[0] == pytest.approx(0.02)


def test_trapezoid_sharp_corners():
    tr = parse_trajectory("trapezoid:amp=0.01,period=8,blend=0,hold=0")
    assert isinstance(tr, Trapezoid) and tr.ramp == 2.0
    tr.start(0.0)
    assert tr(1.0) == pytest.approx((0.005, 0.005, 0.0))
    assert tr(3.0) == pytest.approx((0.01, 0.0, 0.0))
    assert tr(5.0) == pytest.approx((0.005, -0.005, 0.0))
    assert tr(7.0) == pytest.approx((0.0, 0.0, 0.0))
    assert tr(9.0)[0] == pytest.approx(0.005)  # periodic


def test_trapezoid_blended_is_smooth_and_consistent():
    tr = parse_trajectory("trapezoid:amp=0.01,period=8,hold=0.5")
    assert tr.blend == 0.5
    tr.start(0.001)
    ts = np.linspace(0.0, 17.0, 3401)
    xs = np.array([tr(t) for t in ts])
    assert xs[:, 0].min() == pytest.approx(0.001) and xs[:, 0].max() == pytest.approx(0.011)
    assert np.abs(np.diff(xs[:, 1])).max() < 2e-4  # continuous speed (a sharp corner jumps 6.7e-3)
    for t in (0.7, 1.1, 2.3, 4.6, 4.9, 6.0, 8.8):
        assert tr(t)[1] == pytest.approx(numeric_derivative(tr, t), abs=1e-7)
        assert tr(t)[2] == pytest.approx(numeric_derivative(tr, t, k=1), abs=1e-5)


def test_csv_reference(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text("t_s,x_ref_m\n0,0.001\n1,0.003\n2,0.002\n")
    ref = parse_trajectory(f"csv:{path}")
    assert isinstance(ref, CsvReference) and ref.duration == 2.0
    ref.start(0.5)
    assert ref(0.5)[0] == pytest.approx(0.002)  # absolute coordinates
    assert ref(5.0) == (0.002, 0.0, 0.0)  # held at the end
    rel = parse_trajectory(f"csv:{path},relative=1,hold=1")
    rel.start(0.5)
    assert rel(0.0)[0] == pytest.approx(0.5)
    assert rel(2.0)[0] == pytest.approx(0.502)


@pytest.mark.parametrize(
    "spec,needle",
    [
        ("circle:r=1", "unknown trajectory"),
        ("sine:amp=0.01", "needs period"),
        ("sine:amp=0.01,period=0", "period must be positive"),
        ("sine:amp=x,period=1", "not a number"),
        ("sine:amp=0.01,period=1,speed=2", "sine takes"),
        ("trapezoid:amp=0.01,period=4,ramp=3", "ramp must be"),
        ("trapezoid:amp=0.01,period=4,ramp=1,blend=0.6", "blend must be"),
        ("csv:", "needs a path"),
        ("csv:/nonexistent/ref.csv", "No such file"),
    ],
)
def test_trajectory_errors(spec, needle):
    with pytest.raises(TrajectoryError, match=needle):
        parse_trajectory(spec)


def test_csv_reference_rejects_bad_files(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m\n0,1\n1,2\n")
    with pytest.raises(TrajectoryError, match="x_ref_m"):
        parse_trajectory(f"csv:{bad}")
    bad.write_text("t_s,x_ref_m\n0,1\n0,2\n")
    with pytest.raises(TrajectoryError, match="increase"):
        parse_trajectory(f"csv:{bad}")


# --- safety ------------------------------------------------------------------------

LIMITS = {"supply_v": 12.0, "theta_min_rad": 10.0, "theta_max_rad": 200.0, "f_max_N": 50.0, "i_max_A": 1.0}


def meas(theta=100.0, i=0.1, f=20.0, status=int(P.Status.ARMED | P.Status.HANDSHAKE)):
    return Measurement(theta, i, 0.0, f, 0.0, 0.0, status, 0, 0)


def test_limits_from_controller_mapping_object_and_overrides():
    a = HostLimits.from_controller(LIMITS)
    assert (a.theta_min, a.theta_max, a.f_max, a.i_max, a.supply_v) == (10.0, 200.0, 50.0, 1.0, 12.0)

    class Lim:
        supply_v, theta_min_rad, theta_max_rad, f_max_N, i_max_A = 24.0, 0.0, 100.0, 30.0, 2.0

    b = HostLimits.from_controller(Lim(), theta_max=150.0, max_missing=9)
    assert (b.theta_max, b.supply_v, b.max_missing) == (150.0, 24.0, 9)
    with pytest.raises(ValueError, match="no f_max_N limit"):
        HostLimits.from_controller({"theta_min_rad": 0, "theta_max_rad": 1, "i_max_A": 1})
    with pytest.raises(ValueError, match="0 <= min < max"):
        HostLimits.from_controller(LIMITS, theta_min=-1.0)


@pytest.mark.parametrize(
    "m,needle",
    [
        (meas(theta=201.0), "above the limit"),
        (meas(theta=9.0), "below the limit"),
        (meas(f=51.0), "force 51.00 N above"),
        (meas(status=int(P.Status.HANDSHAKE | P.Status.FAULT_WATCHDOG)), "FAULT_WATCHDOG"),
        (meas(status=int(P.Status.HANDSHAKE)), "disarmed itself"),
    ],
)
def test_monitor_stops(m, needle):
    mon = SafetyMonitor(HostLimits.from_controller(LIMITS))
    mon.check(meas(), 0.0)
    with pytest.raises(SafetyStop, match=needle):
        mon.check(m, 1.0)


def test_monitor_current_debounce_and_missing_telemetry():
    mon = SafetyMonitor(HostLimits.from_controller(LIMITS, max_missing=3))
    mon.check(meas(i=1.5), 0)
    mon.check(meas(i=-1.5), 0)
    mon.check(meas(i=0.2), 0)  # resets
    mon.check(meas(i=1.5), 0)
    mon.check(meas(i=1.5), 0)
    with pytest.raises(SafetyStop, match="current"):
        mon.check(meas(i=1.5), 0)
    mon.telemetry(False, 0.0, 0.01)
    mon.telemetry(False, 0.01, 0.01)
    mon.telemetry(True, 0.02, 0.01)
    mon.telemetry(False, 0.03, 0.01)
    mon.telemetry(False, 0.04, 0.01)
    with pytest.raises(MissingTelemetry, match="3 consecutive ticks"):
        mon.telemetry(False, 0.05, 0.01)


# --- the clock -----------------------------------------------------------------------


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_ticker_schedule_overruns_and_skips():
    c = FakeClock()
    tk = Ticker(0.01, spin_s=0.0, clock=c, sleep=c.sleep)
    tk.start()
    a = tk.wait()
    assert (a.k, a.t_sched, a.late) == (0, 0.0, 0.0)
    c.t += 0.004  # work well inside the period
    b = tk.wait()
    assert (b.k, b.t_sched) == (1, 0.01) and b.late == pytest.approx(0.0)
    c.t += 0.013  # overran into tick 2 (due at 0.02), by 3 ms
    d = tk.wait()
    assert tk.overruns == 1 and d.k == 2 and d.late == pytest.approx(0.003)
    c.t += 0.03  # stalled past ticks 3 and 4
    e = tk.wait()
    assert tk.skipped == 2 and e.k == 5 and tk.overruns == 2
    st = tk.stats()
    assert st["ticks"] == 4 and st["overruns"] == 2 and st["skipped"] == 2
    assert st["jitter_max_us"] == pytest.approx(3000.0)


def test_ticker_real_clock_keeps_the_grid():
    tk = Ticker(0.005, spin_s=2e-4)
    tk.start()
    ticks = [tk.wait() for _ in range(20)]
    # a loaded machine may skip ticks, but never leaves the grid
    ks = [t.k for t in ticks]
    assert ks[0] == 0 and all(b > a for a, b in zip(ks, ks[1:], strict=False)) and ks[-1] == 19 + tk.skipped
    assert all(t.t_sched == pytest.approx(0.005 * t.k, abs=1e-12) for t in ticks)
    assert all(t.t_wake >= t.t_sched for t in ticks)


# --- the run log ---------------------------------------------------------------------


def row(k):
    return [k * 0.01, 0.1, 0.002, 31.4, 1e-4, 13.9, 1e-3] + [float(k)] * (len(COLUMNS) - 7)


def test_run_log_is_tsa_log_and_readable_mid_run(tmp_path):
    path = tmp_path / "run.csv"
    log = RunLog(path, LogMeta(sample_rate_hz=100.0, notes="test"), flush_s=0.1)
    for k in range(50):
        log.write(row(k))
    time.sleep(0.12)
    log.write(row(50))  # the first write after 100 ms hands the rows to the OS
    mid = read_log(path)  # while still open
    assert len(mid) == 51
    for k in range(51, 4000):
        log.write(row(k))  # ~1 MB: more than the default 8 kB buffer holds
    text = path.read_bytes()
    assert text.endswith(b"\n")  # only whole rows on disk, at any moment
    log.finish({"reason": "completed"})
    full = read_log(path)
    assert len(full) == 4000 and set(COLUMNS) - {
        "t_s",
        "u_V",
        "i_A",
        "theta_rad",
        "x_m",
        "f_N",
        "x_ref_m",
    } <= set(full.extra)
    side = json.loads(path.with_suffix(".json").read_text())
    assert side["format"] == "tsa-log/1" and side["hil"]["result"] == {"reason": "completed"}


def test_log_writer_hands_only_whole_rows_to_the_os(tmp_path):
    from tsa_jax.logs import LogWriter

    path = tmp_path / "w.csv"
    w = LogWriter(path, LogMeta(sample_rate_hz=1000.0), ["t_s", "u_V", "i_A", "theta_rad", "x_m", "f_N"], flush_s=10)
    header = path.read_bytes()
    for k in range(20000):  # ~600 kB, never flushed by time
        w.write([k * 1e-3, 0.123456789, 0.0, 1.0, 0.0, 13.9])
    assert path.read_bytes() == header  # nothing half-written reached the OS
    w.flush()
    assert path.read_bytes().endswith(b"\n") and len(read_log(path)) == 20000
    w.close()


# --- the command line ----------------------------------------------------------------


def cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "tsa_jax.hil", *args], capture_output=True, text=True, timeout=timeout)


def one_line(p):
    lines = p.stderr.strip().splitlines()
    return len(lines) == 1 and "Traceback" not in p.stderr


def test_cli_help_and_usage_errors():
    assert cli("run", "--help").returncode == 0
    p = cli("run", "--port", "/dev/null")
    assert p.returncode == 2 and one_line(p) and "required" in p.stderr
    p = cli("fly")
    assert p.returncode == 2 and one_line(p)


def test_cli_controller_module_or_file(tmp_path):
    bad = tmp_path / "controller.json"
    bad.write_text("{}")
    args = ["run", "--port", "/dev/null", "--controller", str(bad), "--trajectory", "sine:amp=0.01,period=4"]
    p = cli(*args, "--duration", "1", "--log", str(tmp_path / "r.csv"))
    assert p.returncode == 2 and one_line(p)
    if importlib.util.find_spec("tsa_jax.hil.controllers") is None:
        assert "tsa_jax.hil.controllers is not available" in p.stderr
    else:
        assert str(bad) in p.stderr


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--trajectory", "zigzag:a=1"], "unknown trajectory"),
        (["--trajectory", "sine:amp=0.01,period=4", "--duration", "-1"], "duration"),
        (["--trajectory", "sine:amp=0.01,period=4", "--rate", "5000"], "rate must be"),
        (["--trajectory", "sine:amp=0.01,period=4", "--spin-us", "-5"], "spin must not be negative"),
        (["--trajectory", "sine:amp=0.01,period=4", "--telemetry-timeout-ms", "0"], "telemetry timeout must be"),
        (["--trajectory", "sine:amp=0.01,period=4", "--theta-min-rev", "-2"], "twist limits"),
        (["--trajectory", "sine:amp=0.01,period=4", "--log", "run.json"], "name it .csv"),
        (["--trajectory", "sine:amp=0.01,period=4", "--log", "."], "is a folder, not a file"),
    ],
)
def test_cli_bad_input_with_test_double(tmp_path, extra, needle):
    sys.path.insert(0, str(ROOT / "tests"))
    from hil_doubles import write_test_double

    ctrl = write_test_double(tmp_path / "pd.json")
    args = [
        "run",
        "--port",
        "/dev/null",
        "--controller",
        str(ctrl),
        "--duration",
        "1",
        "--log",
        str(tmp_path / "r.csv"),
    ]
    if "--duration" in extra:
        args = args[:6] + args[8:]
    p = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "hil_doubles.py"), *args, *extra],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2, p.stderr
    assert needle in p.stderr and one_line(p)


def test_cli_missing_port_is_a_link_failure(tmp_path):
    sys.path.insert(0, str(ROOT / "tests"))
    from hil_doubles import write_test_double

    ctrl = write_test_double(tmp_path / "pd.json")
    p = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "hil_doubles.py"), "run", "--port", str(tmp_path / "ttyNONE"),
         "--controller", str(ctrl), "--trajectory", "sine:amp=0.01,period=4", "--duration", "1",
         "--log", str(tmp_path / "r.csv")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 4 and one_line(p) and "cannot open" in p.stderr


def test_max_missing_default_spans_50_ms_at_least_5_ticks():
    from tsa_jax.hil.__main__ import missing_ticks

    assert [missing_ticks(r) for r in (20.0, 50.0, 100.0, 250.0, 500.0, 1000.0)] == [5, 5, 5, 13, 25, 50]


# --- boundaries ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "module",
    [
        "tsa_jax.hil.protocol",
        "tsa_jax.hil.runtime",
        "tsa_jax.hil.__main__",
        "hil.emulator",
        "hil.emulator.__main__",
    ],
)
def test_hil_imports_without_jax(module):
    code = f"import sys, {module}; sys.exit('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


class ScriptedLink:
    """A link that answers each `recv` with the next item of `script` (None:
    nothing came, after sleeping the timeout out as select would; nothing once
    the script is done), recording the timeouts it was given."""

    def __init__(self, script=()):
        self.timeouts, self.script = [], list(script)

    def recv(self, timeout):
        self.timeouts.append(timeout)
        frame = self.script.pop(0) if self.script else None
        if frame is None:
            time.sleep(timeout)
        return frame


def test_telemetry_wait_sleeps_then_polls_until_its_deadline():
    from tsa_jax.hil.session import DeviceSession

    link = ScriptedLink()
    t0 = time.monotonic()
    assert DeviceSession(link).await_telemetry(7, 0.05, spin_s=0.02) is None
    assert time.monotonic() - t0 >= 0.05
    first, rest = link.timeouts[0], link.timeouts[1:]
    assert 0.0 < first <= 0.03  # asleep only until the spin begins
    assert all(t == 0.0 for t in rest)  # then polled (not at all if the sleep overran the deadline)
    link = ScriptedLink()
    DeviceSession(link).await_telemetry(7, 0.02)  # no spin: one sleep over the whole wait
    assert len(link.timeouts) == 1 and 0.019 < link.timeouts[0] <= 0.02


def test_telemetry_wait_returns_the_answer_that_arrives_while_polling():
    from tsa_jax.hil.session import DeviceInfo, DeviceSession

    stale = P.Frame(P.Telemetry(0, 0, 0, 0, 0, 0, 0, 6, 0), 0, 900)  # the answer to sample 6
    answer = P.Frame(P.Telemetry(1216, 0, 0, 0, 0, 0, 0, 7, 0), 1, 1000)
    link = ScriptedLink([None, None, stale, answer])
    s = DeviceSession(link)
    s.info = DeviceInfo(1, 1216, 40000, 1600, 100, 12000, 799, 50, "x")
    m = s.await_telemetry(7, 1.0, spin_s=0.99)
    assert m is not None and m.theta == pytest.approx(TWO_PI) and s.stale == 1
    assert 0.0 < link.timeouts[0] <= 0.01 and link.timeouts[1:] == [0.0, 0.0, 0.0]


def test_measurement_units():
    from tsa_jax.hil.session import DeviceInfo, DeviceSession

    info = DeviceInfo(1, 1216, 40000, 1600, 100, 12000, 799, 50, "x")
    s = DeviceSession(link=None)
    s.info = info
    m = s._measurement(P.Telemetry(1216, -25, 48000, 13900, 1997, 3, 1, 2, 0), 2**32 - 10)
    assert m.theta == pytest.approx(TWO_PI) and m.x == pytest.approx(-1e-3) and m.i == pytest.approx(0.048)
    assert m.f == pytest.approx(13.9) and m.u_dev == pytest.approx(1.997)
    m2 = s._measurement(P.Telemetry(0, 0, 0, 0, 0, 0, 0, 0, 0), 5)  # the device clock wrapped
    assert m2.dev_t - m.dev_t == pytest.approx(15e-6)
    assert np.isclose(info.sensors()["x_m"]["quantum"], 4e-5)
