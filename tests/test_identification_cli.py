"""python -m identification: fit and simulate end to end; bad input exits 2 with
one line."""

import json
import subprocess
import sys

import numpy as np
import pytest

from identification.__main__ import main
from identification._fitlogs import FIT_SUBSTEPS
from tsa_jax import logs
from tsa_jax._cli import run
from tsa_jax.synth import SynthConfig, generate


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("TSA_JAX_CACHE", "off")


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    log, truth = generate(SynthConfig(duration_s=20.0, seed=31))
    path = logs.write_log(d / "run.csv", log)
    (d / "run.truth.json").write_text(json.dumps(truth))
    return path


def _one_line_error(capsys, argv, *needles):
    assert run(main, argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


def test_help():
    res = subprocess.run([sys.executable, "-m", "identification", "fit", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "params.json" in res.stdout


def test_fit_then_simulate(short_log, tmp_path, capsys):
    out = tmp_path / "params.json"
    plots = tmp_path / "plots"
    assert main(["fit", str(short_log), "-o", str(out), "--plots", str(plots), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    truth = json.loads(short_log.with_name("run.truth.json").read_text())["truth"]["values"]
    assert doc["schema"] == "tsa-params/1"
    assert doc["params"]["R"] == pytest.approx(truth["R"], rel=0.02)
    assert doc["stderr"]["L_a"] is None
    assert doc["fit"]["stderr_method"] == "hessian"
    assert doc["fit"]["substeps"] == FIT_SUBSTEPS == 20
    assert sorted(p.name for p in plots.iterdir()) == [
        "fit_channels.png",
        "fit_params.png",
        "fit_residuals.png",
    ]
    printed = capsys.readouterr().out
    assert "not identifiable" in printed and "wrote" in printed

    pred = tmp_path / "pred.csv"
    capsys.readouterr()
    argv = ["simulate", "--params", str(out), str(short_log), "-o", str(pred), "--plots", str(tmp_path / "sim")]
    assert main(argv) == 0
    p, m = logs.read_log(pred), logs.read_log(short_log)
    # the replay's error per channel, said, as RMS over the measured spread
    said = capsys.readouterr().out
    assert (tmp_path / "sim" / "simulate_channels.png").stat().st_size > 10_000
    for c in ("theta", "i", "x", "f"):
        e = np.sqrt(np.mean((getattr(p, c) - getattr(m, c)) ** 2)) / np.std(getattr(m, c))
        assert f"{c} {100 * e:.3g} %" in said
    np.testing.assert_array_equal(p.t, m.t)
    np.testing.assert_array_equal(p.u, m.u)
    assert list(p.columns()) == list(m.columns())
    # an open-loop replay of the same input from the fitted model follows the log
    assert np.sqrt(np.mean((p.x - m.x) ** 2)) < 1e-3
    assert np.sqrt(np.mean((p.f - m.f) ** 2)) < 0.5
    # ... from the true rest position: the fitted rest offset of this log is
    # put back (p0 moves by it: the start by exactly that, the rest of the
    # trace about as much, the spring pulling a little against it)
    x_zero = doc["fit"]["per_log"][0]["x_zero"]
    assert f"rest offset x_zero {x_zero:.3g} m" in said
    from identification import replay
    from tsa_jax.paramsfile import read_params

    without = replay(read_params(out)["values"], m)
    assert x_zero != 0.0
    assert p.x[0] - without.x[0] == pytest.approx(x_zero, rel=1e-6)
    np.testing.assert_allclose(p.x - without.x, x_zero, rtol=0.2)
    # the fitted log moved and renamed: known by its samples, offset put back
    (tmp_path / "moved").mkdir()
    moved = tmp_path / "moved" / "renamed.csv"
    moved.write_text(short_log.read_text())
    moved.with_suffix(".json").write_text(short_log.with_suffix(".json").read_text())
    assert main(["simulate", "--params", str(out), str(moved), "-o", str(tmp_path / "pm.csv")]) == 0
    assert f"rest offset x_zero {x_zero:.3g} m" in capsys.readouterr().out
    np.testing.assert_array_equal(logs.read_log(tmp_path / "pm.csv").x, p.x)
    # another log (one force sample differs from the fitted one's): no offset, and said
    other = tmp_path / "other.csv"
    lines = short_log.read_text().splitlines(keepends=True)
    head = lines[0].rstrip("\n").split(",")
    cells = lines[5].rstrip("\n").split(",")
    cells[head.index("f_N")] = repr(float(cells[head.index("f_N")]) + 1e-3)
    other.write_text("".join([*lines[:5], ",".join(cells) + "\n", *lines[6:]]))
    other.with_suffix(".json").write_text(short_log.with_suffix(".json").read_text())
    assert main(["simulate", "--params", str(out), str(other), "-o", str(tmp_path / "p2.csv")]) == 0
    said = capsys.readouterr().out
    assert "rest offset" not in said and "not a log these parameters were fitted to" in said
    unshifted = replay(read_params(out)["values"], logs.read_log(other))
    np.testing.assert_allclose(logs.read_log(tmp_path / "p2.csv").x, unshifted.x, rtol=0, atol=1e-12)
    # a params.json from before fingerprints: matched by the path it names
    legacy = tmp_path / "legacy.json"
    per_log = [{k: v for k, v in e.items() if k != "fingerprint"} for e in doc["fit"]["per_log"]]
    legacy.write_text(json.dumps({**doc, "fit": {**doc["fit"], "per_log": per_log}}))
    assert main(["simulate", "--params", str(legacy), str(short_log), "-o", str(tmp_path / "pl.csv")]) == 0
    assert main(["simulate", "--params", str(legacy), str(moved), "-o", str(tmp_path / "pl2.csv")]) == 0
    said = capsys.readouterr().out
    assert said.count(f"rest offset x_zero {x_zero:.3g} m") == 1 and "not a log these" in said
    # replayed at the substeps the file says it was fitted at, unless told others
    coarse = tmp_path / "coarse.json"
    coarse.write_text(json.dumps({**doc, "fit": {**doc["fit"], "substeps": 5}}))
    assert main(["simulate", "--params", str(coarse), str(other), "-o", str(tmp_path / "p3.csv")]) == 0
    at_five = replay(read_params(out)["values"], logs.read_log(other), 5)
    np.testing.assert_allclose(logs.read_log(tmp_path / "p3.csv").x, at_five.x, rtol=0, atol=1e-12)
    assert np.max(np.abs(at_five.x - unshifted.x)) > 1e-9
    # ... and in 2 this string's replay blows up: one line, no log written
    _one_line_error(
        capsys,
        ["simulate", "--params", str(out), str(other), "-o", str(tmp_path / "p5.csv"), "--substeps", "2"],
        "identification simulate: the replay diverged at t = ",
        "at 2 substeps per sample: give more (--substeps)",
    )
    assert not (tmp_path / "p5.csv").exists()
    coarse.write_text(json.dumps({**doc, "fit": {**doc["fit"], "substeps": "5"}}))
    _one_line_error(
        capsys,
        ["simulate", "--params", str(coarse), str(other), "-o", str(tmp_path / "p6.csv")],
        "coarse.json: fit.substeps '5' is not a whole number",
    )
    assert (
        main(["simulate", "--params", str(coarse), str(other), "-o", str(tmp_path / "p4.csv"), "--substeps", "20"]) == 0
    )
    np.testing.assert_allclose(logs.read_log(tmp_path / "p4.csv").x, unshifted.x, rtol=0, atol=1e-12)


def test_fit_descends_from_both_starts_unless_told_one(short_log, tmp_path):
    """`fit` descends from the nominal start and the equation-error estimates,
    keeps the likelier optimum (unless within START_TIE) and records both
    likelihoods; with `--one-start`, only from the one that scores better,
    `start_nll` null."""
    from identification._fit import START_NAMES, START_TIE

    docs = {}
    for flag in ([], ["--one-start"]):
        out = tmp_path / f"params{len(flag)}.json"
        assert main(["fit", str(short_log), "-o", str(out), "--quiet", *flag]) == 0
        docs[not flag] = json.loads(out.read_text())["fit"]
    assert docs[False]["start_nll"] is None and docs[False]["start"] in START_NAMES
    nll = docs[True]["start_nll"]
    assert sorted(nll) == sorted(START_NAMES) and all(np.isfinite(v) for v in nll.values())
    # the start that scores better is the one the single descent took, and it
    # is kept unless the other is likelier past the tie
    first = docs[False]["start"]
    other = next(n for n in START_NAMES if n != first)
    assert docs[True]["start"] == (other if nll[other] < nll[first] - START_TIE else first)
    # the start not kept is the rival weighed against the kept one; one descent, none
    rival = docs[True]["rival_optimum"]
    assert rival["start"] == next(n for n in START_NAMES if n != docs[True]["start"])
    assert docs[False]["rival_optimum"] is None


def test_simulate_accepts_a_minimal_params_file(short_log, tmp_path, capsys):
    params = tmp_path / "min.json"
    params.write_text(json.dumps({"params": {"R": 9.7, "K_t": 0.1186, "K_b": 0.0611}, "effects": {}, "rig": {}}))
    assert main(["simulate", "--params", str(params), str(short_log), "-o", str(tmp_path / "p.csv")]) == 0
    assert "rig is not" not in capsys.readouterr().out
    # a rig block that is not the log's: said, key by key, and the log's taken
    rig = logs.read_log(short_log).meta.rig
    block = {"load_mass_kg": rig.load_mass_kg * 2, "gear_ratio": rig.gear_ratio, "n_strands": rig.n_strands + 1}
    params.write_text(json.dumps({"params": {"R": 9.7}, "rig": block}))
    assert main(["simulate", "--params", str(params), str(short_log), "-o", str(tmp_path / "p2.csv")]) == 0
    said = capsys.readouterr().out
    assert f"load_mass_kg {rig.load_mass_kg:g} (params {2 * rig.load_mass_kg:g})" in said
    assert f"n_strands {rig.n_strands:g} (params {rig.n_strands + 1:g})" in said and "gear_ratio" not in said
    a, b = (logs.read_log(tmp_path / f).x for f in ("p.csv", "p2.csv"))
    np.testing.assert_array_equal(a, b)


def test_missing_sidecar_exits_2(short_log, tmp_path, capsys):
    lone = tmp_path / "lone.csv"
    lone.write_text(short_log.read_text())
    _one_line_error(capsys, ["fit", str(lone), "-o", str(tmp_path / "p.json")], "sidecar missing")


def test_wrong_columns_exit_2(short_log, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    text = short_log.read_text().replace("f_N", "force", 1)
    bad.write_text(text)
    bad.with_suffix(".json").write_text(short_log.with_suffix(".json").read_text())
    _one_line_error(capsys, ["fit", str(bad), "-o", str(tmp_path / "p.json")], "f_N", "missing")


def test_non_increasing_time_exits_2(short_log, tmp_path, capsys):
    lines = short_log.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    bad = tmp_path / "swap.csv"
    bad.write_text("\n".join(lines) + "\n")
    bad.with_suffix(".json").write_text(short_log.with_suffix(".json").read_text())
    _one_line_error(capsys, ["fit", str(bad), "-o", str(tmp_path / "p.json")], "row 11", "t_s")


def test_one_log_given_twice_exits_2_before_any_work(short_log, tmp_path, capsys, monkeypatch):
    import identification._fitlogs as F

    monkeypatch.setattr(F, "fit_logs", lambda *a, **k: pytest.fail("fitted a log given twice"))
    copy = tmp_path / "copy.csv"
    copy.write_text(short_log.read_text())
    copy.with_suffix(".json").write_text(short_log.with_suffix(".json").read_text())
    out = tmp_path / "p.json"
    for second in (short_log, copy):  # by name, and as a copy under another
        _one_line_error(capsys, ["fit", str(short_log), str(second), "-o", str(out)], "the same samples as")
    assert not out.exists()


def test_unknown_option_values_exit_2(short_log, tmp_path, capsys):
    _one_line_error(
        capsys,
        ["fit", str(short_log), "-o", str(tmp_path / "p.json"), "--effects", "magic"],
        "unknown effect",
    )
    _one_line_error(
        capsys,
        ["simulate", "--params", str(tmp_path / "none.json"), str(short_log), "-o", str(tmp_path / "x.csv")],
        "not found",
    )
    _one_line_error(
        capsys,
        ["diagnose", str(short_log), "-o", str(tmp_path / "r.json"), "--substeps", "0"],
        "--substeps must be positive",
    )


def test_outputs_that_cannot_be_written_exit_2_before_any_work(short_log, tmp_path, capsys, monkeypatch):
    import identification._diagnose as D
    import identification._fitlogs as F
    import identification._replay as R

    def never(*a, **k):
        raise AssertionError("the work began before the output was checked")

    for module, name in ((F, "fit_logs"), (D, "diagnose_log"), (R, "replay")):
        monkeypatch.setattr(module, name, never)
    sidecar = short_log.with_suffix(".json")
    inputs = {p: p.read_bytes() for p in (short_log, sidecar)}
    (tmp_path / "a_file").write_text("x")
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"params": {"R": 9.7}}))
    log, where = str(short_log), str(tmp_path)
    for argv, needle in [
        (["fit", log, "-o", str(sidecar)], "run.json: is one of this command's inputs"),
        (["fit", log, "-o", where], "is a folder, not a file"),
        (["fit", log, "-o", f"{where}/a_file/p.json"], "a_file is a file, not a folder"),
        (["fit", log, "-o", f"{where}/p.json", "--plots", f"{where}/a_file"], "is not a folder"),
        (["diagnose", log, "-o", str(sidecar)], "would overwrite it"),
        (["diagnose", log, "-o", f"{where}/r.json", "--plots", f"{where}/a_file/plots"], "a_file is a file"),
        (["simulate", "--params", str(params), log, "-o", log], "run.csv: is one of this command's inputs"),
        (["simulate", "--params", str(params), log, "-o", f"{where}/pred.json"], "name it .csv"),
        (["simulate", "--params", str(params), log, "-o", f"{where}/params.csv"], "sidecar"),
        (["simulate", "--params", str(params), where, "-o", f"{where}/pred.csv"], "is a folder, not a log file"),
    ]:
        _one_line_error(capsys, argv, needle)
    assert {p: p.read_bytes() for p in inputs} == inputs
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "params.json"]
    # the start may be refined in place (it has been read): the fit is reached
    with pytest.raises(AssertionError, match="the work began"):
        main(["fit", log, "--start", str(params), "-o", str(params)])


def test_compile_settings_are_added_only_where_unset_and_known():
    from identification._runtime import FUSION_EMITTERS_JAXLIB, FUSION_EMITTERS_OFF, xla_flags

    known = FUSION_EMITTERS_JAXLIB[0]
    assert xla_flags("", known).split() == ["--xla_backend_optimization_level=1", FUSION_EMITTERS_OFF]
    mine = "--xla_backend_optimization_level=3 --xla_cpu_use_fusion_emitters=true"
    assert xla_flags(mine, known) == mine  # the user's own settings win
    for unknown in ((0, 4), FUSION_EMITTERS_JAXLIB[1]):  # XLA would abort on a flag it lacks
        assert xla_flags("--xla_dump_to=/tmp/x", unknown).split() == [
            "--xla_dump_to=/tmp/x",
            "--xla_backend_optimization_level=1",
        ]


def test_the_installed_xla_accepts_the_compile_settings():
    # XLA aborts the process on a flag it does not know: run one computation
    # under the CLI's settings in a fresh interpreter.
    code = (
        "import os; from identification._runtime import configure_jax; configure_jax(cache=False); "
        "import jax.numpy as jnp; print(os.environ['XLA_FLAGS']); print(float(jnp.sum(jnp.arange(4.0) ** 2)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    flags, value = out.stdout.split("\n")[:2]
    assert "--xla_backend_optimization_level=1" in flags and float(value) == 14.0
    from identification._runtime import FUSION_EMITTERS_OFF, xla_flags

    assert (FUSION_EMITTERS_OFF in flags) == (FUSION_EMITTERS_OFF in xla_flags(""))  # as this jaxlib is gated


def test_an_unknown_stderr_method_exits_2(short_log, tmp_path, capsys):
    argv = ["fit", str(short_log), "-o", str(tmp_path / "p.json"), "--stderr-method", "newton"]
    _one_line_error(capsys, argv, "--stderr-method", "newton")
