"""Replay a log's input through a model: what `simulate` writes."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax.logs import Log

from ._fitlogs import FIT_SUBSTEPS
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
