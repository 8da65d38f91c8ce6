"""The emulator's parts without a pty: the device's rules (firmware behaviour)
and the simulated rig (the core's physics and sensors)."""

import math
import subprocess
import sys

import numpy as np
import pytest

from hil.emulator import Device, DeviceSpec, Reading, RigModel
from hil.emulator.__main__ import DEFAULT_RIG, build, parser
from tsa_jax.hil import protocol as P
from tsa_jax.numpy_plant import NumpyTSA

REST = Reading(motor_counts=6080, linear_counts=0, current_uA=0, force_mN=13900)


def frame(msg, seq=1):
    return P.Frame(msg, seq, 0)


def ready_device(spec=None):
    d = Device(spec or DeviceSpec())
    (reply,) = d.handle(frame(P.Hello()), 0.0, REST)
    assert isinstance(reply, P.Ready)
    return d


def armed_device(t=0.0):
    d = ready_device()
    (ack,) = d.handle(frame(P.Arm(), 2), t, REST)
    assert ack.result == P.Result.OK
    return d


# --- the device's rules ------------------------------------------------------------


def test_before_handshake_requests_are_refused_and_commands_ignored():
    d = Device()
    (ack,) = d.handle(frame(P.Arm(), 5), 0.0, REST)
    assert (ack.acked_type, ack.acked_seq, ack.result) == (P.MsgType.ARM, 5, P.Result.E_STATE)
    (ack,) = d.handle(frame(P.Sample(), 6), 0.0, REST)
    assert ack.result == P.Result.E_STATE
    assert d.handle(frame(P.Command(3000)), 0.0, REST) == []
    assert d.u_mV == 0 and not d.armed


def test_hello_of_another_version_is_refused():
    d = Device()
    (reply,) = d.handle(frame(P.Hello(2)), 0.0, REST)
    assert reply == P.Refused(P.VERSION, 2)
    assert not d.handshake
    (ack,) = d.handle(frame(P.Arm()), 0.0, REST)
    assert ack.result == P.Result.E_STATE


def test_ready_reports_the_spec():
    spec = DeviceSpec(counts_per_rev=2432, supply_mV=24000, firmware_id="x")
    (r,) = Device(spec).handle(frame(P.Hello()), 0.0, REST)
    assert (r.counts_per_rev, r.supply_mV, r.watchdog_ms, r.firmware_id) == (2432, 24000, 50, "x")


def test_commands_apply_only_while_armed_and_are_pwm_quantised():
    d = ready_device()
    d.handle(frame(P.Command(2000), 3), 0.0, REST)
    assert d.u_mV == 0
    d.handle(frame(P.Arm(), 4), 0.0, REST)
    d.handle(frame(P.Command(2000), 5), 0.001, REST)
    step = 12000 / 799
    assert d.u_mV == round(round(2000 / step) * step)  # 1997 mV: 133 of 799 PWM steps
    assert d.cmd_seq == 5
    d.handle(frame(P.Command(-32000), 6), 0.002, REST)
    assert d.u_mV == -12000  # clipped to the supply
    (tlm,) = d.handle(frame(P.Sample(), 9), 0.003, REST)
    assert (tlm.u_mV, tlm.cmd_seq, tlm.sample_seq) == (-12000, 6, 9)
    assert tlm.status & P.Status.ARMED and tlm.status & P.Status.HANDSHAKE


def test_watchdog_trips_at_50_ms_and_needs_rearm():
    d = armed_device()
    d.handle(frame(P.Command(1000), 3), 0.010, REST)
    d.tick(0.059, REST)
    assert d.armed and d.u_mV == 1006  # 1000 mV on the PWM's 15 mV grid
    d.tick(0.0601, REST)  # just past 50 ms after the last command
    assert not d.armed and d.u_mV == 0 and d.faults & P.Status.FAULT_WATCHDOG
    d.handle(frame(P.Command(1000), 4), 0.061, REST)
    assert d.u_mV == 0  # ignored until re-armed
    (ack,) = d.handle(frame(P.Arm(), 5), 0.07, REST)
    assert ack.result == P.Result.OK and d.faults == 0
    d.handle(frame(P.Command(1000), 6), 0.08, REST)
    assert d.u_mV != 0


def test_watchdog_counts_from_arm():
    d = armed_device(t=1.0)
    d.watchdog(1.049)
    assert d.armed
    d.watchdog(1.050)
    assert not d.armed


