"""Batched runs of one scenario (issue 5, parts 2-4): B variations stepped in lockstep by the
fused engine of :mod:`cdm_arm.engine`, in chunks handed to any ``concurrent.futures``-style
executor (a process pool by default; ``dask.distributed`` for a cluster).

A :class:`Variation` changes any of: payload and link mass scale, cable stiffness and damping
scale, disturbance amplitude and frequency, measurement noise on q (with its seed), TDE delay
and controller gains. Each variation's numbers are those of running it alone with
:func:`cdm_arm.engine.simulate_fast` (or :func:`cdm_arm.simulate`), to round-off:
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
    python -c "from distributed import Client; from cdm_arm.runs.batch import run_sweep; \\
               run_sweep('benchmarks/robustness_2dof.toml', 'out/robustness', \\
                         executor=Client('tcp://127.0.0.1:8786'))"

or in-process ``distributed.LocalCluster(n_workers=2, threads_per_worker=1)``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..control import CONTROLLERS, make_controller
from ..control.tde import describe_estimator, estimator
from ..engine import Element, Engine
from ..errors import ScenarioError, read_toml
from ..experiment.scenario import Scenario, ctrl_gains, load_scenario
from ..model.arm import Arm
from ..outdir import OutDir, atomic_write, dumps
from ..signals.disturbance import CosineDisturbance, NoDisturbance

#: Seed index per controller (the sorted order of the first three): frozen, see Sweep.
_SEED_INDEX = {"astmftsm": 0, "nftsm": 1, "tdc": 2}

__all__ = ["Variation", "simulate_batch", "load_sweep", "run_sweep", "Sweep",
           "variation_inputs"]


@dataclass(frozen=True)
class Variation:
    """One variation of a scenario. ``None`` (or the neutral value) keeps the scenario's.

    Attributes:
        payload: Point mass at the end effector [kg].
        mass_scale: Factor on every link mass and inertia.
        stiffness_scale, damping_scale: Factors on the cable stiffness k_s and damping d_s.
        disturbance_amplitude: A [N·m] of τ_d = A cos(ω t) (scalar or per joint).
        disturbance_omega: ω [rad/s] (scalar or per joint).
        noise_std: Encoder noise on the measured q [rad] (scalar or per joint).
        tde_delay_steps: TDE delay L [control periods].
        gains: Controller gain overrides (names of the controller's gains dataclass).
        seed: Seed of the noise.
        tag: Free label kept with the result.
    """

    payload: float = 0.0
    mass_scale: float = 1.0
    stiffness_scale: float = 1.0
    damping_scale: float = 1.0
    disturbance_amplitude: Any = None
    disturbance_omega: Any = None
    noise_std: Any = 0.0
    tde_delay_steps: int | None = None
    gains: Mapping[str, Any] = field(default_factory=dict)
    seed: int | None = None
    tag: Any = None

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        for k, v in out.items():
            if isinstance(v, np.ndarray):
                out[k] = v.tolist()
        out["gains"] = dict(self.gains)
        return out


# ---------------------------------------------------------------------- building a variation
_ARMS: dict[tuple, Arm] = {}


def _base_arm(scenario: Scenario) -> Arm:
    key = ("base", scenario.arm, scenario.transmission)
    if key not in _ARMS:
        _ARMS[key] = scenario.build_arm()
    return _ARMS[key]


def _variant_arm(scenario: Scenario, v: Variation) -> Arm:
    """The arm of a variation; variations with the same payload and mass scale share one
    Pinocchio model (so one abaInParallel group)."""
    base = _base_arm(scenario)
    mkey = ("model", scenario.arm, scenario.transmission, float(v.payload), float(v.mass_scale))
    if mkey not in _ARMS:
        _ARMS[mkey] = (base if (v.payload == 0.0 and v.mass_scale == 1.0)
                       else base.with_payload(float(v.payload), float(v.mass_scale)))
    arm = _ARMS[mkey]
    if v.stiffness_scale != 1.0 or v.damping_scale != 1.0:
        tr = arm.transmission
        arm = arm.with_transmission(tr.replace(
            cable_stiffness=tr.cable_stiffness * float(v.stiffness_scale),
            cable_damping=tr.cable_damping * float(v.damping_scale)))
    return arm


def variation_inputs(scenario: Scenario, controller: str, v: Variation) -> dict[str, Any]:
    """The arguments of :func:`~cdm_arm.simulate` (and ``simulate_fast``) that run
    variation ``v`` alone: ``arm``, ``controller``, ``reference``, ``envelope``, ``duration``,
    ``dt``, ``disturbance``, ``q0``, ``faults``."""
    from ..simulation.closed_loop import Faults

    arm = _variant_arm(scenario, v)
    n = arm.n_joints
    # Automatic gains (cdm_arm.control.tuning) are chosen once, on the nominal arm, and shared by
    # the variations, as a deployed controller's gains would be.
    tuning = scenario.tuning(controller)
    gains = (dict(tuning.gains) if tuning is not None
             else scenario.controller_gains(controller)[1])
    gains.update(v.gains)
    if v.tde_delay_steps is not None:
        gains["tde_delay_steps"] = int(v.tde_delay_steps)
    ctrl = make_controller(controller, n, scenario.control_period, gains,
                           key=f"controllers.{controller}")
    dist = scenario.build_disturbance(n)
    if v.disturbance_amplitude is not None or v.disturbance_omega is not None:
        if isinstance(dist, CosineDisturbance):
            amp, om, ph, off = dist.amplitude, dist.omega, dist.phase, dist.offset
        else:
            amp, om, ph, off = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        if v.disturbance_amplitude is not None:
            amp = np.broadcast_to(np.asarray(v.disturbance_amplitude, dtype=float), (n,))
        if v.disturbance_omega is not None:
            om = np.broadcast_to(np.asarray(v.disturbance_omega, dtype=float), (n,))
        dist = CosineDisturbance(amp, om, n, phase=ph, offset=off)
    elif isinstance(dist, NoDisturbance):
        dist = NoDisturbance(n)
    return {**scenario.simulation_inputs(controller), "arm": arm, "controller": ctrl,
            "plant": scenario.build_plant(arm),
            "disturbance": dist, "faults": Faults(noise_std=v.noise_std, seed=v.seed)}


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
                summary["variation"] = v.as_dict()
                out[i] = summary
        del eng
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
        :meth:`SimulationResult.metrics` without the wall time, plus ``variation``) or a
        SimulationResult.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if controller not in CONTROLLERS:
        raise ScenarioError(f"unknown controller {controller!r}", key="controller",
                            value=controller)
    variations = list(variations)
    B = len(variations)
    if B == 0:
        return []
    own = False
    if executor == "process":
        executor = worker_pool()
        own = True
    workers = _workers(executor)
    if chunk_size is None:
        # Four chunks per worker at least: runs that stop early (envelope left) make chunks
        # uneven, and one chunk per worker left a core idle (B = 1000: 229x vs 336x).
        chunk_size = max(1, min(100, math.ceil(B / (4 * workers))))
    chunks = [variations[i:i + chunk_size] for i in range(0, B, chunk_size)]
    bar = None
    if progress is None or progress:
        from tqdm import tqdm

        bar = tqdm(total=B, desc=f"{controller} x{B}", unit="run", delay=0.5,
                   disable=progress is None and B < 2)
    out: list[Any] = [None] * B
    try:
        if executor is None:
            port = scenario
            for ci, chunk in enumerate(chunks):
                res, _ = _run_chunk(port, controller, chunk, record, threads, parallel)
                out[ci * chunk_size: ci * chunk_size + len(chunk)] = res
                if on_chunk is not None:
                    on_chunk(res)
                if bar is not None:
                    bar.update(len(chunk))
        else:
            port = _portable(scenario)
            futures = {}
            for ci, chunk in enumerate(chunks):
                fut = executor.submit(_run_chunk, port, controller, chunk, record, threads,
                                      parallel)
                futures[fut] = ci
            for fut in _as_completed(executor, futures):
                ci = futures[fut]
                res, _ = fut.result()
                out[ci * chunk_size: ci * chunk_size + len(res)] = res
                if on_chunk is not None:
                    on_chunk(res)
                if bar is not None:
                    bar.update(len(res))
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


# ---------------------------------------------------------------------- sweep files
_VAR_FIELDS = ("payload", "mass_scale", "stiffness_scale", "damping_scale",
               "disturbance_amplitude", "disturbance_omega", "noise_std", "tde_delay_steps")


@dataclass(frozen=True)
class Sweep:
    """A Monte Carlo sweep: scenario, controllers, run count and the distributions."""

    name: str
    scenario: Scenario
    controllers: tuple[str, ...]
    runs: int
    seed: int
    chunk_size: int | None
    sample: dict[str, Any]
    gains: dict[str, dict[str, Any]]
    source: Path | None = None

    def unequal_estimators(self) -> str | None:
        """``"unequal estimators: ..."`` when the controllers of the sweep do not share one TDE
        setting (a ``tde_*`` override in the scenario's controller tables, or a ``tde_*`` gain
        distribution of the sweep for some controllers); ``None`` when they do."""
        line = self.scenario.unequal_estimators(self.controllers)
        drawn = [f"[gains.{c}] draws {', '.join(k for k in g if k.startswith('tde_'))}"
                 for c, g in self.gains.items() if any(k.startswith("tde_") for k in g)]
        if not drawn:
            return line
        return (line or "unequal estimators:") + " " + "; ".join(drawn)

    def draws(self, controller: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray],
                                              np.ndarray]:
        """The sampled values: (variation fields, gains of ``controller``, noise seeds),
        each an array of ``runs`` values; the same field draws for every controller (common
        random numbers), gain draws from a generator of their own per controller. A TDE
        delay is rounded down to an integer."""
        rng = np.random.default_rng(self.seed)
        draws = {k: _draw(rng, spec, self.runs, k) for k, spec in self.sample.items()}
        # The controller's index in the original registry order fixes its draws: adding a
        # controller to the package must not change the variations of the others.
        grng = np.random.default_rng([self.seed, _SEED_INDEX.get(
            controller, len(_SEED_INDEX) + sorted(CONTROLLERS).index(controller))])
        gdraws = {k: _draw(grng, spec, self.runs, f"gains.{controller}.{k}")
                  for k, spec in self.gains.get(controller, {}).items()}
        for d in (draws, gdraws):
            if "tde_delay_steps" in d:
                d["tde_delay_steps"] = np.floor(d["tde_delay_steps"]).astype(np.int64)
        seeds = rng.integers(0, 2**31 - 1, size=self.runs)
        return draws, gdraws, seeds

    def variations(self, controller: str) -> list[Variation]:
        """The sampled variations (see :meth:`draws`)."""
        draws, gdraws, seeds = self.draws(controller)
        out = []
        for i in range(self.runs):
            kw = {k: _py(draws[k][i]) for k in draws}
            out.append(Variation(**kw, gains={k: _py(v[i]) for k, v in gdraws.items()},
                                 seed=int(seeds[i]), tag=i))
        return out

    def check_draws(self) -> None:
        """Every drawn value valid, before any run: per controller, a controller built with
        the smallest and with the largest draw of each gain (the bounds of gains are
        one-sided), and the TDE delays within the run."""
        scenario = self.scenario
        n = scenario.build_arm().n_joints
        steps = scenario.steps()
        for ctrl in self.controllers:
            draws, gdraws, _ = self.draws(ctrl)
            base = dict(scenario.data.get("controllers", {}).get(ctrl, {}))
            base.pop("type", None)
            delays = [draws["tde_delay_steps"]] if "tde_delay_steps" in draws else []
            for gain, values in gdraws.items():
                key = f"gains.{ctrl}.{gain}"
                if gain == "tde_delay_steps":
                    delays.append(values)
                for v in (values.min(), values.max()):
                    try:
                        make_controller(ctrl, n, scenario.control_period,
                                        {**base, gain: _py(v)}, key=f"gains.{ctrl}")
                    except ScenarioError as exc:
                        raise ScenarioError(f"a drawn value {_py(v)!r}: {exc.reason}",
                                            source=self.source, key=key, value=_py(v)
                                            ) from None
            for d in delays:
                if d.size and int(d.max()) >= steps:
                    raise ScenarioError(f"a drawn TDE delay of {int(d.max())} control periods "
                                        f"is not shorter than the run ({steps} periods)",
                                        source=self.source, key="tde_delay_steps",
                                        value=int(d.max()))


def _py(x: Any) -> Any:
    return x.item() if isinstance(x, np.generic) else x


def _draw(rng: np.random.Generator, spec: Any, size: int, key: str) -> np.ndarray:
    """A distribution (checked by :func:`_check_distribution`): a number (fixed),
    {uniform = [lo, hi]}, {loguniform = [lo, hi]}, {choice = [...]}, {normal = [mean, std]}."""
    if isinstance(spec, int | float) and not isinstance(spec, bool):
        return np.full(size, spec)
    (kind, args), = spec.items()
    if kind == "uniform":
        return rng.uniform(args[0], args[1], size)
    if kind == "loguniform":
        return np.exp(rng.uniform(math.log(args[0]), math.log(args[1]), size))
    if kind == "normal":
        return rng.normal(args[0], args[1], size)
    if kind == "choice":
        return np.asarray(args)[rng.integers(0, len(args), size)]
    raise ScenarioError(f"unknown distribution {kind!r}", key=key, value=kind)


#: Largest ``runs`` of a sweep (per controller).
MAX_RUNS = 1_000_000
_DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")
#: Variation field -> (lowest value, whether the lowest value itself is allowed, integer).
_FIELD_RANGE: dict[str, tuple[float, bool, bool]] = {
    "payload": (0.0, True, False), "mass_scale": (0.0, False, False),
    "stiffness_scale": (0.0, False, False), "damping_scale": (0.0, True, False),
    "disturbance_amplitude": (-math.inf, True, False),
    "disturbance_omega": (-math.inf, True, False), "noise_std": (0.0, True, False),
    "tde_delay_steps": (1.0, True, True),
}
_SWEEP_KEYS = ("name", "description", "scenario", "controllers", "runs", "seed", "chunk_size",
               "sample", "gains", "tde")
_FOLDER_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _check_distribution(spec: Any, key: str, source: Path,
                        lowest: tuple[float, bool, bool] | None = None) -> list[float]:
    """The values that bound a distribution's support (its ends, or every choice), after
    checking its form; ``lowest`` = (bound, bound allowed, integer) of the field."""
    def bad(msg: str, value: Any = spec) -> ScenarioError:
        return ScenarioError(msg, source=source, key=key, value=value)

    if _is_number(spec):
        if not math.isfinite(spec):
            raise bad(f"expected a finite number, got {spec!r}")
        ends = [float(spec)]
    else:
        if not (isinstance(spec, dict) and len(spec) == 1):
            raise bad("expected a number or one of {uniform, loguniform, normal, choice} = "
                      f"[...], got {spec!r}")
        (kind, args), = spec.items()
        if kind not in _DISTRIBUTIONS:
            raise bad(f"unknown distribution {kind!r}; choose one of {list(_DISTRIBUTIONS)}")
        if not (isinstance(args, list) and all(_is_number(a) for a in args)):
            raise bad(f"{kind} expects a list of numbers, got {args!r}")
        if any(not math.isfinite(a) for a in args):
            raise bad(f"{kind} expects finite numbers, got {args!r}")
        if kind == "choice":
            if not args:
                raise bad("choice expects at least one value, got []")
            ends = [float(a) for a in args]
        else:
            if len(args) != 2:
                raise bad(f"{kind} expects two numbers [" + (
                    "mean, std" if kind == "normal" else "low, high") + f"], got {args!r}")
            a, b = float(args[0]), float(args[1])
            if kind == "normal":
                if b < 0:
                    raise bad(f"normal expects std >= 0, got [{a:g}, {b:g}]")
                if lowest is not None and lowest[0] > -math.inf and b > 0:
                    raise bad(f"normal draws can fall below {lowest[0]:g}, the lowest value "
                              "of this field; use uniform or loguniform")
                ends = [a]
            else:
                if a > b:
                    raise bad(f"{kind} expects low <= high, got [{a:g}, {b:g}]")
                if kind == "uniform" and not math.isfinite(b - a):
                    raise bad(f"uniform range [{a:g}, {b:g}] is too wide to draw from")
                if kind == "loguniform" and a <= 0:
                    raise bad(f"loguniform expects 0 < low, got [{a:g}, {b:g}]")
                ends = [a, b]
    if lowest is not None:
        low, closed, integer = lowest
        for v in ends:
            if v < low or (v == low and not closed):
                raise bad(f"values must be {'>=' if closed else '>'} {low:g}, got {v:g}")
            if integer and v != int(v) and "uniform" not in (spec if isinstance(spec, dict)
                                                              else {}):
                raise bad(f"values must be integers, got {v:g}")
    return ends


def _sweep_name(data: Mapping[str, Any], path: Path) -> str:
    if "name" not in data:
        stem = re.sub(r"[^A-Za-z0-9._+-]", "_", path.stem).lstrip("._") or "sweep"
        return stem
    name = data["name"]
    if not (isinstance(name, str) and _FOLDER_NAME.match(name) and name not in (".", "..")):
        raise ScenarioError(f"must be a plain folder name (letters, digits, ._+- and no '/' "
                            f"or leading '.'): it names the output folder, got {name!r}",
                            source=path, key="name", value=name)
    return name


def _int_key(data: Mapping[str, Any], key: str, path: Path, default: int | None, low: int,
             high: int | None = None) -> int | None:
    if key not in data:
        return default
    v = data[key]
    if not (isinstance(v, int) and not isinstance(v, bool)) or v < low or (
            high is not None and v > high):
        rng = f">= {low}" + (f" and <= {high}" if high is not None else "")
        raise ScenarioError(f"expected an integer {rng}, got {v!r}", source=path, key=key,
                            value=v)
    return v


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (see ``benchmarks/robustness_2dof.toml``)::

        name = "robustness_2dof"                # the output folder's name (plain name)
        scenario = "paper_2dof.toml"            # relative to the sweep file
        controllers = ["astmftsm", "nftsm", "tdc"]
        runs = 500                              # per controller, 1 .. 1e6
        seed = 2024                             # >= 0
        chunk_size = 50                         # optional, >= 1
        [sample]                                # Variation fields
        payload = {uniform = [0.0, 0.3]}
        noise_std = {choice = [0.0, 1e-5, 1e-4]}
        [gains.astmftsm]                        # optional gain distributions
        k3 = {uniform = [6.0, 10.0]}

    Everything is checked here, before any run, with the key path in the message: the keys,
    the scenario (validated as ``cdm-arm check`` does), the controllers (known, listed once),
    each distribution (its form, its support within the field's range: no negative payload,
    TDE delay within the run) and each gain distribution (known gain names; a controller
    built at each end of the support).
    """
    path = Path(path)
    data = read_toml(path, "sweep", ScenarioError)
    unknown = sorted(set(data) - set(_SWEEP_KEYS))
    if unknown:
        raise ScenarioError(f"unknown key; allowed: {list(_SWEEP_KEYS)}", source=path,
                            key=unknown[0], value=unknown[0])
    name = _sweep_name(data, path)
    if "description" in data and not isinstance(data["description"], str):
        raise ScenarioError("expected a string", source=path, key="description",
                            value=data["description"])
    if "scenario" not in data:
        raise ScenarioError("missing required field (the scenario file, relative to this "
                            "one)", source=path, key="scenario")
    if not isinstance(data["scenario"], str) or not data["scenario"]:
        raise ScenarioError(f"expected a file name, got {data['scenario']!r}", source=path,
                            key="scenario", value=data["scenario"])
    scenario = load_scenario((path.parent / data["scenario"]).resolve())
    if "tde" in data:
        # The sweep's estimator for every controller: the scenario's [tde] replaced.
        scenario = scenario.with_tde(data["tde"], source=path)
    scenario.validate()
    if "controllers" in data:
        controllers = data["controllers"]
        if not (isinstance(controllers, list) and all(isinstance(c, str) for c in controllers)):
            raise ScenarioError(f"expected a list of controller names, got {controllers!r}",
                                source=path, key="controllers", value=controllers)
    else:
        controllers = scenario.controller_names()
    if not controllers:
        raise ScenarioError(f"no controller to run; list some of {sorted(CONTROLLERS)}",
                            source=path, key="controllers", value=controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ScenarioError(f"unknown controller {c!r}; choose from {sorted(CONTROLLERS)}",
                                source=path, key="controllers", value=c)
    dup = sorted({c for c in controllers if controllers.count(c) > 1})
    if dup:
        raise ScenarioError(f"controller {dup[0]!r} listed twice", source=path,
                            key="controllers", value=dup[0])
    runs = _int_key(data, "runs", path, 100, 1, MAX_RUNS)
    seed = _int_key(data, "seed", path, 0, 0)
    chunk_size = _int_key(data, "chunk_size", path, None, 1)
    sample = data.get("sample", {})
    if not isinstance(sample, dict):
        raise ScenarioError("expected a table of Variation fields", source=path, key="sample",
                            value=sample)
    steps = scenario.steps()
    for k, spec in sample.items():
        if k not in _VAR_FIELDS:
            raise ScenarioError(f"unknown variation field; allowed: {list(_VAR_FIELDS)}",
                                source=path, key=f"sample.{k}", value=k)
        ends = _check_distribution(spec, f"sample.{k}", path, _FIELD_RANGE[k])
        if k == "tde_delay_steps" and max(ends) >= steps:
            raise ScenarioError(f"TDE delay up to {max(ends):g} control periods is not "
                                f"shorter than the run ({steps} periods)", source=path,
                                key=f"sample.{k}", value=spec)
    gains = data.get("gains", {})
    if not isinstance(gains, dict):
        raise ScenarioError("expected a table per controller", source=path, key="gains",
                            value=gains)
    for ctrl, table in gains.items():
        _check_gain_distributions(scenario, ctrl, table, controllers, path)
    sweep = Sweep(name=name, scenario=scenario, controllers=tuple(controllers), runs=runs,
                  seed=seed, chunk_size=chunk_size, sample=dict(sample), gains=dict(gains),
                  source=path)
    sweep.check_draws()
    return sweep


def _check_gain_distributions(scenario: Scenario, ctrl: str, table: Any,
                              controllers: Sequence[str], path: Path) -> None:
    """Gain names of the controller's gains class; a controller built at each end of each
    gain's support (the others at the scenario's values) must be valid."""
    key = f"gains.{ctrl}"
    if ctrl not in controllers:
        raise ScenarioError(f"not a controller of this sweep ({list(controllers)})",
                            source=path, key=key, value=ctrl)
    if not isinstance(table, dict):
        raise ScenarioError("expected a table of gain distributions", source=path, key=key,
                            value=table)
    names = {f.name for f in fields(CONTROLLERS[ctrl].gains_class)}
    base = scenario.controller_gains(ctrl)[1]
    n = scenario.build_arm().n_joints
    for gain, spec in table.items():
        if gain not in names:
            raise ScenarioError(f"unknown gain; {CONTROLLERS[ctrl].gains_class.__name__} has "
                                f"{sorted(names)}", source=path, key=f"{key}.{gain}",
                                value=gain)
        for v in _check_distribution(spec, f"{key}.{gain}", path):
            value: Any = int(v) if gain == "tde_delay_steps" and v == int(v) else v
            try:
                make_controller(ctrl, n, scenario.control_period, {**base, gain: value},
                                key=key)
            except ScenarioError as exc:
                raise ScenarioError(f"at {v:g}: {exc.reason}", source=path,
                                    key=f"{key}.{gain}", value=v) from None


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
    own_dir = not isinstance(out_dir, OutDir)
    out = OutDir(out_dir, fresh=True, force=force) if own_dir else out_dir
    from .report import SWEEP_PLOT_NAMES

    out.check_names(("runs.jsonl", "summary.json", "report.md", *SWEEP_PLOT_NAMES))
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
        write_sweep_report(sweep, all_rows, summary, out.path)
        out.mark_complete()
        return summary
    finally:
        if own is not None:
            own.shutdown()
        if own_dir:
            out.close()


# ---------------------------------------------------------------------- robustness report
def _kept(r: dict[str, Any]) -> bool:
    return r["envelope_violation"] is None and r["diverged"] is None


def _stats(values: list[float]) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"mean": None, "median": None, "p95": None, "max": None}
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def summarise(sweep: Sweep, rows: Mapping[str, list[dict[str, Any]]],
              timing: Mapping[str, float]) -> dict[str, Any]:
    """Per controller: envelope-kept fraction, divergences, error and torque statistics
    (over joints: the worst joint of each run), wall time and aggregate real-time factor."""
    out: dict[str, Any] = {"name": sweep.name, "runs_per_controller": sweep.runs,
                           "scenario": sweep.scenario.name, "duration": sweep.scenario.duration,
                           "controllers": {}}
    for ctrl, rs in rows.items():
        kept = [_kept(r) for r in rs]
        wall = timing.get(ctrl, float("nan"))
        sim = sum(r["simulated_time_s"] for r in rs)
        rs = [r for r in rs if r["diverged"] is None]  # error / torque statistics
        out["controllers"][ctrl] = {
            "runs": len(kept),
            "envelope_kept_fraction": float(np.mean(kept)) if kept else None,
            "diverged": len(kept) - len(rs),
            "rms_error_max_joint": _stats([max(r["rms_error"]) for r in rs]),
            "post_move_rms_error_max_joint": _stats([
                max(r["post_move_rms_error"]) for r in rs
                if r.get("post_move_rms_error") is not None]),
            "torque_variation_max_joint": _stats([max(r["torque_variation"]) for r in rs]),
            "max_abs_error_max_joint": _stats([max(r["max_abs_error"]) for r in rs]),
            "rms_torque_max_joint": _stats([max(r["rms_torque"]) for r in rs]),
            "peak_torque_max_joint": _stats([max(r["peak_torque"]) for r in rs]),
            "wall_time_s": wall,
            "aggregate_real_time_factor": sim / wall if wall > 0 else None,
        }
    return out


def comparison_table(summary: Mapping[str, Any]) -> list[str]:
    """Markdown rows: per controller, envelope kept, mean worst-joint RMS error (whole run
    and post-move) and mean worst-joint torque variation."""
    def f(x: Any) -> str:
        return "–" if x is None else f"{x:.3g}"

    out = ["| controller | envelope kept | mean worst-joint RMS e [rad] | mean worst-joint "
           "post-move RMS e [rad] | mean worst-joint τ variation [N·m/s] |",
           "|---|---|---|---|---|"]
    for ctrl, c in summary["controllers"].items():
        kept = c["envelope_kept_fraction"]
        out.append(f"| {ctrl} | {'–' if kept is None else f'{100 * kept:.1f} %'} | "
                   f"{f(c['rms_error_max_joint']['mean'])} | "
                   f"{f(c['post_move_rms_error_max_joint']['mean'])} | "
                   f"{f(c['torque_variation_max_joint']['mean'])} |")
    return out


def breakdown(rows: Mapping[str, list[dict[str, Any]]], key: str, bins: int = 3
              ) -> dict[str, list[tuple[str, int, float, float | None]]]:
    """Per controller, per group of the variation field ``key`` (each value of a discrete
    field, else ``bins`` equal-count bins): (group, runs, kept fraction, mean worst-joint
    RMS error of the runs that did not diverge)."""
    out: dict[str, list[tuple[str, int, float, float | None]]] = {}
    for ctrl, rs in rows.items():
        x = np.array([float(r["variation"][key]) for r in rs])
        values = np.unique(x)
        if values.size <= 6:
            groups = [(f"{v:g}", x == v) for v in values]
        else:
            edges = np.quantile(x, np.linspace(0, 1, bins + 1))
            which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
            groups = [(f"[{edges[i]:.3g}, {edges[i + 1]:.3g}]", which == i) for i in range(bins)]
        lines = []
        for label, mask in groups:
            sel = [r for r, m in zip(rs, mask, strict=True) if m]
            rms = [max(r["rms_error"]) for r in sel if r["diverged"] is None]
            lines.append((label, len(sel), float(np.mean([_kept(r) for r in sel])),
                          float(np.mean(rms)) if rms else None))
        out[ctrl] = lines
    return out


def breakdown_table(rows: Mapping[str, list[dict[str, Any]]], key: str, label: str
                    ) -> list[str]:
    """Markdown rows of :func:`breakdown`: kept % and mean worst-joint RMS per group."""
    table = breakdown(rows, key)
    if not table:
        return []
    groups = [g for g, *_ in next(iter(table.values()))]
    out = ["| controller | " + " | ".join(f"{label} {g}" for g in groups) + " |",
           "|---|" + "---|" * len(groups)]
    for ctrl, cells in table.items():
        out.append(f"| {ctrl} | " + " | ".join(
            f"{100 * k:.0f} % kept, RMS {'–' if m is None else f'{m:.3g}'} (n = {n})"
            for _, n, k, m in cells) + " |")
    return out


def write_sweep_report(sweep: Sweep, rows: Mapping[str, list[dict[str, Any]]],
                       summary: Mapping[str, Any], out_dir: str | Path) -> Path:
    """``report.md`` plus the plots of :func:`cdm_arm.runs.report.plot_sweep` (envelope kept
    against each dimension the sweep varied)."""
    from .report import plot_sweep

    out = Path(out_dir)
    dist = sweep.scenario.data.get("disturbance", {})
    base = {k: float(np.max(dist.get(f, 0.0))) for k, f in (
        ("disturbance_amplitude", "amplitude"), ("disturbance_omega", "omega"))}
    plots = [p.name for p in plot_sweep(rows, out, sweep.name, base)]

    def f(x: Any) -> str:
        return "–" if x is None else f"{x:.3g}"

    lines = [f"# Robustness sweep: {sweep.name}", "",
             f"Scenario `{sweep.scenario.name}` ({sweep.scenario.duration:g} s at "
             f"{1 / sweep.scenario.control_period:g} Hz), {sweep.runs} runs per controller, "
             f"seed {sweep.seed}. The same variations (common random numbers) for every "
             "controller; sampled: " + ", ".join(f"`{k}` = {v}" for k, v in sweep.sample.items())
             + ".", "",
             "| controller | runs | envelope kept | diverged | RMS error (worst joint) mean / "
             "p95 [rad] | max abs error p95 [rad] | RMS torque mean [N·m] | peak torque p95 "
             "[N·m] | wall [s] | aggregate RTF |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for ctrl, c in summary["controllers"].items():
        lines.append(
            f"| {ctrl} | {c['runs']} | {100 * c['envelope_kept_fraction']:.1f} % | "
            f"{c['diverged']} | {f(c['rms_error_max_joint']['mean'])} / "
            f"{f(c['rms_error_max_joint']['p95'])} | {f(c['max_abs_error_max_joint']['p95'])} | "
            f"{f(c['rms_torque_max_joint']['mean'])} | {f(c['peak_torque_max_joint']['p95'])} | "
            f"{c['wall_time_s']:.1f} | {f(c['aggregate_real_time_factor'])}x |")
    unequal = sweep.unequal_estimators()
    if unequal:
        lines += ["", f"**{unequal}**"]
    else:
        est = describe_estimator(estimator(sweep.scenario.tde_gains()))
        delay = " (the sampled `tde_delay_steps` for every controller alike)" if (
            "tde_delay_steps" in sweep.sample) else ""
        lines += ["", f"Estimator: every controller uses the same TDE ({est}){delay}."]
    lines += ["", "The comparison (mean over the runs of the worst joint's value; post-move: after "
              "the move ends plus 1 s; torque variation: total variation of τ_m per second):",
              "", *comparison_table(summary), ""]
    for key, label in (("tde_delay_steps", "TDE delay L"),
                       ("damping_scale", "cable damping scale")):
        if key in sweep.sample:
            lines += [f"By {label}:", "", *breakdown_table(rows, key, label), ""]
    lines += ["", "Error and torque statistics over the runs that did not diverge (a violating "
              "AST-MFTSM run stops at its violation, so they cover the samples up to it); "
              "'envelope kept' counts a diverged run as not kept.", ""]
    overview = [p for p in plots if p == "kept_by_dimension.png"]
    lines += [f"![{p}]({p})" for p in overview]
    lines += ["", "Per dimension: " + ", ".join(f"[{p}]({p})" for p in plots
                                                if p not in overview) + "." if plots else
              "No dimension was varied."]
    lines += ["", "Per-run metrics: `runs.jsonl`; this summary: `summary.json`."]
    path = out / "report.md"
    atomic_write(path, "\n".join(lines) + "\n")
    return path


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
    out_path = out_path or Path("out") / sweep.name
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
        with OutDir(out_path, fresh=True, force=force) as folder:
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
    return 0
