"""End to end over a pseudo-terminal: `python -m tsa_jax.hil run` (with the PD
test double as its controller) against `python -m hil.emulator` (a simulated
rig, no hardware). Real time on a shared machine: the runs are short and the
assertions leave room for a loaded scheduler, never for wrong behaviour."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tsa_jax.hil import protocol as P
from tsa_jax.hil.link import SerialLink
from tsa_jax.hil.session import DeviceSession, HandshakeError, RequestError
from tsa_jax.logs import read_log

ROOT = Path(__file__).resolve().parents[1]
HOST = [sys.executable, str(ROOT / "tests" / "hil_doubles.py"), "run"]
sys.path.insert(0, str(ROOT / "tests"))
from hil_doubles import write_test_double  # noqa: E402

# Real-time loops: `make test` runs them alone, after the rest (beside the
# compiling workers, in session 8, three of them missed deadlines in the full
# suite and passed alone).
pytestmark = pytest.mark.realtime

# This machine is a shared VM whose vCPUs are at times descheduled for tens of
# milliseconds: runs longer than a moment would now and then trip the 50 ms
# watchdog for reasons that have nothing to do with what they test. They give
# the emulator a 500 ms watchdog; the 50 ms one is tested on its own (SIGKILL).
NOISY = ("--watchdog-ms", "500")
EXAMPLE_RIG = {"spring_k_n_per_m": 300.0, "spring_free_x_m": -0.03}
TWO_PI = 2 * math.pi


class Emulator:
    def __init__(self, tmp_path, *args):
        self.events_path = tmp_path / f"events{id(self)}.jsonl"
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hil.emulator",
                "--events",
                str(self.events_path),
                "--duration",
                "120",
                *args,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        self.port = self.proc.stdout.readline().strip()
        assert self.port.startswith("/dev/"), self.proc.stderr.read()

    def events(self, name=None):
        if not self.events_path.exists():
            return []
        out = []
        for line in self.events_path.read_text().splitlines():
            try:
                e = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line being written
            if name is None or e["event"] == name:
                out.append(e)
        return out

    def wait_event(self, name, timeout=3.0, **match):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for e in self.events(name):
                if all(e.get(k) == v for k, v in match.items()):
                    return e
            time.sleep(0.02)
        raise AssertionError(f"no {name} {match} event within {timeout} s; events: {self.events()[-5:]}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def emulator(tmp_path):
    started = []

    def start(*args):
        emu = Emulator(tmp_path, *args)
        started.append(emu)
        return emu

    yield start
    for emu in started:
        emu.stop()


@pytest.fixture
def controller(tmp_path):
    return write_test_double(tmp_path / "pd.json", rig=EXAMPLE_RIG, kp=3.0, kd=0.05)


def host_args(emu, controller, log, duration, trajectory="sine:amp=0.005,period=4", *extra):
    return [
        *HOST, "--port", emu.port, "--controller", str(controller), "--trajectory", trajectory,
        "--duration", str(duration), "--log", str(log), "--quiet", *extra,
    ]  # fmt: skip


def run_host(*args, timeout=60):
    return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def wait_rows(log: Path, n: int, timeout=30.0, host=None):
    """Until `log` has `n` rows; a `host` process that exits first, or the
    timeout, fails with what the host said (its exit status and stderr)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and log.read_bytes().count(b"\n") > n:
            return
        if host is not None and host.poll() is not None:
            raise AssertionError(f"the host exited ({host.returncode}) before {n} rows: {host.stderr.read()}")
        time.sleep(0.02)
    rows = log.read_bytes().count(b"\n") if log.exists() else None
    raise AssertionError(f"the host wrote fewer than {n} rows in {timeout} s ({rows} rows; log exists: {log.exists()})")


def is_subsequence(small, big):
    it = iter(big)
    return all(any(s == b for b in it) for s in small)


# --- a normal run -------------------------------------------------------------------

# The stated tracking error of the PD test double on the emulated rig (from a
# 12-revolution pretwist), sine of 5 mm amplitude (10 mm peak to peak), 4 s
# period, after the 1 s hold: 1 mm RMS, 3 mm max. In a NumPy simulation of the
# same loop without link or scheduler it reaches 0.09 mm RMS, 0.20 mm max; over
# the pty on this shared machine, 0.1-0.6 mm RMS depending on the load.
TRACK_RMS_MM, TRACK_MAX_MM = 1.0, 3.0


