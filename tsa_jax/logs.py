"""The `tsa-log/1` format (DESIGN.md section 4): CSV samples plus a JSON sidecar.

`read_log` returns a `Log` of NumPy arrays and metadata, or raises a `LogError`
subclass whose message names the file, the row and the column. Rows are numbered
from 1 for the first data row (the header is row 0, so row N is line N + 1 of the
file). Nothing is ever dropped silently. No JAX here: the hardware runtime
writes logs with this module.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ._rigconfig import RigConfig

FORMAT = "tsa-log/1"
REQUIRED = ("t_s", "u_V", "i_A", "theta_rad", "x_m", "f_N")
OPTIONAL = ("x_ref_m",)
_FIELDS = {
    "t_s": "t",
    "u_V": "u",
    "i_A": "i",
    "theta_rad": "theta",
    "x_m": "x",
    "f_N": "f",
    "x_ref_m": "x_ref",
}
# Values beyond these cannot be in the stated unit for a rig of this kind; such a
# column is more likely in mm, mA, degrees, PWM counts... and is refused.
_PLAUSIBLE = {
    "u_V": 100.0,
    "i_A": 50.0,
    "theta_rad": 2 * math.pi * 1000,
    "x_m": 5.0,
    "f_N": 5000.0,
    "x_ref_m": 5.0,
}
RATE_TOLERANCE = 0.01


# --- errors --------------------------------------------------------------------


class LogError(ValueError):
    """A log that cannot be read as it stands. `path`, `row` (1-based data row,
    0 for the header, None where no row applies) and `column` say where."""

    _column_word = "column"

    def __init__(self, path, row, column, reason):
        self.path, self.row, self.column, self.reason = str(path), row, column, reason
        where = [self.path]
        if row is not None:
            where.append(f"row {row} (line {row + 1})")
        if column is not None:
            where.append(f"{self._column_word} {column!r}")
        super().__init__(", ".join(where) + f": {reason}")


class SidecarError(LogError):
    """The JSON sidecar is missing, malformed, or not `tsa-log/1` (`column` is
    then the offending key)."""

    _column_word = "key"


class MissingColumnError(LogError):
    """A required column is absent."""


class NonNumericError(LogError):
    """A cell of a required column is empty or not a number (or a row is ragged)."""


class NonFiniteError(LogError):
    """A cell holds NaN or an infinity."""


class NonIncreasingTimeError(LogError):
    """`t_s` does not strictly increase."""


class SampleRateError(LogError):
    """The sampling interval disagrees with the sidecar's rate by more than 1 %."""


class UnitError(LogError):
    """A column's unit is not the one the format requires, or cannot be trusted."""


# --- the data structure --------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LogMeta:
    """The sidecar: `sample_rate_hz`, `rig`, `nominal` (datasheet values, SI),
    `notes`, optional `sensors` (per column: `quantum`, `noise_std`), and any
    other keys, kept in `extra`."""

    sample_rate_hz: float
    rig: RigConfig = dataclasses.field(default_factory=RigConfig)
    nominal: dict = dataclasses.field(default_factory=dict)
    notes: str = ""
    sensors: dict = dataclasses.field(default_factory=dict)
    extra: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        d = {
            "format": FORMAT,
            "sample_rate_hz": self.sample_rate_hz,
            "rig": self.rig.to_dict(),
            "nominal": dict(self.nominal),
            "notes": self.notes,
        }
        if self.sensors:
            d["sensors"] = self.sensors
        d.update(self.extra)
        return d


