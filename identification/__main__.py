"""python -m identification {fit, simulate, diagnose}: the command line of DESIGN.md section 5."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from tsa_jax._cli import Parser, output_file, output_folder

from ._fitlogs import FIT_SUBSTEPS
from ._runtime import configure_jax
from ._uncertainty import STDERR_METHODS


def parser() -> Parser:
    p = Parser(prog="python -m identification", description="Identify TSA rig parameters from tsa-log/1 logs.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    f = sub.add_parser(
        "fit",
        help="fit the rig's parameters to one or more logs",
        description="Output-error fit (multiple shooting) of the baseline parameters, shared by "
        "all logs, with cluster-robust standard errors (by default the sandwich over windows on the exact "
        "Hessian); writes tsa-params/1.",
    )
    f.add_argument("logs", nargs="+", type=Path, metavar="LOG.csv")
    f.add_argument("-o", "--output", required=True, type=Path, help="params.json to write")
    f.add_argument("--plots", type=Path, metavar="DIR", help="write figures (PNG) into DIR")
    f.add_argument("--start", type=Path, metavar="PARAMS", help="start from this params.json (else nominal)")
    f.add_argument("--free", help="comma-separated parameters to fit (default: the baseline but p0)")
    f.add_argument("--effects", default="", help="comma-separated catalogue effects to include and fit")
    f.add_argument("--window", type=float, default=2.0, help="multiple-shooting window [s] (default 2)")
    # FIT_SUBSTEPS (why 20: _fitlogs), not the library's 5; the diagnosis keeps 5
    # (blind run 35 at 10: the same decisions, 38 % slower)
    f.add_argument(
        "--substeps",
        type=int,
        default=FIT_SUBSTEPS,
        help=f"integration substeps per sample (default {FIT_SUBSTEPS})",
    )
    f.add_argument(
        "--one-start",
        action="store_true",
        help="descend only from whichever of the given (or nominal) start and the equation-error estimates "
        "explains the data better (default: from both, the likelier optimum kept, as diagnose's baseline does)",
    )
    # hessian: on 24 random rigs (the encoder's grid drawn) the cluster sandwich
    # on Gauss-Newton's curvature covered J, r and k_s on 12, 10 and 12 of 24,
    # on the exact Hessian on 14, 12, 14; over 20 sensor draws of rig 8001 on
    # 12, 12, 9 against 17, 17, 15 (fit_calibration.py; BLIND_RUNS.md, session 33)
    f.add_argument(
        "--stderr-method",
        choices=STDERR_METHODS,
        default=STDERR_METHODS[0],
        help="how the standard errors are taken: the cluster sandwich over windows on the exact Hessian "
        "(default) or on its Gauss-Newton part (cluster), or Gauss-Newton with the residuals' "
        "autocorrelation (gn), or per channel (channels)",
    )
    f.add_argument("--quiet", action="store_true", help="no progress bar")

    s = sub.add_parser(
        "simulate",
        help="replay a log's input through a model",
        description="Replay the logged u_V through the model of a params file (only params, "
        "effects and rig are needed) and write the predicted log (CSV + sidecar).",
    )
    s.add_argument("log", type=Path, metavar="LOG.csv")
    s.add_argument("--params", required=True, type=Path, help="params.json (tsa-params/1)")
    s.add_argument("-o", "--output", required=True, type=Path, help="pred.csv to write")
    s.add_argument(
        "--substeps",
        type=int,
        help=f"integration substeps per sample (default: the params file's fit.substeps, else {FIT_SUBSTEPS})",
    )
    s.add_argument("--plots", type=Path, metavar="DIR", help="write the measured and replayed channels (PNG) into DIR")

    d = sub.add_parser(
        "diagnose",
        help="locate and name what physics the model leaves out",
        description="Fit the baseline on a training span, locate where the validation residual "
        "exceeds the noise, rank and fit the catalogue effects (and an off-catalogue "
        "correction), and write a tsa-diagnosis/1 report.",
    )
    d.add_argument("log", type=Path, metavar="LOG.csv")
    d.add_argument("-o", "--output", required=True, type=Path, help="report.json to write")
    d.add_argument("--plots", type=Path, metavar="DIR", help="write figures (PNG) into DIR")
    d.add_argument("--train", type=float, default=0.7, help="training fraction of the log (default 0.7)")
    d.add_argument(
        "--substeps", type=int, default=5, help="integration substeps per sample (default 5; more for a stiff string)"
    )
    d.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def _names(text: str | None, known, what: str) -> tuple[str, ...]:
    if not text:
        return ()
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown {what} {bad[0]!r} (known: {', '.join(known)})")
    return names


def _fit(args) -> int:
    import tsa_jax as T
    from tsa_jax.logs import read_log, sidecar_path
    from tsa_jax.paramsfile import read_params

    from ._fit import FitOptions
    from ._fitlogs import BASELINE_FREE, fit_logs, params_document

    logs = [read_log(p) for p in args.logs]
    _refuse_twice(args.logs, logs)
    effects = _names(args.effects, T.EFFECT_NAMES, "effect")
    free = _names(args.free, [n for n in T.SPECS if n != "p0"], "parameter") or BASELINE_FREE
    start = read_params(args.start)["values"] if args.start else None
    if args.window <= 0 or args.substeps < 1:
        raise ValueError("--window and --substeps must be positive")
    # (the --start file may be refined in place: it has been read)
    output_file(args.output, keep=[*args.logs, *map(sidecar_path, args.logs)])
    if args.plots:
        output_folder(args.plots)
    options = FitOptions(
        window_s=args.window, substeps=args.substeps, progress=not args.quiet, every_start=not args.one_start
    )
    result = fit_logs(logs, free, start, effects, options, stderr_method=args.stderr_method)
    doc = params_document(result)
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    if args.plots:
        from ._plots import plot_fit

        plot_fit(result, args.plots)
    _print_table(result)
    print(f"wrote {args.output}")
    return 0


def _refuse_twice(paths, logs) -> None:
    """One recording given twice (by name or as a copy) would count its samples
    twice, narrowing its standard errors by sqrt(2): refused, naming both."""
    first = {}
    for path, log in zip(paths, logs, strict=True):
        fingerprint = log.fingerprint()
        if fingerprint in first:
            raise ValueError(f"{path} holds the same samples as {first[fingerprint]}: give each log once")
        first[fingerprint] = path


def _print_table(result) -> None:
    import tsa_jax as T

    from ._tsa import rest_offset_names

    unc = result.uncertainty
    names = [s.name for s in T.PARAM_SPECS if s.name in result.free or (unc and s.name in unc.stderr)]
    print(f"{'parameter':10s} {'value':>12s} {'std. error':>12s}")
    for n in names:
        se = unc.stderr.get(n) if unc else None
        rel = f" ({100 * se / abs(result.values[n]):.2g} %)" if se else ""
        shown = f"{se:.3g}" if se is not None else "not identifiable"
        print(f"{n:10s} {result.values[n]:12.6g} {shown:>12s}{rel}")
    p0_se = f"{result.p0_stderr:.3g}" if result.p0_stderr else "-"
    print(f"{'p0':10s} {result.values['p0']:12.6g} {p0_se:>12s} (derived from the rest state)")
    for pl, label in zip(result.per_log, rest_offset_names(len(result.per_log)), strict=True):
        se = pl.get("x_zero_stderr")
        print(
            f"{label:10s} {pl['x_zero']:12.3g} {(f'{se:.3g}' if se else '-'):>12s} "
            "(rest offset: true position at rest less the x reading)"
        )
    for n in names:
        if unc and not unc.identifiable.get(n, True):
            print(f"  {n}: {unc.reasons[n]}")
        elif unc and n in unc.widened:
            print(f"  {n}: {unc.widened[n]}")
    if unc and unc.null_directions:
        for d in unc.null_directions:
            print("near-null direction:", ", ".join(f"{k} {v:+.2f}" for k, v in d.items()))
    print(
        f"normalised loss {result.loss:.4g} (1 = explained to the sensor noise), {result.steps} steps, "
        f"{result.wall_s:.1f} s"
    )


def fitted_entry(doc: dict, log, log_path: Path) -> dict | None:
    """The entry of `doc`'s `fit.per_log` (a params.json's) for `log`, read from
    `log_path`: the one with the log's fingerprint (the same samples, wherever
    the file now is), else, in a file written before fingerprints, the one with
    its path. None if that log was not fitted."""
    entries = (doc.get("fit") or {}).get("per_log") or []
    if any(e.get("fingerprint") for e in entries):
        match = [e for e in entries if e.get("fingerprint") == log.fingerprint()]
    else:
        match = [e for e in entries if e.get("log") and Path(e["log"]).resolve() == log_path.resolve()]
    return match[0] if match else None


def rig_differences(given: dict, rig) -> list[str]:
    """The keys of a params file's `rig` block (`given`) whose values differ from
    the log's rig configuration `rig`, each as 'key LOG_VALUE (params VALUE)'."""
    mine = rig.to_dict()
    return [
        f"{k} {mine[k]:g} (params {v:g})"
        for k, v in given.items()
        if k in mine and v is not None and float(v) != float(mine[k])
    ]


