"""The fused engine: B closed loops stepped in lockstep on a leading batch axis, their state in
one workspace (:mod:`.layout`), advanced by the compiled kernels of :mod:`.loop`; Pinocchio is
called through the native shim (:mod:`cdm_arm.plant.native`) from compiled code, or from Python
between the kernels when the shim is unavailable."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..control.base import Controller
from ..control.law import CompiledController, law_addresses
from ..errors import ScenarioError
from ..model.arm import Arm
from ..plant import native as _native
from ..plant.flexible import DEFAULT_METHOD, DEFAULT_SUBSTEPS, DIVERGENCE_LIMIT, FlexiblePlant
from ..plant.kernels.interrupt import watch_signals
from ..plant.kernels.layout import (
    _A_MARG,
    _E_ATOL,
    _E_EXP,
    _E_GROW,
    _E_MIN,
    _E_RTOL,
    _E_SAFE,
    _E_SHRINK,
    _H_B,
    _H_BN,
    _H_BR,
    _H_EC,
    _H_HASLIM,
    _H_K,
    _H_N,
    _H_ND,
    _H_NN,
    _H_NP,
    _H_NR,
    _H_NS,
    _H_NX,
    _H_RECORD,
    _H_S,
    _H_STOP,
    _H_SUB,
    _H_USEDTAB,
    _H_USEENV,
    _J_MAX,
    _S_ACTIVE,
    _S_DSTEP,
    _S_VJ,
    _S_VK,
    allocate,
    f_shapes,
    i_shapes,
)
from ..plant.kernels.rosenbrock import _jacobian_aged
from ..plant.step_control import StepControl
from ..plant.tableaus import RosenbrockTableau
from ..signals.envelope import Envelope
from ..signals.trajectory import Quintic
from .bridge import PinocchioBridge
from .loop import (
    _k_control,
    _k_final,
    _k_run,
    _k_stage,
    _k_stage0,
    _k_substep_inputs,
)
from .pyperiod import PythonCallPeriod
from .results import EngineResults
from .sampling import disturbance_params, sample_envelope, sample_reference

#: Wall time a chunk of the compiled loop aims at [s] (the progress bar's update interval).
CHUNK_SECONDS = 0.1

__all__ = ["Element", "Engine"]


@dataclass
class Element:
    """One run of a batch: its arm (plant), controller, disturbance, noise and q0."""

    arm: Arm
    controller: Controller
    disturbance: Any = None
    noise_std: Any = 0.0
    seed: int | None = None
    torque_limit: Any = None


class Engine(PinocchioBridge, PythonCallPeriod, EngineResults):
    """B closed loops stepped in lockstep on a leading batch axis.

    Every element shares the reference, envelope, timing, controller *kind* and number of
    joints; each has its own arm (masses, transmission), gains, TDE delay, disturbance,
    noise and torque limit.

    Args:
        elements: The runs.
        reference, envelope, duration, dt, q0: As for :func:`simulate`.
        record: Keep the full trajectories (else only the running metrics).
        parallel: Stage ABAs by ``pinocchio.abaInParallel`` on a ModelPool (batch); False:
            ``pinocchio.aba`` per element (the single-run path, as FlexiblePlant).
        threads: Threads of ``abaInParallel``.
        method, substeps, control, jacobian_reuse: The plant's integrator, as for
            :class:`FlexiblePlant` (``substeps=None``: error-controlled sub-steps with
            ``control``).
        threshold: Convergence threshold of the running metrics [rad].
        dtab: Sampled disturbance (N, n) used by every element instead of cosines.
        delayed, dropped: Sample-fault indices (shared).
        native: Call Pinocchio through the native shim (None: if it loads).
        record_every: With ``record``, keep every N-th sample (samples 0, N, 2N, ...).
    """

    def __init__(self, elements: list[Element], reference: Quintic, envelope: Envelope,
                 duration: float, dt: float, q0: np.ndarray, record: bool = False,
                 parallel: bool = True, threads: int = 1, method: str = DEFAULT_METHOD,
                 substeps: int | None = DEFAULT_SUBSTEPS, threshold: float = 1e-3,
                 dtab: np.ndarray | None = None,
                 delayed: tuple[int, ...] = (), dropped: tuple[int, ...] = (),
                 native: bool | None = None, record_every: int = 1,
                 control: StepControl | None = None,
                 jacobian_reuse: int | None = None) -> None:
        self.elements = elements
        B = self.B = len(elements)
        arm0 = elements[0].arm
        n = self.n = arm0.n_joints
        kinds = {type(e.controller) for e in elements}
        if len(kinds) != 1:
            raise ScenarioError("a batch runs one controller kind", key="controller")
        ctrl0 = elements[0].controller
        if not isinstance(ctrl0, CompiledController):
            raise ScenarioError(
                f"the fused engine runs controllers with a compiled law "
                f"(cdm_arm.control.law.CompiledController); {type(ctrl0).__name__} has none: "
                f"use the reference engine", key="controller", value=ctrl0.label)
        self.controller_name = elements[0].controller.label
        self.uses_envelope = elements[0].controller.uses_envelope
        self.duration, self.dt = float(duration), float(dt)
        K = self.K = int(round(duration / dt))
        N = self.N = K + 1
        self.threshold = float(threshold)
        self.record = record
        self.record_every = int(record_every)
        self.parallel = parallel and B > 1
        self.threads = threads
        self.plants = [FlexiblePlant(e.arm, method, substeps, control,
                                     jacobian_reuse=jacobian_reuse) for e in elements]
        self._native_models: dict[int, tuple[Any, Any]] = {}
        self.native = None if native is False else self._native_library()
        if native and self.native is None:
            raise RuntimeError(f"native Pinocchio calls requested but unavailable: "
                               f"{_native.status()}")
        tab: RosenbrockTableau = self.plants[0].tableau
        self.tab = tab
        self.new_eval = [tab.new_evaluation(i) for i in range(tab.stages)]
        self.substeps = substeps
        self.control = self.plants[0].control
        self.h = dt / (substeps or 1)
        s = tab.stages
        params = [np.ascontiguousarray(e.controller.P, dtype=float) for e in elements]
        # The law's state at rest at q0 with the holding torque sizes the state rows.
        states = [self._initial_law_state(e, p, np.asarray(q0, dtype=float))
                  for e, p in zip(elements, self.plants, strict=True)]
        NP = max(1, max(p.size for p in params))
        NX = max(1, max(x.size for x in states))
        # Noise, drawn exactly as simulate does (rng.normal(size=(N, n)) * std).
        noise_rows = []
        nidx = np.full(B, -1, dtype=np.int64)
        for b, e in enumerate(elements):
            std = np.broadcast_to(np.asarray(e.noise_std, dtype=float), (n,))
            if np.any(std > 0):
                nidx[b] = len(noise_rows)
                noise_rows.append(np.random.default_rng(e.seed).normal(size=(N, n)) * std)
        Bn, Nn = (len(noise_rows), N) if noise_rows else (1, 1)
        Nd = N if dtab is not None else 1
        Br, Nr = (B, K // self.record_every + 1) if record else (1, 1)
        fsh = f_shapes(B, n, N, s, NP, NX, Nd, Bn, Nn, Br, Nr)
        ish = i_shapes(B, n, N, s)
        self.wf, self.wi, self.off, views = allocate(fsh, ish)
        for name, view in views.items():
            setattr(self, name, view)
        self.HDR[:5] = [dt, self.h, tab.gamma, self.threshold, DIVERGENCE_LIMIT]
        ih = self.IHDR
        ih[_H_B], ih[_H_N], ih[_H_NS], ih[_H_S] = B, n, N, s
        ih[_H_NP], ih[_H_NX] = NP, NX
        ih[_H_ND], ih[_H_BN], ih[_H_NN], ih[_H_BR], ih[_H_NR] = Nd, Bn, Nn, Br, Nr
        ih[_H_USEENV] = int(self.uses_envelope)
        ih[_H_USEDTAB] = int(dtab is not None)
        self.has_limit = any(e.torque_limit is not None for e in elements)
        ih[_H_HASLIM] = int(self.has_limit)
        ih[_H_RECORD] = self.record_every if record else 0
        ih[_H_K] = K
        ih[_H_SUB] = substeps or 0
        ih[_H_EC] = int(substeps is None)
        ctl = self.control
        self.ECP[[_E_RTOL, _E_ATOL, _E_SAFE, _E_GROW, _E_SHRINK, _E_MIN, _E_EXP]] = [
            ctl.rtol, ctl.atol, ctl.safety, ctl.max_growth, ctl.max_shrink, ctl.min_step,
            -1.0 / (tab.embedded_order + 1)]
        self.TMH[:] = tab.m_hat
        self.HB[:] = self.h
        self.JAGE[:, _J_MAX] = self.plants[0].jacobian_reuse
        if self.plants[0].multistep is not None:
            self.MSW[:] = self.plants[0].multistep.table()
        if self.native is not None:
            self.NFN[:] = [self.native.aba_address, self.native.derivatives_address,
                           self.native.aba_minv_address]
        self.T[:] = np.arange(N) * dt
        self.REF[:] = sample_reference(reference, self.T)
        self.ENV[:] = sample_envelope(envelope, self.T)
        self.TA[:], self.TC[:], self.TM[:] = tab.a, tab.c, tab.m
        self.NEWEVAL[:] = self.new_eval
        self.LAWFN[:] = law_addresses(ctrl0)
        for b, (p, x) in enumerate(zip(params, states, strict=True)):
            self.LSZ[b] = [p.size, x.size]
            self.LP[b, :p.size] = p
        self.NIDX[:] = nidx
        if noise_rows:
            self.NOISE[:] = np.stack(noise_rows)
        if dtab is not None:
            self.DTAB[:] = dtab
        self.LIMIT[:] = np.inf
        self.use_dtab = dtab is not None
        for i in delayed:
            if i < N:
                self.DELAYED[i] = 1
        for i in dropped:
            if i < N:
                self.DROPPED[i] = 1
        self.models = [p._model for p in self.plants]
        self.datas = [p._data for p in self.plants]
        for b, (e, p) in enumerate(zip(elements, self.plants, strict=True)):
            self._set_plant(b, p)
            dp = disturbance_params(e.disturbance, n)
            if dp is None and dtab is None:
                raise ScenarioError("a batch element needs a cosine or no disturbance",
                                    key="disturbance")
            if dp is not None:
                self.DIST[b] = dp
            if e.torque_limit is not None:
                self.LIMIT[b] = np.broadcast_to(np.asarray(e.torque_limit, dtype=float), (n,))
        self.q0 = np.asarray(q0, dtype=float)
        # Groups of consecutive elements sharing one Pinocchio model: their stage ABAs go to
        # one abaInParallel call (a ModelPool holds one model per *thread*, so a group is
        # one model); singletons call pinocchio.aba (read through Data.ddq).
        self.groups: list[tuple[int, int, Any]] = []
        self.singles: list[int] = list(range(B))
        if self.parallel and self.native is None:
            self.singles = []
            b = 0
            while b < B:
                g1 = b + 1
                while g1 < B and self.models[g1] is self.models[b]:
                    g1 += 1
                if g1 - b > 1:
                    pool = pin.ModelPool(self.models[b], max(1, threads))
                    self.groups.append((b, g1, pool))
                    self.ACCSEL[b:g1] = 1
                else:
                    self.singles.append(b)
                b = g1
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.ACTIVE[:] = 1
        self.STAT[:] = 0
        self.STAT[:, _S_ACTIVE] = 1
        self.STAT[:, _S_VK] = -1
        self.STAT[:, _S_VJ] = -1
        self.STAT[:, _S_DSTEP] = -1
        self.STATF[:] = 0.0
        self.ACC[:] = 0.0
        self.ACC[:, _A_MARG] = np.inf
        self.LAB[:] = -1
        self.REC[:] = 0.0
        del n
        self.LX[:] = 0.0
        self.SUBC[:] = 0
        self.HB[:] = self.h
        for b, (e, p) in enumerate(zip(self.elements, self.plants, strict=True)):
            st = p.equilibrium_state(self.q0)
            self.X[b] = st.x
            ms = p.multistep  # chosen at the start state (only the native loop runs it)
            self.MSI[b] = 0
            self.MSI[b, 2] = int(ms is not None and self.native is not None
                                 and ms.selects(p, st.x, self.dt))
            self.TAUM[b] = p.holding_torque(self.q0)
            self.PREV[b, 0], self.PREV[b, 1] = st.q, st.dq
            x = self._initial_law_state(e, p, self.q0)
            self.LX[b, :x.size] = x

    @staticmethod
    def _initial_law_state(e: Element, plant: FlexiblePlant, q0: np.ndarray) -> np.ndarray:
        """The controller's state at rest at q0, holding the arm (SPEC section 1, Start)."""
        return np.ascontiguousarray(
            e.controller.initial_state(q0, plant.holding_torque(q0)), dtype=float)

    # ------------------------------------------------------------------ the loop
    def run(self, progress: Any = None, switches: list[tuple[float, list[FlexiblePlant]]]
            | None = None) -> float:
        """Run every element to its end; returns the wall time of the loop [s].

        Per sample: ``computeABADerivatives`` per element, then stage kernels with one
        ``aba`` (per element, or ``abaInParallel`` on the pool) before each stage that needs
        a new evaluation; the last stage's kernel also checks divergence and runs the
        controller of the next sample."""
        if self.native is not None:
            return self._run_native(progress, switches)
        K, T, dt = self.K, self.T, self.dt
        wf, wi, off = self.wf, self.wi, self.off
        active = self.ACTIVE
        stages, substeps = self.tab.stages, self.substeps
        new_eval = self.new_eval
        cad, aba, world = pin.computeABADerivatives, pin.aba, pin.Convention.WORLD
        minv = pin.computeMinverse
        models, datas = self.models, self.datas
        PQ, PV, PT = self.PIN[0], self.PIN[1], self.PIN[2]
        pq, pv, pt = list(PQ), list(PV), list(PT)
        threads = self.threads
        ACCA = self.ACCA
        groups = [(pool, PQ[g0:g1].T, PV[g0:g1].T, PT[g0:g1].T, ACCA[g0:g1].T)
                  for g0, g1, pool in self.groups]
        singles_all = set(self.singles)
        abap = pin.abaInParallel
        k_stage0, k_stage, k_final, k_control = _k_stage0, _k_stage, _k_final, _k_control
        k_sub = _k_substep_inputs
        jage = self.JAGE
        switches = list(switches or [])
        last_stage = stages - 1
        wall0 = time.perf_counter()
        stopped = k_control(wf, wi, off, 0)
        idx = [b for b in range(self.B) if active[b]]
        sidx = [b for b in idx if b in singles_all]
        for k in range(K):
            if not idx:
                break
            if substeps is None:
                if self._ec_period_python(k, idx):
                    idx = [b for b in range(self.B) if active[b]]
                    sidx = [b for b in idx if b in singles_all]
                last_stage_done = True
            else:
                last_stage_done = False
                for sub in range(substeps):
                    if sub > 0:
                        k_sub(wf, wi, off)
                    for b in idx:
                        if jage[b, 0] == 0:
                            cad(models[b], datas[b], pq[b], pv[b], pt[b])
                        else:
                            aba(models[b], datas[b], pq[b], pv[b], pt[b], world)
                            minv(models[b], datas[b])
                    k_stage0(wf, wi, off, False)
                    for b in idx:
                        _jacobian_aged(b, True, jage)
                    for i in range(1, stages):
                        if new_eval[i]:
                            for pool, gq, gv, gt, ga in groups:
                                abap(threads, pool, gq, gv, gt, ga)
                            for b in sidx:
                                aba(models[b], datas[b], pq[b], pv[b], pt[b], world)
                        if i < last_stage:
                            k_stage(wf, wi, off, i, False, False)
                        elif sub < substeps - 1:
                            k_stage(wf, wi, off, i, True, False)
                self.SUBC[idx, 0] += substeps
                self.SUBC[idx, 2] = substeps
            fuse = not switches
            stopped = k_final(wf, wi, off, last_stage, k, fuse, last_stage_done)
            if not fuse:
                while switches and T[k + 1] >= switches[0][0] - 1e-12 * dt:
                    for b, plant in enumerate(switches.pop(0)[1]):
                        self._set_plant(b, plant)
                stopped += k_control(wf, wi, off, k + 1)
            if stopped:
                idx = [b for b in range(self.B) if active[b]]
                sidx = [b for b in idx if b in singles_all]
            if progress is not None and k % 200 == 0:
                progress(min(200, K - k))
        return time.perf_counter() - wall0

    def _run_native(self, progress: Any, switches: list[tuple[float, list[FlexiblePlant]]]
                    | None, chunk: int = 1000) -> float:
        """:meth:`run` with the whole time loop compiled (:func:`_k_run`), in chunks of at
        most ``chunk`` steps sized to about :data:`CHUNK_SECONDS` each (one step first); a
        chunk ends at each scheduled plant switch, and early on a signal (polled inside the
        loop, :mod:`cdm_arm.plant.kernels.interrupt`): its handler runs at the next bytecode, or, if
        it does not raise, the period resumes at the next call."""
        K, T, dt, wf, wi, off = self.K, self.T, self.dt, self.wf, self.wi, self.off
        switches, wall0 = list(switches or []), time.perf_counter()
        _k_control(wf, wi, off, 0)
        k, size = 0, 1
        with watch_signals(self.IHDR):
            while k < K and self.ACTIVE.any():
                t0 = time.perf_counter()
                k1, switch = min(K, k + size), False
                if switches:  # the switch applies after the first step whose end reaches it
                    k_sw = max(k, int(np.searchsorted(T[1:], switches[0][0] - 1e-12 * dt)))
                    if k_sw < k1:
                        k1, switch = k_sw + 1, True
                done = int(_k_run(wf, wi, off, k, k1, not switch))
                if self.IHDR[_H_STOP]:
                    self.IHDR[_H_STOP] = 0
                elif switch and done == k1:
                    while switches and T[k1] >= switches[0][0] - 1e-12 * dt:
                        for b, plant in enumerate(switches.pop(0)[1]):
                            self._set_plant(b, plant)
                    _k_control(wf, wi, off, k1)
                if progress is not None:
                    progress(done - k)
                if done > k:
                    per_step = max(time.perf_counter() - t0, 1e-9) / (done - k)
                    size = max(1, min(chunk, int(CHUNK_SECONDS / per_step)))
                k = done
        return time.perf_counter() - wall0