def test_sine_run_tracks_and_logs(emulator, controller, tmp_path):
    # The emulator integrates the rig in wall-clock time: starved of the CPU by
    # the suite's compiles on the other worker, its plant runs ahead of the loop
    # (once 2.7 mm RMS in `make test`, 0.1-0.6 mm alone). One more run on a miss;
    # both runs' figures are in the message if that misses too.
    tries = []
    for attempt in range(2):
        emu = emulator("--pretwist-rev", "12", *NOISY)
        log = tmp_path / f"run{attempt}.csv"
        summary = tmp_path / f"summary{attempt}.json"
        p = run_host(*host_args(emu, controller, log, 10, "sine:amp=0.005,period=4", "--summary", str(summary),
                                "--max-missing", "25"))  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert "completed 10 s" in p.stdout
        res = json.loads(summary.read_text())
        tries.append(res["tracking"])
        if res["tracking"]["rms_mm"] < TRACK_RMS_MM and res["tracking"]["max_mm"] < TRACK_MAX_MM:
            break
        if attempt == 0:
            emu.stop()
    assert tries[-1]["rms_mm"] < TRACK_RMS_MM and tries[-1]["max_mm"] < TRACK_MAX_MM, tries
    data = read_log(log)  # tsa-log/1, as identification reads it
    assert len(data) == res["samples"] == 1000  # skipped ticks too, flagged, on the uniform grid
    assert (data.extra["skipped"] == 1).sum() == res["timing"]["skipped"]
    assert data.meta.sample_rate_hz == 100.0
    assert data.meta.extra["hil"]["simulated"] is True and "emulated rig" in data.meta.notes
    assert data.meta.rig.spring_k_n_per_m == 300.0
    assert data.meta.sensors["x_m"]["quantum"] == pytest.approx(4e-5)
    assert data.x.max() - data.x.min() == pytest.approx(0.010, abs=0.002)  # the sine's 10 mm
    assert data.theta.min() > 4 * TWO_PI and data.theta.max() < 38 * TWO_PI
    for col in ("late_us", "rtt_us", "ctrl_us", "overruns", "tlm_ok", "dev_t_s", "u_dev_V", "status"):
        assert col in data.extra
    ok = data.extra["tlm_ok"] == 1
    assert ok.mean() > 0.8
    # the device applied what the host commanded, in order, on the PWM's 15 mV grid
    commands = emu.events("command")
    ran = data.extra["skipped"] == 0  # a skipped tick sent nothing
    sent = [0] + [int(round(u * 1000)) for u in data.u[ran]] + [0, 0]  # + the feed after ARM, the safe stop
    assert len(commands) >= 0.9 * len(sent)
    assert is_subsequence([c["u_mV"] for c in commands], sent)
    assert max(abs(c["applied_mV"] - c["u_mV"]) for c in commands) <= 12000 / 799 / 2 + 1
    assert emu.wait_event("disarmed")  # the safe stop at the end
    assert not emu.events("fault")


# --- faults ---------------------------------------------------------------------------


def test_corrupted_bytes_resync_and_no_wrong_command(emulator, controller, tmp_path):
    emu = emulator("--corrupt-rate", "0.003", "--seed", "11", *NOISY)
    log = tmp_path / "run.csv"
    summary = tmp_path / "s.json"
    p = run_host(*host_args(emu, controller, log, 4, "sine:amp=0.003,period=3", "--summary", str(summary),
                            "--max-missing", "25"))  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(summary.read_text())
    data = read_log(log)
    rx_errors = emu.events("rx_error")
    assert len(rx_errors) > 0, "the emulator corrupted nothing it received"
    assert res["device"]["frames_dropped_by_host"] > 0, "the host saw no corrupted frame"
    assert (data.extra["tlm_ok"] == 0).any()
    # Every command the device applied is one the host sent, in order.
    ran = data.extra["skipped"] == 0
    sent = [0] + [int(round(u * 1000)) for u in data.u[ran]] + [0, 0]  # + the feed after ARM, the safe stop
    applied = [e["u_mV"] for e in emu.events("command")]
    assert len(applied) > 0.8 * len(sent)
    assert is_subsequence(applied, sent)


def test_dropped_frames_and_latency(emulator, controller, tmp_path):
    emu = emulator("--drop-rate", "0.05", "--latency-ms", "2", "--seed", "3", *NOISY)
    log = tmp_path / "run.csv"
    p = run_host(*host_args(emu, controller, log, 3, "sine:amp=0.003,period=3", "--max-missing", "25"))
    assert p.returncode == 0, p.stderr
    data = read_log(log)
    ok = data.extra["tlm_ok"] == 1
    assert 0 < (~ok).sum() < 0.6 * len(ok)  # dropped SAMPLEs or TELEMETRY: ticks without telemetry
    assert np.median(data.extra["rtt_us"][ok]) > 4000  # 2 ms each way


