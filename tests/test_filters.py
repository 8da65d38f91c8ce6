"""Noise estimates of a channel, with and without the input taken out."""

import numpy as np
import pytest

from identification._filters import noise_std
from identification._tsa import log_data
from tsa_jax.sensors import SensorModel
from tsa_jax.synth import SynthConfig, generate

R = 9.7  # Ohm: the current follows the voltage within a sample (L / R = 31 us)


def _current_like(seed, n=6000, dt=0.01, sigma=0.01, dither=0.2):
    """i_k = slow part + u_{k-1} / R + white noise: a held voltage with a dither."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    u = 3.0 * np.sin(2 * np.pi * 0.3 * t) + dither * rng.standard_normal(n)
    i = 0.05 * np.sin(2 * np.pi * 0.1 * t) + np.concatenate([[0.0], u[:-1]]) / R
    noise = sigma * rng.standard_normal(n)
    return u, i + noise, float(np.std(noise))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_part_of_a_channel_that_follows_the_input_is_not_counted_as_noise(seed):
    u, i, sigma = _current_like(seed)
    assert noise_std(i, u=u) == pytest.approx(sigma, rel=0.03)
    # blind to the input, the dither's 0.2 V / R = 21 mA counts as noise
    assert noise_std(i) > 2.0 * sigma


def test_a_channel_the_input_does_not_reach_keeps_its_estimate():
    rng = np.random.default_rng(5)
    t = np.arange(6000) * 0.01
    u = 0.2 * rng.standard_normal(t.size)
    y = np.sin(2 * np.pi * 0.2 * t) + 0.03 * rng.standard_normal(t.size)
    assert noise_std(y, u=u) == pytest.approx(noise_std(y), rel=0.01)
    assert noise_std(y, u=np.zeros_like(u)) == pytest.approx(noise_std(y), rel=1e-3)


def test_a_constant_channel_falls_back_to_its_quantisation_noise():
    y, u = np.full(500, 0.4), np.random.default_rng(0).standard_normal(500)
    assert noise_std(y, 0.1, u=u) == pytest.approx(0.1 / np.sqrt(12.0))


@pytest.mark.parametrize("excitation", ["multisine", "steps"])
def test_a_synthetic_logs_current_noise_is_the_sensors(excitation):
    """The synthetic rig's current: 10 mA of white noise, under a 0.2 V dither
    (multisine) or 3 V steps every 50 ms: both gave 2.2 and 7.3 times that
    before the input was taken out."""
    cfg = SynthConfig(duration_s=20.0, seed=3, excitation=excitation)
    log, _ = generate(cfg)
    sensors = SensorModel.seed_rig(cfg.rig)
    i = log_data(log).names.index("i")
    assert log_data(log).sigma[i] == pytest.approx(sensors.i.noise_std, rel=0.05)
