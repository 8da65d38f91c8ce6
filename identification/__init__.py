"""Identification of TSA rig parameters from logs, and the diagnosis of missing physics.

The engine (multiple-shooting output-error fit, Gauss-Newton uncertainty) is
generic over `FitModel`s; `TSAFitModel` is the built-in rig.
"""

from ._data import LogData, Windows, cut_windows
from ._diagnose import diagnose_log, validation_loss
from ._fit import FitOptions, FitResult, Problem, fit, residuals, simulate_windows
from ._fitlogs import BASELINE_FREE, fit_logs, params_document, start_values
from ._idim import equation_error_estimates
from ._ktau import fit_k_tau
from ._model import FitModel
from ._replay import replay
from ._tsa import TSAFitModel, log_data, rest_state
from ._uncertainty import Uncertainty, uncertainty

__all__ = [
    "BASELINE_FREE",
    "FitModel",
    "FitOptions",
    "FitResult",
    "LogData",
    "Problem",
    "TSAFitModel",
    "Uncertainty",
    "Windows",
    "cut_windows",
    "diagnose_log",
    "validation_loss",
    "equation_error_estimates",
    "fit",
    "fit_k_tau",
    "fit_logs",
    "log_data",
    "params_document",
    "replay",
    "rest_state",
    "residuals",
    "simulate_windows",
    "start_values",
    "uncertainty",
]
