"""`python -m tsa_jax.tune`: the batched search, sharding over two CPU devices,
the command line, and a controller file the NumPy runtime loads."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from tsa_jax._cli import run
from tsa_jax.hil.controllers import load_controller
from tsa_jax.paramsfile import read_params
from tsa_jax.tune.__main__ import main

EXAMPLE = Path("examples/truth/example.truth.json")

TINY = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from tsa_jax.control.scenario import example_rig
from tsa_jax.paramsfile import read_params
from tsa_jax.tune import build, candidates, evaluate_gain_sets
values = read_params("examples/truth/example.truth.json")["values"]
problem = build("arc", values, example_rig(), n_plants=2, seed=3, reference={"duration_s": 1.0},
                dtype=jnp.float64)
J, m = evaluate_gain_sets(problem, candidates(problem, 3, seed=4), chunk=2, progress=False)
print(json.dumps({"devices": len(jax.devices()), "J": J.tolist(), "max_err": m["max_err"].tolist()}))
"""


def test_batch_sharded_over_two_cpu_devices_equals_one_device():
    """The same 3 gain sets x 2 plants (6 closed loops, chunks of 2 split over 2
    devices) give the same objective as on one device."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    runs = []
    for e in (env, {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}):
        out = subprocess.run([sys.executable, "-c", TINY], capture_output=True, text=True, env=e, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    two, one = runs
    assert (two["devices"], one["devices"]) == (2, 1)
    assert np.isfinite(one["J"]).all()
    np.testing.assert_allclose(two["J"], one["J"], rtol=1e-9)
    np.testing.assert_allclose(two["max_err"], one["max_err"], rtol=1e-9)


def test_tune_writes_a_controller_the_numpy_runtime_loads(tmp_path, capsys, monkeypatch):
    import tsa_jax.tune._search as S

    seen = {}  # the problem the command built, and how it searched it
    real = S.tune
    monkeypatch.setattr(S, "tune", lambda problem, **kw: (seen.update(problem=problem, **kw), real(problem, **kw))[1])
    out = tmp_path / "controller.json"
    # the gradient refinement is tested below on its own (compiling it is what costs)
    argv = [
        "--params",
        str(EXAMPLE),
        "-o",
        str(out),
        "--candidates",
        "6",
        "--plants",
        "2",
        "--steps",
        "0",
        "--duration",
        "2",
        "--quiet",
    ]
    assert run(main, argv) == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "tsa-controller/1" and doc["kind"] == "arc"
    # without refinement, the file's gains are the batch's best, as scored again
    problem = seen["problem"]
    cands = S.candidates(problem, 6, seed=seen["seed"])
    J, _ = S.evaluate_gain_sets(problem, cands, progress=False)
    score = S._aggregate(np.where(np.isfinite(J), J, np.inf))
    best = int(np.argmin(score))
    assert doc["tuning"]["score"] == pytest.approx(score[best], rel=1e-6)
    assert doc["tuning"]["default_score"] == pytest.approx(score[0], rel=1e-6)
    assert doc["tuning"]["source"] == ("default" if best == 0 else "search")
    assert doc["gains"] == pytest.approx({k: float(v[best]) for k, v in cands.items()}, rel=1e-12)
    assert doc["tuning"]["closed_loops"] == 12
    assert len(doc["tuning"]["max_err_mm"]) == 2
    ctrl = load_controller(out)
    rest = {"theta": 31.4, "i": 0.03, "x": 0.0, "f": 13.9}
    ctrl.reset(rest)
    u = ctrl.step(rest, {"x": 0.0, "dx": 0.0, "ddx": 0.0})
    assert np.isfinite(u) and abs(u) <= ctrl.limits["supply_v"]
    # the model in the file is the identified one
    assert doc["model"]["params"]["R"] == read_params(EXAMPLE)["values"]["R"]


def _cli(argv):
    return subprocess.run([sys.executable, "-m", "tsa_jax.tune", *argv], capture_output=True, text=True, timeout=300)


def test_tune_help_exits_0():
    out = _cli(["--help"])
    assert out.returncode == 0 and "--params" in out.stdout


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--params", "missing.json", "-o", "x.json"], "file not found"),
        (["--params", str(EXAMPLE), "-o", "x.json", "--rate", "0"], "--rate"),
        (["--params", str(EXAMPLE), "-o", "x.json", "--candidates", "0"], "--candidates"),
        (["--params", str(EXAMPLE)], "required"),
        (["--params", str(EXAMPLE), "-o", "x.json", "--amplitude-mm", "400"], "safe twist range allows"),
        (["--params", str(EXAMPLE), "-o", str(EXAMPLE)], "is one of this command's inputs"),
        (["--params", str(EXAMPLE), "-o", str(EXAMPLE.parent)], "is a folder, not a file"),
    ],
)
def test_tune_usage_errors_exit_2_with_one_line(argv, message, capsys):
    assert run(main, argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_tune_needs_a_rig_block(tmp_path, capsys):
    doc = json.loads(EXAMPLE.read_text())
    doc.pop("rig")
    p = tmp_path / "norig.json"
    p.write_text(json.dumps(doc))
    assert run(main, ["--params", str(p), "-o", str(tmp_path / "c.json")]) == 2
    assert "rig" in capsys.readouterr().err


def test_sampled_plants_follow_stderr_and_the_default_spread():
    from tsa_jax.tune import sample_values

    values = read_params(EXAMPLE)["values"]
    draws, sig = sample_values(values, {"R": 0.97}, 400, seed=0, default_sigma=0.05)
    assert draws[0] == values
    R = np.log([d["R"] / values["R"] for d in draws[1:]])
    J = np.log([d["J"] / values["J"] for d in draws[1:]])
    assert sig["R"] == pytest.approx(0.1) and sig["J"] == pytest.approx(0.05)
    assert np.std(R) == pytest.approx(0.1, rel=0.15) and np.std(J) == pytest.approx(0.05, rel=0.15)
    assert np.abs(R).max() <= 2.5 * 0.1 + 1e-12


def test_refinement_lowers_the_smooth_objective():
    import jax

    from tsa_jax.control.scenario import example_rig
    from tsa_jax.tune import build, refine

    with jax.enable_x64(False):
        problem = build(
            "lqr",
            read_params(EXAMPLE)["values"],
            example_rig(),
            n_plants=2,
            seed=0,
            reference={"duration_s": 2.0},
            dtype=jnp.float32,
        )
        start = {k: problem.doc["gains"][k] * (0.3 if k == "k_p" else 1.0) for k in problem.names}
        _, history = refine(problem, start, steps=6, lr=0.1, progress=False)
    assert history[-1] < history[0]
