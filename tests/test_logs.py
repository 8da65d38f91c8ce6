"""tsa-log/1: round trips and one test per rejection class (file, row, column)."""

import dataclasses
import json

import numpy as np
import pytest

from tsa_jax import logs as L
from tsa_jax._rigconfig import RigConfig

HEADER = "t_s,u_V,i_A,theta_rad,x_m,f_N"


def _sidecar(**over):
    d = {
        "format": "tsa-log/1",
        "sample_rate_hz": 100.0,
        "rig": RigConfig().to_dict(),
        "nominal": {"R": 9.7},
        "notes": "test",
    }
    d.update(over)
    return d


def _write(tmp_path, rows, header=HEADER, sidecar=None, name="log.csv"):
    path = tmp_path / name
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    if sidecar is not False:
        path.with_suffix(".json").write_text(json.dumps(sidecar or _sidecar()))
    return path


def _rows(n=5, dt=0.01):
    return [f"{k * dt:.2f},1.0,0.1,{31.4 + k * 0.01},{k * 1e-4},5.0" for k in range(n)]


def _error(exc_type, path, row, column):
    with pytest.raises(exc_type) as info:
        L.read_log(path)
    e = info.value
    assert type(e) is exc_type
    assert (e.row, e.column) == (row, column)
    assert path.stem in str(e)  # the CSV, or its sidecar
    if row is not None:
        assert f"row {row}" in str(e)
    if column is not None:
        assert repr(column) in str(e)
    return e


def test_reads_a_valid_log(tmp_path):
    log = L.read_log(_write(tmp_path, _rows()))
    assert len(log) == 5 and log.dt == 0.01
    np.testing.assert_allclose(log.theta, 31.4 + np.arange(5) * 0.01)
    assert log.x_ref is None
    assert log.meta.rig == RigConfig()
    assert log.outputs.shape == (5, 4)


def test_missing_sidecar(tmp_path):
    e = _error(L.SidecarError, _write(tmp_path, _rows(), sidecar=False), None, None)
    assert "sidecar missing" in str(e)


def test_sidecar_not_json(tmp_path):
    path = _write(tmp_path, _rows())
    path.with_suffix(".json").write_text("{not json")
    _error(L.SidecarError, path, None, None)


def test_sidecar_wrong_format(tmp_path):
    _error(L.SidecarError, _write(tmp_path, _rows(), sidecar=_sidecar(format="tsa-log/9")), None, "format")


def test_missing_column(tmp_path):
    path = _write(tmp_path, [r.rsplit(",", 1)[0] for r in _rows()], header="t_s,u_V,i_A,theta_rad,x_m")
    _error(L.MissingColumnError, path, 0, "f_N")


def test_non_numeric_cell(tmp_path):
    rows = _rows()
    rows[2] = rows[2].replace(",0.1,", ",abc,")
    e = _error(L.NonNumericError, _write(tmp_path, rows), 3, "i_A")
    assert "'abc'" in str(e)


def test_empty_cell(tmp_path):
    rows = _rows()
    rows[1] = rows[1].replace(",5.0", ",")
    _error(L.NonNumericError, _write(tmp_path, rows), 2, "f_N")


def test_ragged_row(tmp_path):
    rows = _rows()
    rows[3] += ",7"
    _error(L.NonNumericError, _write(tmp_path, rows), 4, None)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_value(tmp_path, bad):
    rows = _rows()
    rows[4] = rows[4].replace(",1.0,", f",{bad},")
    e = _error(L.NonFiniteError, _write(tmp_path, rows), 5, "u_V")
    # the value as a user wrote it, not numpy's repr (np.float64(nan))
    assert f"value {float(bad)} is not finite" in str(e)


@pytest.mark.parametrize("t2", ["0.01", "0.005"])
def test_time_not_increasing(tmp_path, t2):
    rows = _rows()
    rows[2] = t2 + rows[2][4:]
    e = _error(L.NonIncreasingTimeError, _write(tmp_path, rows), 3, "t_s")
    assert f"time {float(t2)} does not exceed the previous 0.01" in str(e)


def test_sample_rate_disagrees_with_sidecar(tmp_path):
    rows = [f"{k * 0.0102:.4f},1.0,0.1,31.4,0.0,5.0" for k in range(20)]  # 98 Hz vs 100 Hz
    _error(L.SampleRateError, _write(tmp_path, rows), 2, "t_s")


def test_sample_rate_within_one_percent_is_accepted(tmp_path):
    rows = [f"{k * 0.01005:.5f},1.0,0.1,31.4,0.0,5.0" for k in range(20)]  # 0.5 % off
    assert len(L.read_log(_write(tmp_path, rows))) == 20


def test_unit_in_header_not_si(tmp_path):
    e = _error(L.UnitError, _write(tmp_path, _rows(), header="t_s,u_V,i_A,theta_rad,x_mm,f_N"), 0, "x_mm")
    assert "'m'" in str(e)


def test_unit_implausible_values(tmp_path):
    rows = _rows()
    rows[3] = rows[3].replace(",0.1,", ",150.0,")  # mA written into i_A
    _error(L.UnitError, _write(tmp_path, rows), 4, "i_A")


def test_unit_voltage_beyond_supply(tmp_path):
    rows = _rows()
    rows[0] = rows[0].replace(",1.0,", ",255.0,")  # PWM counts, not volts
    _error(L.UnitError, _write(tmp_path, rows), 1, "u_V")


