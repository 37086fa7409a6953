"""cdm-arm: simulate and control cable-driven arms.

Run, compare and sweep controllers on a scenario file, check an arm or a scenario, view the
results in the browser, or tune gains live in the browser. `cdm-arm COMMAND --help` gives
each command's options. Output folders (--out) are checked before any work, locked against a
second writer and written atomically.

Exit codes (run, compare, sweep): 0 every run kept its envelope; 3 a run left its envelope
(files still written); 4 a run diverged (partial result written); 2 bad input (one line on
stderr, nothing run); 1 internal error (a bug: a traceback); 130 / 143 interrupted by Ctrl-C /
SIGTERM (what finished is kept, the folder is marked partial in partial.json). Over several
runs the highest code wins.
"""

from __future__ import annotations

import argparse
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .cli_support import (
    _WARNINGS,
    ERROR_MAX,
    EXIT_HELP,
    RUN_FILES,
    UsageError,
    _check_controllers,
    _command,
    _exit_code,
    _formatter,
    _load,
    _names,
    _on_signal,
    _Parser,
    _record_every_option,
    _run_one,
    _save_interrupted,
    _shown_path,
    _summary,
    _warn_if_public,
    inputs_ok,
    nonnegative_int,
    positive_int,
)
from .control import CONTROLLERS
from .errors import (
    EXIT_INPUT,
    EXIT_OK,
    CdmArmError,
    ScenarioError,
    describe_file_kind,
    one_line,
    read_toml,
)
from .experiment.scenario import ENGINES
from .model.arm import ArmNotice, DefaultTransmissionWarning, MissingMeshWarning, load_arm
from .model.link_inertia import DEFAULT_DENSITY, DEFAULT_REPAIR_BOUND, InertiaOptions
from .notices import say, silence_stdout
from .outdir import OutDir, check_out_arg
from .runs.figures import compare_figure_names, plot_compare
from .runs.report import write_report
from .simulation.result import SimulationResult

__all__ = ["main"]


def cmd_run(args: argparse.Namespace) -> int:
    out_path = check_out_arg(args.out)
    scenario = _load(args.scenario, args.record_every)
    _check_controllers(scenario, [args.controller], "--controller")
    inputs_ok()
    with OutDir(out_path, kind="run", names=RUN_FILES, command=_command(args)) as out:
        out.clear()  # a previous run's files (its manifest's): no stale plot survives
        try:
            out.mark_partial("running (or killed)", command=_command(args))
            result, code = _run_one(scenario, args.controller, out, not args.no_plots,
                                    None if not args.quiet else False, args.engine,
                                    args.record_every)
        except KeyboardInterrupt as exc:
            saved = _save_interrupted(exc, out, scenario)
            out.mark_partial(f"interrupted ({exc}) before the run finished; {saved}",
                             command=_command(args))
            print(f"cdm-arm: interrupted ({exc}); {saved}; {out_path} marked partial",
                  file=sys.stderr)
            return _exit_code(exc)
        out.mark_complete()
    if not args.quiet:
        say(_summary(result, scenario.convergence_threshold))
        written = [out_path / f for f in RUN_FILES if (out_path / f).is_file()]
        say("wrote " + ", ".join(str(f) for f in written))
    return code


def cmd_compare(args: argparse.Namespace) -> int:
    out_path = check_out_arg(args.out)
    scenario = _load(args.scenario, args.record_every)
    names = _names(args.controllers) if args.controllers else scenario.controller_names()
    if not names:
        raise UsageError(f"--controllers: no controller named in {args.controllers!r}")
    _check_controllers(scenario, names, "--controllers")
    figures = compare_figure_names(scenario.build_arm().joint_names)
    inputs_ok()
    unequal = scenario.unequal_estimators(names)
    if unequal:
        say(unequal)
    results: dict[str, SimulationResult] = {}
    worst = EXIT_OK
    with OutDir(out_path, kind="compare", fresh=True, force=args.force,
                names=("report.md", "partial.json", *figures), command=_command(args)
                ) as out:
        try:
            out.mark_partial("running (or killed)", finished=[], command=_command(args))
            for name in names:
                sub = out.sub(name, names=RUN_FILES)
                result, code = _run_one(scenario, name, sub, not args.no_plots,
                                        None if not args.quiet else False, args.engine,
                                        args.record_every)
                sub.mark_complete()
                results[name] = result
                worst = max(worst, code)
                out.mark_partial("running (or killed)", finished=list(results),
                                 command=_command(args))
                if not args.quiet:
                    say(_summary(result, scenario.convergence_threshold))
            written = ([] if args.no_plots else
                       [p.name for p in plot_compare(results, out)])
            t1 = float(scenario.data["trajectory"]["t1"])
            report = write_report(results, out, f"{scenario.name}: {scenario.description}",
                                  scenario.convergence_threshold, t1=t1, command=_command(args),
                                  claims=scenario.paper_claims,
                                  figures=[f for f in written if f.startswith("fig")])
        except KeyboardInterrupt as exc:
            out.mark_partial(f"interrupted ({exc}); finished runs kept", finished=list(results),
                             command=_command(args))
            print(f"cdm-arm: interrupted ({exc}); {out_path} marked partial "
                  f"({len(results)} of {len(names)} runs finished)", file=sys.stderr)
            return _exit_code(exc)
        out.mark_complete()
    if not args.quiet:
        figures = "" if args.no_plots else f" and its figures ({out_path}/*.png)"
        say(f"wrote {out_path / report.name}{figures}, one folder per run")
    return worst


