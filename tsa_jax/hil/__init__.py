"""tsa_jax.hil: the NumPy-only side that drives a rig over a serial port (no JAX).

`controllers` loads a `controller.json` (schema `tsa-controller/1`) and steps
the controller it describes (`load_controller`); `protocol` (frames and
messages, hil/PROTOCOL.md), `link` (a serial port of frames), `session` (the
conversation with the device), `trajectory`, `safety`, `clock` (the fixed-rate
loop), `logger` (tsa-log/1 with timing columns), `runtime` (the loop) and
`python -m tsa_jax.hil run`.
"""