@dataclasses.dataclass(frozen=True)
class Log:
    """One recording: arrays of shape `(N,)` in SI units, and its metadata.

    `t` [s], `u` [V] (held until the next sample), `i` [A], `theta` [rad],
    `x` [m], `f` [N], `x_ref` [m] or None; `extra` holds any other columns.
    """

    t: np.ndarray
    u: np.ndarray
    i: np.ndarray
    theta: np.ndarray
    x: np.ndarray
    f: np.ndarray
    meta: LogMeta
    x_ref: np.ndarray | None = None
    extra: dict = dataclasses.field(default_factory=dict)
    path: str | None = None

    def __len__(self) -> int:
        return len(self.t)

    @property
    def dt(self) -> float:
        """Nominal sample period [s], from the sidecar's rate."""
        return 1.0 / self.meta.sample_rate_hz

    @property
    def outputs(self) -> np.ndarray:
        """Measured `(theta, i, x, f)`, shape `(N, 4)`: the simulator's output order."""
        return np.stack([self.theta, self.i, self.x, self.f], axis=1)

    def window(self, start: int, stop: int) -> Log:
        """Rows `start:stop` (time kept as recorded)."""
        cut = lambda a: None if a is None else a[start:stop]  # noqa: E731
        return dataclasses.replace(
            self,
            t=self.t[start:stop],
            u=self.u[start:stop],
            i=self.i[start:stop],
            theta=self.theta[start:stop],
            x=self.x[start:stop],
            f=self.f[start:stop],
            x_ref=cut(self.x_ref),
            extra={k: v[start:stop] for k, v in self.extra.items()},
        )

    def fingerprint(self) -> str:
        """SHA-256 (hex) of the required channels' samples as float64: the same
        recording under any name, place or file format, and a different one on
        any change of a sample."""
        h = hashlib.sha256(b"tsa-log/1")
        for name in REQUIRED:
            h.update(np.ascontiguousarray(getattr(self, _FIELDS[name]), dtype="<f8").tobytes())
        return h.hexdigest()

    def columns(self) -> dict[str, np.ndarray]:
        cols = {name: getattr(self, field) for name, field in _FIELDS.items()}
        if self.x_ref is None:
            del cols["x_ref_m"]
        cols.update(self.extra)
        return cols


# --- reading -------------------------------------------------------------------


def sidecar_path(path) -> Path:
    path = Path(path)
    return path.with_suffix(".json")


def _read_sidecar(path: Path) -> LogMeta:
    side = sidecar_path(path)
    if not side.exists():
        raise SidecarError(side, None, None, f"sidecar missing (every log needs {side.name})")
    try:
        d = json.loads(side.read_text())
    except json.JSONDecodeError as e:
        raise SidecarError(side, None, None, f"not valid JSON (line {e.lineno}: {e.msg})") from None
    return meta_from_json(d, side)


def meta_from_json(d: Mapping, where="sidecar") -> LogMeta:
    """Validate a sidecar dictionary and build its `LogMeta`."""
    if not isinstance(d, Mapping):
        raise SidecarError(where, None, None, "must be a JSON object")
    if d.get("format") != FORMAT:
        raise SidecarError(where, None, "format", f"format is {d.get('format')!r}, expected {FORMAT!r}")
    rate = d.get("sample_rate_hz")
    if not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise SidecarError(where, None, "sample_rate_hz", f"must be a positive number, got {rate!r}")
    rig = d.get("rig") or {}
    if not isinstance(rig, Mapping):
        raise SidecarError(where, None, "rig", "must be an object")
    units = d.get("units") or {}
    for col, unit in units.items():
        want = _unit_of(col)
        if col in _FIELDS and unit != want:
            raise UnitError(where, None, col, f"sidecar states unit {unit!r}; tsa-log/1 requires {want!r}")
    known = {"format", "sample_rate_hz", "rig", "nominal", "notes", "sensors"}
    return LogMeta(
        sample_rate_hz=float(rate),
        rig=RigConfig.from_dict(rig),
        nominal={k: v for k, v in (d.get("nominal") or {}).items()},
        notes=d.get("notes") or "",
        sensors=d.get("sensors") or {},
        extra={k: v for k, v in d.items() if k not in known},
    )


def _unit_of(column: str) -> str:
    return column.split("_", 1)[1] if "_" in column else ""


def _base_of(column: str) -> str:
    return column.rsplit("_", 1)[0] if "_" in column else column