@pytest.mark.parametrize(
    "reading,fault",
    [
        (Reading(48640 + 1, 0, 0, 13900), P.Status.FAULT_TWIST_HIGH),
        (Reading(-1, 0, 0, 13900), P.Status.FAULT_TWIST_LOW),
        (Reading(6080, 0, 2_000_001, 13900), P.Status.FAULT_CURRENT),
        (Reading(6080, 0, -2_000_001, 13900), P.Status.FAULT_CURRENT),
        (Reading(6080, 0, 0, 100_001), P.Status.FAULT_FORCE),
    ],
)
def test_soft_limits_latch_and_block_arm(reading, fault):
    d = armed_device()
    d.handle(frame(P.Command(3000), 3), 0.0, REST)
    for k in range(3):  # current and force are debounced over 3 checks
        d.tick(0.001 * (k + 1), reading)
    assert d.faults & fault and not d.armed and d.u_mV == 0
    (ack,) = d.handle(frame(P.Arm(), 4), 0.01, reading)
    assert ack.result == P.Result.E_LIMIT and ack.status & fault
    (ack,) = d.handle(frame(P.Arm(), 5), 0.02, REST)  # back in range: arming clears it
    assert ack.result == P.Result.OK and d.faults == 0


def test_current_spike_shorter_than_debounce_is_tolerated():
    d = armed_device()
    spike = Reading(6080, 0, 5_000_000, 13900)
    d.tick(0.001, spike)
    d.tick(0.002, spike)
    d.tick(0.003, REST)
    d.tick(0.004, spike)
    assert d.armed and d.faults == 0


def test_config_and_home_only_while_disarmed():
    d = armed_device()
    (ack,) = d.handle(frame(P.Config(1000, 500, 5000), 3), 0.0, REST)
    assert ack.result == P.Result.E_STATE
    d.handle(frame(P.Disarm(), 4), 0.0, REST)
    (ack,) = d.handle(frame(P.Config(0, 500, 5000), 5), 0.0, REST)
    assert ack.result == P.Result.E_RANGE
    (ack,) = d.handle(frame(P.Config(7000, 500, 5000), 6), 0.0, REST)
    assert ack.result == P.Result.OK and ack.status & P.Status.CONFIGURED
    assert (d.twist_max_counts, d.i_max_mA, d.f_max_mN) == (7000, 500, 5000)
    (ack,) = d.handle(frame(P.Home(100, -3), 7), 0.0, REST)
    assert ack.result == P.Result.OK
    r = d.reading(REST)
    assert (r.motor_counts, r.linear_counts) == (100, -3)
    d.handle(frame(P.Home(200, 0), 8), 0.0, r)  # homing again is relative to the raw counts
    assert d.reading(REST).motor_counts == 200


def test_device_to_host_message_is_a_type_error():
    d = ready_device()
    (ack,) = d.handle(frame(P.Telemetry(0, 0, 0, 0, 0, 0, 0, 0, 0), 3), 0.0, REST)
    assert ack.result == P.Result.E_TYPE


def test_rx_errors_count_and_flag_clears_on_telemetry():
    d = ready_device()
    d.rx_error(0.0, "CrcError")
    d.rx_error(0.0, "CrcError")
    (tlm,) = d.handle(frame(P.Sample(), 3), 0.0, REST)
    assert tlm.rx_errors == 2 and tlm.status & P.Status.RX_ERROR
    (tlm,) = d.handle(frame(P.Sample(), 4), 0.0, REST)
    assert tlm.rx_errors == 2 and not tlm.status & P.Status.RX_ERROR


# --- the simulated rig ---------------------------------------------------------------


def test_rig_starts_at_static_equilibrium():
    rig = RigModel({}, DEFAULT_RIG, noise_scale=0.0)
    theta, i, x, f = rig.outputs()
    assert theta == pytest.approx(5 * 2 * math.pi, abs=rig.sensors.theta.quantum)
    assert x == pytest.approx(0.0, abs=1e-9)
    # tension = weight + spring (x_ext = -0.03 m, k = 300 N/m)
    assert f == pytest.approx(0.5 * 9.81 + 300 * 0.03, rel=1e-6)
    assert i == 0.0


def test_rig_with_given_p0_solves_the_rest_position():
    rig = RigModel({"p0": 0.4996}, DEFAULT_RIG, noise_scale=0.0)
    theta, _, x, f = rig.outputs()
    assert f == pytest.approx(0.5 * 9.81 + 300 * (x + 0.03), rel=1e-9)
    assert x != 0.0


