"""Routed cable arms on the compiled engine: :func:`simulate_cables_fast`, the arguments,
checks, result and exceptions of :func:`cdm_arm.simulation.cable_loop.simulate_cables` (the
readable definition, kept as the reference), its loop compiled (:mod:`.cable_loop`)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ..control.base import Controller
from ..control.distribution import TensionDistribution
from ..control.law import CompiledController, law_addresses
from ..errors import (
    DIVERGENCE_LIMIT,
    EnvelopeViolation,
    ScenarioError,
    SimulationDiverged,
    StepSizeTooSmall,
)
from ..model.arm import Arm
from ..model.routing import CableRouting
from ..plant import native as _native
from ..plant.cables import CablePlant
from ..plant.kernels.cables import _G_CARRY, _work
from ..signals.disturbance import Disturbance
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic
from ..simulation.cable_loop import CableRunInputs, arm_schedule, simulate_cables
from ..simulation.cable_record import CableRecord
from ..simulation.closed_loop import Faults
from ..simulation.result import SimulationResult
from .cable_loop import (
    _C_DQ,
    _C_E,
    _C_K1,
    _C_Q,
    _C_S,
    _C_TAU,
    _C_TD,
    _L_DIDX,
    _L_DKIND,
    _L_DSTEP,
    _L_LAST,
    _L_REJ,
    _L_SAT,
    _L_SUBMAX,
    _L_SUBS,
    _L_VJ,
    _L_VK,
    _LF_DT,
    _LF_DV,
    _LF_VB,
    _LF_VE,
    _NLOOP,
    _NLOOPF,
    _cable_run,
)
from .run import ReferenceEngineNotice
from .sampling import sample_envelope, sample_reference

__all__ = ["simulate_cables_fast"]

#: Samples per call of the compiled loop (a signal is handled between calls).
CHUNK = 500


def simulate_cables_fast(
    arm: Arm,
    controller: Controller,
    reference: Quintic,
    envelope: Envelope | None = None,
    duration: float = 10.0,
    dt: float = 1e-3,
    disturbance: Disturbance | Callable[[float], np.ndarray] | None = None,
    q0: np.ndarray | None = None,
    plant: CablePlant | None = None,
    meta: dict[str, Any] | None = None,
    routing: CableRouting | None = None,
    record_every: int = 1,
    faults: Faults | None = None,
) -> SimulationResult:
    """:func:`~cdm_arm.simulation.cable_loop.simulate_cables` compiled: same arguments, checks,
    :class:`SimulationResult` (equal to the integrators' round-off: the same algorithm) and
    exceptions. ``plant`` selects the integrator (its tableau and :class:`StepControl`). The
    controller's compiled law runs on the engine's copy of its state (the controller object
    is left untouched). A controller without a compiled law, or a machine without the native
    Pinocchio shim, runs in ``simulate_cables`` instead, with a
    :class:`~cdm_arm.engine.ReferenceEngineNotice`."""
    args = (arm, controller, reference, envelope, duration, dt, disturbance, q0, plant, meta,
            routing, record_every, faults)
    lib = _native.load()
    if not isinstance(controller, CompiledController) or lib is None:
        why = (_native.status() if lib is None
               else f"{type(controller).__name__} has no compiled law")
        warnings.warn(ReferenceEngineNotice(f"{controller.label}: {why}; running the routed "
                                            "arm in the Python cable loop (simulate_cables)"),
                      stacklevel=2)
        return simulate_cables(*args)
    inputs = CableRunInputs.checked(arm, controller, reference, envelope, duration, dt,
                                    disturbance, q0, plant, routing, record_every, faults)
    faults, routing, envelope = inputs.faults, inputs.routing, inputs.envelope
    plant, dist, q0 = inputs.plant, inputs.distribution, inputs.q0
    disturbance = inputs.disturbance
    run = _Run(plant, dist, controller, lib, q0, duration, dt)
    run.sample(reference, envelope, disturbance, faults)
    if faults.active:
        meta = {**(meta or {}), "faults": faults.describe()}
    try:
        wall = run.loop()
    except KeyboardInterrupt as exc:  # between chunks: the samples done go with it
        exc.partial_result = run.result(  # type: ignore[attr-defined]
            routing, controller, envelope, {**(meta or {}), "interrupted": True},
            record_every, time.perf_counter() - run.wall0)
        raise
    return run.result(routing, controller, envelope, meta, record_every, wall)


class _Run:
    """The arrays of one compiled routed run, its loop and its result."""

    def __init__(self, plant: CablePlant, dist: TensionDistribution, ctrl: CompiledController,
                 lib: Any, q0: np.ndarray, duration: float, dt: float) -> None:
        r = plant.routing
        self.plant, self.dt, self.duration = plant, float(dt), float(duration)
        n, m, c = self.n, self.m, self.c = plant.n, plant.m, plant.c
        K = self.K = int(round(duration / dt))
        N = self.N = K + 1
        tab = plant.tableau
        self.lib, self._models = lib, []  # the native models live with the run
        self.P, self.nat = self._plant(plant.arm, r)
        self.D = dist.packed()
        self.TAB = (np.array(tab.a), np.array(tab.c), np.array(tab.m), np.array(tab.m_hat),
                    np.array([tab.new_evaluation(i) for i in range(tab.stages)], np.int64))
        ctl = plant.control
        self.ECP = np.array([ctl.rtol, ctl.atol, ctl.safety, ctl.max_growth, ctl.max_shrink,
                             ctl.min_step, -1.0 / (tab.embedded_order + 1)])
        self.W = _work(n, m, c, tab.stages)
        self.ST, self.SG = np.zeros(4, np.int64), np.zeros(4)
        self.SG[_G_CARRY] = 0.0
        self.LS, self.LF = np.zeros(_NLOOP, np.int64), np.zeros(_NLOOPF)
        self.LS[[_L_VK, _L_VJ, _L_LAST]] = -1  # no sample kept yet
        self.lawfn = np.array(law_addresses(ctrl), dtype=np.int64)
        self.LP = np.ascontiguousarray(ctrl.P, dtype=float)
        hold = dist(plant.arm.gravity(q0))
        self.LX = np.ascontiguousarray(ctrl.initial_state(q0, hold.joint_torque), dtype=float)
        self.x = np.array(plant.equilibrium_state(q0, hold.tensions).x)
        self.HOLD = np.zeros((3, max(n, m, c)))
        self.HOLD[0, :c], self.HOLD[1, :m], self.HOLD[2, :n] = (
            hold.tensions, hold.motor_torque, hold.joint_torque)
        self.LS[_L_SAT] = int(hold.saturated)
        self.SCR, self.TP = np.zeros((5, n)), np.zeros(self.D[1].shape[1])
        self.REC = np.zeros((7, N, n))
        self.TENS, self.CMD, self.MOTOR = np.zeros((N, c)), np.zeros((N, c)), np.zeros((N, m))
        self.SLACK, self.SAT = np.zeros((N, c), bool), np.zeros(N, bool)
        self.T = np.arange(N) * dt
        self.uses_env = bool(ctrl.uses_envelope)
        self.wall0 = time.perf_counter()

    def _plant(self, arm: Arm, r: CableRouting) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """The kernels' plant parameters P and native-call row of an arm on a routing."""
        P = (np.array(r.routing, float), np.array(r.motor_map, float), *(
            np.array(a, float) for a in (r.stiffness, r.damping, r.tension_offset, r.open,
                                         r.motor_inertia, r.motor_damping,
                                         r.viscous_friction, r.coulomb_friction,
                                         r.coulomb_velocity)))
        model = self.lib.model(arm.model)
        self._models.append(model)
        return P, np.array([self.lib.aba_address, self.lib.derivatives_address, model.handle,
                            model.new_data()], dtype=np.int64)

    def sample(self, reference: Quintic, envelope: Envelope, disturbance: Any,
               faults: Faults) -> None:
        """Reference, envelope, disturbance and faults at every sample time (as the loop
        calls or draws them)."""
        n, N, dt = self.n, self.N, self.dt
        noise, limit, dropped, delayed = faults.sampled(n, N)
        # the arm changes: (first sample on the new plant, its P and native-call row)
        self.switches = [
            (int(np.searchsorted(self.T, t_ev - 1e-12 * dt)), *self._plant(a, r))
            for t_ev, a, r in arm_schedule(self.plant.arm, self.plant.routing, faults)]
        flags = [np.zeros(N, np.int8), np.zeros(N, np.int8)]
        for flag, samples in zip(flags, (delayed, dropped), strict=True):
            flag[[i for i in samples if 0 <= i < N]] = 1
        self.FAULTS = (np.zeros((1, n)) if noise is None else np.ascontiguousarray(noise),
                       *flags, np.full(n, np.inf) if limit is None else np.array(limit, float),
                       np.stack([self.x[:n], self.x[n + self.m:2 * n + self.m]]))
        self.REF = np.ascontiguousarray(sample_reference(reference, self.T))
        self.ENV = np.ascontiguousarray(sample_envelope(envelope, self.T))
        rows = [np.asarray(disturbance(float(t)), dtype=float) for t in self.T]
        for t, row in zip(self.T, rows, strict=True):
            if row.shape != (self.n,) or not np.all(np.isfinite(row)):
                raise ScenarioError(f"the disturbance at t = {t:.6g} s should be {self.n} "
                                    f"finite numbers [N·m], got {row.tolist()!r:.80}",
                                    key="disturbance", value=float(t))
        self.DTAB = np.array(rows)

    def loop(self) -> float:
        """Run to the end or the stop in chunks of :data:`CHUNK` samples; the wall time [s]
        (the kernel compiled, or loaded from numba's cache, by an empty call before)."""
        self._call(0, 0)
        self.wall0 = time.perf_counter()
        k = 0
        switches = list(self.switches)
        while 0 <= k < self.N:
            while switches and switches[0][0] <= k:  # a fresh plant from sample k on
                _k, self.P, self.nat = switches.pop(0)
                self.SG[_G_CARRY] = 0.0
            end = min(self.N, k + CHUNK, *(sw[0] for sw in switches[:1]))
            k = self._call(k, end)
        return time.perf_counter() - self.wall0

    def _call(self, k0: int, k1: int) -> int:
        return int(_cable_run(k0, k1, self.K, self.x, self.T, self.REF, self.ENV, self.DTAB,
                              self.lawfn, self.LP, self.LX, self.dt, self.uses_env, self.P,
                              self.D, self.nat, self.TAB, float(self.plant.tableau.gamma),
                              self.ECP, DIVERGENCE_LIMIT, self.W, self.ST, self.SG, self.LS,
                              self.LF, self.HOLD, self.SCR, self.TP, self.FAULTS, self.REC,
                              self.TENS,
                              self.CMD, self.SLACK, self.SAT, self.MOTOR))

    def divergence(self) -> SimulationDiverged | None:
        """The error that stopped the run, or None."""
        kind, i, step = (int(self.LS[a]) for a in (_L_DKIND, _L_DIDX, _L_DSTEP))
        t, value = float(self.LF[_LF_DT]), float(self.LF[_LF_DV])
        arm = self.plant.arm
        if kind == 1:
            return SimulationDiverged("tau_m", arm.joint_names[i], t, value, step=step)
        if kind == 0:
            return None
        var, who = self.plant._names()[i]
        if kind == 3:
            return StepSizeTooSmall(var, who, t, value, self.plant.control.min_step, step=step)
        return SimulationDiverged(var, who, t, value, step=step)

    def result(self, routing: CableRouting, ctrl: Controller, envelope: Envelope,
               meta: dict[str, Any] | None, every: int, wall: float) -> SimulationResult:
        arm, LS = self.plant.arm, self.LS
        sl = slice(0, int(LS[_L_LAST]) + 1, int(every))
        violation = None
        if LS[_L_VK] >= 0:
            violation = EnvelopeViolation(arm.joint_names[int(LS[_L_VJ])],
                                          float(self.T[LS[_L_VK]]), float(self.LF[_LF_VE]),
                                          float(self.LF[_LF_VB]))
        div = self.divergence()
        info = {"arm": arm.source, "n_joints": self.n, "routing": routing.source,
                "integrator": {**self.plant.describe(), "engine": "compiled",
                               "substeps_total": int(LS[_L_SUBS]),
                               "substeps_max_per_period": int(LS[_L_SUBMAX]),
                               "rejected": int(LS[_L_REJ])}, **(meta or {})}
        record = CableRecord(routing.cable_names, self.TENS, self.CMD, self.SLACK, self.SAT,
                             self.MOTOR, np.array(routing.tension_min),
                             np.array(routing.tension_max), np.array(routing.open),
                             np.array(routing.routing))
        rec = {"q": _C_Q, "dq": _C_DQ, "e": _C_E, "tau_m": _C_TAU, "tau_d": _C_TD, "S": _C_S,
               "k1": _C_K1}
        arrays = {name: self.REC[i][sl].copy() for name, i in rec.items()}
        arrays.update(q_ref=self.REF[sl, 0].copy(), dq_ref=self.REF[sl, 1].copy(),
                      env_low=self.ENV[sl, 0].copy(), env_high=self.ENV[sl, 1].copy())
        result = SimulationResult(
            t=self.T[sl].copy(), **arrays, joint_names=arm.joint_names,
            controller=ctrl.label, duration=self.duration, dt=self.dt, violation=violation,
            diverged=None if div is None else str(div), wall_time_s=wall, meta=info,
            record_every=int(every), cables=record.sliced(sl))
        if div is not None:
            div.partial_result = result  # type: ignore[attr-defined]
            raise div
        return result
