"""tsa_jax.hil: the NumPy-only side that drives a rig (no JAX is imported here).

`controllers` loads a `controller.json` (schema `tsa-controller/1`) and steps
the controller it describes (`load_controller`).
"""
