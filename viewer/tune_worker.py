"""Worker processes of ``cdm-arm tune``: runs of a scenario outside the server process, kept
warm (numba kernels loaded, arm built) and cancelled when a newer change makes them stale.

A :class:`WarmPool` keeps ``size`` worker processes (``spawn``: the server has threads). Each
worker loads the scenario once at start and runs it for a few control periods with every
controller of the page (:func:`_warm_up`), so the first real run pays no compilation or cache
load. A job is keyed (page, controller label): submitting a job cancels the queued and
running jobs of its key. A cancelled job's reply is never delivered; a running one that
would still take longer than a fresh worker needs to start is stopped by killing its worker
(a compiled run cannot be interrupted), which the pool replaces by a new warm worker in the
background; one about to finish is left to finish (typing "12" cancels the run of "1").

Jobs (:class:`Job`): ``"run"`` (one run of the scenario data with one controller: the run
for the page and its metrics), ``"windows"`` (the stable windows of M̄ of its gains,
:mod:`cdm_arm.control.tuning`; the tune server sends these to a pool of its own, niced, so that they
never take the CPU from a run or the page) and ``"sweep"`` (a small batch of variations
around the current point, by :func:`cdm_arm.runs.batch.simulate_batch`).
A job's errors come back as one-line messages (our :class:`~cdm_arm.errors.CdmArmError`
text), never as tracebacks.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing as mp
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Job", "WarmPool", "run_job"]

#: Control periods of each controller's warm-up run.
WARM_UP_STEPS = 20
#: Default :attr:`WarmPool.kill_after` [s].
KILL_AFTER = 1.0


@dataclass
class Job:
    """One unit of work for a worker.

    Attributes:
        key: (page id, controller label): a newer job of the same key cancels this one.
        kind: ``"run"`` or ``"sweep"``.
        data: The scenario's tables (paths absolute), as :func:`scenario_from_mapping` takes.
        label: The controller label to run.
        extra: Sweep parameters (``runs``, ``spread``, ``seed``).
        done: Called with the reply (a dict) in a pool thread; never for a cancelled job.
        after: Called with the second reply of a run (``{"windows": ...}``, the stable
            windows of its gains, computed after the run is sent), if any.
    """

    key: tuple[Any, str]
    kind: str
    data: dict[str, Any]
    label: str
    done: Callable[[dict[str, Any]], None]
    extra: dict[str, Any] = field(default_factory=dict)
    after: Callable[[dict[str, Any]], None] | None = None
    id: int = 0
    phase: str = "queued"
    cancelled: bool = False
    submitted: float = 0.0
    started: float = 0.0


# ---------------------------------------------------------------------- in the worker
_ARMS: dict[tuple[str, str | None], Any] = {}


def _scenario(data: dict[str, Any]) -> Any:
    """The scenario of ``data``, its arm built once per worker."""
    import copy

    from cdm_arm.experiment.scenario import scenario_from_mapping

    scenario = scenario_from_mapping(copy.deepcopy(data))
    key = (scenario.arm, scenario.transmission)
    if key not in _ARMS:
        _ARMS[key] = scenario.build_arm()
    scenario._arm_cache.append(_ARMS[key])  # noqa: SLF001 - the cache the scenario keeps
    return scenario


def _windows(scenario: Any, label: str) -> list[dict[str, Any]] | None:
    """Per joint, M̄ and its stable window for the gains of ``label`` (None: no analysis)."""
    from cdm_arm.control.tuning import TUNABLE

    table = scenario.data.get("controllers", {}).get(label, {})
    if table.get("type", label) not in TUNABLE:
        return None
    tuning, _ = scenario.check_gains(label)
    return tuning.describe()["joints"]


def run_job(kind: str, data: dict[str, Any], label: str, extra: dict[str, Any]
            ) -> dict[str, Any]:
    """Do one job here; the reply: ``{"ok": True, ...}`` or ``{"ok": False, "error": line}``."""
    from cdm_arm.errors import CdmArmError, SimulationDiverged

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # said once by the server when it loaded the file
            scenario = _scenario(data)
            if kind == "sweep":
                return {"ok": True, **_sweep(scenario, label, extra),
                        "worker_s": time.perf_counter() - t0}
            scenario.validate()
            if kind == "windows":
                from viewer.tune_settings import k1_ceiling_of

                return {"ok": True, "windows": _windows(scenario, label),
                        "k1_ceiling": k1_ceiling_of(scenario, label)}
            from cdm_arm.experiment.scenario import run_scenario
            from viewer.data import run_from_result

            note = None
            try:
                result = run_scenario(scenario, label, progress=False)
            except SimulationDiverged as exc:
                result, note = exc.partial_result, str(exc)
            metrics = result.metrics(scenario.convergence_threshold)
            run = run_from_result(result, label)
            run.metrics = metrics | {"meta": run.metrics.get("meta", {}), "dt": result.dt,
                                     "duration": result.duration}
            return {"ok": True, "run": run, "metrics": metrics, "diverged": note,
                    "worker_s": time.perf_counter() - t0,
                    "worker_cpu_s": time.process_time() - c0}
    except CdmArmError as exc:
        return {"ok": False, "error": str(exc).splitlines()[0] if str(exc) else repr(exc)}
    except Exception as exc:  # a bug, not an input: still one line in the page
        return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}


def _sweep(scenario: Any, label: str, extra: dict[str, Any]) -> dict[str, Any]:
    """``runs`` variations around the scenario: every tunable gain of ``label`` and the
    disturbance amplitude scaled by log-uniform factors within ``spread`` (e.g. 1.25:
    [0.8, 1.25]), the payload (the scenario's, from t = 0) plus up to ``spread - 1`` kg, the
    scenario's encoder noise and seed kept; the envelope-kept rate. The batch runs the
    variations of :class:`cdm_arm.runs.variation.Variation` only: the scenario's other faults are
    left out (named in ``left_out``)."""
    import numpy as np

    from cdm_arm.control import CONTROLLERS
    from cdm_arm.control.tuning import TUNABLE
    from cdm_arm.runs.batch import simulate_batch
    from cdm_arm.runs.variation import Variation
    from cdm_arm.signals.disturbance import CosineDisturbance

    if label not in CONTROLLERS:
        from cdm_arm.errors import ScenarioError

        raise ScenarioError(f"'sweep around here' runs registered controllers only ("
                            f"{sorted(CONTROLLERS)}); {label!r} is a variant label",
                            key="controller", value=label)
    runs, spread = int(extra.get("runs", 16)), float(extra.get("spread", 1.25))
    rng = np.random.default_rng(int(extra.get("seed", 0)))
    gains = dict(scenario.data.get("controllers", {}).get(label, {}))
    n = scenario.build_arm().n_joints
    dist = scenario.build_disturbance(n)
    faults = scenario.build_faults()
    base = float(faults.payload_change[1]) if faults.payload_change else 0.0
    left_out = [k for k in ("torque_limit", "stiffness_drop", "dropped_samples",
                            "delayed_samples") if getattr(faults, k)]
    if faults.payload_change and faults.payload_change[0] > 0:
        left_out.append("payload_change's time (the payload is there from t = 0)")
    variations = []
    for _ in range(runs):
        g = {}
        for name in TUNABLE.get(label, ()):
            if name in gains:
                g[name] = (np.asarray(gains[name], dtype=float)
                           * np.exp(rng.uniform(-1, 1) * np.log(spread))).tolist()
        amp = None
        if isinstance(dist, CosineDisturbance):
            amp = (dist.amplitude * np.exp(rng.uniform(-1, 1) * np.log(spread))).tolist()
        variations.append(Variation(payload=base + rng.uniform(0, spread - 1.0), gains=g,
                                    disturbance_amplitude=amp, noise_std=faults.noise_std,
                                    seed=faults.seed))
    t0 = time.perf_counter()
    rows = simulate_batch(scenario, label, variations, executor=None, progress=False)
    kept = sum(1 for r in rows if r.get("envelope_violation") is None
               and r.get("diverged") is None)
    return {"runs": runs, "kept": kept, "spread": spread, "payload": base,
            "left_out": left_out, "batch_s": time.perf_counter() - t0}


def _warm_up(data: dict[str, Any], labels: list[str]) -> None:
    """Run each controller for :data:`WARM_UP_STEPS` control periods (loads the compiled
    kernels and builds the arm)."""
    dt = float(data.get("control_period", 1e-3))
    short = dict(data, duration=WARM_UP_STEPS * dt)
    short.pop("record_every", None)
    for label in labels:
        run_job("run", short, label, {})


def _worker_main(conn: Any, data: dict[str, Any], labels: list[str], nice: int) -> None:
    """A worker: warm up, say "ready", then answer jobs until the pipe closes."""
    import os

    from cdm_arm.runs.batch import _worker_init

    _worker_init()  # SIGTERM kills it, Ctrl-C is the parent's, dies with its parent
    if nice:
        os.nice(nice)
    _warm_up(data, labels)
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        job_id, kind, job_data, label, extra = msg
        conn.send(("done", (job_id, run_job(kind, job_data, label, extra))))
        conn.send(("after", (job_id, None)))


# ---------------------------------------------------------------------- in the server
@dataclass
class _Worker:
    proc: Any
    conn: Any
    ready: bool = False
    job: Job | None = None
    killed: bool = False


class WarmPool:
    """``size`` warm worker processes for the jobs of every page of a tune server.

    Args:
        data: The scenario's tables (for the workers' warm-up).
        labels: Controller labels to warm up.
        size: Worker processes (default 2).
        nice: Niceness added to the workers (a pool for work off the critical path).
    """

    def __init__(self, data: dict[str, Any], labels: list[str], size: int = 2,
                 nice: int = 0) -> None:
        self._nice = int(nice)
        self._ctx = mp.get_context("spawn")
        self._warm = dict(data)
        self._labels = list(labels)
        self._size = max(1, int(size))
        self._lock = threading.RLock()
        self._queue: deque[Job] = deque()
        self._workers: list[_Worker] = []
        self._ids = itertools.count(1)
        self._closed = False
        #: Jobs cancelled (queued or running), and running ones stopped by killing their worker.
        self.cancelled = 0
        self.killed = 0
        self.cancelled_ids: list[int] = []
        #: Running jobs cancelled by killing their worker, and left to finish unseen.
        self.abandoned = 0
        #: A cancelled running job is killed when it would run longer than this [s]: about
        #: what a replacement worker takes to start and warm up (0.9-1.4 s measured here).
        self.kill_after = KILL_AFTER
        self._took: dict[tuple[str, str], float] = {}
        #: Workers that died before they were ready, and what that means for the page.
        self.failed = 0
        self.error: str | None = None
        self._threads = [threading.Thread(target=self._slot, daemon=True,
                                          name="tune-worker-slot") for _ in range(self._size)]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ workers
    def _slot(self) -> None:
        """One worker at a time, replaced when it dies, until the pool closes. The worker is
        started from this thread, which lives as long as the pool: a worker dies with the
        thread that started it (``PR_SET_PDEATHSIG``, see :mod:`cdm_arm.runs.batch`)."""
        while True:
            with self._lock:
                if self._closed or self.failed >= 3:
                    return
                parent, child = self._ctx.Pipe()
                proc = self._ctx.Process(target=_worker_main,
                                         args=(child, self._warm, self._labels, self._nice),
                                         daemon=True, name="cdm-arm-tune-worker")
                proc.start()  # under the lock: close() kills it, never misses it
                child.close()
                w = _Worker(proc, parent)
                self._workers.append(w)
            self._read(w)

    def _read(self, w: _Worker) -> None:
        while True:
            try:
                kind, payload = w.conn.recv()
            except (EOFError, OSError):
                break
            job, call = None, None
            with self._lock:
                if kind == "ready":
                    w.ready = True
                elif kind == "done":
                    job_id, reply = payload
                    job = w.job if w.job is not None and w.job.id == job_id else None
                    if job is not None:
                        job.phase = "after"  # cancelling it now needs no kill
                        self._took[(job.kind, job.key[1])] = time.monotonic() - job.started
                        call = None if job.cancelled else job.done
                else:  # "after": the worker is free again
                    job_id, reply = payload
                    job, w.job = w.job, None
                    call = (job.after if job is not None and job.id == job_id
                            and not job.cancelled and reply is not None else None)
                self._dispatch()
            if call is not None:
                try:
                    call(reply)
                except Exception as exc:  # a page that went away mid-reply
                    print(f"cdm-arm tune: could not show a result: {type(exc).__name__}: "
                          f"{exc}", flush=True)
        with self._lock:  # the worker died (killed to cancel a job, or crashed)
            if w in self._workers:
                self._workers.remove(w)
            lost, w.job = w.job, None
            if not w.ready and not w.killed and not self._closed:  # do not loop on it
                self.failed += 1
                self.error = (f"a tune worker process exited during its warm-up (exit code "
                              f"{w.proc.exitcode})")
        w.proc.join(1.0)
        if lost is not None and not lost.cancelled:
            lost.done({"ok": False, "error": "the worker process died during the run "
                                             f"(exit code {w.proc.exitcode})"})

    def _dispatch(self) -> None:
        with self._lock:
            for w in self._workers:
                if not self._queue:
                    return
                if w.ready and w.job is None and not w.killed:
                    job = self._queue.popleft()
                    w.job = job
                    job.phase = "running"
                    job.started = time.monotonic()
                    try:
                        w.conn.send((job.id, job.kind, job.data, job.label, job.extra))
                    except (OSError, ValueError):
                        w.job = None
                        self._queue.appendleft(job)

    # ------------------------------------------------------------------ jobs
    def submit(self, job: Job) -> Job:
        """Queue ``job``; cancel the queued and running jobs of its key (:meth:`cancel`)."""
        with self._lock:
            job.id = next(self._ids)
            job.submitted = time.monotonic()
            self.cancel(job.key)
            self._queue.append(job)
            self._dispatch()
        return job

    def cancel(self, key: tuple[Any, str] | None = None, page: Any = None) -> int:
        """Cancel the jobs of ``key`` (or of every key of ``page``); returns how many.

        A queued job is dropped. A running one never delivers its reply; its worker is
        killed (and replaced) when the job would still take more than :attr:`kill_after`
        seconds by the last run of its kind and label (unknown: killed), else left to
        finish (a replacement worker would take longer to start)."""
        def hit(j: Job) -> bool:
            return j.key == key if page is None else j.key[0] == page

        n = 0
        with self._lock:
            for j in [j for j in self._queue if hit(j)]:
                self._queue.remove(j)
                j.cancelled = True
                self.cancelled_ids.append(j.id)
                n += 1
            now = time.monotonic()
            for w in self._workers:
                job = w.job
                if job is None or not hit(job) or job.cancelled or w.killed:
                    continue
                job.cancelled = True
                if job.phase == "after":  # its run is done: nothing to stop
                    continue
                self.cancelled_ids.append(job.id)
                n += 1
                took = self._took.get((job.kind, job.key[1]), math.inf)
                if took - (now - job.started) > self.kill_after:
                    w.killed = True  # a replacement starts faster than it would finish
                    self.killed += 1
                    w.proc.kill()
                else:
                    self.abandoned += 1  # about to finish: its reply is dropped
            self.cancelled += n
        return n

    def busy(self) -> int:
        """Jobs queued or running."""
        with self._lock:
            return len(self._queue) + sum(1 for w in self._workers if w.job is not None)

    def ready(self) -> int:
        """Warm workers ready for a job."""
        with self._lock:
            return sum(1 for w in self._workers if w.ready and not w.killed)

    def pids(self) -> list[int]:
        with self._lock:
            return [w.proc.pid for w in self._workers]

    def close(self) -> None:
        """Stop every worker (SIGKILL: their jobs are abandoned)."""
        with self._lock:
            self._closed = True
            workers = list(self._workers)
            for w in workers:
                w.proc.kill()
        for w in workers:
            w.proc.join(2.0)
        for t in self._threads:
            t.join(2.0)
        for w in workers:
            w.conn.close()
