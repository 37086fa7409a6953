"""The Optuna studies of ``cdm-arm optimize``: one per controller in one SQLite file, held
while a command uses it, checked against the plan before any work (:class:`Studies`), and
run round by round to the budget through the batch engine (:func:`run_trials`)."""

from __future__ import annotations

import dataclasses
import fcntl
import functools
import json
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...experiment.scenario import Scenario
from ...outdir import signals_deferred
from .objective import trial_metrics
from .plan import N_STARTUP_TRIALS, Plan, StudyError
from .space import plain

if TYPE_CHECKING:
    from ..variation import Variation

__all__ = ["Studies", "check_study", "study_trials", "run_batches", "run_trials",
           "with_gains"]


def _quiet_optuna() -> Any:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


class _StudyFile:
    """The SQLite file of the studies, held (``flock``) while a command uses it."""

    def __init__(self, path: Path) -> None:
        optuna = _quiet_optuna()
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise StudyError(f"{path}: cannot open the study file ({exc.strerror})") from None
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise StudyError(f"{path}: another cdm-arm optimize is using this study; wait "
                             "for it or give another --study") from None
        try:
            self.storage = optuna.storages.RDBStorage(f"sqlite:///{path.resolve()}")
            self.names = set(optuna.study.get_all_study_names(self.storage))
        except Exception as exc:  # sqlalchemy's errors: not an SQLite / Optuna file
            self.close()
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StudyError(f"{path}: not an Optuna study file ({first})") from None

    def close(self) -> None:
        storage = getattr(self, "storage", None)
        if storage is not None:
            storage.remove_session()
            storage.engine.dispose()
            self.storage = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _study_name(controller: str) -> str:
    return controller


def check_study(plan: Plan, file: _StudyFile) -> dict[str, int]:
    """Before any work: each controller's study in the file, if there, was made with the same
    settings and search space (else :class:`StudyError` naming what differs). Returns the
    completed trials per controller."""
    import optuna

    settings = json.loads(json.dumps(plan.settings()))
    done = {}
    for c in plan.controllers:
        name = _study_name(c)
        if name not in file.names:
            done[c] = 0
            continue
        study = optuna.load_study(study_name=name, storage=file.storage)
        attrs = study.user_attrs
        for key, want in (("settings", settings),
                          ("space", json.loads(json.dumps(plan.spaces[c].describe())))):
            have = attrs.get(key)
            if have != want:
                diff = (sorted(k for k in set(want) | set(have or {})
                               if (have or {}).get(k) != want.get(k)) if isinstance(have, dict)
                        else [key])
                raise StudyError(f"{plan.study_path}: the study of {c} was made with other "
                                 f"settings ({key}: {', '.join(diff)} differ); give another "
                                 "--study (or --out) to start afresh")
        done[c] = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    return done


def _open_study(plan: Plan, file: _StudyFile, controller: str) -> Any:
    """The controller's study, created (settings and space recorded, the scenario's own gains
    enqueued as the first trial) or loaded; trials a killed command left running are marked
    failed. The sampler is TPE, seeded from the training seed and the trials so far (a resumed
    study does not replay the random start of the interrupted one)."""
    import optuna

    name = _study_name(controller)
    space = plan.spaces[controller]
    so_far = 0
    if name in file.names:
        so_far = len(optuna.load_study(study_name=name, storage=file.storage).trials)
    seed = (plan.train.seed * 1_000_003 + so_far) % 2**32
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                         n_startup_trials=N_STARTUP_TRIALS)
    study = optuna.create_study(storage=file.storage, study_name=name, sampler=sampler,
                                direction="minimize", load_if_exists=True)
    if name not in file.names:
        study.set_user_attr("settings", plan.settings())
        study.set_user_attr("space", space.describe())
        study.set_user_attr("controller", controller)
        file.names.add(name)
    study.set_user_attr("trials", plan.trials)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    centre_done = any(t.user_attrs.get("center") for t in study.get_trials(
        deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,
                                optuna.trial.TrialState.WAITING)))
    if not centre_done:
        study.enqueue_trial(space.center_params(), user_attrs={"center": True})
    return study


def study_trials(study: Any, budget: int) -> list[Any]:
    """The first ``budget`` completed trials of a study, by trial number (the budget every
    controller gets, whatever a previous command ran beyond it)."""
    import optuna

    done = [t for t in study.get_trials(deepcopy=False,
                                        states=(optuna.trial.TrialState.COMPLETE,))]
    return sorted(done, key=lambda t: t.number)[:budget]


def with_gains(variations: Sequence[Variation], gains: Mapping[str, Any]) -> list[Variation]:
    """The variations with ``gains`` as their gain overrides (on top of their own)."""
    return [dataclasses.replace(v, gains={**v.gains, **gains}) for v in variations]


