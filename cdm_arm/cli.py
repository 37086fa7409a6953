"""`cdm-arm`: run, compare, view and tune scenarios. Thin: it parses arguments and calls the
library (``tune``: change gains in the browser, each change re-run in a fraction of a second).

Exit codes: 0 clean run; 2 bad input (one line on stderr); 3 the envelope was violated (files
still written); 4 the simulation diverged (partial result written); 130 / 143 interrupted by
SIGINT / SIGTERM (what finished is kept, the folder is marked partial in ``partial.json``).

Output folders (``--out``) are checked before any work, locked against a second writer and
written atomically (:mod:`cdm_arm.outdir`).
"""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from .control import CONTROLLERS
from .errors import (
    CdmArmError,
    ScenarioError,
    SimulationDiverged,
    describe_file_kind,
    one_line,
    read_toml,
)
from .experiment.scenario import ENGINES, Scenario, load_scenario, run_scenario
from .model.arm import ArmNotice, DefaultTransmissionWarning, MissingMeshWarning, load_arm
from .notices import say, silence_stdout
from .outdir import OutDir, check_out_arg
from .runs.figures import compare_figure_names, plot_compare, plot_run
from .runs.report import write_report
from .simulation.result import SimulationResult

__all__ = ["main"]

EXIT_OK, EXIT_INPUT, EXIT_VIOLATION, EXIT_DIVERGED = 0, 2, 3, 4
#: Longest error line printed [characters] (a message quoting a hostile name is cut).
ERROR_MAX = 2000
#: A run that fails this early [s] most likely has gains that do not fit the arm.
EARLY_FAILURE_S = 0.05


class UsageError(CdmArmError):
    """Bad command-line input that is not a scenario or model error."""


class _HeldWarnings:
    """One-line warnings, held back while the input is checked (see :func:`inputs_ok`)."""

    def __init__(self) -> None:
        self.held: list[str] | None = None

    def hold(self) -> None:
        self.held = []

    def emit(self, line: str) -> None:
        if self.held is None:
            print(line, file=sys.stderr)
        else:
            self.held.append(line)

    def release(self, print_held: bool = True) -> None:
        held, self.held = self.held or [], None
        if print_held:
            for line in held:
                print(line, file=sys.stderr)


_WARNINGS = _HeldWarnings()


def inputs_ok() -> None:
    """The input is checked: print the warnings held so far, and later ones at once."""
    _WARNINGS.release()


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (``signum``)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _on_signal(signum: int, frame: object) -> None:
    raise Interrupted(signum)


def _exit_code(exc: KeyboardInterrupt) -> int:
    return 128 + (exc.signum if isinstance(exc, Interrupted) else signal.SIGINT)


RUN_FILES = ("metrics.json", "trajectory.npz", "tracking.png", "error.png", "torque.png",
             "partial.json")


def _load(path: str, record_every: int | None = None) -> Scenario:
    scenario = load_scenario(path)
    scenario.validate(record_every)
    return scenario


def _run_one(scenario: Scenario, controller: str, out: OutDir, plots: bool,
             progress: bool | None, engine: str, record_every: int | None
             ) -> tuple[SimulationResult, int]:
    try:
        result = run_scenario(scenario, controller, progress=progress, engine=engine,
                              record_every=record_every)
        code = EXIT_OK if result.violation is None else EXIT_VIOLATION
    except SimulationDiverged as exc:
        result = exc.partial_result  # type: ignore[assignment]
        code = EXIT_DIVERGED
        print(f"cdm-arm: {controller}: {exc}", file=sys.stderr)
    early = (result.violation.t if result.violation is not None
             else result.t[-1] if code == EXIT_DIVERGED else None)
    if early is not None and early < EARLY_FAILURE_S:
        print(f"cdm-arm: {controller}: failed at t = {early:.3f} s, within "
              f"{EARLY_FAILURE_S * 1e3:.0f} ms of the start: the gains are the likely cause; "
              f"`cdm-arm check {scenario.source or 'SCENARIO'}` shows each joint's stable "
              f"window of M_bar, and removing M_bar (and k1_init, k3, rho1_max, Kp, Kd) from "
              f"[controllers.{controller}], or setting them to \"auto\", gives automatic "
              "gains", file=sys.stderr)
    result.save(out, scenario.convergence_threshold)
    if plots and len(result.t) > 1:
        plot_run(result, out)
    return result, code