def _parse_cell(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def read_log(path) -> Log:
    """Read a `tsa-log/1` CSV and its sidecar; raise a `LogError` subclass naming
    file, row and column for anything it cannot be sure of."""
    path = Path(path)
    if not path.exists():
        raise LogError(path, None, None, "file not found")
    if path.is_dir():
        raise LogError(path, None, None, "is a folder, not a log file")
    meta = _read_sidecar(path)
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise MissingColumnError(path, 0, None, "empty file (no header row)") from None
        rows = list(reader)
    _check_header(path, header)
    index = {name: k for k, name in enumerate(header)}
    wanted = [c for c in REQUIRED + OPTIONAL if c in index]
    data = {c: np.empty(len(rows)) for c in wanted}
    extra_text = {c: [] for c in header if c not in data}
    for r, cells in enumerate(rows, start=1):
        if len(cells) != len(header):
            raise NonNumericError(path, r, None, f"{len(cells)} cells where the header has {len(header)}")
        for c in wanted:
            text = cells[index[c]].strip()
            value = _parse_cell(text)
            if value is None:
                what = "empty cell" if not text else f"not a number: {text!r}"
                raise NonNumericError(path, r, c, what)
            data[c][r - 1] = value
        for c in extra_text:
            extra_text[c].append(cells[index[c]])
    if not rows:
        raise NonNumericError(path, None, None, "no data rows")
    extra = {}
    for c, texts in extra_text.items():
        values = [_parse_cell(t) for t in texts]
        extra[c] = np.array(values, float) if all(v is not None for v in values) else np.array(texts)
    return _assemble(path, data, meta, extra)


def _check_header(path, header):
    seen = set()
    for c in header:
        if c in seen:
            raise MissingColumnError(path, 0, c, "column appears twice in the header")
        seen.add(c)
    for col in REQUIRED:
        if col in seen:
            continue
        base = _base_of(col)
        other = [h for h in header if _base_of(h) == base and h != col]
        if other:
            raise UnitError(
                path,
                0,
                other[0],
                f"unit {_unit_of(other[0])!r}; tsa-log/1 requires {col!r} in {_unit_of(col)!r}",
            )
        raise MissingColumnError(path, 0, col, f"required column missing (header: {', '.join(header)})")


def check_arrays(path, data: dict[str, np.ndarray], meta: LogMeta) -> None:
    """The checks on values: finite, time increasing, rate, plausible units."""
    for c, a in data.items():
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise NonFiniteError(path, int(bad[0]) + 1, c, f"value {float(a[bad[0]])} is not finite")
    t = data["t_s"]
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = int(bad[0])
        raise NonIncreasingTimeError(
            path, k + 2, "t_s", f"time {float(t[k + 1])!r} does not exceed the previous {float(t[k])!r}"
        )
    if steps.size:
        expected = 1.0 / meta.sample_rate_hz
        median = float(np.median(steps))
        if abs(median - expected) > RATE_TOLERANCE * expected:
            off = np.flatnonzero(np.abs(steps - expected) > RATE_TOLERANCE * expected)
            raise SampleRateError(
                path,
                int(off[0]) + 2,
                "t_s",
                f"sample interval {median:.6g} s ({1 / median:.6g} Hz, median) disagrees with the "
                f"sidecar's {meta.sample_rate_hz:g} Hz by more than {RATE_TOLERANCE:.0%}",
            )
    supply = meta.rig.supply_v
    limits = dict(_PLAUSIBLE)
    if supply:
        limits["u_V"] = min(limits["u_V"], 2.0 * supply)
    for c, a in data.items():
        if c not in limits:
            continue
        over = np.flatnonzero(np.abs(a) > limits[c])
        if over.size:
            k = int(over[0])
            raise UnitError(
                path,
                k + 1,
                c,
                f"value {a[k]:g} exceeds {limits[c]:g} {_unit_of(c)}: cannot be sure the column is in {_unit_of(c)}",
            )


def _assemble(path, data, meta, extra) -> Log:
    check_arrays(path, data, meta)
    return Log(
        t=data["t_s"],
        u=data["u_V"],
        i=data["i_A"],
        theta=data["theta_rad"],
        x=data["x_m"],
        f=data["f_N"],
        x_ref=data.get("x_ref_m"),
        meta=meta,
        extra=extra,
        path=str(path),
    )


def read_mat(path, mapping: Mapping[str, str], meta: LogMeta | Mapping | str | os.PathLike) -> Log:
    """Read a MATLAB `.mat` file (scipy) given `mapping` from log column names
    (`t_s`, `u_V`, ...) to MAT variables; `name:k` picks column k (0-based) of a
    matrix. `meta` is a `LogMeta`, a sidecar dict, or the path of a sidecar."""
    try:
        from scipy.io import loadmat
    except ImportError as e:  # pragma: no cover - scipy is in the test extra
        raise ImportError("reading .mat files needs scipy: pip install 'tsa-jax[mat]'") from e
    path = Path(path)
    if isinstance(meta, (str, os.PathLike)):
        side = Path(meta)
        meta = meta_from_json(json.loads(side.read_text()), side)
    elif not isinstance(meta, LogMeta):
        meta = meta_from_json(meta, path)
    mat = loadmat(path, squeeze_me=False)
    missing = [c for c in REQUIRED if c not in mapping]
    if missing:
        raise MissingColumnError(path, None, missing[0], "no MAT variable mapped to this required column")
    data, extra, n = {}, {}, None
    for col, spec in mapping.items():
        name, _, k = spec.partition(":")
        if name not in mat:
            raise MissingColumnError(path, None, col, f"MAT variable {name!r} not in the file")
        arr = np.asarray(mat[name])
        if not np.issubdtype(arr.dtype, np.number):
            raise NonNumericError(path, None, col, f"MAT variable {name!r} is not numeric")
        arr = arr.astype(float)
        arr = arr[:, int(k)] if k else arr.reshape(-1)
        if n is not None and arr.size != n:
            raise NonNumericError(path, None, col, f"{arr.size} samples where other columns have {n}")
        n = arr.size
        (data if col in _FIELDS else extra)[col] = arr
    return _assemble(path, data, meta, extra)


# --- writing -------------------------------------------------------------------


def write_log(path, log: Log) -> Path:
    """Write `log` as CSV (shortest round-trip float text) plus its sidecar;
    raise `read_log`'s `LogError` for a log it would refuse (a simulation that
    diverged: NaNs), writing nothing."""
    path = Path(path)
    cols = log.columns()
    check_arrays(path, {c: a for c, a in cols.items() if c in REQUIRED + OPTIONAL}, log.meta)
    names = list(cols)
    n = len(log)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        arrays = [cols[c] for c in names]
        for k in range(n):
            w.writerow([_fmt(a[k]) for a in arrays])
    sidecar_path(path).write_text(json.dumps(log.meta.to_json(), indent=2) + "\n")
    return path


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v) + 0.0)  # + 0.0 writes -0.0 as 0.0
    return str(v)