def test_rig_follows_the_numpy_plant():
    """Same integrator as tsa_jax.numpy_plant with the same voltage sequence."""
    rig = RigModel({"f_asym": 0.1}, DEFAULT_RIG, noise_scale=0.0)
    plant = NumpyTSA.from_rig(rig.values, DEFAULT_RIG)
    y = rig.y
    u = 2.0 * np.sin(np.arange(200) * 0.05)
    for k, uk in enumerate(u):
        rig.set_voltage(uk)
        rig.advance_to((k + 1) * 0.01)
        y = plant.advance(y, uk, 0.01, 20)
    assert np.allclose(rig.y, [float(c) for c in y], rtol=1e-9, atol=1e-12)


def test_sensor_delay_delays_x_and_f():
    d = 0.02
    plain = RigModel({}, DEFAULT_RIG, noise_scale=0.0)
    late = RigModel({"d": d}, DEFAULT_RIG, noise_scale=0.0)
    xs, fs, xl, fl, th, thl = [], [], [], [], [], []
    for k in range(300):
        for r in (plain, late):
            r.set_voltage(4.0)
            r.advance_to(k * 0.001)
        _, _, x, f = plain.outputs()
        t2, _, x2, f2 = late.outputs()
        (
            xs.append(x),
            fs.append(f),
            xl.append(x2),
            fl.append(f2),
            th.append(plain.outputs()[0]),
            thl.append(t2),
        )
    assert th == thl  # theta and i are not delayed
    k0 = 100  # compare x(t - d) with the delayed channel
    assert np.allclose(xl[k0:], xs[k0 - 20 : 300 - 20], atol=1e-9)
    assert np.allclose(fl[k0:], fs[k0 - 20 : 300 - 20], atol=1e-6)
    assert not np.allclose(xl[k0:], xs[k0:], atol=1e-7)


def test_measurement_is_quantised_like_the_seed_rig():
    rig = RigModel({}, DEFAULT_RIG, seed=3)
    readings = [rig.measure() for _ in range(2000)]
    f = np.array([r.force_mN for r in readings])
    i = np.array([r.current_uA for r in readings])
    assert set(np.unique(f % 100)) == {0}  # 0.1 N steps
    assert set(np.unique(i % 1600)) == {0}  # 1.6 mA steps
    assert 5 < np.std(i) / 1000 < 15  # 10 mA noise
    assert readings[0].motor_counts == 5 * 1216


def test_emulator_default_rig_is_the_synthetic_one():
    from tsa_jax.synth import SynthConfig

    assert DEFAULT_RIG == SynthConfig().rig


def test_build_from_arguments_with_effects_and_params(tmp_path):
    args = parser().parse_args(["--effect", "deadzone:u_dz=0.4", "--param", "R=8.5", "--rig", "load_mass_kg=0.7"])
    rig, spec, faults = build(args)
    assert rig.values["u_dz"] == 0.4 and rig.values["R"] == 8.5 and rig.rig.load_mass_kg == 0.7
    assert spec.counts_per_rev == 1216 and spec.linear_nm_per_count == 40000 and spec.supply_mV == 12000
    args = parser().parse_args(["--params", "examples/truth/example.truth.json"])
    rig, *_ = build(args)
    assert rig.values["f_asym"] == pytest.approx(0.19)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--effect", "nope"], "unknown effect"),
        (["--param", "Q=1"], "not a baseline parameter"),
        (["--corrupt-rate", "1.5"], "corrupt-rate"),
        (["--params", "/nonexistent.json"], "file not found"),
    ],
)
def test_emulator_bad_input_is_one_line_exit_2(argv, needle):
    p = subprocess.run([sys.executable, "-m", "hil.emulator", *argv], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


@pytest.mark.parametrize("extra", [{}, {"kappa": 3000.0, "rho": 0.004}])
def test_numpy_equilibrium_length_matches_the_jax_plant(extra):
    """tsa_jax.numpy_plant.NumpyTSA.equilibrium_length (added for the emulator)
    against TSAPlant.equilibrium_length."""
    import jax.numpy as jnp

    import tsa_jax as T

    rig = T.Rig.make(n=2, l0=0.5, m=0.5, k_ext=300.0, x_ext=-0.03, dtype=jnp.float64)
    params = T.Params.nominal(jnp.float64, **extra)
    theta, F = 40.0, 14.2
    want = float(T.TSAPlant(rig).equilibrium_length(jnp.float64(theta), F, params))
    got = float(NumpyTSA(extra, n=2.0, l0=0.5, m=0.5, k_ext=300.0, x_ext=-0.03).equilibrium_length(theta, F))
    assert got == pytest.approx(want, rel=1e-12)
    # and it is the equilibrium: the string pulls F there
    plant = NumpyTSA({**extra, "p0": got}, n=2.0, l0=0.5)
    assert float(plant.force(theta, 0.0, 0.0, 0.0)) == pytest.approx(F, rel=1e-6)
