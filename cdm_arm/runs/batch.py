"""Batched runs of one scenario (issue 5, parts 2-4): B variations stepped in lockstep by the
fused engine of :mod:`cdm_arm.engine`, in chunks handed to any ``concurrent.futures``-style
executor (a process pool by default; ``dask.distributed`` for a cluster).

A :class:`Variation` changes any of: payload and link mass scale, cable stiffness and damping
scale, disturbance amplitude and frequency, measurement noise on q (with its seed), TDE delay
and controller gains. Each variation's numbers are those of running it alone with
:func:`cdm_arm.engine.simulate_fast` (or :func:`cdm_arm.simulation.closed_loop`), to round-off:
``tests/test_batch.py`` checks it.

Each chunk is one :class:`~cdm_arm.engine.Engine`: with the native Pinocchio calls
(:mod:`cdm_arm.plant.native`, the default where a C++ compiler is present) its whole time loop is
one compiled call, Pinocchio's ``aba`` / ``computeABADerivatives`` called per element and
stage from compiled code. Without them, ``parallel=True`` groups the variations of a chunk that
share the link model (same payload and mass scale) and sends their stage ABAs to one
``pinocchio.abaInParallel`` call; the Jacobian is then one Python-level call per element and
step, the bottleneck of that path.

Cluster (optional extra ``cluster`` = ``dask[distributed]``)::

    dask scheduler &                       # or: dask scheduler --port 8786
    dask worker tcp://127.0.0.1:8786 --nworkers 2 --nthreads 1 &
    python -c "from distributed import Client; from cdm_arm.runs.sweep import run_sweep; \\
               run_sweep('benchmarks/robustness_2dof.toml', 'out/robustness', \\
                         executor=Client('tcp://127.0.0.1:8786'))"

or in-process ``distributed.LocalCluster(n_workers=2, threads_per_worker=1)``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from ..control import CONTROLLERS
from ..engine import Element, Engine
from ..errors import (
    ScenarioError,
)
from ..experiment.scenario import Scenario, ctrl_gains, load_scenario
from .sweep_report import error_profile
from .variation import Variation, _forget_variant_arms, variation_inputs

__all__ = ["simulate_batch", "worker_pool", "stop_pool"]


#: Most bytes of recording one engine call of a sweep holds to compute its summaries (the
#: chunk is split into calls below it).
SUMMARY_MEMORY = 256 * 2**20


def _run_chunk(scenario: Scenario, controller: str, variations: Sequence[Variation],
               record: bool, threads: int, parallel: bool = True) -> tuple[list[Any], float]:
    """Run one chunk in this process: (summaries or SimulationResults, wall time [s])."""
    from ..simulation.closed_loop import check_feasible

    t0 = time.perf_counter()
    inputs = [variation_inputs(scenario, controller, v) for v in variations]
    first = inputs[0]
    n = first["arm"].n_joints
    q0 = first["reference"](0.0).q.copy() if first["q0"] is None else first["q0"]
    check_feasible(first["arm"], first["reference"], first["envelope"], q0, first["duration"],
                   first["dt"])
    # Group variations sharing a link model next to each other (abaInParallel groups).
    order = sorted(range(len(inputs)), key=lambda i: id(inputs[i]["arm"].model))
    # The summaries are the metrics of the full results (post-move errors, convergence at
    # several thresholds need the samples): recorded, measured, dropped, in engine calls of
    # at most SUMMARY_MEMORY bytes of recording (parallel=False: bit-identical whatever the
    # split).
    per_run = sum(scenario.run_bytes(n, 1))
    size = len(order) if record else max(1, int(SUMMARY_MEMORY // per_run))
    out: list[Any] = [None] * len(inputs)
    wall = 0.0
    for start in range(0, len(order), size):
        part = order[start:start + size]
        elements = [Element(inputs[i]["arm"], inputs[i]["controller"], inputs[i]["disturbance"],
                            inputs[i]["faults"].noise_std, inputs[i]["faults"].seed)
                    for i in part]
        eng = Engine(elements, first["reference"], first["envelope"], first["duration"],
                     first["dt"], q0, record=True, parallel=parallel, threads=threads,
                     threshold=scenario.convergence_threshold,
                     **scenario.integrator_settings())
        wall = eng.run()
        for b, i in enumerate(part):
            v = variations[i]
            meta = {"arm": first["arm"].source, "n_joints": n, "scenario": scenario.name,
                    "variation": v.as_dict(), "gains": ctrl_gains(inputs[i]["controller"]),
                    "convergence_threshold": scenario.convergence_threshold,
                    "reference_settles_at": scenario.settles_at()}
            result = eng.result(b, wall, meta)
            if record:
                out[i] = result
            else:
                summary = result.metrics()
                for key in ("wall_time_s", "real_time_factor"):
                    summary.pop(key)
                summary["integrator"] = result.meta["integrator"]
                summary["error_profile"] = error_profile(
                    result.t, result.e, lost=not summary["completed"])
                summary["variation"] = v.as_dict()
                out[i] = summary
        del eng
    _forget_variant_arms()
    return out, time.perf_counter() - t0


def _portable(scenario: Scenario) -> Scenario:
    """The scenario without its cached arm (picklable for another process)."""
    return dataclasses.replace(scenario, _arm_cache=[])


def simulate_batch(
    scenario: Scenario | str | Path,
    controller: str,
    variations: Sequence[Variation],
    executor: Executor | Any | None = None,
    chunk_size: int | None = None,
    record: bool = False,
    threads: int = 1,
    progress: bool | None = None,
    parallel: bool = False,
    on_chunk: Callable[[list[Any]], None] | None = None,
) -> list[Any]:
    """Run every variation of ``scenario`` with ``controller``.

    Args:
        scenario: A :class:`Scenario` or its file.
        controller: Controller name.
        variations: The B variations.
        executor: Where the chunks run: ``None`` runs them here, in this process; ``"process"``
            a :class:`~concurrent.futures.ProcessPoolExecutor` on every core; or any object
            with ``submit(fn, *args) -> future`` (a concurrent.futures executor, a
            ``distributed.Client``).
        chunk_size: Variations per chunk (default: at least four chunks per worker of the
            executor, at most 100 variations each).
        record: Return full :class:`~cdm_arm.SimulationResult` objects (memory:
            about 3.5 MB per 20 s run) instead of metric summaries.
        threads: Threads of ``abaInParallel`` inside a chunk.
        parallel: Stage ABAs of variations sharing a link model by ``abaInParallel``
            (faster when many variations share a model; Pinocchio's parallel ABA differs
            from ``pinocchio.aba`` by ~1e-14 relative, which the sign() switching of the
            sliding-mode laws can amplify, and the groups depend on the chunking).
            Default False: ``pinocchio.aba`` per element, bit-identical to
            :func:`~cdm_arm.engine.simulate_fast` of each variation alone, whatever the
            chunking or executor.
        progress: Progress bar over runs (with an ETA).
        on_chunk: Called with each chunk's entries as soon as the chunk finishes (in
            completion order; ``run_sweep`` streams them to ``runs.jsonl``).

    Returns:
        One entry per variation, in order: a summary dict (the keys of
        :meth:`SimulationResult.metrics` without the wall time, plus ``variation`` and
        ``error_profile``, the run's running squared error as numpy arrays,
        :func:`cdm_arm.runs.sweep_report.error_profile`) or a SimulationResult.
    """
    scenario, variations = check_batch_inputs(scenario, controller, variations, chunk_size,
                                              record, threads)
    B = len(variations)
    if B == 0:
        return []
    own = False
    if executor == "process":
        executor = worker_pool()
        own = True
    workers = _workers(executor)
    try:
        noisy = any(np.any(np.asarray(v.noise_std) != 0) for v in variations)
        chunk_size = chunk_plan(scenario, controller, B, chunk_size, workers, record, noisy)
    except BaseException:
        if own:
            executor.shutdown()
        raise
    starts = range(0, B, chunk_size)
    bar = None
    if progress is None or progress:
        from tqdm import tqdm

        bar = tqdm(total=B, desc=f"{controller} x{B}", unit="run", delay=0.5,
                   disable=progress is None and B < 2)
    out: list[Any] = [None] * B

    def finished(i0: int, res: list[Any]) -> None:
        out[i0:i0 + len(res)] = res
        if on_chunk is not None:
            on_chunk(res)
        if bar is not None:
            bar.update(len(res))

    try:
        if executor is None:
            for i0 in starts:
                res, _ = _run_chunk(scenario, controller, variations[i0:i0 + chunk_size],
                                    record, threads, parallel)
                finished(i0, res)
        else:
            # Chunks are streamed into the executor, at most IN_FLIGHT_PER_WORKER per worker
            # queued or running: the parent holds a bounded number of jobs and results.
            port = _portable(scenario)
            todo = iter(starts)
            pending: dict[Any, int] = {}

            def fill() -> None:
                while len(pending) < IN_FLIGHT_PER_WORKER * workers:
                    i0 = next(todo, None)
                    if i0 is None:
                        return
                    fut = executor.submit(_run_chunk, port, controller,
                                          variations[i0:i0 + chunk_size], record, threads,
                                          parallel)
                    pending[fut] = i0

            fill()
            while pending:
                fut = next(iter(_as_completed(executor, pending)))
                i0 = pending.pop(fut)
                res, _ = fut.result()
                finished(i0, res)
                fill()
    except BaseException:
        if own:
            stop_pool(executor)
            own = False
        raise
    finally:
        if bar is not None:
            bar.close()
        if own:
            executor.shutdown()
    return out


#: Chunks queued or running per worker of an executor (the rest wait in the parent).
IN_FLIGHT_PER_WORKER = 2
#: Most memory one chunk's engine may take [bytes] (also at most MEMORY_FRACTION of the
#: available memory shared by the workers): an automatic chunk size is lowered to fit, a
#: chunk_size that does not fit is refused before any run.
CHUNK_MEMORY_LIMIT = 1 << 30


def check_batch_inputs(scenario: Any, controller: Any, variations: Any, chunk_size: Any,
                       record: Any, threads: Any) -> tuple[Scenario, list[Variation]]:
    """The arguments of :func:`simulate_batch`, checked before any run: a
    :class:`ScenarioError` naming the argument and its value."""
    if isinstance(scenario, str | Path):
        scenario = load_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"scenario must be a Scenario or a scenario file path, got "
                            f"{type(scenario).__name__} {scenario!r}", key="scenario",
                            value=scenario)
    if not isinstance(controller, str) or controller not in CONTROLLERS:
        raise ScenarioError(f"unknown controller {controller!r}; choose one of "
                            f"{sorted(CONTROLLERS)}", key="controller", value=controller)
    if isinstance(variations, Variation) or not isinstance(variations, Iterable):
        raise ScenarioError(f"variations must be a sequence of Variation, got "
                            f"{type(variations).__name__}", key="variations",
                            value=variations)
    variations = list(variations)
    for i, v in enumerate(variations):
        if not isinstance(v, Variation):
            raise ScenarioError(f"variations[{i}] must be a Variation, got "
                                f"{type(v).__name__} {v!r}", key=f"variations[{i}]", value=v)
    n = scenario.build_arm().n_joints
    for i, v in enumerate(variations):
        for name in ("noise_std", "disturbance_amplitude", "disturbance_omega"):
            value = getattr(v, name)
            if type(value) not in (float, int) and value is not None and np.ndim(value) == 1 \
                    and np.size(value) != n:
                raise ScenarioError(f"variations[{i}].{name} has {np.size(value)} values, the "
                                    f"arm has {n} joints", key=f"variations[{i}].{name}",
                                    value=value)
    for name, value in (("chunk_size", chunk_size), ("threads", threads)):
        if value is None and name == "chunk_size":
            continue
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ScenarioError(f"{name} must be an integer >= 1, got {value!r}", key=name,
                                value=value)
    if not isinstance(record, bool):
        raise ScenarioError(f"record must be true or false, got {record!r}", key="record",
                            value=record)
    return scenario, variations


def chunk_bytes(scenario: Scenario, controller: str, size: int, record: bool,
                noisy: bool) -> int:
    """Memory [bytes] of one chunk of ``size`` variations, as :func:`_run_chunk` runs it: the
    engine's two workspaces (:mod:`cdm_arm.plant.kernels.layout`, the shapes its constructor
    allocates: per-element solver buffers, per-sample reference and envelope, noise rows
    when ``noisy``, the recording of every sample) and the results' copies of the recording.
    The engine always records (the summaries are the metrics of full results): with
    ``record`` in one call holding every variation, whose results are all kept; without, in
    calls of at most :data:`SUMMARY_MEMORY` bytes of recording, one result alive at a time."""
    from ..plant.kernels.layout import f_shapes, i_shapes

    arm = scenario.build_arm()
    n = arm.n_joints
    ctrl = scenario.build_controller(controller, n)
    P = getattr(ctrl, "P", np.zeros(0))
    X = getattr(ctrl, "X", np.zeros(0))
    s = scenario.build_plant(arm).tableau.stages
    K = scenario.steps()
    N = K + 1
    B = size if record else min(size, max(1, int(SUMMARY_MEMORY // sum(scenario.run_bytes(n, 1)))))
    Br, Nr = B, K + 1  # record_every = 1 in _run_chunk's engine calls
    Bn, Nn = (B, N) if noisy else (1, 1)
    fsh = f_shapes(B, n, N, s, max(1, len(P)), max(1, len(X)), 1, Bn, Nn, Br, Nr)
    ish = i_shapes(B, n, N, s)
    total = sum(8 * int(np.prod(v)) for v in (*fsh.values(), *ish.values()))
    rec = 8 * int(np.prod(fsh["REC"]))
    return total + (rec if record else rec // B)


def chunk_plan(scenario: Scenario, controller: str, B: int, chunk_size: int | None,
               workers: int, record: bool, noisy: bool) -> int:
    """The chunk size: the one given, or automatic (at least four chunks per worker, at
    most 100 variations); either within the memory bound of a chunk
    (:data:`CHUNK_MEMORY_LIMIT`, and the available memory shared by ``workers``), checked
    before any run: an automatic size is lowered to fit, a given one that does not fit is
    refused with the estimate and the largest size that fits. ``B``: the runs;
    ``noisy``: some run has encoder noise (its noise table is in the engine)."""
    from ..experiment.scenario import MEMORY_FRACTION, _bytes, available_memory

    have = available_memory()
    limit = CHUNK_MEMORY_LIMIT if have is None else min(
        CHUNK_MEMORY_LIMIT, MEMORY_FRACTION * have / max(1, workers))
    one = chunk_bytes(scenario, controller, 1, record, noisy)
    per = max(1, chunk_bytes(scenario, controller, 2, record, noisy) - one)
    fit = int((limit - one) // per) + 1 if one <= limit else 0
    if fit < 1:
        raise ScenarioError(
            f"one run needs about {_bytes(one)} of engine memory, more than the "
            f"{_bytes(limit)} a chunk may take (CHUNK_MEMORY_LIMIT, or {MEMORY_FRACTION:g} of "
            f"the available memory over {workers} worker(s)); record fewer samples or "
            "shorten the run", source=scenario.source, key="duration",
            value=scenario.duration)
    if chunk_size is None:
        # Four chunks per worker at least: runs that stop early (envelope left) make chunks
        # uneven, and one chunk per worker left a core idle (B = 1000: 229x vs 336x).
        return max(1, min(100, math.ceil(B / (4 * workers)), fit))
    size = min(int(chunk_size), B)
    need = one + (size - 1) * per
    if need > limit:
        raise ScenarioError(
            f"a chunk of {size} runs needs about {_bytes(need)} of engine memory "
            f"({_bytes(per)} per run{', recorded' if record else ''}), more than the "
            f"{_bytes(limit)} a chunk may take (CHUNK_MEMORY_LIMIT, or {MEMORY_FRACTION:g} of "
            f"the available memory over {workers} worker(s)); give chunk_size <= {fit}",
            source=scenario.source, key="chunk_size", value=chunk_size)
    return size


def _worker_init() -> None:
    """In each worker process: SIGTERM kills it (the parent's handler is not inherited),
    Ctrl-C is left to the parent (which stops the pool), and on Linux the worker dies with
    its parent (``PR_SET_PDEATHSIG``), so no worker outlives a killed sweep."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def worker_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """A process pool whose workers :func:`stop_pool` can stop at once (see
    :func:`_worker_init`)."""
    return ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1,
                               initializer=_worker_init)


def stop_pool(pool: Any, timeout: float = 3.0) -> None:
    """Stop a process pool now: cancel queued chunks, SIGTERM its workers, SIGKILL those still
    alive after ``timeout`` [s]. Other executors are shut down without waiting."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)
        except (OSError, ValueError, AttributeError, AssertionError):
            pass
    manager = getattr(pool, "_executor_manager_thread", None)
    try:
        pool.shutdown(wait=False, cancel_futures=True)
    except TypeError:  # an executor without cancel_futures
        pool.shutdown(wait=False)
    if manager is not None:
        # The pool's manager thread notices its dead workers and ends; forget its wake-up
        # pipe, which it has closed, or concurrent.futures' exit hook writes to it (EBADF).
        manager.join(timeout)
        try:
            from concurrent.futures import process as _cfp

            _cfp._threads_wakeups.pop(manager, None)
        except (ImportError, AttributeError, TypeError):  # pragma: no cover
            pass


def _workers(executor: Any) -> int:
    if executor is None:
        return 1
    for attr in ("_max_workers",):
        if hasattr(executor, attr):
            return int(getattr(executor, attr))
    if hasattr(executor, "nthreads"):  # distributed.Client
        try:
            return max(1, sum(executor.nthreads().values()))
        except Exception:  # pragma: no cover - scheduler not reachable
            return 1
    return os.cpu_count() or 1


def _as_completed(executor: Any, futures: Iterable[Any]) -> Iterable[Any]:
    """concurrent.futures.as_completed, or distributed's for a Client's futures."""
    futures = list(futures)
    if futures and type(futures[0]).__module__.startswith("distributed"):
        from distributed import as_completed as das

        return das(futures)
    return as_completed(futures)