def test_unit_stated_in_sidecar(tmp_path):
    with pytest.raises(L.UnitError) as info:
        L.read_log(_write(tmp_path, _rows(), sidecar=_sidecar(units={"f_N": "kgf"})))
    assert info.value.column == "f_N"


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    n = 50
    meta = L.LogMeta(
        sample_rate_hz=100.0,
        rig=RigConfig(n_strands=3, neutral_strand=True),
        nominal={"R": 9.5},
        notes="rt",
        sensors={"x_m": {"quantum": 4e-5}},
        extra={"operator": "bench"},
    )
    log = L.Log(
        t=np.arange(n) * 0.01,
        u=rng.normal(size=n),
        i=rng.normal(size=n) * 0.1,
        theta=30 + rng.random(n),
        x=rng.random(n) * 0.01,
        f=5 + rng.random(n),
        meta=meta,
        x_ref=rng.random(n) * 0.01,
        extra={"loop_us": rng.random(n) * 100},
    )
    path = L.write_log(tmp_path / "rt.csv", log)
    back = L.read_log(path)
    for k in ("t", "u", "i", "theta", "x", "f", "x_ref"):
        np.testing.assert_array_equal(getattr(back, k), getattr(log, k))
    np.testing.assert_array_equal(back.extra["loop_us"], log.extra["loop_us"])
    assert back.meta == meta
    # a log `read_log` would refuse is not written (a simulation that diverged)
    log.x[7] = np.nan
    with pytest.raises(L.NonFiniteError) as err:
        L.write_log(tmp_path / "nan.csv", log)
    assert (err.value.row, err.value.column) == (8, "x_m")
    assert not (tmp_path / "nan.csv").exists() and not (tmp_path / "nan.json").exists()


def test_fingerprint_knows_the_samples_not_the_file(tmp_path):
    rng = np.random.default_rng(3)
    n = 40
    cols = {k: rng.normal(size=n) for k in ("u", "i", "theta", "x", "f")}
    log = L.Log(t=np.arange(n) * 0.01, meta=L.LogMeta(sample_rate_hz=100.0), **cols)
    back = L.read_log(L.write_log(tmp_path / "first.csv", log))
    # the same samples: another name and place, other metadata, extra columns
    same = dataclasses.replace(
        back,
        path="elsewhere.csv",
        meta=L.LogMeta(sample_rate_hz=100.0, notes="moved"),
        x_ref=cols["x"],
        extra={"k": cols["u"]},
    )
    assert log.fingerprint() == back.fingerprint() == same.fingerprint()
    assert len(log.fingerprint()) == 64 and int(log.fingerprint(), 16) >= 0
    # one sample one ulp off, two channels swapped, a window: another recording
    nudged = dataclasses.replace(log, f=log.f.copy())
    nudged.f[17] = np.nextafter(nudged.f[17], np.inf)
    swapped = dataclasses.replace(log, x=log.f, f=log.x)
    prints = {log.fingerprint(), nudged.fingerprint(), swapped.fingerprint(), log.window(0, n - 1).fingerprint()}
    assert len(prints) == 4


def test_log_writer_streams_a_readable_log(tmp_path):
    meta = L.LogMeta(sample_rate_hz=100.0)
    cols = list(L.REQUIRED) + ["loop_dt_s"]
    path = tmp_path / "stream.csv"
    with L.LogWriter(path, meta, cols, flush_s=0.0) as w:
        for k in range(10):
            w.write(
                {
                    "t_s": k * 0.01,
                    "u_V": 0.5,
                    "i_A": 0.01,
                    "theta_rad": 31.4,
                    "x_m": 0.0,
                    "f_N": 5.0,
                    "loop_dt_s": 0.01,
                }
            )
            if k == 4:  # readable while still being written
                assert len(L.read_log(path)) == 5
    log = L.read_log(path)
    assert len(log) == 10 and list(log.extra) == ["loop_dt_s"]


def test_window_keeps_every_channel(tmp_path):
    log = L.read_log(_write(tmp_path, _rows(8)))
    w = log.window(2, 6)
    assert len(w) == 4 and w.t[0] == log.t[2] and w.meta is log.meta


def test_read_mat_with_mapping(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    n = 30
    t = np.arange(n) * 0.01
    data = np.stack([t, np.ones(n), 0.1 * np.ones(n), 31.4 + t, 1e-3 * t, 5 + t], axis=1)
    scipy_io.savemat(tmp_path / "rig.mat", {"data": data, "ref": 0.01 * t[:, None]})
    mapping = {
        "t_s": "data:0",
        "u_V": "data:1",
        "i_A": "data:2",
        "theta_rad": "data:3",
        "x_m": "data:4",
        "f_N": "data:5",
        "x_ref_m": "ref",
    }
    log = L.read_mat(tmp_path / "rig.mat", mapping, _sidecar())
    np.testing.assert_allclose(log.f, 5 + t)
    np.testing.assert_allclose(log.x_ref, 0.01 * t)
    with pytest.raises(L.MissingColumnError) as info:
        L.read_mat(tmp_path / "rig.mat", dict(mapping, f_N="force"), _sidecar())
    assert info.value.column == "f_N"
    bad = data.copy()
    bad[7, 3] = np.nan
    scipy_io.savemat(tmp_path / "bad.mat", {"data": bad, "ref": 0.01 * t[:, None]})
    with pytest.raises(L.NonFiniteError) as info:
        L.read_mat(tmp_path / "bad.mat", mapping, _sidecar())
    assert (info.value.row, info.value.column) == (8, "theta_rad")