def test_host_sigkill_watchdog_zeroes_motor_within_50_ms(emulator, controller, tmp_path):
    emu = emulator()
    log = tmp_path / "run.csv"
    host = subprocess.Popen(host_args(emu, controller, log, 30), cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        wait_rows(log, 60, host=host)
        host.send_signal(signal.SIGKILL)
        host.wait(5)
    finally:
        if host.poll() is None:
            host.kill()
    fault = emu.wait_event("fault", fault="FAULT_WATCHDOG")
    commands = emu.events("command")
    last = commands[-1]
    assert last["applied_mV"] != 0 or any(c["applied_mV"] for c in commands[-20:])  # the motor was driven
    assert fault["last_command_t"] == pytest.approx(last["t"], abs=1e-6)
    gap = fault["t"] - last["t"]
    assert 0.050 - 1e-6 <= gap <= 0.055, f"watchdog tripped {gap * 1e3:.1f} ms after the last command"
    # The killed host's log is readable and lost at most the last 100 ms.
    data = read_log(log)
    armed = emu.events("armed")[-1]["t"]
    assert data.t[-1] >= (last["t"] - armed) - 0.100 - 0.02


def test_disconnect_exits_nonzero_with_log_intact(emulator, controller, tmp_path):
    emu = emulator("--disconnect-at", "2.0", *NOISY)
    log = tmp_path / "run.csv"
    p = run_host(*host_args(emu, controller, log, 20))
    assert p.returncode == 4
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert "disconnected" in lines[0] or "no telemetry" in lines[0]
    data = read_log(log)
    assert 1.0 < data.t[-1] < 5.0  # 2 s of device time after the handshake (stalls pause it)
    side = json.loads(log.with_suffix(".json").read_text())
    assert side["hil"]["result"]["reason"] == "link"


def test_host_soft_limit_stops_before_the_device(emulator, controller, tmp_path):
    emu = emulator(*NOISY)
    log = tmp_path / "run.csv"
    # A 20 mm rise needs about 20 revolutions; the host allows 8. Slowly: the host
    # checks every 10 ms and the device's own limit is only 10 % further.
    traj = "sine:amp=0.01,period=20,hold=0.5"
    p = run_host(*host_args(emu, controller, log, 10, traj, "--theta-max-rev", "8", "--max-missing", "25"))
    assert p.returncode == 3, p.stderr
    assert "above the limit 8.00 rev" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    data = read_log(log)
    assert data.theta.max() / TWO_PI < 8.3
    emu.wait_event("disarmed")
    assert not emu.events("fault")  # the device's own limit (8.8 rev) was never reached


def raw_session(emu) -> DeviceSession:
    s = DeviceSession(SerialLink(emu.port))
    s.handshake()
    return s


def test_device_soft_limit_trips_and_refuses_rearm(emulator):
    emu = emulator(*NOISY)
    s = raw_session(emu)
    m0 = s.sample()
    s.configure(m0.theta + 0.5 * TWO_PI, 2.0, 100.0)  # half a revolution of room
    s.arm()
    tripped = None
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        s.command(6.0)
        m = s.sample(0.05)
        if m is not None and m.status & P.Status.FAULT_TWIST_HIGH:
            tripped = m
            break
        time.sleep(0.005)
    assert tripped is not None, "the device never tripped its twist limit"
    assert not tripped.status & P.Status.ARMED
    time.sleep(0.02)
    m = s.sample()
    assert m.u_dev == 0.0
    with pytest.raises(RequestError, match="E_LIMIT") as e:
        s.arm()
    assert e.value.status & P.Status.FAULT_TWIST_HIGH
    s.link.close()


def test_handshake_version_mismatch_is_refused(emulator, controller, tmp_path):
    emu2 = emulator("--protocol-version", "2")
    p = run_host(*host_args(emu2, controller, tmp_path / "run.csv", 5))
    assert p.returncode == 4
    assert "speaks protocol version 2, this host speaks 1" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not emu2.events("armed")
    # and the other way: a HELLO of an unknown version to a version-1 device
    emu = emulator()
    s = DeviceSession(SerialLink(emu.port))
    with pytest.raises(HandshakeError, match="speaks protocol version 1, this host speaks 9"):
        s.handshake(version=9)
    with pytest.raises(RequestError, match="E_STATE"):
        s.arm()
    s.link.close()


def test_sigterm_stops_safely(emulator, controller, tmp_path):
    emu = emulator(*NOISY)
    log = tmp_path / "run.csv"
    host = subprocess.Popen(host_args(emu, controller, log, 30), cwd=ROOT, stderr=subprocess.PIPE, text=True)
    wait_rows(log, 60, host=host)
    host.send_signal(signal.SIGTERM)
    err = host.communicate(timeout=10)[1]
    assert host.returncode == 128 + signal.SIGTERM
    assert "interrupted" in err and "Traceback" not in err
    emu.wait_event("disarmed")
    assert not emu.events("fault")  # stopped by the host, not by the watchdog
    data = read_log(log)
    side = json.loads(log.with_suffix(".json").read_text())
    assert side["hil"]["result"]["reason"] == "interrupted" and side["hil"]["result"]["samples"] == len(data)
    last_cmd = emu.events("command")[-1]
    assert last_cmd["u_mV"] == 0  # the last word was a zero command


def test_emulator_prints_only_the_path_first(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "hil.emulator", "--duration", "5"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, cwd=ROOT)  # fmt: skip
    try:
        first = proc.stdout.readline()
        assert first.rstrip("\n") == first.strip() and os.path.exists(first.strip())
        assert first.strip().startswith("/dev/pts/")
    finally:
        proc.terminate()
        proc.wait(5)


def test_info_command_reports_the_device(emulator):
    emu = emulator()
    p = subprocess.run([sys.executable, "-m", "tsa_jax.hil", "info", "--port", emu.port], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)  # fmt: skip
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["firmware_id"] == "tsa-rig-emulator/1" and info["counts_per_rev"] == 1216
    assert info["version"] == P.VERSION and info["watchdog_ms"] == 50
