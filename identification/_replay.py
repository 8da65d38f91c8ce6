"""Replay a log's input through a model: what `simulate` writes."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax.logs import Log

from ._fitlogs import FIT_SUBSTEPS
from ._locate import CHANNELS
from ._tsa import TSAFitModel


def replay(values: dict[str, float], log: Log, substeps: int = FIT_SUBSTEPS) -> Log:
    """The log with its measured channels replaced by the model's prediction from
    the first sample's estimated state under the logged input (open loop). `p0`
    is derived from this log's rest state, as in fitting."""
    model, data = TSAFitModel.from_log(log)
    params = model.params({k: jnp.asarray(v) for k, v in values.items() if k != "p0"})
    feats = model.start_features(data, np.array([0]))
    y0 = model.initial_states(params, {k: jnp.asarray(v) for k, v in feats.items()})[0]
    out = np.asarray(T.simulate(model.plant, params, jnp.asarray(log.u), y0, log.dt, substeps).outputs)
    notes = f"predicted by tsa-jax from {log.path or 'a log'} (open-loop replay of u_V)"
    meta = dataclasses.replace(log.meta, notes=notes)
    return dataclasses.replace(
        log, theta=out[:, 0], i=out[:, 1], x=out[:, 2], f=out[:, 3], meta=meta, extra={}, path=None
    )


def replay_nrmse(measured: Log, predicted: Log) -> dict[str, float]:
    """Per channel, RMS(predicted - measured) / std(measured) over the whole log
    (DESIGN.md section 5's `val_nrmse`, of an open-loop replay rather than of
    windows started from the data). A channel that does not vary gets inf."""
    out = {}
    for c in CHANNELS:
        m, e = getattr(measured, c), getattr(predicted, c) - getattr(measured, c)
        sd = float(np.std(m))
        out[c] = float(np.sqrt(np.mean(e**2)) / sd) if sd > 0 else float("inf")
    return out
