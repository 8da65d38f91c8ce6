"""What the fitting engine needs of a plant.

A `FitModel` is an `equinox.Module` that wraps a simulatable plant (a
`tsa_jax.AbstractPlant`: vector field, substep, output map) with what fitting
needs on top: parameter metadata, how named parameter values become the plant's
parameters (derived quantities included), and how a window's initial state is
estimated from the data. The TSA rig (`TSAFitModel`) is the built-in one; see
`identification/examples/linear_stage.py` for a user-defined plant.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from tsa_jax import AbstractPlant, ParamSpec

from ._data import LogData


class FitModel(eqx.Module):
    """Interface of an identifiable plant (one instance per log)."""

    plant: eqx.AbstractVar[AbstractPlant]

    @abc.abstractmethod
    def specs(self) -> tuple[ParamSpec, ...]:
        """Every parameter the model knows: name, unit, nominal, bounds, transform."""

    @abc.abstractmethod
    def params(self, values: dict[str, Array]):
        """The plant's parameter pytree from named values (derived ones computed)."""

    @abc.abstractmethod
    def start_features(self, data: LogData, starts: np.ndarray) -> dict[str, np.ndarray]:
        """Smoothed measurements at the window starts, (W,) arrays, from which
        `initial_states` builds the states (NumPy; computed once)."""

    @abc.abstractmethod
    def initial_states(self, params, features: dict[str, Array]) -> Array:
        """Initial states (W, n_states) of the windows, differentiable in `params`."""

    def nuisance_scales(self) -> dict[int, float]:
        """State index -> scale of a free per-window initial-state correction."""
        return {}

    def unresolved(self, values: dict[str, float], dt: float) -> dict[str, str]:
        """Parameters whose only trace at sample period `dt` lies below what the
        data resolve, with the reason; they are held, not fitted. Default: none."""
        return {}

    def priors(self) -> dict[str, float]:
        """Ridge weights w of a Gaussian prior on parameters (residual w z in
        the fitted coordinate z, added wherever the name is free). Default: none."""
        return {}

    def hold_first(self) -> tuple[str, ...]:
        """Parameters held at their start for a few steps before the rest of the
        fit frees them (when they can trap a fit from a poor start). Default: none."""
        return ()

    def penalties(self, params, h) -> Array:
        """Residuals (in noise units) that are zero wherever the fixed-step
        integrator with substep `h` [s] is valid for `params`, and grow steeply
        outside; appended to the fit's residuals. Default: none."""
        return jnp.zeros(0, h.dtype)

    def initial_guess(self, data: LogData, values: dict[str, float]) -> dict[str, float]:
        """Starting values from the data where the model can say (equation error);
        `values` are the current ones. Default: none."""
        return {}
