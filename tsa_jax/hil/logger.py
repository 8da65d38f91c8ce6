"""The run log: `tsa-log/1` (readable by `read_log` and `identification fit`)
with the loop's timing columns, streamed by `tsa_jax.logs.LogWriter` (whole
rows reach the OS at least every 100 ms; fsync at the end).

Row k is tick k: `t_s = k / rate` (the scheduled time), the measurement taken
at that tick, and `u_V`, the voltage commanded from it (held until the next
row). Beyond the format's columns:

    x_ref_m, dx_ref_m_s   the reference
    t_host_s              when the tick actually started [s since the start]
    late_us               start - scheduled time [us]
    rtt_us                SAMPLE sent -> TELEMETRY received [us]
    ctrl_us               controller step time [us]
    busy_us               the previous tick's work time [us]
    overruns              missed deadlines so far (cumulative)
    tlm_ok                1 if this tick's telemetry came, 0 if the previous
                          measurement was repeated
    skipped               1 for a tick the loop woke too late to run: the row
                          holds the previous command and measurement (so the
                          log stays on its uniform grid), 0 otherwise
    dev_t_s               device time of the sample [s]
    u_dev_V               voltage the device was applying when it sampled
    status                device status flags (hil/PROTOCOL.md)
    rx_errors             frames the device has dropped (cumulative, wraps)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..logs import LogMeta, LogWriter, sidecar_path

COLUMNS = (
    "t_s", "u_V", "i_A", "theta_rad", "x_m", "f_N", "x_ref_m", "dx_ref_m_s",
    "t_host_s", "late_us", "rtt_us", "ctrl_us", "busy_us", "overruns", "tlm_ok", "skipped",
    "dev_t_s", "u_dev_V", "status", "rx_errors",
)  # fmt: skip


class RunLog:
    """A `LogWriter` over `COLUMNS`; `finish(result)` adds the run's outcome to the
    sidecar (under `hil.result`) and fsyncs."""

    def __init__(self, path, meta: LogMeta, flush_s: float = 0.1):
        self.path = Path(path)
        self.meta = meta
        self._writer = LogWriter(self.path, meta, COLUMNS, flush_s=flush_s)
        self.rows = 0

    def write(self, row) -> None:
        self._writer.write(row)
        self.rows += 1

    def finish(self, result: dict | None = None) -> None:
        self._writer.close()
        if result is None:
            return
        doc = self.meta.to_json()
        doc.setdefault("hil", {})["result"] = result
        side = sidecar_path(self.path)
        tmp = side.with_name(side.name + ".tmp")
        with open(tmp, "w") as fh:
            fh.write(json.dumps(doc, indent=2) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, side)
