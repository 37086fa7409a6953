"""Running a sweep: :func:`run_sweep` (the batch of every controller on the drawn variations,
streamed to ``runs.jsonl``, then its summary and report), the files it writes
(:func:`sweep_files`), and ``cdm-arm sweep`` (:func:`sweep_command`, its exit code
:func:`sweep_exit_code`). The sweep file itself is :mod:`.sweep`.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..atomic import dumps
from ..errors import (
    EXIT_DIVERGED,
    EXIT_OK,
    EXIT_VIOLATION,
    ScenarioError,
)
from ..outdir import OutDir
from .batch import _workers, simulate_batch, stop_pool, worker_pool
from .sweep import MAX_RUNS, Sweep, load_sweep
from .sweep_report import summarise, write_sweep_report

__all__ = ["run_sweep", "sweep_command", "sweep_files", "sweep_exit_code"]


def sweep_files(sweep: Sweep) -> tuple[str, ...]:
    """Every file a sweep writes in its output folder (checked before any work)."""
    from .figures import sweep_plot_names

    gains = sorted({g for table in sweep.gains.values() for g in table})
    return ("runs.jsonl", "summary.json", "report.md", "partial.json",
            *sweep_plot_names(gains))


def run_sweep(path: str | Path | Sweep, out_dir: str | Path | OutDir,
              executor: Any = "process", runs: int | None = None,
              progress: bool | None = True, workers: int | None = None,
              force: bool = False) -> dict[str, Any]:
    """Run a sweep for each of its controllers and write ``runs.jsonl``, ``summary.json``,
    ``report.md`` and the plots to ``out_dir``. Returns the summary.

    ``executor``: ``"process"`` (a pool of ``workers`` processes, default one per core),
    ``None`` (this process) or any executor (see :func:`simulate_batch`). ``out_dir`` must be
    new or empty (``force``: cleared); it is locked while the sweep runs (:class:`OutDir`).
    Each chunk's rows are appended to ``runs.jsonl`` as soon as the chunk finishes; at the
    end the file is rewritten in order (controller, then variation). Interrupted (Ctrl-C,
    SIGTERM): the pool's workers are stopped, what finished stays in ``runs.jsonl``,
    ``summary.json`` covers it with ``"partial": true`` and ``partial.json`` marks the
    folder; the KeyboardInterrupt is re-raised.
    """
    sweep = path if isinstance(path, Sweep) else load_sweep(path)
    if runs is not None:
        if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
            raise ScenarioError(f"runs must be an integer in [1, {MAX_RUNS}], got {runs!r}",
                                key="runs", value=runs)
        sweep = dataclasses.replace(sweep, runs=runs)
    # Every chunk plan checked before the first run (the memory of a chunk).
    sweep.check_chunks((workers or os.cpu_count() or 1) if executor == "process"
                       else _workers(executor))
    own_dir = not isinstance(out_dir, OutDir)
    files = sweep_files(sweep)
    out = OutDir(out_dir, kind="sweep", fresh=True, force=force, names=files
                 ) if own_dir else out_dir
    out.expect(files)
    own = None
    try:
        out.mark_partial("running (or killed)", finished=[])
        if executor == "process":
            own = executor = worker_pool(workers)
        all_rows: dict[str, list[dict[str, Any]]] = {}
        timing: dict[str, float] = {}
        done: dict[str, list[dict[str, Any]]] = {}
        stream = out.stream("runs.jsonl")
        try:
            def keep(ctrl: str) -> Callable[[list[Any]], None]:
                def on_chunk(rows: list[Any]) -> None:
                    done.setdefault(ctrl, []).extend(rows)
                    stream.write("".join(dumps(r, indent=None) + "\n" for r in rows))
                    stream.flush()
                return on_chunk

            for ctrl in sweep.controllers:
                t0 = time.perf_counter()
                rows = simulate_batch(sweep.scenario, ctrl, sweep.variations(ctrl),
                                      executor=executor, chunk_size=sweep.chunk_size,
                                      progress=progress, on_chunk=keep(ctrl))
                timing[ctrl] = time.perf_counter() - t0
                all_rows[ctrl] = rows
                out.mark_partial("running (or killed)", finished=list(all_rows))
        except BaseException as exc:
            if own is not None:
                stop_pool(own)
                own = None
            stream.close()
            if isinstance(exc, KeyboardInterrupt):
                partial = summarise(sweep, done, {})
                partial["partial"] = True
                out.write_json("summary.json", partial)
                out.mark_partial(f"interrupted ({exc or 'SIGINT'}); the finished runs are in "
                                 "runs.jsonl", finished=list(all_rows),
                                 runs_done={c: len(r) for c, r in done.items()})
            raise
        stream.close()
        out.write("runs.jsonl", "".join(dumps(r, indent=None) + "\n"
                                        for rows in all_rows.values() for r in rows))
        summary = summarise(sweep, all_rows, timing)
        out.write_json("summary.json", summary)
        write_sweep_report(sweep, all_rows, summary, out)
        out.mark_complete()
        return summary
    finally:
        if own is not None:
            own.shutdown()
        if own_dir:
            out.close()


def sweep_command(sweep_file: str, out: str | None = None, runs: int | None = None,
                  workers: int | None = None, chunk_size: int | None = None,
                  scheduler: str | None = None, force: bool = False,
                  say: Callable[[str], None] = print,
                  ready: Callable[[], None] | None = None) -> int:
    """What ``cdm-arm sweep`` runs: validate everything, check the output folder, run."""
    from ..outdir import check_out_arg

    out_path = check_out_arg(out) if out is not None else None
    sweep = load_sweep(sweep_file)
    if runs is not None:
        if not 1 <= runs <= MAX_RUNS:
            raise ScenarioError(f"--runs must be in [1, {MAX_RUNS}], got {runs}", key="runs",
                                value=runs)
        sweep = dataclasses.replace(sweep, runs=runs)
        sweep.check_draws()
    if chunk_size is not None:
        sweep = dataclasses.replace(sweep, chunk_size=chunk_size)
    sweep.check_chunks(1 if workers == 1 else (workers or os.cpu_count() or 1))
    out_path = out_path or Path("out") / sweep.name
    sweep.scenario.warn_unstable_gains(list(sweep.controllers))  # before any run
    unequal = sweep.unequal_estimators()
    if unequal:
        say(unequal)
    if ready is not None:
        ready()  # the sweep is checked (the CLI prints the warnings it held back)
    t0 = time.perf_counter()
    client = None
    if scheduler:  # reached before the output folder is touched
        try:
            from distributed import Client
        except ImportError as exc:
            raise ScenarioError("--scheduler needs the 'cluster' extra (dask[distributed])",
                                key="scheduler", value=scheduler) from exc
        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ScenarioError(f"cannot reach the dask scheduler: {exc}", key="scheduler",
                                value=scheduler) from None
    try:
        with OutDir(out_path, kind="sweep", fresh=True, force=force, names=sweep_files(sweep),
                    command=f"cdm-arm sweep {sweep_file}") as folder:
            if client is not None:
                summary = run_sweep(sweep, folder, executor=client)
            else:
                summary = run_sweep(sweep, folder,
                                    executor=None if workers == 1 else "process",
                                    workers=workers)
    finally:
        if client is not None:
            client.close()
    for ctrl, c in summary["controllers"].items():
        say(f"{ctrl}: envelope kept in {100 * c['envelope_kept_fraction']:.1f} % of "
            f"{c['runs']} runs, {c['diverged']} diverged; aggregate "
            f"{c['aggregate_real_time_factor']:.0f}x real time")
    say(f"wrote {out_path / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    return sweep_exit_code(summary)


def sweep_exit_code(summary: Mapping[str, Any]) -> int:
    """The CLI's exit code of a sweep, by the rule of run and compare: 4 if a run diverged,
    else 3 if a run left its envelope, else 0 (:data:`cdm_arm.errors.EXIT_OK`...)."""
    ctrls = summary["controllers"].values()
    if any(c["diverged"] for c in ctrls):
        return EXIT_DIVERGED
    if any(c["envelope_kept_fraction"] < 1.0 for c in ctrls):
        return EXIT_VIOLATION
    return EXIT_OK