def _simulate(args) -> int:
    from tsa_jax.logs import NonFiniteError, read_log, sidecar_path, write_log
    from tsa_jax.paramsfile import read_params

    from ._replay import replay, replay_nrmse

    doc = read_params(args.params)
    log = read_log(args.log)
    output_file(args.output, keep=[args.log, sidecar_path(args.log), args.params], log=True)
    if args.plots:
        output_folder(args.plots)
    if args.substeps is None:  # the discretisation the parameters were fitted under
        args.substeps = (doc.get("fit") or {}).get("substeps") or FIT_SUBSTEPS
        if not isinstance(args.substeps, int):
            raise ValueError(f"{args.params}: fit.substeps {args.substeps!r} is not a whole number")
    if args.substeps < 1:
        raise ValueError("--substeps must be positive")
    values = dict(doc["values"])
    differ = rig_differences(doc.get("rig") or {}, log.meta.rig)
    if differ:  # a log of another rig (or another set-up of this one): replayed as the log's sidecar says
        print(f"{args.log}'s rig is not the params file's: {', '.join(differ)}; replayed with the log's")
    fitted = fitted_entry(doc, log, args.log)
    if fitted is not None and fitted.get("x_zero") is not None:
        # the log this params.json was fitted to: its reading at rest was off by
        # the fitted rest offset, which p0 (derived from that reading) needs back
        values["x_zero"] = float(fitted["x_zero"])
        print(f"rest offset x_zero {values['x_zero']:.3g} m from the fit of this log")
    elif fitted is None and (per_log := (doc.get("fit") or {}).get("per_log")):
        how = (
            ""
            if any(e.get("fingerprint") for e in per_log)
            else f" (by path: {', '.join(e.get('log') or '?' for e in per_log)})"
        )
        print(f"{args.log} is not a log these parameters were fitted to{how}: its x reading at rest is taken as true")
    pred = replay(values, log, args.substeps)
    try:
        write_log(args.output, pred)
    except NonFiniteError as e:  # the input's columns are the log's: a stiff string in too few substeps
        raise ValueError(
            f"the replay diverged at t = {log.t[e.row - 1]:.2f} s (sample {e.row}) at {args.substeps} substeps "
            "per sample: give more (--substeps)"
        ) from None
    err = replay_nrmse(log, pred)
    print("replay error (RMS, of the measured spread): " + ", ".join(f"{c} {100 * e:.3g} %" for c, e in err.items()))
    if args.plots:
        from ._plots import plot_replay

        print(f"wrote {plot_replay(log, pred, err, args.plots)}")
    print(f"wrote {args.output} ({len(pred)} samples)")
    return 0


