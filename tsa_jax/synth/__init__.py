"""Synthetic rig: realistic `tsa-log/1` logs from the plant, with any catalogue
effects, a data-collection controller and the seed rig's sensors."""

from ._generate import SynthConfig, generate, multisine, safe_twist_range
from ..sensors import Channel, SensorModel

__all__ = ["Channel", "SensorModel", "SynthConfig", "generate", "multisine", "safe_twist_range"]