def cmd_sweep(args: argparse.Namespace) -> int:
    from .runs.sweep_run import sweep_command

    try:
        return sweep_command(args.sweep, out=args.out, runs=args.runs, workers=args.workers,
                             chunk_size=args.chunk_size, scheduler=args.scheduler,
                             force=args.force, say=say, ready=inputs_ok)
    except KeyboardInterrupt as exc:
        print(f"cdm-arm: interrupted ({exc or 'SIGINT'}); workers stopped, finished runs kept "
              "in runs.jsonl, folder marked partial", file=sys.stderr)
        return _exit_code(exc)


def cmd_optimize(args: argparse.Namespace) -> int:
    from .runs.optimize import optimize_command

    try:
        return optimize_command(args.scenario, args.sweep, args.trials,
                                controllers=args.controllers, test=args.test,
                                test_seed=args.test_seed, out=args.out, workers=args.workers,
                                study=args.study, command=_command(args), say=say,
                                ready=inputs_ok, progress=not args.quiet)
    except KeyboardInterrupt as exc:
        print(f"cdm-arm: interrupted ({str(exc) or 'SIGINT'}); workers stopped, the study keeps "
              "the finished trials (rerun the same command to resume), folder marked partial",
              file=sys.stderr)
        return _exit_code(exc)


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a scenario, or an arm (URDF path or robot name) with its transmission; for an
    arm, say what the loader changed (one line each)."""
    target = args.target
    if not target.strip():
        raise UsageError("check: empty target; give a scenario or sweep file, a URDF or a "
                         "robot name")
    p = Path(target)
    if p.exists() and not p.is_file():
        raise UsageError(f"{target}: cannot read: it is {describe_file_kind(p.stat().st_mode)}, "
                         "not a regular file")
    if target.endswith(".toml"):
        if args.transmission:
            raise UsageError(f"--transmission is for an arm; the scenario {target} names its "
                             "own (key 'transmission')")
        data = read_toml(target, "TOML", ScenarioError)
        if "arm" not in data and set(data) & {"scenario", "runs", "sample", "gains", "seed",
                                              "chunk_size"}:  # a sweep file
            from .runs.sweep import load_sweep

            sweep = load_sweep(target)
            say(f"{target}: valid sweep '{sweep.name}': {sweep.runs} runs of "
                f"{', '.join(sweep.controllers)} on scenario '{sweep.scenario.name}', sampling "
                f"{', '.join(sweep.sample) or 'nothing'}")
            return EXIT_OK
        scenario = _load(target)
        arm = scenario.build_arm()
        say(f"{target}: valid scenario '{scenario.name}' on {arm!r}")
        for name in scenario.controller_names():
            tuning, problems = scenario.check_gains(name)
            say("\n".join(tuning.summary(name)))
            for line in problems:
                print(f"cdm-arm: warning: {target}: {name}: {line}", file=sys.stderr)
        return EXIT_OK
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=ArmNotice)  # printed below, on stdout
        warnings.filterwarnings("default", category=MissingMeshWarning)
        arm = load_arm(target, args.transmission, lock=_names(args.lock),
                       keep=_names(args.keep), package_dirs=args.package_dir or (),
                       inertia=InertiaOptions(repair=args.repair_inertia,
                                              from_geometry=args.inertia_from_geometry,
                                              density=args.density))
    print(f"{target}: valid arm {arm!r}, transmission from "
          f"{_shown_path(arm.transmission.source)}")
    for line in arm.notices or ["nothing (every joint of the file is simulated as written)"]:
        print(f"  changed: {line}")
    groups: dict[str, list[str]] = {}
    for link, joint in arm.merged_links.items():
        groups.setdefault(joint, []).append(link)
    if groups:
        print("  merged (links on fixed joints, into the moving body they hang on; 'world' = "
              "the base): " + "; ".join(f"{j}: {', '.join(links)}" for j, links in groups.items()))
    return EXIT_OK


def cmd_view(args: argparse.Namespace) -> int:
    try:
        from viewer.app import serve
    except ImportError as exc:
        raise UsageError(f"the viewer needs the 'viewer' extra (pip install 'cdm_arm[viewer]'):"
                         f" {exc}") from exc
    _warn_if_public(args, "the viewer has no authentication, anyone who can reach this "
                    "address sees the runs")
    extra = {"package_dirs": args.package_dir} if args.package_dir else {}
    serve([Path(d) for d in args.dirs], host=args.host, port=args.port, **extra)
    return EXIT_OK


def cmd_tune(args: argparse.Namespace) -> int:
    try:
        from viewer.tune import serve_tune
    except ImportError as exc:
        raise UsageError(f"tune needs the 'viewer' extra (pip install 'cdm_arm[viewer]'): "
                         f"{exc}") from exc
    _warn_if_public(args, "the tune page has no authentication, anyone who can reach this "
                    "address can run and save scenarios")
    names = _names([*(args.controller or []), *(args.controllers or [])]) or None
    inputs_ok()
    serve_tune(args.scenario, names, host=args.host, port=args.port, workers=args.workers)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cdm-arm", description=__doc__, formatter_class=_formatter)
    parser.add_argument("--version", action="version", version=f"cdm-arm {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true",
                        help="say more (e.g. every missing mesh file, not only their count)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                title="commands")

    def add(name: str, help: str, epilog: str | None = None) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=help, epilog=epilog,
                              parents=[common], formatter_class=_formatter)

    p = add("run", "run one controller on a scenario", EXIT_HELP)
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controller", required=True,
                   help=f"one of {sorted(CONTROLLERS)}, a label of the scenario, or "
                        "path/to/file.py:ClassName (your own controller)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-plots", action="store_true", help="write no figure")
    p.add_argument("--quiet", action="store_true", help="no summary, no progress bar")
    p.add_argument("--engine", choices=ENGINES, default="fast",
                   help="fast (numba-fused, default) or reference (plain NumPy); same results "
                        "to round-off")
    _record_every_option(p)
    p.set_defaults(func=cmd_run)

    p = add("compare", "run every controller of a scenario and write a report", EXIT_HELP)
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--controllers", metavar="A,B",
                   help="comma-separated controllers, e.g. \"astmftsm, tdc\" (default: the "
                        "scenario's, else every controller)")
    p.add_argument("--no-plots", action="store_true",
                   help="write no figure (report.md and the runs' data only)")
    p.add_argument("--quiet", action="store_true", help="no summary, no progress bar")
    p.add_argument("--engine", choices=ENGINES, default="fast",
                   help="fast (numba-fused, default) or reference (plain NumPy)")
    p.add_argument("--force", action="store_true",
                   help="clear an output folder that already holds results (else refused)")
    _record_every_option(p)
    p.set_defaults(func=cmd_compare)

    p = add("sweep", "Monte Carlo sweep of a scenario (batched, parallel)", EXIT_HELP)
    p.add_argument("sweep", help="sweep TOML file (e.g. benchmarks/robustness_2dof.toml)")
    p.add_argument("--out", help="output folder")
    p.add_argument("--runs", type=positive_int, help="override the runs per controller")
    p.add_argument("--workers", type=positive_int, help="worker processes (default: cores)")
    p.add_argument("--chunk-size", type=positive_int, help="variations per chunk")
    p.add_argument("--scheduler", help="dask.distributed scheduler address (a cluster)")
    p.add_argument("--force", action="store_true",
                   help="clear an output folder that already holds results (else refused)")
    p.set_defaults(func=cmd_sweep)

    from .runs.optimize import DEFAULT_TRIALS

    p = add("optimize", "tune every controller's gains with the same budget and objective "
                        "(Optuna) on a training sweep, then score them on a held-out test set",
            EXIT_HELP)
    p.add_argument("scenario", help="scenario TOML file whose gains are tuned")
    p.add_argument("--sweep", required=True,
                   help="training set: a sweep file (its [sample], runs and seed), e.g. "
                        "benchmarks/optimize_train.toml")
    p.add_argument("--trials", type=positive_int, default=DEFAULT_TRIALS,
                   help=f"trials per controller, the same for all ({DEFAULT_TRIALS})")
    p.add_argument("--controllers", help="comma-separated subset (default: the scenario's)")
    held = p.add_mutually_exclusive_group()
    held.add_argument("--test", metavar="TEST.toml",
                      help="test set: another sweep file (default: the training sweep drawn "
                           "with --test-seed)")
    held.add_argument("--test-seed", type=nonnegative_int, metavar="S",
                      help="seed of the test set (default: the training seed + 1)")
    p.add_argument("--out", help="output folder (default: out/optimize_<scenario name>); "
                                 "rerun on it to resume")
    p.add_argument("--workers", type=positive_int, help="worker processes (default: cores)")
    p.add_argument("--study", metavar="study.db",
                   help="the Optuna SQLite file (default: OUT/study.db); the same file "
                        "resumes its studies")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_optimize)

    p = add("check", "validate a scenario, or an arm and its transmission")
    p.add_argument("target", help="scenario TOML, URDF path or example-robot-data name")
    p.add_argument("--transmission", help="transmission TOML (default: sidecar or rule)")
    p.add_argument("--lock", metavar="J1,J2", help="also lock these joints at 0")
    p.add_argument("--keep", metavar="J1,J2",
                   help="simulate these joints although the end-effector rule would lock them")
    p.add_argument("--package-dir", action="append", metavar="DIR",
                   help="folder where package:// meshes are looked up (repeatable)")
    p.add_argument("--repair-inertia", type=float, default=DEFAULT_REPAIR_BOUND,
                   metavar="BOUND",
                   help="repair a link inertia whose triangle inequality fails by at most "
                        f"BOUND of its largest moment (default {DEFAULT_REPAIR_BOUND:g}; 0: "
                        "none; a scenario's [inertia] repair)")
    p.add_argument("--inertia-from-geometry", action="store_true",
                   help="links with no inertia (or zero moments) get it from their collision "
                        "(else visual) shapes; a scenario's [inertia] from_geometry = true")
    p.add_argument("--density", type=float, default=DEFAULT_DENSITY, metavar="KG_M3",
                   help=f"density of --inertia-from-geometry [kg/m³] ({DEFAULT_DENSITY:g})")
    p.set_defaults(func=cmd_check)

    p = add("view", "serve the web viewer on run or compare folders")
    p.add_argument("dirs", nargs="+", help="run folders, or compare folders")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (8080); a busy port is an error")
    p.add_argument("--package-dir", action="append", metavar="DIR",
                   help="folder where package:// meshes are looked up (repeatable)")
    p.set_defaults(func=cmd_view)

    p = add("tune", "tune gains in the browser: every change re-runs the scenario (viewer on "
                    "127.0.0.1; save, sweep around here)")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controllers", action="append", metavar="A,B",
                   help="comma-separated controllers (labels) of the page, e.g. \"astmftsm, "
                        "tdc\" (default: the scenario's)")
    p.add_argument("--controller", action="extend", nargs="+", metavar="NAME",
                   help=argparse.SUPPRESS)  # the older spelling: --controller a b
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (8080); a busy port is an error")
    p.add_argument("--workers", type=positive_int, default=2,
                   help="worker processes that run the scenario (2)")
    p.set_defaults(func=cmd_tune)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
    except SystemExit as exc:  # argparse: usage error (exit 2, one line) or --help (0)
        return int(exc.code or 0)

    verbose = bool(getattr(args, "verbose", False))

    def one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
        _WARNINGS.emit(f"cdm-arm: warning: {message}")
        if verbose and isinstance(message, MissingMeshWarning):
            for uri in message.meshes:
                _WARNINGS.emit(f"cdm-arm: warning:   mesh file not found: {uri}")

    _WARNINGS.hold()
    code = EXIT_INPUT
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    main_thread = _in_main_thread()
    if main_thread:
        for sig, handler in previous.items():
            if handler is not signal.SIG_IGN:  # a signal ignored by the caller stays ignored
                signal.signal(sig, _on_signal)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("once", DefaultTransmissionWarning)
            warnings.showwarning = one_line_warning
            code = int(args.func(args))
            return code
    except CdmArmError as exc:
        print(f"cdm-arm: error: {one_line(str(exc), ERROR_MAX)}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"cdm-arm: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt as exc:
        print(f"cdm-arm: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
        return _exit_code(exc)
    except RecursionError:
        print("cdm-arm: error: input nested too deeply", file=sys.stderr)
        return EXIT_INPUT
    finally:
        # Warnings raised while the input was checked are printed once it is known to be
        # good: a refused input gets its one error line only.
        _WARNINGS.release(print_held=code != EXIT_INPUT)
        if main_thread:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        try:
            sys.stdout.flush()
        except OSError:
            silence_stdout()


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
