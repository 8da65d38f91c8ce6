"""The NumPy runtime's controllers (`tsa_jax.hil.controllers`): no JAX, the
same voltages as the JAX controllers over whole closed loops, the interface the
HIL runtime calls."""

import json
import math
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from tsa_jax.control import design as D
from tsa_jax.control import from_document, references, simulate
from tsa_jax.control import scenario as S
from tsa_jax.hil.controllers import Controller, load_controller


def test_importing_the_runtime_controllers_does_not_import_jax():
    code = (
        "import sys, tsa_jax.hil, tsa_jax.hil.controllers as c; "
        "assert 'jax' not in sys.modules, 'jax imported'; print(c.KINDS)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "arc" in out.stdout


def _example(rate):
    truth = json.load(open("examples/truth/example.truth.json"))["truth"]["values"]
    n = int(round(6.0 * rate))
    ref = references.sine(np.arange(n) / rate, 0.009, 6.0)
    sc = S.make(S.example_rig(), truth, ref, rate, theta0=5 * 2 * math.pi, limits=(12.0, 0.0, 250.0, 1.5))
    return sc, truth, ref


@pytest.mark.parametrize(("kind", "rate"), [("arc", 100.0), ("arc_seed", 100.0), ("lqr", 100.0), ("arc", 1000.0)])
def test_numpy_runtime_matches_jax_over_a_closed_loop(kind, rate):
    """float64 closed loop with the JAX controller (example rig, quantised and
    noisy sensors); the NumPy controller, fed the same measurements, returns
    the same voltages to 1e-9 V at every step."""
    sc, truth, ref = _example(rate)
    doc = D.design(kind, truth, sc.rig, ref, rate)
    cl, _ = simulate(
        from_document(doc, jnp.float64),
        sc.plant,
        sc.params,
        sc.y0,
        jnp.asarray(ref),
        sc.dt,
        sc.substeps,
        jnp.asarray(sc.quanta),
        jnp.asarray(sc.noise),
    )
    meas, u_jax = np.asarray(cl.meas), np.asarray(cl.u)
    assert np.ptp(u_jax) > 1.0  # a real manoeuvre, not a constant voltage
    doc = json.loads(json.dumps(doc))  # through JSON, as the runtime reads it
    for fast in (True, False):  # the ARC's written-out float step, and the shared law on floats
        ctrl = Controller(doc, fast=fast)
        ctrl.reset(dict(zip(("theta", "i", "x", "f"), meas[0], strict=True)))
        u_np = np.array(
            [
                ctrl.step(
                    {"t": k * sc.dt, "theta": m[0], "i": m[1], "x": m[2], "f": m[3]},
                    {"x": r[0], "dx": r[1], "ddx": r[2]},
                )
                for k, (m, r) in enumerate(zip(meas, ref, strict=True))
            ]
        )
        assert np.abs(u_np - u_jax).max() <= 1e-9, fast


def test_runtime_interface(tmp_path):
    sc, truth, ref = _example(100.0)
    doc = D.design("arc", truth, sc.rig, ref, 100.0)
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(doc))
    ctrl = load_controller(str(path))
    assert (ctrl.kind, ctrl.rate_hz) == ("arc", 100.0)
    assert ctrl.limits["supply_v"] == 12.0 and ctrl.limits["theta_max_rad"] > ctrl.limits["theta_min_rad"] > 0
    rest = {"t": 0.0, "theta": np.float64(31.4), "i": 0.03, "x": 0.0, "f": 13.9}
    ctrl.reset(rest)
    u = ctrl.step(rest, {"x": 0.0, "dx": 0.0, "ddx": 0.0})
    assert isinstance(u, float) and abs(u) < 1.0  # holding the load at rest needs little voltage
    # a reference far above the load saturates at the supply, never beyond
    for _ in range(5):
        u = ctrl.step(rest, {"x": 0.05, "dx": 0.0, "ddx": 0.0})
    assert u == 12.0
    # the twist guard: above theta_max the controller does not twist further
    high = dict(rest, theta=ctrl.limits["theta_max_rad"] + 1.0)
    assert ctrl.step(high, {"x": 0.05, "dx": 0.0, "ddx": 0.0}) <= 0.0
    # a NaN reading never becomes a NaN voltage
    assert ctrl.step(dict(rest, f=float("nan")), {"x": 0.0, "dx": 0.0, "ddx": 0.0}) == 0.0