def _summary(result: SimulationResult, threshold: float) -> str:
    m = result.metrics(threshold)
    rms = ", ".join(f"{x:.3g}" for x in m["rms_error"])
    if m["diverged"] is not None:
        return (f"{result.controller}: DIVERGED after {m['simulated_time_s']:.6g} s of "
                f"{result.duration:g} s ({m['diverged']}); partial result written, RMS error "
                f"[{rms}] rad over the {m['samples']} sample(s) before it")
    status = "envelope kept" if m["envelope_violation"] is None else (
        f"ENVELOPE VIOLATED at t = {m['envelope_violation']['t']:.4f} s on joint "
        f"'{m['envelope_violation']['joint']}'")
    rtf = m["real_time_factor"]
    return (f"{result.controller}: {status}; RMS error [{rms}] rad; "
            f"{m['wall_time_s']:.2f} s wall" + (f" ({rtf:.2f}x real time)" if rtf else ""))


def _check_controllers(scenario: Scenario, names: list[str]) -> None:
    n = scenario.build_arm().n_joints
    for name in names:
        scenario.build_controller(name, n)


def cmd_run(args: argparse.Namespace) -> int:
    out_path = check_out_arg(args.out)
    scenario = _load(args.scenario, args.record_every)
    _check_controllers(scenario, [args.controller])
    inputs_ok()
    with OutDir(out_path, kind="run", names=RUN_FILES, command=_command(args)) as out:
        out.clear()  # a previous run's files (its manifest's): no stale plot survives
        out.mark_partial("running (or killed)", command=_command(args))
        try:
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
        say(f"wrote {out_path / 'metrics.json'}, {out_path / 'trajectory.npz'}")
    return code


def _save_interrupted(exc: KeyboardInterrupt, out: OutDir, scenario: Scenario) -> str:
    """Save the samples an engine attached to the interruption (``exc.partial_result``, a
    SimulationResult up to the last finished step), if it did; says what was saved."""
    partial = getattr(exc, "partial_result", None)
    if not isinstance(partial, SimulationResult) or len(partial.t) == 0:
        return "no samples saved (the engine returned none)"
    partial.save(out, scenario.convergence_threshold)
    return f"the {len(partial.t)} samples up to t = {partial.t[-1]:.6g} s saved"


def _command(args: argparse.Namespace) -> str:
    """The command line that made a folder (for report.md and partial.json)."""
    argv = getattr(args, "argv", None)
    return "cdm-arm " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None
                                                           else argv))


def cmd_compare(args: argparse.Namespace) -> int:
    out_path = check_out_arg(args.out)
    scenario = _load(args.scenario, args.record_every)
    names = args.controllers.split(",") if args.controllers else scenario.controller_names()
    known = set(CONTROLLERS) | set(scenario.data.get("controllers", {}))
    unknown = [c for c in names if c not in known]
    if unknown:
        raise UsageError(f"unknown controller(s) {unknown}; choose from {sorted(known)}")
    if len(set(names)) != len(names):
        raise UsageError(f"controller listed twice in --controllers: {names}")
    _check_controllers(scenario, names)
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
        out.mark_partial("running (or killed)", finished=[], command=_command(args))
        try:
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
            written = [p.name for p in plot_compare(results, out)]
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
        say(f"wrote {out_path / report.name}")
    return worst


def cmd_sweep(args: argparse.Namespace) -> int:
    from .runs.sweep import sweep_command

    try:
        return sweep_command(args.sweep, out=args.out, runs=args.runs, workers=args.workers,
                             chunk_size=args.chunk_size, scheduler=args.scheduler,
                             force=args.force, say=say, ready=inputs_ok)
    except KeyboardInterrupt as exc:
        print(f"cdm-arm: interrupted ({exc or 'SIGINT'}); workers stopped, finished runs kept "
              "in runs.jsonl, folder marked partial", file=sys.stderr)
        return _exit_code(exc)


def _names(text: str | None) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()] if text else []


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
                       keep=_names(args.keep), package_dirs=args.package_dir or ())
    print(f"{target}: valid arm {arm!r}, transmission from {arm.transmission.source}")
    for line in arm.notices or ["nothing (every joint of the file is simulated as written)"]:
        print(f"  changed: {line}")
    groups: dict[str, list[str]] = {}
    for link, joint in arm.merged_links.items():
        groups.setdefault(joint, []).append(link)
    if groups:
        print("  merged (links on fixed joints, into the moving body they hang on; 'world' = "
              "the base): " + "; ".join(f"{j}: {', '.join(links)}" for j, links in groups.items()))
    return EXIT_OK


