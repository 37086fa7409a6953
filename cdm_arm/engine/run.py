"""Single runs on the fused engine: :func:`simulate_fast`, the same arguments, checks, result
and exceptions as :func:`cdm_arm.simulation.closed_loop`; and the one-time compilation."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ..control.base import Controller
from ..control.law import CompiledController
from ..errors import ScenarioError, SimulationDiverged
from ..model.arm import Arm
from ..plant.flexible import FlexiblePlant
from ..signals.disturbance import Disturbance
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic
from ..simulation.closed_loop import (
    Faults,
    check_faults,
    check_feasible,
    check_run_inputs,
    simulate,
)
from ..simulation.result import SimulationResult
from .core import Element, Engine
from .sampling import disturbance_params

__all__ = ["simulate_fast", "warmup", "kernels_cached", "ReferenceEngineNotice"]


class ReferenceEngineNotice(UserWarning):
    """A run went to the reference engine: a controller without a compiled law, or a routed
    cable arm on a machine without the native Pinocchio shim."""


def simulate_fast(
    arm: Arm,
    controller: Controller,
    reference: Quintic,
    envelope: Envelope | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    disturbance: Disturbance | Callable[[float], np.ndarray] | None = None,
    q0: np.ndarray | None = None,
    plant: FlexiblePlant | None = None,
    progress: bool | None = None,
    meta: dict[str, Any] | None = None,
    faults: Faults | None = None,
    record_every: int = 1,
) -> SimulationResult:
    """:func:`cdm_arm.simulation.closed_loop` on the fused engine: same arguments, same checks,
    same :class:`SimulationResult` (to round-off), same exceptions.

    ``plant`` only selects the integrator (``FlexiblePlant(arm, method, substeps, control,
    jacobian_reuse=...)``: tableau, fixed sub-steps or error control and its tolerances, the
    steps a Jacobian serves).
    The controller's compiled law runs in the engine on the engine's copy of its state, so
    the controller object itself is left untouched. A controller without a compiled law
    (a plain :class:`~cdm_arm.control.Controller`) runs in the reference engine instead,
    with a :class:`ReferenceEngineNotice`.
    """
    if not isinstance(controller, CompiledController):
        warnings.warn(ReferenceEngineNotice(
            f"{controller.label}: {type(controller).__name__} has no compiled law "
            f"(cdm_arm.control.CompiledController); running it in the reference engine"),
            stacklevel=2)
        return simulate(arm, controller, reference, envelope, duration, dt, disturbance, q0,
                        plant, progress, meta, faults, record_every)
    check_run_inputs(arm, controller, duration, dt, record_every)
    if faults is not None:
        check_faults(arm, faults)
    n = arm.n_joints
    envelope = envelope or Envelope.unconstrained(n)
    faults = faults or Faults()
    q0 = reference(0.0).q.copy() if q0 is None else arm.check_q(q0, "q0")
    check_feasible(arm, reference, envelope, q0, duration, dt)
    _ensure_compiled(arm, controller, dt, announce=progress is None or bool(progress))
    plant = plant or FlexiblePlant(arm)
    method, substeps, control = plant.method, plant.substeps, plant.control
    reuse = plant.jacobian_reuse
    K = int(round(duration / dt))
    dtab = None
    if disturbance_params(disturbance, n) is None:
        t_arr = np.arange(K + 1) * dt
        dtab = np.array([np.asarray(disturbance(float(t)), dtype=float) for t in t_arr])
    el = Element(arm, controller, disturbance, faults.noise_std, faults.seed,
                 faults.torque_limit)
    eng = Engine([el], reference, envelope, duration, dt, q0, record=True, parallel=False,
                 method=method, substeps=substeps, control=control, jacobian_reuse=reuse,
                 dtab=dtab,
                 delayed=faults.delayed_samples, dropped=faults.dropped_samples,
                 record_every=record_every)
    switches = [(t_event, [FlexiblePlant(a, method, substeps, control,
                                         jacobian_reuse=reuse)])
                for t_event, a in faults.arm_schedule(arm)]
    bar = None
    if progress is None or progress:
        from tqdm import tqdm

        bar = tqdm(total=K, desc=f"{controller.label} on {arm.name} (fast)", unit="step",
                   delay=1.0, leave=False, mininterval=0.5)
    info = {"arm": arm.source, "n_joints": n, **(meta or {})}
    if faults.active:
        info["faults"] = faults.describe()
    wall0 = time.perf_counter()
    try:
        wall = eng.run(progress=None if bar is None else bar.update, switches=switches)
    except KeyboardInterrupt as exc:
        # Ctrl-C / SIGTERM: the samples finished so far go with the interruption (the CLI
        # saves them, marked partial). The compiled loop is interrupted between chunks.
        exc.partial_result = eng.result(0, time.perf_counter() - wall0,  # type: ignore[attr-defined]
                                        {**info, "interrupted": True})
        raise
    finally:
        if bar is not None:
            bar.close()
    result = eng.result(0, wall, info)
    div = eng.divergence(0)
    if div is not None:
        div.partial_result = result
        raise div
    return result


_COMPILED = False


def _ensure_compiled(arm: Arm, controller: Controller, dt: float, announce: bool) -> None:
    """Compile (or load from numba's cache) every kernel once per process, before a timed run,
    so that no run's wall time and real-time factor include the compilation: a 20-sample run
    on the same arm (the kernels' types do not depend on the arm or the law)."""
    global _COMPILED
    if _COMPILED:
        return
    _COMPILED = True
    import sys

    if announce and not kernels_cached(controller):
        print("cdm-arm: compiling the fast engine (numba, once: about 20 s; cached after)",
              file=sys.stderr)
    n = arm.n_joints
    q0 = np.clip(np.zeros(n), arm.lower_limits, arm.upper_limits)
    try:
        simulate_fast(arm, controller, Quintic(q0, q0, 0.0, 1.0, n=n),
                      None, 20 * dt, dt, progress=False)
    except (SimulationDiverged, ScenarioError):
        pass  # the warm-up only needs the kernels compiled, not a good run


def _engine_kernels(controller: Controller | None) -> list[Any]:
    """The numba kernels a fused run calls from Python (numba caches only those: the
    functions they call are compiled into them) and, where the controller has them, its
    compiled law's."""
    from . import loop

    kernels = [loop._k_control, loop._k_run]
    if controller is not None:
        kernels += [getattr(type(controller), a, None) for a in ("law", "applied_law")]
    return [k for k in kernels if getattr(k, "_cache", None) is not None
            and hasattr(k._cache, "_cache_file")]


def kernels_cached(controller: Controller | None = None) -> bool:
    """Whether numba's on-disk cache holds every kernel of the fast engine (and of
    ``controller``'s law) for the current sources: its index file exists and matches the
    source file's stamp (numba's own check). ``False`` means the next run compiles them
    (about 20 s); ``False`` too where the cache cannot be read (the notice errs on saying
    it)."""
    try:
        return all(bool(k._cache._cache_file._load_index()) for k in _engine_kernels(controller))
    except Exception:  # numba's private cache API moved: say that it may compile
        return False


def warmup() -> None:
    """Compile (or load from the numba cache) every kernel: a 20-sample run per law."""
    from pathlib import Path

    from ..control import CONTROLLERS, make_controller
    from ..model.arm import load_arm
    from ..signals.envelope import ConstantBound

    urdf = Path(__file__).resolve().parents[2] / "urdf" / "cable_arm_2dof.urdf"
    if not urdf.is_file():
        return
    arm = load_arm(urdf)
    ref = Quintic(0.0, 0.5, 0.0, 1.0, n=2)
    env = Envelope(ConstantBound(0.5, 2), ConstantBound(0.5, 2))
    for name in CONTROLLERS:
        ctrl = make_controller(name, 2, 1e-3)
        simulate_fast(arm, ctrl, ref, env, 0.02, 1e-3, progress=False)
