"""The rig emulator: a simulated TSA rig behind a pseudo-terminal that speaks the
firmware's protocol (`python -m hil.emulator`). NumPy only, no JAX.

`RigModel` (the plant and its sensors in real time), `Device` (the firmware's
rules), `PtyPort` (the paced, fault-injecting cable) and `Emulator` (the loop).
"""

from .device import Device, DeviceSpec
from .loop import Emulator
from .port import Faults, PtyPort
from .rig import Reading, RigModel

__all__ = ["Device", "DeviceSpec", "Emulator", "Faults", "PtyPort", "Reading", "RigModel"]
