"""The rig's serial protocol, version 1 (hil/PROTOCOL.md): frames, messages, codec.

A frame on the wire is `COBS(payload) 0x00`. The payload is

    type u8 | seq u16 | time_us u32 | fields | CRC-16/CCITT-FALSE (big-endian)

with every multi-byte field little-endian; the CRC covers everything before it.
A frame whose CRC, COBS structure or length is wrong is dropped whole, and the
decoder starts afresh at the next zero byte. No JAX, no I/O: the host runtime,
the rig emulator and the tests share this module (the firmware has its own C++
implementation of the same text).
"""

from __future__ import annotations

import binascii
import dataclasses
import enum
import struct
from typing import ClassVar

VERSION = 1
MAX_PAYLOAD = 64  # bytes before COBS, CRC included
MAX_ENCODED = MAX_PAYLOAD + 1 + (MAX_PAYLOAD // 254)  # COBS adds one byte per 254
HEADER = struct.Struct("<BHI")  # type, seq, device time [us]
CRC = struct.Struct(">H")
FIRMWARE_ID_MAX = 24  # bytes of ASCII at the end of READY


class MsgType(enum.IntEnum):
    HELLO = 0x01
    ARM = 0x02
    DISARM = 0x03
    COMMAND = 0x04
    SAMPLE = 0x05
    CONFIG = 0x06
    HOME = 0x07
    READY = 0x81
    ACK = 0x82
    TELEMETRY = 0x83
    REFUSED = 0x84


class Status(enum.IntFlag):
    """Telemetry and ACK status bits. FAULT_* are latched until the next ARM."""

    ARMED = 1 << 0
    HANDSHAKE = 1 << 1
    FAULT_WATCHDOG = 1 << 2
    FAULT_TWIST_HIGH = 1 << 3
    FAULT_TWIST_LOW = 1 << 4
    FAULT_CURRENT = 1 << 5
    FAULT_FORCE = 1 << 6
    RX_ERROR = 1 << 7  # a frame was dropped since the previous TELEMETRY
    CONFIGURED = 1 << 8  # CONFIG accepted since the handshake


FAULTS = (
    Status.FAULT_WATCHDOG | Status.FAULT_TWIST_HIGH | Status.FAULT_TWIST_LOW | Status.FAULT_CURRENT | Status.FAULT_FORCE
)


def fault_names(status: int) -> list[str]:
    """Names of the fault bits set in `status`, e.g. ['FAULT_WATCHDOG']."""
    return [f.name for f in Status if f & FAULTS and status & f]


class Result(enum.IntEnum):
    OK = 0
    E_STATE = 1  # not allowed now (before the handshake, CONFIG while armed, ...)
    E_LIMIT = 2  # ARM refused: a limit is exceeded now
    E_LENGTH = 3  # fields have the wrong length for the type
    E_TYPE = 4  # unknown message type
    E_RANGE = 5  # a CONFIG value out of range


# --- CRC and COBS ---------------------------------------------------------------


def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, initial 0xFFFF, no reflection, no
    final xor (check value of b'123456789': 0x29B1). `binascii.crc_hqx` is this
    CRC with a caller-given initial value."""
    return binascii.crc_hqx(data, crc)


class FrameError(ValueError):
    """A frame the decoder dropped; subclasses say why. `header` is
    `(type, seq, time_us)` when the CRC was good (a frame sent as such, whose
    type or field length this side does not accept), else None."""

    header: tuple[int, int, int] | None = None


class CobsError(FrameError):
    """The bytes between two delimiters are not valid COBS."""


class CrcError(FrameError):
    """The CRC does not match."""


class LengthError(FrameError):
    """Too short for a header and CRC, too long, or fields of the wrong length."""


class UnknownTypeError(FrameError):
    """The type byte names no message of this protocol version."""


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing (Cheshire and Baker): no zero bytes in
    the output; the delimiter is not appended."""
    out = bytearray()
    segments = bytes(data).split(b"\0")
    for k, seg in enumerate(segments):
        last = k == len(segments) - 1
        full_blocks = False
        while len(seg) >= 254:
            out.append(0xFF)
            out += seg[:254]
            seg = seg[254:]
            full_blocks = True
        if last and full_blocks and not seg:
            break  # a 0xFF block implies no zero after it; nothing follows
        out.append(len(seg) + 1)
        out += seg
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Inverse of `cobs_encode`; raises `CobsError` on a malformed block."""
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        if code == 0:
            raise CobsError("zero byte inside a COBS frame")
        end = i + code
        if end > n:
            raise CobsError("COBS block runs past the end of the frame")
        block = enc[i + 1 : end]
        if 0 in block:
            raise CobsError("zero byte inside a COBS block")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# --- messages --------------------------------------------------------------------


class Message:
    """Base of the message dataclasses: `TYPE` and the `FIELDS` struct."""

    TYPE: ClassVar[MsgType]
    FIELDS: ClassVar[struct.Struct]
    TAIL: ClassVar[bool] = False  # a variable-length ASCII tail after FIELDS
    NAMES: ClassVar[tuple[str, ...]] = ()

    def pack(self) -> bytes:
        values = [getattr(self, name) for name in self.NAMES]
        tail = b""
        if self.TAIL:
            *values, text = values
            tail = text.encode("ascii", "replace")[:FIRMWARE_ID_MAX]
        try:
            return self.FIELDS.pack(*values) + tail
        except struct.error as e:
            raise ValueError(f"{self.TYPE.name}: {e}") from None

    @classmethod
    def unpack(cls, data: bytes) -> Message:
        size = cls.FIELDS.size
        if (len(data) < size or len(data) > size + FIRMWARE_ID_MAX) if cls.TAIL else len(data) != size:
            raise LengthError(f"{cls.TYPE.name}: {len(data)} field bytes, expected {size}")
        values = cls.FIELDS.unpack(data[:size])
        if cls.TAIL:
            try:
                tail = data[size:].decode("ascii")
            except UnicodeDecodeError:
                raise LengthError(f"{cls.TYPE.name}: firmware id is not ASCII") from None
            return cls(*values, tail)
        return cls(*values)


def _message(type_: MsgType, fmt: str, tail: bool = False):
    def wrap(cls):
        cls = dataclasses.dataclass(frozen=True)(cls)
        cls.TYPE, cls.FIELDS, cls.TAIL = type_, struct.Struct(fmt), tail
        cls.NAMES = tuple(f.name for f in dataclasses.fields(cls))
        return cls

    return wrap


@_message(MsgType.HELLO, "<B")
class Hello(Message):
    """Host -> device: begin a session speaking protocol `version`."""

    version: int = VERSION


@_message(MsgType.ARM, "<")
class Arm(Message):
    """Host -> device: clear latched faults and enable the bridge (refused while a
    limit is exceeded). The watchdog starts now."""


@_message(MsgType.DISARM, "<")
class Disarm(Message):
    """Host -> device: zero the PWM and disable the bridge."""


@_message(MsgType.COMMAND, "<h")
class Command(Message):
    """Host -> device: armature voltage [mV]; feeds the watchdog. No reply."""

    u_mV: int


@_message(MsgType.SAMPLE, "<")
class Sample(Message):
    """Host -> device: ask for one TELEMETRY frame (sampled on receipt)."""


@_message(MsgType.CONFIG, "<iHI")
class Config(Message):
    """Host -> device, disarmed only: soft limits. Twist is allowed in
    [0, twist_max_counts]; |current| <= i_max_mA; force <= f_max_mN."""

    twist_max_counts: int
    i_max_mA: int
    f_max_mN: int


@_message(MsgType.HOME, "<ii")
class Home(Message):
    """Host -> device, disarmed only: declare the present encoder counts."""

    motor_counts: int
    linear_counts: int


@_message(MsgType.READY, "<BHIHHHHH", tail=True)
class Ready(Message):
    """Device -> host, the answer to a HELLO it accepts: its scales and identity."""

    version: int
    counts_per_rev: int  # motor encoder counts per output-shaft revolution
    linear_nm_per_count: int  # linear encoder resolution [nm]
    current_lsb_uA: int  # current channel resolution [uA]
    force_lsb_mN: int  # force channel resolution [mN]
    supply_mV: int  # H-bridge supply
    pwm_top: int  # PWM counts at full scale (the command's resolution)
    watchdog_ms: int
    firmware_id: str


@_message(MsgType.ACK, "<BHBH")
class Ack(Message):
    """Device -> host: the result of ARM, DISARM, CONFIG or HOME (or E_STATE /
    E_TYPE / E_LENGTH for a request it could not take)."""

    acked_type: int
    acked_seq: int
    result: int
    status: int


@_message(MsgType.TELEMETRY, "<iiiihHHHH")
class Telemetry(Message):
    """Device -> host, the answer to SAMPLE: raw counts and SI-scaled integers."""

    motor_counts: int
    linear_counts: int
    current_uA: int
    force_mN: int
    u_mV: int  # voltage applied now
    status: int
    cmd_seq: int  # seq of the last COMMAND applied
    sample_seq: int  # seq of the SAMPLE answered
    rx_errors: int  # frames dropped by the device since power-on (wraps)


@_message(MsgType.REFUSED, "<BB")
class Refused(Message):
    """Device -> host: the answer to a HELLO of a version it does not speak. The
    layouts of HELLO's and REFUSED's first bytes never change between versions."""

    version: int  # the device's
    requested: int  # the host's


MESSAGES: dict[int, type[Message]] = {
    m.TYPE: m for m in (Hello, Arm, Disarm, Command, Sample, Config, Home, Ready, Ack, Telemetry, Refused)
}


@dataclasses.dataclass(frozen=True)
class Frame:
    """A decoded frame: the message, the sender's `seq` and device time [us]."""

    msg: Message
    seq: int
    time_us: int


# --- framing ---------------------------------------------------------------------


def payload(msg: Message, seq: int, time_us: int) -> bytes:
    """Header, fields and CRC (before COBS)."""
    body = HEADER.pack(msg.TYPE, seq & 0xFFFF, time_us & 0xFFFFFFFF) + msg.pack()
    out = body + CRC.pack(crc16_ccitt(body))
    if len(out) > MAX_PAYLOAD:
        raise ValueError(f"{msg.TYPE.name} payload of {len(out)} bytes exceeds {MAX_PAYLOAD}")
    return out


def encode(msg: Message, seq: int, time_us: int = 0) -> bytes:
    """The bytes to send: COBS of the payload, then the zero delimiter."""
    return cobs_encode(payload(msg, seq, time_us)) + b"\0"


def decode_payload(data: bytes) -> Frame:
    """A payload (after COBS) -> `Frame`, or a `FrameError` subclass."""
    if len(data) < HEADER.size + CRC.size:
        raise LengthError(f"frame of {len(data)} bytes is shorter than header and CRC")
    if len(data) > MAX_PAYLOAD:
        raise LengthError(f"frame of {len(data)} bytes exceeds {MAX_PAYLOAD}")
    body, (crc,) = data[:-2], CRC.unpack(data[-2:])
    if crc16_ccitt(body) != crc:
        raise CrcError("CRC mismatch")
    header = HEADER.unpack(body[: HEADER.size])
    cls = MESSAGES.get(header[0])
    try:
        if cls is None:
            raise UnknownTypeError(f"unknown message type 0x{header[0]:02x}")
        return Frame(cls.unpack(body[HEADER.size :]), header[1], header[2])
    except FrameError as e:
        e.header = header
        raise


def decode(frame_bytes: bytes) -> Frame:
    """One encoded frame (with or without its delimiter) -> `Frame`."""
    if frame_bytes.endswith(b"\0"):
        frame_bytes = frame_bytes[:-1]
    return decode_payload(cobs_decode(frame_bytes))


class Decoder:
    """Streaming decoder: `feed` bytes as they arrive, get the frames completed.

    Anything wrong drops the bytes up to the next delimiter, and the decoder
    resynchronises there; an empty frame (two delimiters in a row) is ignored, so
    a sender may lead with a delimiter to flush a receiver's partial frame.
    Counters of what was dropped are kept in `errors` by exception class name.
    """

    def __init__(self, on_error=None):
        self._on_error = on_error  # called with each FrameError, as it happens
        self._buf = bytearray()
        self._overflow = False
        self.frames = 0
        self.errors: dict[str, int] = {}
        self.last_error: FrameError | None = None

    @property
    def dropped(self) -> int:
        return sum(self.errors.values())

    def _drop(self, err: FrameError) -> None:
        name = type(err).__name__
        self.errors[name] = self.errors.get(name, 0) + 1
        self.last_error = err
        if self._on_error is not None:
            self._on_error(err)

    def _complete(self, enc: bytes) -> Frame | None:
        if not enc:
            return None
        try:
            frame = decode_payload(cobs_decode(enc))
        except FrameError as e:
            self._drop(e)
            return None
        self.frames += 1
        return frame

    def feed(self, data: bytes) -> list[Frame]:
        out = []
        parts = bytes(data).split(b"\0")
        for part in parts[:-1]:  # each ends at a delimiter
            if self._overflow:
                self._drop(LengthError(f"frame longer than {MAX_ENCODED} encoded bytes"))
            else:
                frame = self._complete(bytes(self._buf) + part)
                if frame is not None:
                    out.append(frame)
            self._buf.clear()
            self._overflow = False
        tail = parts[-1]
        if not self._overflow:
            self._buf += tail
            if len(self._buf) > MAX_ENCODED:
                self._overflow = True
                self._buf.clear()
        return out
