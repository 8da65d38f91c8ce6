"""Synthetic rig: realistic `tsa-log/1` logs from the plant, with any catalogue
effects, a data-collection controller and the seed rig's sensors."""

from ..sensors import Channel, SensorModel
from ._generate import SynthConfig, generate, multisine, safe_twist_range

__all__ = ["Channel", "SensorModel", "SynthConfig", "generate", "multisine", "safe_twist_range"]
