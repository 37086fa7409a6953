"""The plant alone on the engine's kernels (issue 13, item 5): :meth:`FlexiblePlant.step` and
:meth:`FlexiblePlant.rollout` from Python run the same compiled control period as the fused
loop (:func:`cdm_arm.plant.kernels.period._period`, batch of one, Pinocchio through the native
shim), so a user's own Python controller gets the engine's plant speed. A workspace laid out as the
engine's (:mod:`.layout`, B = 1, one sample) keeps the dispatch to a few arguments.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Any

import numba as nb
import numpy as np

from ..errors import DIVERGENCE_LIMIT, SimulationDiverged, StepSizeTooSmall
from . import native as _native
from .kernels.adams import _M_AGE, _M_HAVE, _M_NODES, _M_ON, _NMSI, _NMSV, _ms_period
from .kernels.layout import (
    _ACCA,
    _ACCSEL,
    _ACTIVE,
    _C_ACC,
    _C_MAX,
    _C_REJ,
    _DFR,
    _DONE,
    _E_ATOL,
    _E_EXP,
    _E_GROW,
    _E_MIN,
    _E_RTOL,
    _E_SAFE,
    _E_SHRINK,
    _ECP,
    _F,
    _F_DT,
    _F_DV,
    _HB,
    _HDR,
    _IHDR,
    _J_AGE,
    _J_CARRY,
    _J_MAX,
    _JAGE,
    _JW,
    _KS,
    _LU,
    _MSD,
    _MSG,
    _MSI,
    _MSM,
    _MSP,
    _MSU,
    _MSV,
    _MSW,
    _NAT,
    _NEWEVAL,
    _NFN,
    _NIHDR,
    _NPP,
    _NSTAT,
    _NSTATF,
    _OUT,
    _PIN,
    _PIV,
    _PP,
    _PTRS,
    _REJL,
    _S_DIDX,
    _S_DKIND,
    _STAT,
    _STATF,
    _STEPM,
    _STRD,
    _SUBC,
    _TA,
    _TAUM,
    _TC,
    _TD,
    _TM,
    _TMH,
    _X,
    _XI,
    _XN,
    F_NAMES,
    I_NAMES,
    MS_NODES,
    allocate,
    f_shapes,
    i_shapes,
)
from .kernels.pointers import _v1, _v2, _v3
from .kernels.rosenbrock import _after_step, _pin_inputs

if TYPE_CHECKING:  # annotations only: flexible imports this module on first use
    from .flexible import FlexiblePlant

__all__ = ["CompiledStepper", "native_library"]


def native_library() -> Any:
    """The native shim, or None (then FlexiblePlant steps in NumPy, with a warning once)."""
    lib = _native.load()
    if lib is None:
        global _WARNED
        if not _WARNED:
            _WARNED = True
            warnings.warn(f"FlexiblePlant: compiled step unavailable ({_native.status()}); "
                          "using the NumPy step", stacklevel=4)
    return lib


_WARNED = False


@nb.njit(cache=True, inline="always")
def _begin(wf, wi, off, x0, t0, dt, fresh):
    """Start from x0 at t0 with period dt: the element active, its counters cleared, and the
    integrator's memory (the reused link derivatives, the carried first sub-step) dropped
    unless the step continues the last one: it serves only a step that starts where the last
    one ended (FlexiblePlant's _StepMemory rule; ``fresh``: t0 is not the last end, else x0
    is compared with it here)."""
    ih = _v1(wi, off, _IHDR, 4)
    n, substeps = ih[0], ih[3]
    hdr = _v1(wf, off, _HDR, 16)
    X, HB = _v2(wf, off, _X, 1, 4 * n), _v1(wf, off, _HB, 1)
    JW, JAGE = _v2(wf, off, _JW, 1, 1), _v2(wi, off, _JAGE, 1, 2)
    STAT, SUBC = _v2(wi, off, _STAT, 1, _NSTAT), _v2(wi, off, _SUBC, 1, 4)
    for r in range(4 * n):
        if fresh:
            break
        fresh = not (x0[r] == X[0, r])
    if fresh:
        JAGE[0, _J_AGE] = 0
        JW[0, _J_CARRY] = 0.0
        MSI = _v2(wi, off, _MSI, 1, _NMSI)
        MSI[0, _M_NODES] = 0
        MSI[0, _M_HAVE] = 0
        MSI[0, _M_AGE] = 0
    for r in range(4 * n):
        X[0, r] = x0[r]
    hdr[0] = dt
    hdr[5] = t0
    HB[0] = dt / (substeps if substeps > 0 else 1)
    _v1(wi, off, _ACTIVE, 1)[0] = 1
    for c in range(_NSTAT):
        STAT[0, c] = 0
    for c in range(4):
        SUBC[0, c] = 0


@nb.njit(cache=True)
def _k_step(wf, wi, off, x0, tau, td, t0, dt, fresh, xs):
    """One period from x0 at t0 (:func:`_begin`) with the held inputs tau, td; xs[1] = the
    state after it. Returns 1, or 0 if the element stopped."""
    _begin(wf, wi, off, x0, t0, dt, fresh)
    n = tau.shape[0]
    return _periods(wf, wi, off, tau.reshape((1, n)), td.reshape((1, n)), xs)


@nb.njit(cache=True)
def _k_rollout(wf, wi, off, x0, taus, tds, t0, dt, fresh, xs):
    """Periods k = 0 .. K-1 from x0 at t0 (:func:`_begin`) with the held inputs taus[k],
    tds[k]; xs[k + 1] = the state after period k. Returns the number of periods done (fewer
    if the element stopped)."""
    _begin(wf, wi, off, x0, t0, dt, fresh)
    return _periods(wf, wi, off, taus, tds, xs)


@nb.njit(cache=True, inline="always")
def _periods(wf, wi, off, taus, tds, xs):
    """Periods k = 0 .. K-1 from X with the held inputs taus[k], tds[k]; xs[k + 1] = the state
    after period k. Returns the number of periods done (fewer if the element stopped).
    Header: HDR = [dt, -, gamma, -, -, t0], IHDR = [n, s, error control, fixed sub-steps]."""
    hdr = _v1(wf, off, _HDR, 16)
    ih = _v1(wi, off, _IHDR, 4)
    ih_all = _v1(wi, off, _IHDR, _NIHDR)  # signals are not watched here (_H_SIGFD = 0)
    dt, gamma, t0 = hdr[0], hdr[2], hdr[5]
    n, s, ec, substeps = ih[0], ih[1], ih[2] != 0, ih[3]
    m = 4 * n
    active, stepm = _v1(wi, off, _ACTIVE, 1), _v1(wi, off, _STEPM, 1)
    X, XN, XI = _v2(wf, off, _X, 1, m), _v2(wf, off, _XN, 1, m), _v2(wf, off, _XI, 1, m)
    KS, F = _v3(wf, off, _KS, 1, s, m), _v2(wf, off, _F, 1, m)
    LU, PIV = _v3(wf, off, _LU, 1, 3 * n + 4, n), _v2(wi, off, _PIV, 1, n)
    PP, TAUM, TD = _v3(wf, off, _PP, 1, _NPP, n), _v2(wf, off, _TAUM, 1, n), _v2(wf, off, _TD,
                                                                                  1, n)
    PIN, PTRS = _v3(wf, off, _PIN, 3, 1, n), _v2(wi, off, _PTRS, 1, 4)
    STRD, DFR = _v2(wi, off, _STRD, 1, 2), _v2(wf, off, _DFR, 1, n)
    ACCA, ACCSEL = _v2(wf, off, _ACCA, 1, n), _v1(wi, off, _ACCSEL, 1)
    TA, TC, TM = _v2(wf, off, _TA, s, s), _v2(wf, off, _TC, s, s), _v1(wf, off, _TM, s)
    TMH, HB, DONE = _v1(wf, off, _TMH, s), _v1(wf, off, _HB, 1), _v1(wf, off, _DONE, 1)
    REJL, SUBC, ECP = _v1(wi, off, _REJL, 1), _v2(wi, off, _SUBC, 1, 4), _v1(wf, off, _ECP, 7)
    STAT, STATF = _v2(wi, off, _STAT, 1, _NSTAT), _v2(wf, off, _STATF, 1, _NSTATF)
    nat, fn = _v2(wi, off, _NAT, 1, 7), _v1(wi, off, _NFN, 3)
    ne = _v1(wi, off, _NEWEVAL, s)
    JW, JAGE = _v2(wf, off, _JW, 1, 1), _v2(wi, off, _JAGE, 1, 2)
    MSG, MSU = _v3(wf, off, _MSG, 1, MS_NODES, m), _v3(wf, off, _MSU, 1, MS_NODES, n)
    MSD, MSW = _v3(wf, off, _MSD, 1, MS_NODES, n), _v2(wf, off, _MSW, 7, MS_NODES)
    MSV, MSI = _v3(wf, off, _MSV, 1, _NMSV, m), _v2(wi, off, _MSI, 1, _NMSI)
    MSM, MSP = _v1(wi, off, _MSM, 1), _v3(wf, off, _MSP, 1, MS_NODES, 2 * n)
    limit = 1e10
    for k in range(taus.shape[0]):
        for j in range(n):
            TAUM[0, j] = taus[k, j]
            TD[0, j] = tds[k, j]
        _pin_inputs(X[0], PP[0], TD[0], TAUM[0], PIN[0, 0], PIN[1, 0], PIN[2, 0], n)
        t = t0 + k * dt
        _ms_period(MSG, MSU, MSD, MSP, MSW, MSV, MSI, MSM, ec, substeps, active, stepm, X, XN,
                   XI, KS, F, LU, PIV, PP, TAUM, TD, PIN, PTRS, STRD, DFR, ACCA, ACCSEL, JW,
                   JAGE, TA, TC, TM, TMH, HB, DONE, REJL, SUBC, ECP, STAT, STATF, nat, fn, ne,
                   gamma, t, dt, k, limit, n, ih_all)
        _after_step(active, X, PP, TAUM, TD, PIN, STAT, STATF, t + dt, k, limit, n)
        if active[0] == 0:
            return k
        for r in range(m):
            xs[k + 1, r] = X[0, r]
    return taus.shape[0]


class CompiledStepper:
    """The compiled plant of one :class:`FlexiblePlant` (its arm, tableau and mode).

    Args:
        plant: The plant whose integrator and parameters it runs.
        lib: The native shim (:func:`cdm_arm.plant.native.load`).
    """

    def __init__(self, plant: FlexiblePlant, lib: Any) -> None:
        if DIVERGENCE_LIMIT != 1e10:
            raise RuntimeError("the compiled plant's divergence limit is 1e10")
        self.plant = plant
        tab = plant.tableau
        n = self.n = plant.n
        s = self.s = tab.stages
        fsh = f_shapes(1, n, 1, s, 1, 1, 1, 1, 1, 1, 1)
        ish = i_shapes(1, n, 1, s)
        self.wf, self.wi, self.off, views = allocate(fsh, ish)
        f = {name: views[name] for name in F_NAMES}
        g = {name: views[name] for name in I_NAMES}
        self.f, self.g = f, g
        f["PP"][0] = np.stack([plant._J, plant._dm, plant._ds, plant._ks, plant._Fv, plant._Fc,
                               plant._vs])
        f["TA"][:], f["TC"][:], f["TM"][:], f["TMH"][:] = tab.a, tab.c, tab.m, tab.m_hat
        g["NEWEVAL"][:] = [tab.new_evaluation(i) for i in range(s)]
        ctl = plant.control
        f["ECP"][[_E_RTOL, _E_ATOL, _E_SAFE, _E_GROW, _E_SHRINK, _E_MIN, _E_EXP]] = [
            ctl.rtol, ctl.atol, ctl.safety, ctl.max_growth, ctl.max_shrink, ctl.min_step,
            -1.0 / (tab.embedded_order + 1)]
        self._nmodel = lib.model(plant._model)  # kept: the native model lives with it
        base, ptr = self.wf.ctypes.data, lambda i: base + 8 * int(i)
        out = self.off[_OUT]
        g["PTRS"][0] = [ptr(out + n), ptr(out + n + n * n), ptr(out + n + 2 * n * n), ptr(out)]
        g["STRD"][0] = [n, 1]
        g["NAT"][0] = [self._nmodel.handle, self._nmodel.new_data(),
                       *(ptr(self.off[_PIN] + r * n) for r in range(3)), ptr(out), ptr(out)]
        g["NFN"][:] = [lib.aba_address, lib.derivatives_address, lib.aba_minv_address]
        g["JAGE"][0, _J_MAX] = plant.jacobian_reuse
        f["HDR"][[0, 2]] = [0.0, float(tab.gamma)]
        g["IHDR"][:4] = [n, s, int(plant.substeps is None), plant.substeps or 0]
        if plant.multistep is not None:
            f["MSW"][:] = plant.multistep.table()
        self.X, self.SUBC = f["X"], g["SUBC"]
        self._xs1 = np.empty((2, 4 * n))
        self._ms_dt = math.nan
        self._t_end = math.nan

    def step(self, t0: float, x0: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray,
             dt: float) -> np.ndarray:
        """The state after one period (a new read-only array). Raises the plant's divergence
        errors."""
        fresh = t0 != self._t_end
        self._select(x0, dt, fresh)
        xs = self._xs1
        self._t_end = math.nan
        if _k_step(self.wf, self.wi, self.off, x0, tau_m, tau_d, t0, dt, fresh, xs) < 1:
            raise self._divergence()
        self._t_end = t0 + dt
        x = xs[1].copy()
        x.setflags(write=False)
        return x

    def rollout(self, t0: float, x0: np.ndarray, taus: np.ndarray, tds: np.ndarray,
                dt: float) -> tuple[np.ndarray, tuple[int, int, int]]:
        """States after each period, shape ``(K + 1, 4n)`` (row 0 = x0), and the sub-steps
        (accepted, most in one period, rejected). Raises the plant's divergence errors."""
        fresh = t0 != self._t_end
        self._select(x0, dt, fresh)
        xs = np.empty((len(taus) + 1, x0.size))
        xs[0] = x0
        self._t_end = math.nan
        done = _k_rollout(self.wf, self.wi, self.off, x0, np.ascontiguousarray(taus),
                          np.ascontiguousarray(tds), t0, dt, fresh, xs)
        c = self.SUBC[0]
        counts = (int(c[_C_ACC]), int(c[_C_MAX]), int(c[_C_REJ]))
        if done < len(taus):
            raise self._divergence()
        t_end = t0
        for _ in range(len(taus)):  # as FlexiblePlant's states add up their times
            t_end += dt
        self._t_end = t_end
        return xs, counts

    def _select(self, x0: np.ndarray, dt: float, fresh: bool) -> None:
        """Whether the multistep method runs from x0 with period dt (chosen at a fresh start
        or a new dt: :meth:`~cdm_arm.plant.multistep.MultistepMethod.selects`)."""
        ms = self.plant.multistep
        if ms is not None and (fresh or dt != self._ms_dt):
            self.g["MSI"][0] = 0  # a new start or dt: a new history
            self.g["MSI"][0, _M_ON] = int(ms.selects(self.plant, x0, dt))
            self._ms_dt = dt

    def _divergence(self) -> SimulationDiverged:
        st, stf = self.g["STAT"][0], self.f["STATF"][0]
        i, n = int(st[_S_DIDX]), self.n
        variable = ("q", "theta", "dq", "dtheta")[i // n]
        joint = self.plant.arm.joint_names[i % n]
        if int(st[_S_DKIND]) == 3:
            return StepSizeTooSmall(variable, joint, float(stf[_F_DT]), float(stf[_F_DV]),
                                    self.plant.control.min_step)
        return SimulationDiverged(variable, joint, float(stf[_F_DT]), float(stf[_F_DV]))