class LogWriter:
    """Append samples to a `tsa-log/1` file as they arrive (the hardware loop).

    The sidecar and header are written at once; rows are buffered and flushed to
    the OS at least every `flush_s` seconds, and `close` fsyncs, so a crash loses
    at most the last `flush_s` of data and the file stays readable.
    """

    BUFFER_BYTES = 1 << 22  # 4 MiB: 100 ms of rows at 1 kHz is ~25 kB

    def __init__(self, path, meta: LogMeta, columns, flush_s: float = 0.1):
        import time

        self.path = Path(path)
        self.columns = list(columns)
        missing = [c for c in REQUIRED if c not in self.columns]
        if missing:
            raise ValueError(f"LogWriter needs the columns {missing}")
        sidecar_path(self.path).write_text(json.dumps(meta.to_json(), indent=2) + "\n")
        # A buffer far larger than `flush_s` of rows, so that the OS only ever
        # receives whole rows (at `flush`): the file on disk always ends at a
        # row boundary, readable mid-run and after a crash.
        self._fh = open(self.path, "w", newline="", buffering=self.BUFFER_BYTES)
        self._fh.write(",".join(self.columns) + "\n")
        self._flush_s = flush_s
        self._clock = time.monotonic
        self._last = self._clock()
        self._fh.flush()

    def write(self, row) -> None:
        """One sample: a mapping by column name, or a sequence in column order."""
        if isinstance(row, Mapping):
            row = [row[c] for c in self.columns]
        self._fh.write(",".join(_fmt(float(v)) for v in row) + "\n")
        now = self._clock()
        if now - self._last >= self._flush_s:
            self.flush()

    def flush(self) -> None:
        """Hand the rows written so far to the OS (whole rows only)."""
        self._fh.flush()
        self._last = self._clock()

    def close(self) -> None:
        if self._fh.closed:
            return
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
