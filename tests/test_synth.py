"""The synthetic rig and its command line."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from tsa_jax import RigConfig, logs
from tsa_jax._cli import run
from tsa_jax.paramsfile import read_params
from tsa_jax.synth import SensorModel, SynthConfig, generate
from tsa_jax.synth.__main__ import main


@pytest.fixture(scope="module")
def short():
    return generate(SynthConfig(duration_s=8.0, seed=5, values={"f_asym": 0.15}))


def test_help_exits_zero():
    res = subprocess.run([sys.executable, "-m", "tsa_jax.synth", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--effect" in res.stdout


def test_cli_writes_log_sidecar_and_truth_that_round_trip(tmp_path):
    out = tmp_path / "s.csv"
    rc = main(
        [
            "-o",
            str(out),
            "--duration",
            "3",
            "--seed",
            "2",
            "--effect",
            "deadzone:u_dz=0.4",
            "--param",
            "k_s=50000",
            "--rig",
            "spring_k_n_per_m=200",
        ]
    )
    assert rc == 0
    log = logs.read_log(out)
    assert len(log) == 300 and log.meta.rig.spring_k_n_per_m == 200
    assert log.meta.sensors["x_m"]["quantum"] == pytest.approx(4e-5)
    truth = read_params(tmp_path / "s.truth.json")
    assert truth["effects"] == {"deadzone": {"u_dz": 0.4}}
    assert truth["values"]["k_s"] == 50000.0
    assert truth["truth"]["seed"] == 2
    # written and read back identically
    again = tmp_path / "again.csv"
    logs.write_log(again, log)
    back = logs.read_log(again)
    for k in ("t", "u", "i", "theta", "x", "f"):
        np.testing.assert_array_equal(getattr(back, k), getattr(log, k))


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--effect", "friction"], "unknown effect"),
        (["--param", "zz=1"], "not a baseline"),
        (["--rig", "colour=3"], "unknown rig key"),
        (["--duration", "-1"], "must be positive"),
        (["--x-phase", "0.7"], "--x-phase must lie in [-0.5, 0.5]"),
        (["-o", "log.json"], "name it .csv"),
        (["-o", "."], "is a folder, not a file"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, argv, message):
    assert run(main, ["-o", str(tmp_path / "x.csv"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_seeded_and_deterministic(short):
    log, _ = short
    again, _ = generate(SynthConfig(duration_s=8.0, seed=5, values={"f_asym": 0.15}))
    other, _ = generate(SynthConfig(duration_s=8.0, seed=6, values={"f_asym": 0.15}))
    np.testing.assert_array_equal(log.f, again.f)
    assert not np.array_equal(log.f, other.f)


def test_sensor_quantisation_as_on_the_seed_rig(short):
    log, _ = short
    q = 2 * np.pi / (64 * 19)
    np.testing.assert_allclose(log.theta / q, np.round(log.theta / q), atol=1e-6)
    np.testing.assert_allclose(log.x / 4e-5, np.round(log.x / 4e-5), atol=1e-6)
    np.testing.assert_allclose(log.f / 0.1, np.round(log.f / 0.1), atol=1e-6)
    assert SensorModel.seed_rig(log.meta.rig).theta.quantum == pytest.approx(q)


def test_x_grid_phase_offsets_the_rest_reading_by_a_fraction_of_a_quantum():
    """A real linear encoder's grid lies anywhere against the true rest position:
    with phase c, readings sit on the grid shifted by -c q, so the rest (x = 0)
    reads -c q, and every reading stays within half a quantum of the truth."""
    q, c = 4e-5, 0.3
    rng = np.random.default_rng(0)
    x = rng.uniform(-1e-3, 1e-3, 1000)
    read = SensorModel.seed_rig(RigConfig(), x_phase=c).x.measure(x, rng)
    np.testing.assert_allclose((read + c * q) / q, np.round((read + c * q) / q), atol=1e-9)
    assert np.abs(read - x).max() <= q / 2 + 1e-12
    ref = (np.round(x / q + c) - c) * q  # the grid's definition, written out
    np.testing.assert_allclose(read, ref, rtol=0, atol=1e-15)
    cfg = SynthConfig(duration_s=2.0, seed=5)
    log, _ = generate(dataclasses.replace(cfg, x_phase=c))
    log0, _ = generate(cfg)
    rest = log.t < 0.9
    np.testing.assert_allclose(log.x[rest], -c * q, atol=1e-12)
    np.testing.assert_array_equal(log0.x[rest], 0.0)
    np.testing.assert_array_equal(log.theta, log0.theta)  # the trajectory is the same


def test_starts_at_rest_then_excites_inside_safe_range(short):
    log, truth = short
    lo, hi = truth["truth"]["twist_range_rad"]
    rest = log.t < 0.9
    assert np.ptp(log.theta[rest]) <= 2 * np.pi / (64 * 19) + 1e-12
    assert log.theta.min() >= lo - 0.1 and log.theta.max() <= hi
    assert np.ptp(log.theta) > 20.0  # it moves
    assert np.abs(log.u).max() <= log.meta.rig.supply_v
    assert truth["effects"]["asymmetric_friction"]["f_up"] == pytest.approx(truth["params"]["f_c"] + 0.15)


def test_truth_is_not_in_the_sidecar(tmp_path, short):
    log, truth = short
    path = logs.write_log(tmp_path / "c.csv", log)
    side = json.loads(path.with_suffix(".json").read_text())
    assert "truth" not in side and "effects" not in side and "noise_std" not in json.dumps(side)
