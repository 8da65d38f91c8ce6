"""Tier 2: the real firmware (hil/firmware, compiled with avr-gcc) under simavr,
its UART on a pty, driven by the host's protocol code. Skipped when the AVR
toolchain or simavr is not installed (Debian: gcc-avr avr-libc arduino-core-avr
simavr libsimavr-dev)."""

import fcntl
import math
import shutil
import struct
import subprocess
import time
from pathlib import Path

import pytest

from tsa_jax.hil import protocol as P
from tsa_jax.hil.link import SerialLink
from tsa_jax.hil.session import DeviceSession, HandshakeError, RequestError

ROOT = Path(__file__).resolve().parents[1]
ELF = ROOT / "hil" / "firmware" / "build" / "tsa_rig.elf"
SIM = ROOT / "hil" / "simavr" / "build" / "rig_sim"
CORE = Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h")
SIMAVR = Path("/usr/include/simavr/sim_avr.h")

missing = [
    what
    for what, ok in (
        ("avr-g++ (gcc-avr)", shutil.which("avr-g++")),
        ("the Arduino AVR core (arduino-core-avr)", CORE.exists()),
        ("simavr headers (libsimavr-dev)", SIMAVR.exists()),
        ("make", shutil.which("make")),
    )
    if not ok
]
# Real-time loops: `make test` runs them alone, after the rest (beside the
# compiling workers they missed deadlines).
pytestmark = [
    pytest.mark.skipif(bool(missing), reason=f"AVR toolchain absent: no {', '.join(missing)}"),
    pytest.mark.realtime,
]


@pytest.fixture(scope="module")
def built():
    # pytest-xdist may run this module's tests in two workers: build under a lock.
    lock = ROOT / "hil" / "firmware" / ".build.lock"
    with open(lock, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        for d in ("hil/firmware", "hil/simavr"):
            cmd = ["make", "-s", "-C", str(ROOT / d)]
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            assert p.returncode == 0, p.stderr
    return ELF, SIM


class Rig:
    def __init__(self, built, *args):
        elf, sim = built
        self.proc = subprocess.Popen([str(sim), str(elf), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.port = self.proc.stdout.readline().decode().strip()
        assert self.port.startswith("/dev/"), self.proc.stderr.read()
        self.link = SerialLink(self.port)
        self.session = DeviceSession(self.link, request_timeout_s=0.5)

    def close(self):
        self.link.close()
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.fixture
def rig(built):
    r = Rig(built)
    yield r
    r.close()


def test_handshake_with_the_firmware(rig):
    info = rig.session.handshake(timeout_s=5)
    assert info.version == P.VERSION and info.firmware_id == "tsa-rig-fw/1 atmega328p"
    assert (info.counts_per_rev, info.linear_nm_per_count, info.pwm_top, info.watchdog_ms) == (
        1216,
        40000,
        799,
        50,
    )
    m = rig.session.sample(0.5)
    assert m.status & P.Status.HANDSHAKE and not m.status & P.Status.ARMED
    assert m.f == pytest.approx(13.9)  # 680 mV on A1 -> ADC 139 -> 13.9 N
    assert abs(m.i) < 0.03  # 2.5 V on A0: zero current, within one 26 mA step


def test_requests_before_handshake_and_unknown_version(rig):
    with pytest.raises(RequestError, match="E_STATE"):
        rig.session.arm()
    with pytest.raises(HandshakeError, match="speaks protocol version 1, this host speaks 9"):
        rig.session.handshake(timeout_s=5, version=9)


def command_for(session, volts, seconds):
    m = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.command(volts)
        m = session.sample(0.2) or m
        time.sleep(0.01)
    return m


def test_command_drives_the_encoder_then_watchdog_trips(rig):
    s = rig.session
    info = s.handshake(timeout_s=5)
    s.configure(30 * 2 * math.pi, 1.5, 60.0)
    s.home(10 * 2 * math.pi, 0.0)  # room to untwist: the firmware stops below zero twist
    s.arm()
    m0 = s.sample(0.5)
    assert m0.theta == pytest.approx(10 * 2 * math.pi, abs=info.rad_per_count)
    m1 = command_for(s, 6.0, 0.5)
    assert m1.status & P.Status.ARMED
    assert m1.u_dev == pytest.approx(6.0, abs=12 / 799)  # on the PWM's 15 mV grid
    counts = (m1.theta - m0.theta) / info.rad_per_count
    assert counts > 50  # the quadrature decoder counted forward
    assert m1.x > m0.x  # and the linear encoder too
    m2 = command_for(s, -6.0, 0.5)
    assert m2.theta < m1.theta and m2.u_dev < 0
    # Stop commanding: within 50 ms the firmware zeroes the bridge and latches.
    time.sleep(0.2)
    m3 = s.sample(0.5)
    assert m3.status & P.Status.FAULT_WATCHDOG and not m3.status & P.Status.ARMED
    assert m3.u_dev == 0.0
    time.sleep(0.1)
    m4 = s.sample(0.5)
    assert m4.theta == m3.theta  # the motor has stopped
    s.command(6.0)  # ignored until re-armed
    assert s.sample(0.5).u_dev == 0.0
    s.arm()
    assert not s.sample(0.5).status & P.Status.FAULT_WATCHDOG


def test_bad_crc_is_dropped_and_counted(rig):
    s = rig.session
    s.handshake(timeout_s=5)
    s.configure(30 * 2 * math.pi, 1.5, 60.0)
    s.home(10 * 2 * math.pi, 0.0)
    s.arm()
    m1 = command_for(s, 3.0, 0.2)
    payload = bytearray(P.payload(P.Command(-6000), 0x4242, 0))
    payload[-1] ^= 0x5A  # a wrong CRC
    for _ in range(3):
        rig.link._write(P.cobs_encode(bytes(payload)) + b"\0")
        s.command(3.0)  # keep the watchdog fed with good frames
    m2 = s.sample(0.5)
    assert m2.rx_errors == m1.rx_errors + 3 and m2.status & P.Status.RX_ERROR
    assert m2.u_dev == pytest.approx(3.0, abs=12 / 799)  # the -6 V command was never applied
    assert m2.cmd_seq != 0x4242
    assert not s.sample(0.5).status & P.Status.RX_ERROR  # the flag clears once reported


def test_wrong_length_and_unknown_type_are_acked(rig):
    s = rig.session
    s.handshake(timeout_s=5)
    for type_, fields, result in ((P.MsgType.ARM, b"\x01", P.Result.E_LENGTH), (0x42, b"", P.Result.E_TYPE)):
        body = P.HEADER.pack(type_, 0x1234, 0) + fields
        rig.link._write(P.cobs_encode(body + struct.pack(">H", P.crc16_ccitt(body))) + b"\0")
        frame = rig.link.recv(0.5)
        while frame is not None and not isinstance(frame.msg, P.Ack):
            frame = rig.link.recv(0.5)
        assert frame is not None
        assert (frame.msg.acked_type, frame.msg.acked_seq, frame.msg.result) == (type_, 0x1234, result)


def test_force_limit_refuses_arm(built):
    r = Rig(built, "--force-mv", "4000")  # ADC 819: 81.9 N
    try:
        s = r.session
        s.handshake(timeout_s=5)
        s.configure(30 * 2 * math.pi, 1.5, 50.0)
        with pytest.raises(RequestError, match="E_LIMIT") as e:
            s.arm()
        assert e.value.status & P.Status.FAULT_FORCE
    finally:
        r.close()