def _diagnose(args) -> int:
    from tsa_jax.logs import read_log, sidecar_path

    from ._diagnose import diagnose_log
    from ._fit import DEFAULT_OPTIONS

    log = read_log(args.log)
    if not 0.2 <= args.train <= 0.9:
        raise ValueError("--train must be between 0.2 and 0.9")
    if args.substeps < 1:
        raise ValueError("--substeps must be positive")
    output_file(args.output, keep=[args.log, sidecar_path(args.log)])
    if args.plots:
        output_folder(args.plots)
    options = dataclasses.replace(DEFAULT_OPTIONS, substeps=args.substeps)
    report = diagnose_log(
        log, args.log, train_fraction=args.train, plots=args.plots, progress=not args.quiet, options=options
    )
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(report["summary"])
    print(f"wrote {args.output}")
    return 0


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    configure_jax()
    from tsa_jax.logs import LogError
    from tsa_jax.paramsfile import ParamsFileError

    try:
        return {"fit": _fit, "simulate": _simulate, "diagnose": _diagnose}[args.command](args)
    except (LogError, ParamsFileError, ValueError, KeyError, OSError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        if isinstance(e, OSError) and e.strerror:  # a file it could not read, or write after all (disk full)
            msg = f"{e.filename}: {e.strerror}" if e.filename else e.strerror
        print(f"identification {args.command}: {msg}".splitlines()[0], file=sys.stderr)
        return 2


if __name__ == "__main__":
    from ._ahead import finish

    finish(main())