def _warn_if_public(args: argparse.Namespace, what: str) -> None:
    """One line on stderr when a page is served beyond the loopback interface."""
    if args.host not in ("127.0.0.1", "localhost", "::1") and not args.host.startswith("127."):
        print(f"cdm-arm: warning: serving on {args.host}:{args.port}: {what}", file=sys.stderr)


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
    inputs_ok()
    serve_tune(args.scenario, args.controller, host=args.host, port=args.port,
               workers=args.workers)
    return EXIT_OK


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _record_every_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record-every", type=positive_int, default=None, metavar="N",
                   help="record every N-th sample (default: the scenario's record_every, 1)")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``cdm-arm: error: ...``, exit 2)."""

    def error(self, message: str) -> NoReturn:
        print(f"cdm-arm: error: {self.prog}: {message}", file=sys.stderr)
        raise SystemExit(EXIT_INPUT)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cdm-arm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run one controller on a scenario")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controller", required=True,
                   help=f"one of {sorted(CONTROLLERS)}, a label of the scenario, or "
                        "path/to/file.py:ClassName (your own controller)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no summary, no progress bar")
    p.add_argument("--engine", choices=ENGINES, default="fast",
                   help="fast (numba-fused, default) or reference (plain NumPy); same results "
                        "to round-off")
    _record_every_option(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("compare", help="run every controller of a scenario and write a report")
    p.add_argument("scenario")
    p.add_argument("--out", required=True)
    p.add_argument("--controllers", help="comma-separated subset (default: the scenario's)")
    p.add_argument("--no-plots", action="store_true", help="skip the per-run PNG plots")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--engine", choices=ENGINES, default="fast")
    p.add_argument("--force", action="store_true",
                   help="clear an output folder that already holds results (else refused)")
    _record_every_option(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sweep", help="Monte Carlo sweep of a scenario (batched, parallel)")
    p.add_argument("sweep", help="sweep TOML file (e.g. benchmarks/robustness_2dof.toml)")
    p.add_argument("--out", help="output folder")
    p.add_argument("--runs", type=positive_int, help="override the runs per controller")
    p.add_argument("--workers", type=positive_int, help="worker processes (default: cores)")
    p.add_argument("--chunk-size", type=positive_int, help="variations per chunk")
    p.add_argument("--scheduler", help="dask.distributed scheduler address (a cluster)")
    p.add_argument("--force", action="store_true",
                   help="clear an output folder that already holds results (else refused)")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("check", help="validate a scenario, or an arm and its transmission")
    p.add_argument("target", help="scenario TOML, URDF path or example-robot-data name")
    p.add_argument("--transmission", help="transmission TOML (default: sidecar or rule)")
    p.add_argument("--lock", metavar="J1,J2", help="also lock these joints at 0")
    p.add_argument("--keep", metavar="J1,J2",
                   help="simulate these joints although the end-effector rule would lock them")
    p.add_argument("--package-dir", action="append", metavar="DIR",
                   help="folder where package:// meshes are looked up (repeatable)")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("view", help="serve the web viewer on run or compare folders")
    p.add_argument("dirs", nargs="+", help="run folders, or compare folders")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (8080); a busy port is an error")
    p.add_argument("--package-dir", action="append", metavar="DIR",
                   help="folder where package:// meshes are looked up (repeatable)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("tune", help="tune gains in the browser: every change re-runs the "
                                    "scenario (viewer on 127.0.0.1; save, sweep around here)")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controller", action="extend", nargs="+", metavar="NAME",
                   help="controllers (labels) of the page (default: the scenario's)")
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

    def one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
        _WARNINGS.emit(f"cdm-arm: warning: {message}")

    _WARNINGS.hold()
    code = EXIT_INPUT
    previous = signal.getsignal(signal.SIGTERM)
    main_thread = _in_main_thread()
    if main_thread:
        signal.signal(signal.SIGTERM, _on_signal)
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
            signal.signal(signal.SIGTERM, previous)
        try:
            sys.stdout.flush()
        except OSError:
            silence_stdout()


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