class Studies:
    """The studies of a plan in their SQLite file, opened and checked (:func:`check_study`)
    before any work; held (``flock``) until :meth:`close`.

    Attributes:
        plan: The plan. file: The study file. before: Completed trials per controller found.
    """

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.file = _StudyFile(plan.study_path)
        try:
            self.before = check_study(plan, self.file)
        except BaseException:
            self.file.close()
            raise
        self._open: dict[str, Any] = {}

    def study(self, controller: str) -> Any:
        """The controller's Optuna study (created or loaded on first use)."""
        if controller not in self._open:
            self._open[controller] = _open_study(self.plan, self.file, controller)
        return self._open[controller]

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> Studies:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _start_workers(executor: Any) -> None:
    """Start a process pool's workers from this thread. The workers of
    :func:`~cdm_arm.batch.worker_pool` die with the thread that forked them
    (``PR_SET_PDEATHSIG`` follows the creating thread, not the process): forked from a
    short-lived batch thread they would be killed when it ends."""
    from concurrent.futures import ProcessPoolExecutor

    if isinstance(executor, ProcessPoolExecutor):
        n = getattr(executor, "_max_workers", 1)
        for fut in [executor.submit(os.getpid) for _ in range(n)]:
            fut.result()


def run_batches(scenario: Scenario, jobs: Mapping[Any, tuple[str, Sequence[Variation]]],
                executor: Any, done: Callable[[Any, list[dict[str, Any]]], None]) -> None:
    """Run several batches at once: ``jobs`` maps a key to (controller, variations); each
    batch is one :func:`~cdm_arm.batch.simulate_batch` on ``executor``, all submitted
    together (one thread each waits on its chunks), so the pool's workers stay busy across
    batches; ``done(key, rows)`` is called in this thread as each batch finishes.
    ``executor=None``: one after the other, in this process. Interrupted, the waiting
    threads are left to end when the caller stops the pool (``stop_pool``)."""
    import queue
    import threading

    from ..batch import simulate_batch

    if executor is None or len(jobs) == 1:
        for key, (controller, variations) in jobs.items():
            done(key, simulate_batch(scenario, controller, variations, executor=executor,
                                     progress=False))
        return
    _start_workers(executor)
    finished: queue.Queue = queue.Queue()

    def wait_for(key: Any, controller: str, variations: Sequence[Variation]) -> None:
        try:
            finished.put((key, simulate_batch(scenario, controller, variations,
                                              executor=executor, progress=False), None))
        except BaseException as exc:  # handed to the caller's thread
            finished.put((key, None, exc))

    # Daemon threads: one left waiting on a stopped pool never holds up the exit.
    for key, (controller, variations) in jobs.items():
        threading.Thread(target=wait_for, args=(key, controller, variations), daemon=True,
                         name="cdm-arm-batch").start()
    for _ in range(len(jobs)):
        key, rows, exc = finished.get()
        if exc is not None:
            raise exc
        done(key, rows)


def run_trials(plan: Plan, studies: Studies, executor: Any = None, progress: bool = True,
               on_trial: Callable[[str, int], None] | None = None) -> dict[str, Any]:
    """Run every controller's study to ``plan.trials`` completed trials, round-robin (one
    trial of each controller in turn, so an interrupted command leaves the controllers within
    one trial of each other). A trial runs the training variations at its gains through
    :func:`~cdm_arm.batch.simulate_batch` on ``executor`` (a process pool: all cores).

    Resumable: finished trials are in the SQLite file as soon as they finish; a rerun with
    the same study runs only the missing ones. Interrupted (Ctrl-C, SIGTERM), the running
    trial is marked failed and the KeyboardInterrupt re-raised.

    Returns ``{"ran": trials run now, "kept_from_before": completed trials found,
    "wall_time_s": ...}``.
    """
    import optuna

    train = {c: plan.train.variations(c) for c in plan.controllers}
    done = dict(studies.before)
    total = plan.trials * len(plan.controllers)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=sum(min(d, plan.trials) for d in done.values()),
                   desc="optimize", unit="trial")
    t0 = time.perf_counter()

    def finished(asked: dict[str, Any], gains: dict[str, Any], c: str,
                 rows: list[dict[str, Any]]) -> None:
        m = trial_metrics(rows)
        with signals_deferred():  # told complete, or still in `asked` to be told failed
            trial = asked[c]
            trial.set_user_attr("gains", plain(gains[c]))
            trial.set_user_attr("metrics", m)
            studies.study(c).tell(trial, m["objective"])
            del asked[c]
        done[c] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{c} J={m['objective']:.4g}")
        if on_trial is not None:
            on_trial(c, trial.number)

    try:
        while any(done[c] < plan.trials for c in plan.controllers):
            todo = [c for c in plan.controllers if done[c] < plan.trials]
            asked: dict[str, Any] = {}
            try:
                for c in todo:
                    # A trial is RUNNING in the study from ask(): it is in `asked` before an
                    # interrupt can land, so the handler below tells it failed.
                    with signals_deferred():
                        asked[c] = studies.study(c).ask(plan.spaces[c].distributions())
                gains = {c: plan.spaces[c].gains(t.params) for c, t in asked.items()}
                run_batches(plan.scenario, {c: (c, with_gains(train[c], gains[c]))
                                            for c in todo}, executor,
                            functools.partial(finished, asked, gains))
            except BaseException:
                for c, trial in asked.items():  # the trials still running: failed
                    try:
                        studies.study(c).tell(trial, state=optuna.trial.TrialState.FAIL)
                    except Exception:  # pragma: no cover - the storage itself failed
                        pass
                raise
    finally:
        if bar is not None:
            bar.close()
    ran = sum(done.values()) - sum(studies.before.values())
    return {"ran": ran, "kept_from_before": dict(studies.before),
            "wall_time_s": time.perf_counter() - t0}


