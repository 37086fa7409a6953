"""What the commands of ``cdm-arm`` (:mod:`cdm_arm.cli`) share: the usage error and the
warnings held until the inputs are checked, Ctrl-C and SIGTERM as :class:`Interrupted` with its
exit code, loading a scenario, one run into its folder with its summary, the controller and
name checks, and the argument types and help formatting of the parser.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from .control import CONTROLLERS, is_path_spec
from .errors import (
    EXIT_DIVERGED,
    EXIT_INPUT,
    EXIT_OK,
    EXIT_VIOLATION,
    CdmArmError,
    SimulationDiverged,
    did_you_mean,
)
from .experiment.scenario import Scenario, load_scenario, run_scenario
from .outdir import OutDir
from .runs.figures import plot_run
from .simulation.result import SimulationResult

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


#: Modules whose Python code runs inside native callbacks (llvmlite's object cache is called
#: from LLVM through ctypes while numba compiles or loads a kernel): an exception raised
#: there is lost by ctypes and leaves LLVM in a broken state (a segfault, seen in CI).
_COMPILER_MODULES = ("numba", "llvmlite")

#: Wait [s] before a signal that arrived inside the compiler is delivered again.
SIGNAL_RETRY_S = 0.05


def _inside_compiler(frame: Any) -> bool:
    while frame is not None:
        if frame.f_globals.get("__name__", "").partition(".")[0] in _COMPILER_MODULES:
            return True
        frame = frame.f_back
    return False


def _on_signal(signum: int, frame: Any) -> None:
    """SIGINT / SIGTERM as :class:`Interrupted`; while numba or llvmlite code is on the
    stack (a kernel compiling or loading from its cache) the signal is sent again
    :data:`SIGNAL_RETRY_S` later, until it lands in our own code."""
    if _inside_compiler(frame):
        retry = threading.Timer(SIGNAL_RETRY_S, os.kill, (os.getpid(), signum))
        retry.daemon = True
        retry.start()
        return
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
        print(f"cdm-arm: {controller}: {_early_failure(result, scenario, controller, early)}",
              file=sys.stderr)
    result.save(out, scenario.convergence_threshold)
    if plots and len(result.t) > 1:
        plot_run(result, out)
    return result, code


def _early_failure(result: SimulationResult, scenario: Scenario, controller: str,
                   early: float) -> str:
    """Why a run that failed at ``early`` [s], within EARLY_FAILURE_S of the start, likely
    did: the cables, when the tension distribution of a routed run saturated before it (the
    torque asked was beyond the tension bounds, whatever the gains), else the gains."""
    head = f"failed at t = {early:.3f} s, within {EARLY_FAILURE_S * 1e3:.0f} ms of the start: "
    cables = result.cables
    if cables is not None:
        before = result.t <= early + 0.5 * result.dt
        saturated = int(np.count_nonzero(cables.saturated[before]))
        if saturated:
            return head + (
                f"the cables could not make the commanded joint torque (the tension "
                f"distribution saturated on {saturated} of the {int(before.sum())} recorded "
                "samples before it): the disturbance or the move asks for more than the "
                "tension bounds allow; the report's cable table and metrics.json's `cables` "
                "give the tensions, slack and saturation")
    return head + (
        f"the gains are the likely cause; `cdm-arm check {scenario.source or 'SCENARIO'}` "
        f"shows each joint's stable window of M_bar, and removing M_bar (and k1_init, k3, "
        f"rho1_max, Kp, Kd) from [controllers.{controller}], or setting them to \"auto\", "
        "gives automatic gains")


def _cables_summary(c: dict[str, Any]) -> str:
    """The summary line's part on a routed run's tensions (metrics.json's ``cables``)."""
    names = c["cable_names"]

    def listed(values: list[float], unit: str) -> str:
        return ", ".join(f"{n} {v:.3g}{unit}" for n, v in zip(names, values, strict=True)
                         if v > 0)

    parts = []
    if c["any_slack"]:
        parts.append("slack " + listed(c["slack_time_s"], " s"))
    below = [0.0 if s > 0 else b
             for s, b in zip(c["slack_time_s"], c["below_min_time_s"], strict=True)]
    if any(b > 0 for b in below):
        parts.append("below t_min " + listed(below, " s"))
    if any(p > 1.0 for p in c["peak_over_max"]):
        parts.append("over t_max " + listed([p if p > 1.0 else 0.0
                                             for p in c["peak_over_max"]], "x"))
    if c["saturated_time_s"] > 0:
        parts.append(f"distribution saturated {c['saturated_time_s']:.3g} s")
    return "cables: " + (", ".join(parts) if parts else "tensions within their bounds")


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
    cables = f"{_cables_summary(m['cables'])}; " if "cables" in m else ""
    return (f"{result.controller}: {status}; RMS error [{rms}] rad; {cables}"
            f"{m['wall_time_s']:.2f} s wall" + (f" ({rtf:.2f}x real time)" if rtf else ""))


def _check_controllers(scenario: Scenario, names: list[str], option: str) -> None:
    """Every name given with ``option`` (``--controller``) is a controller of the package, a
    label of the scenario or a path spec, each once; then each is built (its gains checked).
    Then a note for each one the scenario's [controllers] table does not configure: it runs
    on automatic gains."""
    table = scenario.data.get("controllers", {})
    known = sorted(set(CONTROLLERS) | set(table))
    for name in names:
        if name not in known and not is_path_spec(name):
            raise UsageError(f"{option}: unknown controller {name!r}"
                             f"{did_you_mean(name, known)}; choose one of {known}, or give "
                             "path/to/file.py:ClassName (your own controller)")
    if len(set(names)) != len(names):
        raise UsageError(f"{option}: a controller listed twice: {names}")
    n = scenario.build_arm().n_joints
    for name in names:
        scenario.build_controller(name, n)
    unset = [n for n in names if n not in table and not is_path_spec(n)]
    if table and unset:
        _WARNINGS.emit(f"cdm-arm: note: {scenario.source}: no [controllers.<name>] table for "
                       f"{', '.join(unset)}: {'it runs' if len(unset) == 1 else 'they run'} on "
                       f"automatic gains (`cdm-arm check {scenario.source}` prints them)")
    scenario.warn_unstable_gains(names)  # before any run: no gains left silently in a gap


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


def _names(text: str | Sequence[str] | None) -> list[str]:
    """Names from a comma list (``"astmftsm, tdc"``: spaces tolerated), or from several
    such arguments."""
    if not text:
        return []
    parts = [text] if isinstance(text, str) else list(text)
    return [n.strip() for part in parts for n in part.split(",") if n.strip()]


def _shown_path(source: object) -> str:
    """A file path as the user would type it: relative to the current folder when it is
    below it, else as given (``default`` and robot names unchanged)."""
    text = str(source)
    try:
        path = Path(text)
        if path.is_absolute() and path.is_file():
            return str(path.relative_to(Path.cwd()))
    except (ValueError, OSError):
        pass
    return text


def _warn_if_public(args: argparse.Namespace, what: str) -> None:
    """One line on stderr when a page is served beyond the loopback interface."""
    if args.host not in ("127.0.0.1", "localhost", "::1") and not args.host.startswith("127."):
        print(f"cdm-arm: warning: serving on {args.host}:{args.port}: {what}", file=sys.stderr)


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(text, 0)


def _record_every_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record-every", type=positive_int, default=None, metavar="N",
                   help="record every N-th sample (default: the scenario's record_every, 1)")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``cdm-arm: error: run: ...``, exit 2); ``cdm-arm``
    alone prints its usage and the list of commands (to stderr, exit 2)."""

    def error(self, message: str) -> NoReturn:
        if self.prog == "cdm-arm" and "required: COMMAND" in message:
            self.print_help(sys.stderr)
            raise SystemExit(EXIT_INPUT)
        choice = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if choice:
            options = re.findall(r"'?([\w-]+)'?", choice.group(2))
            message += did_you_mean(choice.group(1), options)
        where = self.prog.removeprefix("cdm-arm").strip()
        print(f"cdm-arm: error: {where + ': ' if where else ''}{message}", file=sys.stderr)
        raise SystemExit(EXIT_INPUT)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


#: The exit-code rule, for the help of run, compare and sweep.
EXIT_HELP = ("exit codes: 0 every run kept its envelope; 3 a run left its envelope; 4 a run\n"
             "diverged; 2 bad input; 1 internal error; 130 / 143 interrupted (the highest\n"
             "code over the runs wins)")
